"""What bounds the one-core `fuse` figures (issue 22 item 6): the physical floors on this machine.

    .venv/bin/python bench/bench_bounds.py [--frames 300] [--repeats 5]

The bench bag of the ``fuse`` section (bench_fuse.simulate_bag: ``frames`` corridor frames of
28,800 points from t = 10 s, radar, /tf, /odom) is simulated into a zstd MCAP, and measured,
one core (the caller pins), best of ``repeats``:

- zstd: every Chunk record of the MCAP is read with the mcap library (``StreamReader``,
  ``emit_chunks``) and decompressed with the call mcap's reader makes (``zstandard.decompress``
  with the chunk's uncompressed size); the rate is MB/s of uncompressed output, and ms/frame the
  bag's uncompressed bytes per LiDAR frame (every topic: a chunk holds them all) over that
  rate. The CRC-32 of the uncompressed chunks (zlib, checked by every reader here) the same way;
- memory bandwidth: ``numpy.copyto`` of a 256 MB array into another (each byte read once and
  written once); the ms/frame it implies is one cloud's bytes (``len(msg.data)``) read once and
  written once at that rate, the least a cloud's trip from the page cache into a Cloud can cost;
- the CDR walk: rosbags' ``deserialize_cdr`` of one bench PointCloud2 (from its serialized
  bytes, a memoryview as the reader passes it), and the package's own parser
  (``scanfusion_cli.io.pointcloud2.parse``, what the readers use since issue 22, where it
  exists), against a numpy view of its point data: the
  fields before the data walked with struct (:func:`cdr_cloud_view`, offsets by the CDR rules)
  and ``numpy.frombuffer`` over the rest; the ROS 1 bytes of the same cloud (a small ``.bag``
  simulated alike) with ``deserialize_ros1`` against :func:`ros1_cloud_view`. Each view is
  checked against the deserialised message's data;
- the writer: the bench bag is fused into an MCAP (zstd) and a ROS 1 bag (uncompressed); every
  ROS message of each output (the 14 scans of each frame and the passed-through /tf, /tf_static,
  /odom) is read back as its serialized bytes and put again, pre-encoded, into a fresh writer of
  the same kind (``scanfusion_cli.io.open_writer``, ``BagWriter.put``; open to close, close's
  fsync and rename included); ms/frame is that time over the LiDAR frames.

:func:`run` is what bench/run_bench.py calls (section ``bounds``).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

CLOUD = "sensor_msgs/msg/PointCloud2"
MEM_BYTES = 256 * 2**20


def best_of(fn: Callable[[], object], repeats: int, number: int = 1) -> float:
    """Seconds per call of ``fn``: the best of ``repeats`` runs of ``number`` calls."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return min(times)


# ------------------------------------------------------------------------------- zstd
def zstd_rate(mcap: Path, repeats: int) -> dict[str, Any]:
    """Decompression (and CRC-32) rate over the MCAP's own chunks."""
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with mcap.open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    kinds = sorted({c.compression for c in chunks})
    if kinds != ["zstd"]:
        raise RuntimeError(f"{mcap}: chunks compressed {kinds}, not zstd")
    unc = sum(c.uncompressed_size for c in chunks)
    packed = sum(len(c.data) for c in chunks)
    t_dec = best_of(lambda: [zstandard.decompress(c.data, c.uncompressed_size)
                             for c in chunks], repeats)
    raws = [zstandard.decompress(c.data, c.uncompressed_size) for c in chunks]
    t_crc = best_of(lambda: [zlib.crc32(r) for r in raws], repeats)
    return {"chunks": len(chunks), "uncompressed_bytes": unc, "compressed_bytes": packed,
            "decompress_s": t_dec, "crc_s": t_crc, "zstd_mb_per_s": unc / t_dec / 1e6,
            "crc_mb_per_s": unc / t_crc / 1e6, "zstandard": zstandard.__version__}


