"""Read an MCAP file record by record, without its summary: what a file cut short still holds.

A recorder that dies leaves an MCAP without its summary section and footer (rosbags' reader and
mcap's seeking reader then refuse it), often with a last chunk cut in the middle. A flipped bit
inside a zstd chunk makes that chunk fail to decompress or fail its CRC, while the records around
it are intact. :class:`McapStreamBag` walks the data section from the start, as `mcap recover`
would:

- top-level records are ``opcode:u8, length:u64, content``; a record whose length runs past the
  end of the file marks where the file was cut short: everything before it is returned;
- a chunk is decompressed (none, zstd, lz4) and its CRC checked; its Schema, Channel and Message
  records are read and its messages returned in log-time order;
- a chunk that cannot be decompressed, fails its CRC or holds a malformed record stops the walk
  (everything before it is returned) or, with ``skip_bad``, is skipped and counted;
- the walk ends cleanly at the DataEnd or Footer record (the summary after it is not needed).

Messages come out in file order (chunk by chunk, each chunk sorted by log time): for files a
recorder wrote that is log-time order. Profiles ``ros1`` (ros1msg schemas, ROS 1 serialisation)
and ``ros2`` (ros2msg / ros2idl schemas, CDR) are both read; types come from the schemas the file
carries, or from the built-in typestores when a schema is empty.

Every problem is reported through :class:`~scanfusion_cli.io.base.ReadStats` (``damage``: the
walk stopped early; ``skipped``: chunks or messages left out) and as ReaderError, never as another
exception.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from scanfusion_cli.io import pointcloud2
from scanfusion_cli.io.base import (
    MCAP_MAGIC,
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    ResumePoint,
    TopicInfo,
    error_text,
    file_size,
    in_window,
    undecodable,
    walked_messages,
)
from scanfusion_cli.io.mcap_schema import (
    foreign_note,
    is_own_channel,
    is_ros_channel,
    schema_store,
)
from scanfusion_cli.io.typestore import normalize_typename

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END = 0x05, 0x06, 0x0C, 0x0F
#: A chunk claiming to hold more than this (uncompressed) is taken as damaged, not allocated.
MAX_CHUNK_BYTES = 1 << 31


class _Bad(Exception):
    """A record that cannot be parsed (internal: becomes damage or a skip)."""


@dataclass(frozen=True, slots=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class _Channel:
    id: int
    schema_id: int
    topic: str
    encoding: str


class _Reader:
    """Bounds-checked little-endian reads from one record's content."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes | memoryview) -> None:
        self.buf = buf
        self.pos = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.buf):
            raise _Bad(f"a field of {n} bytes runs past its record")
        out = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return int(struct.unpack("<H", self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack("<I", self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack("<Q", self.take(8))[0])

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as err:
            raise _Bad("a string is not UTF-8") from err

    def rest(self) -> bytes:
        out = bytes(self.buf[self.pos:])
        self.pos = len(self.buf)
        return out


def _schema(content: bytes | memoryview) -> _Schema:
    r = _Reader(content)
    sid = r.u16()
    name = r.string()
    enc = r.string()
    data = r.take(r.u32())
    return _Schema(sid, name, enc, data)


def _channel(content: bytes | memoryview) -> _Channel:
    r = _Reader(content)
    cid = r.u16()
    sid = r.u16()
    topic = r.string()
    enc = r.string()
    r.take(r.u32())  # metadata map: not needed
    return _Channel(cid, sid, topic, enc)


def _message(content: bytes | memoryview) -> tuple[int, int, bytes]:
    """(channel id, log time ns, data) of a Message record."""
    if len(content) < 22:
        raise _Bad(f"a message record of {len(content)} bytes (at least 22 needed)")
    cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", content, 0)
    return int(cid), int(log_time), bytes(content[22:])


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if size > MAX_CHUNK_BYTES:
        raise _Bad(f"the chunk claims {size} uncompressed bytes")
    if kind == "":
        raw = data
    elif kind == "zstd":
        import zstandard

        try:
            raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=max(size, 1))
        except zstandard.ZstdError as err:
            raise _Bad(f"zstd: {err}") from err
    elif kind == "lz4":
        import lz4.frame

        try:
            dec = lz4.frame.LZ4FrameDecompressor()
            raw = dec.decompress(data, max_length=max(size, 1))
        except RuntimeError as err:
            raise _Bad(f"lz4: {err}") from err
    else:
        raise _Bad(f"unknown chunk compression {kind!r}")
    if len(raw) != size:
        raise _Bad(f"the chunk decompresses to {len(raw)} bytes, its header says {size}")
    return bytes(raw)


def metadata_records(path: Path) -> tuple[dict[str, dict[str, str]], str | None]:
    """The Metadata records of an MCAP's data section, walked from the start without the
    summary (a file cut short still has those written before the cut): (name -> key/value
    map, the damage that ended the walk or None). The first record of a name wins."""
    out: dict[str, dict[str, str]] = {}
    try:
        f = path.open("rb")
    except OSError as err:
        return out, f"cannot read ({err.strerror})"
    with f:
        if f.read(8) != MCAP_MAGIC:
            return out, "the file does not start with the MCAP magic"
        pos = 8
        while True:
            head = f.read(9)
            if len(head) < 9:
                return out, f"the file ends at byte {pos + len(head)} (cut short)"
            op, length = struct.unpack("<BQ", head)
            if op in (OP_DATA_END, OP_FOOTER):
                return out, None
            if op != OP_METADATA:
                here = f.tell()
                if f.seek(length, 1) - here != length or f.tell() > path.stat().st_size:
                    return out, f"the record at byte {pos} is incomplete (cut short)"
                pos += 9 + length
                continue
            content = f.read(length)
            if len(content) != length:
                return out, f"the record at byte {pos} is incomplete (cut short)"
            try:
                r = _Reader(content)
                name = r.string()
                pairs = _Reader(r.take(r.u32()))
                rec: dict[str, str] = {}
                while pairs.pos < len(pairs.buf):
                    key = pairs.string()
                    rec[key] = pairs.string()
            except _Bad as err:
                return out, f"the metadata record at byte {pos} is damaged ({err})"
            out.setdefault(name, rec)
            pos += 9 + length


def _records(buf: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, content) of the records in ``buf``; _Bad when one runs past the end."""
    view = memoryview(buf)
    pos, end = 0, len(view)
    while pos < end:
        if pos + 9 > end:
            raise _Bad(f"a record header at byte {pos} of the chunk is incomplete")
        op, length = struct.unpack_from("<BQ", view, pos)
        if length > end - pos - 9:
            raise _Bad(f"a record at byte {pos} of the chunk runs past its end")
        yield int(op), view[pos + 9:pos + 9 + length]
        pos += 9 + length


class McapStreamBag(Bag):
    """One or more MCAP files (a bare .mcap, or the storage files of a rosbag2 folder) read by
    walking their records (see the module docstring)."""

    def __init__(self, paths: Sequence[Path], *, shown: Path | None = None, fmt: str = "mcap",
                 storage: str = "mcap", reason: str | None = None,
                 stats: ReadStats | None = None, scan: bool = True) -> None:
        self.paths = [Path(p) for p in paths]
        self.path = shown or self.paths[0]
        self.stats = stats if stats is not None else ReadStats()
        self.profile = ""
        self._schemas: dict[tuple[int, int], _Schema] = {}
        self._channels: dict[tuple[int, int], _Channel] = {}
        self._stores: dict[tuple[int, int], tuple[Any, str, bool]] = {}
        self._reason = reason
        counts: Counter[tuple[int, int]] = Counter()
        start = end = 0
        damage = None
        chunks = 0
        self._spans: dict[str, tuple[int, int]] | None = {} if scan else None
        if scan:
            first = True
            spans: dict[tuple[int, int], tuple[int, int]] = {}
            for kind, item in self._walk(count_only=True, skip_bad=False):
                if kind == "msg":
                    key, t, _ = item
                    counts[key] += 1
                    lo, hi = spans.get(key, (t, t))
                    spans[key] = (min(lo, t), max(hi, t))
                    if first:
                        start = end = t
                        first = False
                    start, end = min(start, t), max(end, t)
                elif kind == "chunk":
                    chunks += 1
                elif kind == "damage":
                    damage = item
        by_topic: dict[str, list[Any]] = {}
        foreign = [key for key in counts if self._foreign(key)]
        if scan:
            by_name: dict[str, tuple[int, int]] = {}
            for key, (lo, hi) in spans.items():
                if key not in foreign:
                    topic = self._channels[key].topic
                    a, b = by_name.get(topic, (lo, hi))
                    by_name[topic] = (min(a, lo), max(b, hi))
            self._spans = by_name
        note = foreign_note((self._channels[k].topic, self._channels[k].encoding)
                            for k in foreign if not is_own_channel(
                                self._channels[k].topic, self._channels[k].encoding))
        for key in foreign:
            del counts[key]
        if note:
            self.stats.notes.append(note)
        for key, n in counts.items():
            ch = self._channels[key]
            entry = by_topic.setdefault(ch.topic, [self._msgtype(key), 0])
            entry[1] += n
        total = sum(counts.values())
        why = (f"the summary is unreadable ({reason}): read record by record" if reason else
               "read record by record")
        self.info = BagInfo(
            path=str(self.path), format=fmt if self.profile != "ros1" else "mcap-ros1",
            storage=f"{storage} (recovered)", size_bytes=sum(file_size(p) for p in self.paths),
            start_ns=start if total else 0, end_ns=end if total else 0, message_count=total,
            topics=tuple(TopicInfo(k, v[0], v[1]) for k, v in sorted(by_topic.items())),
            damage=f"{why}; {damage}" if damage else why, notes=(note,) if note else (),
        )
        self.chunks = chunks
        if scan:
            self.stats.damage = damage

    # ------------------------------------------------------------------------- walking
    def _walk(self, count_only: bool, skip_bad: bool) -> Iterator[tuple[str, Any]]:
        """('msg', (key, t, data)) | ('chunk', n) | ('skip', text) | ('damage', text)."""
        for fileno, path in enumerate(self.paths):
            where = path.name if len(self.paths) > 1 else ""
            for kind, item in self._walk_file(fileno, path, count_only, skip_bad):
                if kind in ("damage", "skip") and where:
                    item = f"{where}: {item}"
                yield kind, item
                if kind == "damage":
                    return

    def _walk_file(self, fileno: int, path: Path, count_only: bool, skip_bad: bool
                   ) -> Iterator[tuple[str, Any]]:
        try:
            f = path.open("rb")
        except OSError as err:
            yield "damage", f"cannot read {path} ({err.strerror})"
            return
        with f:
            try:
                size = path.stat().st_size
                yield from self._walk_stream(f, size, fileno, count_only, skip_bad)
            except OSError as err:
                yield "damage", f"read error ({err.strerror or err})"

    def _walk_stream(self, f: BinaryIO, size: int, fileno: int, count_only: bool,
                     skip_bad: bool) -> Iterator[tuple[str, Any]]:
        if f.read(8) != MCAP_MAGIC:
            yield "damage", "the file does not start with the MCAP magic"
            return
        pos = 8
        chunk_no = 0
        msgs = 0
        while True:
            head = f.read(9)
            if not head:
                yield "damage", (f"the file ends at byte {pos} without a data end record (cut "
                                 f"short); {chunk_no} chunks and {msgs} messages read")
                return
            if len(head) < 9:
                yield "damage", (f"the record at byte {pos} of {size} is incomplete (cut short); "
                                 f"{chunk_no} chunks and {msgs} messages read before it")
                return
            op, length = struct.unpack("<BQ", head)
            if length > size - pos - 9:
                cut = 0
                if op == OP_CHUNK:  # the last chunk, cut short: what its prefix holds
                    for ev in self._cut_chunk(f.read(), fileno, count_only):
                        cut += ev[0] == "msg"
                        yield ev
                yield "damage", (f"the record at byte {pos} of {size} is incomplete (cut short); "
                                 f"{chunk_no} chunks and {msgs} messages read before it"
                                 + (f", and {cut} messages of the cut chunk" if cut else ""))
                return
            if op in (OP_DATA_END, OP_FOOTER):
                if self._reason:
                    yield "damage", (f"the summary is unreadable ({self._reason}); the data "
                                     f"section is complete ({chunk_no} chunks, {msgs} messages "
                                     f"read): nothing lost")
                return
            if op in (OP_CHUNK, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_HEADER):
                content = f.read(length)
                if len(content) != length:
                    yield "damage", f"the record at byte {pos} could not be read whole"
                    return
                try:
                    if op == OP_CHUNK:
                        events = self._chunk(content, fileno, count_only)
                    else:
                        events = self._top(op, content, fileno, count_only)
                except _Bad as err:
                    what = f"chunk {chunk_no + 1}" if op == OP_CHUNK else "the record"
                    if skip_bad:
                        yield "skip", f"{what} at byte {pos} ({err})"
                    else:
                        yield "damage", (f"{what} at byte {pos} is damaged ({err}); {chunk_no} "
                                         f"chunks and {msgs} messages read before it")
                        return
                else:
                    if op == OP_CHUNK:
                        chunk_no += 1
                        yield "chunk", chunk_no
                    for ev in events:
                        msgs += ev[0] == "msg"
                        yield ev
            else:
                f.seek(length, 1)
            pos += 9 + length

    def _top(self, op: int, content: bytes, fileno: int, count_only: bool
             ) -> list[tuple[str, Any]]:
        if op == OP_HEADER:
            r = _Reader(content)
            self.profile = self.profile or r.string()
            return []
        return self._record(op, memoryview(content), fileno, count_only, [])

    def _record(self, op: int, content: memoryview, fileno: int, count_only: bool,
                out: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
        if op == OP_SCHEMA:
            s = _schema(content)
            self._schemas.setdefault((fileno, s.id), s)
        elif op == OP_CHANNEL:
            c = _channel(content)
            self._channels.setdefault((fileno, c.id), c)
        elif op == OP_MESSAGE:
            cid, t, data = _message(content)
            key = (fileno, cid)
            if key not in self._channels:
                raise _Bad(f"a message on channel {cid}, which no channel record defines")
            out.append(("msg", (key, t, b"" if count_only else data)))
        return out

    def _chunk(self, content: bytes, fileno: int, count_only: bool) -> list[tuple[str, Any]]:
        r = _Reader(content)
        r.u64()
        r.u64()  # message start / end time
        size = r.u64()
        crc = r.u32()
        kind = r.string()
        data = r.take(r.u64())
        raw = _decompress(kind, data, size)
        if crc and zlib.crc32(raw) != crc:
            raise _Bad("CRC mismatch")
        out: list[tuple[str, Any]] = []
        for op, rec in _records(raw):
            self._record(op, rec, fileno, count_only, out)
        out.sort(key=lambda ev: ev[1][1])  # log time; stable
        return out

    def _cut_chunk(self, content: bytes, fileno: int, count_only: bool
                   ) -> list[tuple[str, Any]]:
        """The complete records at the start of a chunk cut short (no CRC can be checked: the
        records' own lengths are the only check)."""
        out: list[tuple[str, Any]] = []
        try:
            r = _Reader(content)
            r.u64()
            r.u64()
            size = r.u64()
            r.u32()
            kind = r.string()
            r.u64()
            data = r.rest()
            if size > MAX_CHUNK_BYTES:
                return out
            if kind == "":
                raw = data
            elif kind == "zstd":
                import zstandard

                raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
            elif kind == "lz4":
                import lz4.frame

                raw = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
            else:
                return out
            view = memoryview(raw)[:size]
            pos = 0
            while pos + 9 <= len(view):
                op, length = struct.unpack_from("<BQ", view, pos)
                if length > len(view) - pos - 9:
                    break
                self._record(int(op), view[pos + 9:pos + 9 + length], fileno, count_only, out)
                pos += 9 + length
        except Exception:  # whatever is damaged in the cut part is simply not recovered
            pass
        out.sort(key=lambda ev: ev[1][1])
        return out

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        return dict(self._spans) if self._spans is not None else super().topic_spans()

    # ------------------------------------------------------------------------- decoding
    def _msgtype(self, key: tuple[int, int]) -> str:
        ch = self._channels[key]
        s = self._schemas.get((key[0], ch.schema_id))
        return normalize_typename(s.name) if s is not None and s.name else "unknown"

    def _foreign(self, key: tuple[int, int]) -> bool:
        """Whether channel ``key`` holds no ROS messages (protobuf, json ...: left out)."""
        ch = self._channels[key]
        s = self._schemas.get((key[0], ch.schema_id))
        return not is_ros_channel(ch.encoding, s.encoding if s is not None else None)

    def _store(self, key: tuple[int, int]) -> tuple[Any, str, bool]:
        """(typestore, type name, is ros1) for the messages of channel ``key``."""
        hit = self._stores.get(key)
        if hit is not None:
            return hit
        ch = self._channels[key]
        s = self._schemas.get((key[0], ch.schema_id))
        if s is None:
            raise ReaderError(f"{self.path}: channel {ch.topic} has no schema")
        hit = schema_store(str(self.path), ch.topic, s.name, s.encoding, s.data, ch.encoding)
        self._stores[key] = hit
        return hit

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """See :meth:`Bag.messages`. A time window is filtered (the walk reads every record:
        without a summary there is no chunk index to skip by); what lies outside is not
        decoded."""
        wanted = None if topics is None else set(topics)

        def message(item: tuple[tuple[int, int], int, bytes]) -> Message | None:
            key, t, data = item
            ch = self._channels[key]
            if (wanted is not None and ch.topic not in wanted) or self._foreign(key) or \
                    not in_window(t, start_ns, end_ns) or \
                    (after is not None and after.seen(ch.topic, t)):
                return None
            try:
                store, name, ros1 = self._store(key)
                msg = pointcloud2.deserialize(store, name, data, ros1)
            except Exception as err:
                if skip_bad:
                    self.stats.skip_message(ch.topic, t, err)
                    return None
                raise undecodable(self.path, ch.topic, t, error_text(err)) from err
            self.stats.last_time_ns = t
            return Message(ch.topic, name, t, msg, data, "ros1" if ros1 else "cdr")

        yield from walked_messages(self._walk(count_only=False, skip_bad=skip_bad), self.stats,
                                   message)

