"""Read benchmark: scanfusion's reader against the bare-library floor, per input format.

A run of ``frames`` XYZIRT clouds of ``points`` points at 10 Hz (plus a 200-beam LaserScan
after each) is written with the libraries' own writers (tests/helpers/bagfactory.py) in a temporary
directory, once per format, and read back with only the LiDAR topic selected:

(a) floor: a bare rosbags ``AnyReader`` loop that deserialises every cloud
    (``reader.deserialize``). AnyReader refuses a ros1-profile MCAP, so its floor is the
    equivalent bare loop: mcap's ``iter_messages`` + ``deserialize_ros1`` of a rosbags typestore
    built from the file's schema;
(b) ours: ``open_bag(path).messages([topic])`` + ``cloud_from_msg`` (the numpy conversion).

Both check every MCAP chunk's CRC (a flipped bit must not pass): rosbags' AnyReader does, and
for the ros1-profile MCAP floor mcap's reader is asked to (``validate_crcs=True``; its default
does not, and zlib's crc32 over the uncompressed chunks is about 0.1 ms per frame here, some
15 % of that floor). For the CDR formats (b) deserialises clouds and scans from a memoryview of
the record, sparing the copy of it (0.6 MB a frame) that rosbags' ``deserialize`` makes from
bytes, so (b) may come out below (a).

Repetitions are interleaved (a, b, a, b, ...) after one untimed warm-up read, and the best of
``repeats`` is kept, because the machine is noisy. ``ratio`` = time(b) / time(a) (target <= 1.2);
``ratio_cpu`` is the same ratio of the process's CPU times (a cross-check on a loaded machine).

glibc's malloc adapts its mmap threshold to the sizes freed so far, and the 0.6 MB clouds sit
on that edge: whichever loop happens to get mmap'd buffers pays a page fault per 4 KB (about
50 ms per 300 frames), and which one it is depends on what ran before. :func:`run` therefore
fixes the thresholds (``mallopt``; a no-op off glibc) so that both loops allocate alike.

    python bench/bench_read.py [frames] [points]
"""

from __future__ import annotations

import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: tests.helpers

from scanfusion_cli.io import cloud_from_msg, open_bag
from scanfusion_cli.io.typestore import normalize_typename, ros2_store
from tests.helpers.bagfactory import LIDAR_TOPIC, synthetic_run, write_bag

#: format -> (file name, label in the table)
FORMATS: dict[str, tuple[str, str]] = {
    "bag": ("run.bag", "ROS 1 bag"),
    "rosbag2-sqlite3": ("run_sqlite3", "rosbag2 sqlite3"),
    "rosbag2-mcap": ("run_mcap", "rosbag2 mcap"),
    "mcap": ("run_ros2.mcap", "bare mcap ros2"),
    "mcap-ros1": ("run_ros1.mcap", "bare mcap ros1"),
}


def floor_anyreader(path: Path, topic: str = LIDAR_TOPIC) -> int:
    """(a) for every format AnyReader opens: deserialise every cloud, nothing else."""
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path], default_typestore=ros2_store()) as reader:
        cons = [c for c in reader.connections if c.topic == topic]
        for con, _, raw in reader.messages(connections=cons):
            reader.deserialize(raw, con.msgtype)
            n += 1
    return n


def floor_mcap_ros1(path: Path, topic: str = LIDAR_TOPIC) -> int:
    """(a) for a ros1-profile MCAP: mcap's reader + rosbags' ROS 1 deserialiser, checking chunk
    CRCs as rosbags' AnyReader does for the other MCAP floors and as ours does."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    stores: dict[int, tuple[Any, str]] = {}
    n = 0
    with path.open("rb") as f:
        for schema, _, msg in make_reader(f, validate_crcs=True).iter_messages(topics=[topic]):
            if schema is None:
                raise ValueError(f"{path}: a message on {topic} without a schema")
            if schema.id not in stores:
                name = normalize_typename(schema.name)
                store = get_typestore(Stores.EMPTY)
                store.register(get_types_from_msg(schema.data.decode(), name))
                stores[schema.id] = (store, name)
            store, name = stores[schema.id]
            store.deserialize_ros1(msg.data, name)
            n += 1
    return n


def ours(path: Path, topic: str = LIDAR_TOPIC) -> int:
    """(b) scanfusion's reader and the PointCloud2 -> numpy conversion."""
    n = 0
    with open_bag(path) as bag:
        for m in bag.messages([topic]):
            cloud_from_msg(m.msg)
            n += 1
    return n


def steady_malloc() -> bool:
    """Fix glibc's mmap (32 MB) and trim (128 MB) thresholds; False where that is not glibc."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_mmap_threshold, 32 << 20)
                    and libc.mallopt(m_trim_threshold, 128 << 20))
    except (OSError, AttributeError):
        return False


def _timed(fn: Callable[[Path], int], path: Path, frames: int) -> tuple[float, float]:
    """(wall, CPU) seconds of one read. The CPU time of this process is the cross-check on a
    shared machine: it does not count the time other work held the CPU."""
    t0, c0 = time.perf_counter(), time.process_time()
    n = fn(path)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    if n != frames:
        raise RuntimeError(f"{fn.__name__} read {n} clouds of {path}, expected {frames}")
    return dt, dc


def run(frames: int = 300, points: int = 28800, repeats: int = 3) -> dict[str, Any]:
    """Measure (a) and (b) for every format; returns the numbers (nothing is written)."""
    out: dict[str, Any] = {"frames": frames, "points": points, "repeats": repeats,
                           "steady_malloc": steady_malloc(), "formats": {}}
    with tempfile.TemporaryDirectory(prefix="bench_read_") as tmp:
        for fmt, (name, label) in FORMATS.items():
            path = write_bag(Path(tmp) / name, fmt, synthetic_run(frames, points))
            size = sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() \
                else path.stat().st_size
            floor = floor_mcap_ros1 if fmt == "mcap-ros1" else floor_anyreader
            _timed(floor, path, frames)  # warm-up: page cache, lazy imports, typestores
            ta: list[float] = []
            tb: list[float] = []
            ca: list[float] = []
            cb: list[float] = []
            for _ in range(repeats):
                for fn, tt, cc in ((floor, ta, ca), (ours, tb, cb)):
                    wall, cpu = _timed(fn, path, frames)
                    tt.append(wall)
                    cc.append(cpu)
            a, b = min(ta), min(tb)
            out["formats"][fmt] = {
                "label": label, "size_mb": size / 1e6,
                "floor_fps": frames / a, "ours_fps": frames / b, "ratio": b / a,
                "floor_s": ta, "ours_s": tb,
                "floor_cpu_s": ca, "ours_cpu_s": cb, "ratio_cpu": min(cb) / min(ca),
            }
            if path.is_dir():
                for p in path.iterdir():
                    p.unlink()
                path.rmdir()
            else:
                path.unlink()
    return out


def table(res: dict[str, Any]) -> str:
    """The results as a markdown table."""
    lines = [
        f"Read benchmark: {res['frames']} frames x {res['points']:,} XYZIRT points "
        f"(+ LaserScan), best of {res['repeats']} interleaved runs",
        "",
        "| format | size (MB) | (a) floor frames/s | (b) ours frames/s | ratio b/a (time) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in res["formats"].values():
        lines.append(f"| {r['label']} | {r['size_mb']:.0f} | {r['floor_fps']:.0f} | "
                     f"{r['ours_fps']:.0f} | {r['ratio']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    print(table(run(*args)))