# --------------------------------------------------------------------- memory bandwidth
def copy_rate(repeats: int, nbytes: int = MEM_BYTES) -> dict[str, Any]:
    """GB/s of numpy.copyto between two ``nbytes`` arrays (each byte read and written once)."""
    src = np.ones(nbytes // 8)
    dst = np.empty_like(src)
    t = best_of(lambda: np.copyto(dst, src), repeats)
    return {"bytes": int(src.nbytes), "copy_s": t, "copy_gb_per_s": src.nbytes / t / 1e9}


# ------------------------------------------------------------------------- the walks
def _align(pos: int, n: int) -> int:
    """CDR aligns to the data's size, counted from after the 4-byte encapsulation header."""
    return 4 + ((pos - 4 + n - 1) // n) * n


def cdr_cloud_view(raw: memoryview) -> npt.NDArray[np.uint8]:
    """The point bytes of a CDR (little-endian) PointCloud2 as a numpy view of ``raw``: the
    header, sizes and fields walked with struct, no copy."""
    u32 = struct.Struct("<I").unpack_from
    pos = 4 + 8  # encapsulation, stamp (int32 sec, uint32 nanosec)
    pos += 4 + u32(raw, pos)[0]  # frame_id: length (with its NUL) and the bytes
    pos = _align(pos, 4) + 8  # height, width
    (nfields,) = u32(raw, pos)
    pos += 4
    for _ in range(nfields):
        pos = _align(pos, 4)
        pos += 4 + u32(raw, pos)[0]  # name
        pos = _align(pos, 4) + 4 + 1  # offset, datatype
        pos = _align(pos, 4) + 4  # count
    pos += 1  # is_bigendian
    pos = _align(pos, 4) + 8  # point_step, row_step
    (n,) = u32(raw, pos)
    return np.frombuffer(raw, np.uint8, n, pos + 4)


def ros1_cloud_view(raw: memoryview) -> npt.NDArray[np.uint8]:
    """The same for a ROS 1 PointCloud2 (no alignment, strings without NUL)."""
    u32 = struct.Struct("<I").unpack_from
    pos = 12  # seq, stamp secs, nsecs
    pos += 4 + u32(raw, pos)[0]  # frame_id
    pos += 8  # height, width
    (nfields,) = u32(raw, pos)
    pos += 4
    for _ in range(nfields):
        pos += 4 + u32(raw, pos)[0] + 4 + 1 + 4  # name, offset, datatype, count
    pos += 1 + 8  # is_bigendian, point_step, row_step
    (n,) = u32(raw, pos)
    return np.frombuffer(raw, np.uint8, n, pos + 4)


def _first_cloud_cdr(mcap: Path) -> bytes:
    from mcap.reader import make_reader

    from scanfusion_cli.contract import LIDAR_TOPIC

    with mcap.open("rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=[LIDAR_TOPIC]):
            return bytes(m.data)
    raise RuntimeError(f"{mcap}: no cloud")


def _first_cloud_ros1(bag: Path) -> bytes:
    from rosbags.rosbag1 import Reader

    from scanfusion_cli.contract import LIDAR_TOPIC

    with Reader(bag) as r:
        for _, _, raw in r.messages([c for c in r.connections if c.topic == LIDAR_TOPIC]):
            return bytes(raw)
    raise RuntimeError(f"{bag}: no cloud")


def walks(mcap: Path, ros1_bag: Path, repeats: int) -> dict[str, Any]:
    """ms of deserialising one cloud with rosbags against a numpy view of its data."""
    from scanfusion_cli.io.typestore import ros1_store, ros2_store

    out: dict[str, Any] = {}
    for kind, raw_b, store, deser, view in (
            ("cdr", _first_cloud_cdr(mcap), ros2_store(), "deserialize_cdr", cdr_cloud_view),
            ("ros1", _first_cloud_ros1(ros1_bag), ros1_store(), "deserialize_ros1",
             ros1_cloud_view)):
        raw = memoryview(raw_b)
        fn = getattr(store, deser)
        msg = fn(raw, CLOUD)
        data = np.asarray(msg.data, dtype=np.uint8)
        if not np.array_equal(view(raw), data):
            raise RuntimeError(f"the {kind} view of the cloud is not its data")
        out[kind] = {"message_bytes": len(raw_b), "cloud_bytes": int(data.size),
                     "points": int(msg.width * msg.height), "point_step": int(msg.point_step),
                     "rosbags_ms": 1e3 * best_of(partial(fn, raw, CLOUD), repeats, 200),
                     "view_ms": 1e3 * best_of(partial(view, raw), repeats, 200),
                     "reader_ms": _reader_ms(store, raw, kind == "ros1", data, repeats)}
    return out


def _reader_ms(store: Any, raw: memoryview, ros1: bool, data: npt.NDArray[np.uint8],
               repeats: int) -> float | None:
    """ms of the package's own PointCloud2 parser (io.pointcloud2.parse, issue 22), None where
    the package has none or it declines the record."""
    try:
        from scanfusion_cli.io import pointcloud2
    except ImportError:
        return None
    msg = pointcloud2.parse(store, CLOUD, raw, ros1)
    if msg is None:
        return None
    if not np.array_equal(np.asarray(msg.data), data):
        raise RuntimeError("io.pointcloud2.parse gave other data than rosbags")
    return 1e3 * best_of(partial(pointcloud2.parse, store, CLOUD, raw, ros1), repeats, 200)


# ------------------------------------------------------------------------------ writer
def _raw_mcap(path: Path) -> list[tuple[str, str, int, bytes]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return [(ch.topic, sch.name, m.log_time, bytes(m.data))
                for sch, ch, m in make_reader(f).iter_messages(log_time_order=True)
                if sch is not None and ch.message_encoding == "cdr"]


def _raw_ros1(path: Path) -> list[tuple[str, str, int, bytes]]:
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        return [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in r.messages()]


def writer_cost(src: Path, tmp: Path, repeats: int) -> dict[str, Any]:
    """ms/frame of putting the pre-encoded messages of fuse's outputs into fresh writers."""
    from scanfusion_cli.contract import LASER_SCAN
    from scanfusion_cli.io import open_writer
    from scanfusion_cli.pipeline import fuse

    out: dict[str, Any] = {}
    for fmt, suffix, read in (("mcap", ".mcap", _raw_mcap), ("bag", ".bag", _raw_ros1)):
        fused = tmp / f"fused{suffix}"
        res = fuse(src, fused, force=True)
        msgs = read(fused)
        dst = tmp / f"again{suffix}"

        def put_all(dst: Path = dst, msgs: list[tuple[str, str, int, bytes]] = msgs,
                    fmt: str = fmt) -> None:
            with open_writer(dst, fmt, force=True) as w:
                for topic, msgtype, t, data in msgs:
                    w.put(topic, msgtype, t, data)

        t = best_of(put_all, repeats)
        frames = res.scans.frames
        scans = sum(1 for m in msgs if m[1] == LASER_SCAN)
        out[fmt] = {"frames": frames, "messages": len(msgs),
                    "scans_per_frame": scans / frames,
                    "others_per_frame": (len(msgs) - scans) / frames,
                    "bytes_per_frame": sum(len(m[3]) for m in msgs) / frames,
                    "put_s": t, "ms_per_frame": 1e3 * t / frames,
                    "output_bytes": fused.stat().st_size}
        fused.unlink()
        dst.unlink()
    return out


# --------------------------------------------------------------------------------- run
def run(frames: int = 300, repeats: int = 5) -> dict[str, Any]:
    """Every floor of the module doc, with the per-frame figures derived from them."""
    import bench_fuse

    from scanfusion_cli.contract import LIDAR_TOPIC

    with tempfile.TemporaryDirectory(prefix="bench_bounds_") as tmp:
        d = Path(tmp)
        bag = d / "corridor.mcap"
        info = bench_fuse.simulate_bag(bag, frames)
        small = d / "small.bag"
        bench_fuse.simulate_bag(small, 3)
        z = zstd_rate(bag, repeats)
        mem = copy_rate(repeats)
        walk = walks(bag, small, repeats)
        wr = writer_cost(bag, d, repeats)
        from scanfusion_cli.io import open_bag

        with open_bag(bag) as b:
            lidar = next(t.count for t in b.info.topics if t.name == LIDAR_TOPIC)
    cloud = walk["cdr"]["cloud_bytes"]
    per_frame = z["uncompressed_bytes"] / lidar
    return {
        "frames": lidar, "repeats": repeats, "bag": info, "zstd": z, "memory": mem,
        "walks": walk, "writer": wr,
        "zstd_bytes_per_frame": per_frame,
        "zstd_ms_per_frame": 1e3 * per_frame / (z["zstd_mb_per_s"] * 1e6),
        "crc_ms_per_frame": 1e3 * per_frame / (z["crc_mb_per_s"] * 1e6),
        "zstd_cloud_ms_per_frame": 1e3 * walk["cdr"]["message_bytes"]
        / (z["zstd_mb_per_s"] * 1e6),
        "memory_ms_per_frame": 1e3 * cloud / (mem["copy_gb_per_s"] * 1e9),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(json.dumps(run(args.frames, args.repeats), indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
