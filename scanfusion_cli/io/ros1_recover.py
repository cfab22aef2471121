"""Read a ROS 1 bag whose index is missing, as ``rosbag reindex`` would.

A recorder that dies (battery, kill -9, full disk) leaves a bag whose header still says
``index_pos = 0`` or points past the end, and whose last chunk may be cut short. rosbags refuses
such a file. This reader walks the records from the start instead: every chunk is decompressed
(none, bz2 or lz4) and its connection and message records are read, until the file ends or a
record is incomplete. Everything before the damage is returned; :attr:`BagInfo.damage` says
where it stopped.

ROS 1 bag v2.0 records: ``header_len:u32, header, data_len:u32, data``; a header is a sequence of
``len:u32 name=value`` fields; op 0x03 bag header, 0x05 chunk, 0x07 connection, 0x02 message,
0x04 index, 0x06 chunk info.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from scanfusion_cli.io.reader import (
    ROS1_MAGIC,
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    TopicInfo,
)
from scanfusion_cli.io.typestore import normalize_typename

OP_MSG, OP_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONN = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
_MAX_RECORD = 1 << 31


class _Truncated(Exception):
    pass


def _fields(buf: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(buf):
        (n,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if n > len(buf) - pos:
            raise _Truncated("header field runs past its record")
        item = buf[pos:pos + n]
        pos += n
        key, sep, value = item.partition(b"=")
        if not sep:
            raise _Truncated("header field without '='")
        out[key.decode("latin-1")] = value
    return out


def _record(f: BinaryIO | memoryview, pos: int, end: int) -> tuple[dict[str, bytes], int, int, int]:
    """(header fields, data offset, data length, next position) of the record at ``pos``."""
    buf = f
    if pos + 4 > end:
        raise _Truncated("record length")
    (hlen,) = struct.unpack_from("<I", buf, pos)  # type: ignore[arg-type]
    if hlen > _MAX_RECORD or pos + 4 + hlen + 4 > end:
        raise _Truncated("record header")
    hdr = _fields(bytes(buf[pos + 4:pos + 4 + hlen]))  # type: ignore[index]
    (dlen,) = struct.unpack_from("<I", buf, pos + 4 + hlen)  # type: ignore[arg-type]
    data_at = pos + 8 + hlen
    if dlen > _MAX_RECORD or data_at + dlen > end:
        raise _Truncated("record data")
    return hdr, data_at, dlen, data_at + dlen


def _op(hdr: dict[str, bytes]) -> int:
    op = hdr.get("op")
    if op is None or len(op) != 1:
        raise _Truncated("record without op")
    return op[0]


def index_is_usable(path: Path) -> bool:
    """False when the bag header's index position is 0 or lies beyond the file."""
    try:
        with path.open("rb") as f:
            head = f.read(13 + 4096 + 64)
        if not head.startswith(ROS1_MAGIC):
            return True
        hdr, _, _, _ = _record(memoryview(head), 13, len(head))
        (index_pos,) = struct.unpack("<Q", hdr["index_pos"])
        return 0 < index_pos < path.stat().st_size
    except (OSError, KeyError, struct.error, _Truncated):
        return False


def _decompress(kind: bytes, data: bytes, size: int) -> bytes:
    if kind == b"none":
        return data
    if kind == b"bz2":
        return bz2.decompress(data)
    if kind == b"lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise _Truncated(f"unknown chunk compression {kind!r}")


class RecoveredRos1Bag(Bag):
    """A ROS 1 bag read record by record, without its index (see the module docstring)."""

    def __init__(self, path: Path, reason: str = "") -> None:
        self.path = path
        self.stats = ReadStats()
        self._conns: dict[int, tuple[str, str, str]] = {}  # id -> topic, type, msgdef
        self._stores: dict[int, tuple[Any, str]] = {}
        counts: dict[int, int] = {}
        start, end = None, None
        damage = None
        for kind, item in self._walk(count_only=True):
            if kind == "msg":
                cid, t, _ = item
                counts[cid] = counts.get(cid, 0) + 1
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
            elif kind == "damage":
                damage = item
        topics: dict[str, list[Any]] = {}
        for cid, n in counts.items():
            topic, msgtype, _ = self._conns[cid]
            entry = topics.setdefault(topic, [msgtype, 0])
            entry[1] += n
        total = sum(counts.values())
        note = "no index (the recording was cut short); read as `rosbag reindex` would"
        self.info = BagInfo(
            path=str(path), format="rosbag1", storage="rosbag1 (unindexed)",
            size_bytes=path.stat().st_size, start_ns=start or 0, end_ns=end or 0,
            message_count=total,
            topics=tuple(TopicInfo(k, v[0], v[1]) for k, v in sorted(topics.items())),
            damage=f"{note}; {damage}" if damage else note,
        )
        self.stats.damage = damage

    def _walk(self, count_only: bool = False) -> Iterator[tuple[str, Any]]:
        """('conn'|'msg'|'damage', payload) in file order."""
        with self.path.open("rb") as f:
            if self.path.stat().st_size == 0:
                yield "damage", "empty file"
                return
            mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield from self._walk_view(memoryview(mapped), count_only)
        finally:
            try:
                mapped.close()
            except BufferError:  # a view still alive elsewhere: the GC closes it
                pass

    def _walk_view(self, view: memoryview, count_only: bool) -> Iterator[tuple[str, Any]]:
        end = len(view)
        try:
            hdr, _, _, pos = _record(view, len(ROS1_MAGIC), end)
        except _Truncated as err:
            yield "damage", f"the bag header is incomplete ({err})"
            return
        chunk_no = 0
        while pos < end:
            at = pos
            try:
                hdr, d0, dlen, pos = _record(view, pos, end)
                op = _op(hdr)
            except _Truncated as err:
                partial = self._partial_chunk(view, at, end)
                n = 0
                if partial is not None:
                    for item in self._chunk(partial, count_only):
                        n += item[0] == "msg"
                        yield item
                yield "damage", (f"the record at byte {at} of {end} is incomplete ({err}); "
                                 f"{chunk_no} complete chunks and {n} messages of a cut chunk "
                                 f"recovered")
                return
            if op == OP_CHUNK:
                try:
                    (size,) = struct.unpack("<I", hdr["size"])
                    raw = _decompress(hdr.get("compression", b"none"), bytes(view[d0:d0 + dlen]),
                                      size)
                except Exception as err:
                    yield "damage", (f"chunk {chunk_no + 1} at byte {at} cannot be decompressed "
                                     f"({type(err).__name__}); {chunk_no} chunks recovered")
                    return
                chunk_no += 1
                yield from self._chunk(raw, count_only)
            elif op == OP_CONN:
                self._conn(hdr, bytes(view[d0:d0 + dlen]))
            elif op == OP_MSG:
                yield from self._msg(hdr, view[d0:d0 + dlen], count_only)
            elif op == OP_CHUNK_INFO:
                # the index section begins: everything is read
                pass

    @staticmethod
    def _partial_chunk(view: memoryview, at: int, end: int) -> bytes | None:
        """What can be decompressed of a chunk record cut short at the end of the file."""
        try:
            (hlen,) = struct.unpack_from("<I", view, at)
            hdr = _fields(bytes(view[at + 4:at + 4 + hlen]))
            if _op(hdr) != OP_CHUNK or at + 8 + hlen > end:
                return None
            data = bytes(view[at + 8 + hlen:end])
            kind = hdr.get("compression", b"none")
            if kind == b"none":
                return data
            if kind == b"bz2":
                return bz2.BZ2Decompressor().decompress(data)
            if kind == b"lz4":
                import lz4.frame

                return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
        except Exception:
            return None
        return None

    def _chunk(self, raw: bytes, count_only: bool) -> Iterator[tuple[str, Any]]:
        view = memoryview(raw)
        pos, end = 0, len(raw)
        while pos < end:
            try:
                hdr, d0, dlen, pos = _record(view, pos, end)
                op = _op(hdr)
            except _Truncated:
                return
            if op == OP_CONN:
                self._conn(hdr, bytes(view[d0:d0 + dlen]))
            elif op == OP_MSG:
                yield from self._msg(hdr, view[d0:d0 + dlen], count_only)

    def _conn(self, hdr: dict[str, bytes], data: bytes) -> None:
        try:
            (cid,) = struct.unpack("<I", hdr["conn"])
            f = _fields(data)
            topic = hdr.get("topic", f.get("topic", b"")).decode()
            msgtype = normalize_typename(f["type"].decode())
            msgdef = f.get("message_definition", b"").decode()
        except (KeyError, struct.error, _Truncated, UnicodeDecodeError):
            return
        self._conns.setdefault(cid, (topic, msgtype, msgdef))

    def _msg(self, hdr: dict[str, bytes], data: memoryview, count_only: bool
             ) -> Iterator[tuple[str, Any]]:
        try:
            (cid,) = struct.unpack("<I", hdr["conn"])
            sec, nsec = struct.unpack("<II", hdr["time"])
        except (KeyError, struct.error):
            return
        if cid not in self._conns:
            return
        t = sec * 1_000_000_000 + nsec
        yield "msg", (cid, t, None if count_only else bytes(data))
        del data

    def _typestore(self, cid: int) -> tuple[Any, str]:
        hit = self._stores.get(cid)
        if hit is None:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            from scanfusion_cli.io.typestore import ros1_store

            _, msgtype, msgdef = self._conns[cid]
            if msgdef.strip():
                store = get_typestore(Stores.EMPTY)
                store.register(get_types_from_msg(msgdef, msgtype))
            else:
                store = ros1_store()
            hit = (store, msgtype)
            self._stores[cid] = hit
        return hit

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False
                 ) -> Iterator[Message]:
        wanted = None if topics is None else set(topics)
        for kind, item in self._walk():
            if kind != "msg":
                continue
            cid, t, raw = item
            topic, msgtype, _ = self._conns[cid]
            if wanted is not None and topic not in wanted:
                continue
            try:
                store, name = self._typestore(cid)
                msg = store.deserialize_ros1(raw, name)
            except Exception as err:
                if skip_bad:
                    self.stats.skipped += 1
                    continue
                raise ReaderError(
                    f"{self.path}: message on {topic} at t = {t * 1e-9:.3f} s cannot be "
                    f"decoded as {msgtype}; --keep-going skips such messages"
                ) from err
            self.stats.last_time_ns = t
            yield Message(topic, msgtype, t, msg)
