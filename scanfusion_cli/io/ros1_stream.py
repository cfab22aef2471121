"""Indexed ROS 1 bags read chunk by chunk, in time order, in memory that does not grow with
the bag.

rosbags' ROS 1 reader loads an index entry for every message of every topic when it opens a
bag (about 175 bytes a message: 70 MB for an hour of LiDAR, radar, /tf and /odom). This reader
keeps only the bag's own summary, its connection records and one chunk-info record per chunk
(start and end time, message count per connection): :attr:`Bag.info` comes from those alone.
:meth:`messages` visits the chunks in order of their start time and merges their messages by
time with a heap; a chunk is loaded when the next message to return could come from it (its
start time is not after the earliest message held), so only the chunks whose time ranges
overlap are in memory at once. Chunks are read with ``pread``, not memory-mapped: the pages of a
mapping stay in the process's resident set once touched, so a mapped 4 GB bag would show 4 GB
of RSS by its end.

Any problem with the index section raises :class:`IndexUnusable` (a ReaderError); the caller
then falls back to rosbags' reader or to the record walk of :mod:`.ros1_recover`. A chunk that
cannot be read mid-way ends the read (ReaderError: the caller reports a partial result) or,
with ``skip_bad``, is skipped and counted.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from scanfusion_cli.io.base import (
    ROS1_MAGIC,
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    ResumePoint,
    TopicInfo,
    in_window,
)
from scanfusion_cli.io.ros1_format import (
    OP_CHUNK,
    OP_CHUNK_INFO,
    OP_CONN,
    OP_INDEX,
    RecordError,
    decompress_chunk,
    header_fields,
    read_record,
    record_op,
    ros1_details,
    stamp_ns,
)
from scanfusion_cli.io.ros1_recover import RecoveredRos1Bag

_MAX_HEADER = 1 << 20


class IndexUnusable(ReaderError):
    """The bag's index section cannot be used (the caller falls back to another reader)."""


class _ChunkInfo(NamedTuple):
    """One chunk: its time range, position, and the connections it holds (a frozenset shared
    by every chunk with the same connections: a chunk costs a few dozen bytes)."""

    start_ns: int
    end_ns: int
    pos: int
    conns: frozenset[int]


class IndexedRos1Bag(Bag):
    """See the module docstring. The connection records and the chunks' contents are read
    and decoded by a :class:`~scanfusion_cli.io.ros1_recover.RecoveredRos1Bag` of the same
    file (which does not walk it: this reader says which chunks to load)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.stats = ReadStats()
        self._records = RecoveredRos1Bag(path, stats=self.stats, scan=False)
        self._chunks: list[_ChunkInfo] = []
        self._counts: dict[int, int] = {}
        self._conn_sets: dict[frozenset[int], frozenset[int]] = {}
        try:
            size = path.stat().st_size
            with path.open("rb") as f:
                head = f.read(len(ROS1_MAGIC) + 8192)
                hdr, _, _, _ = read_record(memoryview(head), len(ROS1_MAGIC), len(head))
                (index_pos,) = struct.unpack("<Q", hdr["index_pos"])
                if not 0 < index_pos < size:
                    raise IndexUnusable("no index")
                f.seek(index_pos)
                tail = f.read(size - index_pos)
        except OSError as err:
            raise IndexUnusable(str(err)) from err
        except (RecordError, KeyError, struct.error) as err:
            raise IndexUnusable(f"{type(err).__name__}: {err}") from err
        try:
            self._read_index(head, hdr, memoryview(tail), index_pos)
        except IndexUnusable:
            raise
        except Exception as err:  # any damage in the index section: use another reader
            raise IndexUnusable(f"{type(err).__name__}: {err}") from err
        conns = self._records.connections
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        for cid, n in self._counts.items():
            if cid not in conns:
                raise IndexUnusable(f"chunk info names unknown connection {cid}")
            topic, msgtype, _ = conns[cid]
            types.setdefault(topic, msgtype)
            counts[topic] = counts.get(topic, 0) + n
        total = sum(counts.values())
        self.info = BagInfo(
            path=str(path), format="rosbag1", storage="rosbag1", size_bytes=size,
            start_ns=min((c.start_ns for c in self._chunks), default=0) if total else 0,
            end_ns=max((c.end_ns for c in self._chunks), default=0) if total else 0,
            message_count=total,
            topics=tuple(TopicInfo(k, types[k], n) for k, n in sorted(counts.items())),
        )

    def _read_index(self, head: bytes, hdr: dict[str, bytes], tail: memoryview, index_pos: int
                    ) -> None:
        """The connection and chunk-info records of the index section ``tail`` (the file from
        ``index_pos`` on)."""
        if head[:len(ROS1_MAGIC)] != ROS1_MAGIC:
            raise IndexUnusable("not a ROS 1 bag v2.0")
        (conn_count,) = struct.unpack("<I", hdr["conn_count"])
        (chunk_count,) = struct.unpack("<I", hdr["chunk_count"])
        pos, size = 0, len(tail)
        while pos < size:
            rec, d0, dlen, pos = read_record(tail, pos, size)
            op = record_op(rec)
            if op == OP_CONN:
                self._records.read_connection(rec, bytes(tail[d0:d0 + dlen]))
            elif op == OP_CHUNK_INFO:
                (ver,) = struct.unpack("<I", rec["ver"])
                if ver != 1:
                    raise IndexUnusable(f"chunk info version {ver}")
                (chunk_pos,) = struct.unpack("<Q", rec["chunk_pos"])
                (n,) = struct.unpack("<I", rec["count"])
                data = bytes(tail[d0:d0 + dlen])
                if len(data) != 8 * n or not 0 < chunk_pos < index_pos:
                    raise IndexUnusable("malformed chunk info")
                pairs = struct.unpack(f"<{2 * n}I", data)
                for cid, cnt in zip(pairs[::2], pairs[1::2], strict=True):
                    self._counts[cid] = self._counts.get(cid, 0) + cnt
                conns = frozenset(pairs[::2])
                conns = self._conn_sets.setdefault(conns, conns)
                self._chunks.append(_ChunkInfo(stamp_ns(rec["start_time"]),
                                               stamp_ns(rec["end_time"]), int(chunk_pos), conns))
        if len(self._records.connections) != conn_count or len(self._chunks) != chunk_count:
            raise IndexUnusable(f"the index lists {len(self._records.connections)} of "
                                f"{conn_count} connections and {len(self._chunks)} of "
                                f"{chunk_count} chunks")
        self._chunks.sort(key=lambda c: (c.start_ns, c.pos))

    @staticmethod
    def _pread(fd: int, n: int, pos: int) -> bytes:
        data = os.pread(fd, n, pos)
        if len(data) != n:
            raise RecordError(f"the file ends inside the record at byte {pos}")
        return data

    def _header(self, fd: int, pos: int) -> tuple[dict[str, bytes], int, int]:
        """(header fields, header length, data length) of the record at ``pos``."""
        (hlen,) = struct.unpack("<I", self._pread(fd, 4, pos))
        if hlen > _MAX_HEADER:
            raise RecordError(f"a record header of {hlen} bytes at byte {pos}")
        rec = header_fields(self._pread(fd, hlen, pos + 4))
        (dlen,) = struct.unpack("<I", self._pread(fd, 4, pos + 4 + hlen))
        return rec, hlen, dlen

    def _chunk_header(self, fd: int, ch: _ChunkInfo) -> tuple[dict[str, bytes], int, int]:
        rec, hlen, dlen = self._header(fd, ch.pos)
        if record_op(rec) != OP_CHUNK:
            raise RecordError(f"no chunk at byte {ch.pos}")
        return rec, hlen, dlen

    def _load(self, fd: int, ch: _ChunkInfo, wanted: set[int], start_ns: int | None = None,
              end_ns: int | None = None) -> list[tuple[int, int, int, bytes]]:
        """(time, order, connection, payload) of the chunk's messages on ``wanted`` in the
        window [start_ns, end_ns). The chunk is read with pread, not mapped: a mapping would
        keep every page read in the process's resident memory until the kernel reclaims it.
        ``order`` is the message's place in the file (chunk position, then place in the
        chunk): with the time, the key of the heap, which no window changes."""
        rec, hlen, dlen = self._chunk_header(fd, ch)
        (size,) = struct.unpack("<I", rec["size"])
        raw = decompress_chunk(rec.get("compression", b"none"),
                               self._pread(fd, dlen, ch.pos + 8 + hlen), size)
        out = []
        for k, (kind, item) in enumerate(self._records.chunk_messages(raw, count_only=False)):
            if kind == "msg":
                cid, t, payload = item
                if cid in wanted and in_window(t, start_ns, end_ns):
                    out.append((t, ch.pos * 1_000_000 + k, cid, payload))
        return out

    #: chunks outside a window are not read (their chunk-info times)
    supports_ranges = True

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """See :meth:`Bag.messages`. A window [start_ns, end_ns) leaves out, unread, the chunks
        whose [start, end] lies outside it (by their chunk-info records), and, undecoded, the
        messages outside it in the chunks read."""
        want_topics = None if topics is None else set(topics)
        conns = self._records.connections
        wanted = {cid for cid, (topic, _, _) in conns.items()
                  if want_topics is None or topic in want_topics}
        chunks = [c for c in self._chunks if not c.conns.isdisjoint(wanted)
                  and (start_ns is None or c.end_ns >= start_ns)
                  and (end_ns is None or c.start_ns < end_ns)]
        fd = os.open(self.path, os.O_RDONLY)
        try:
            heap: list[tuple[int, int, int, bytes]] = []
            i = 0
            while i < len(chunks) or heap:
                while i < len(chunks) and (not heap or chunks[i].start_ns <= heap[0][0]):
                    ch = chunks[i]
                    i += 1
                    try:
                        for item in self._load(fd, ch, wanted, start_ns, end_ns):
                            heapq.heappush(heap, item)
                    except ImportError:
                        raise
                    except Exception as err:  # a damaged chunk: any decompressor's error
                        where = (f"the chunk at byte {ch.pos} (t = {ch.start_ns * 1e-9:.3f} s) "
                                 f"cannot be read ({err})")
                        if skip_bad:
                            self.stats.skip_chunk(where)
                            continue
                        raise ReaderError(f"{self.path}: {where}; --keep-going skips it"
                                          ) from err
                if not heap:
                    continue
                t, _, cid, payload = heapq.heappop(heap)
                topic, msgtype, _ = conns[cid]
                if after is not None and after.seen(topic, t):
                    continue
                msg = self._records.decode(cid, t, payload, skip_bad)
                if msg is not None:
                    yield Message(topic, msgtype, t, msg, payload, "ros1")
        finally:
            os.close(fd)


    def profiles(self) -> dict[str, Any]:
        return self._records.profiles()

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        """From the index data records after each chunk (the time of every message, 12 bytes
        each; no chunk is decompressed)."""
        conns = self._records.connections
        spans: dict[str, tuple[int, int]] = {}
        fd = os.open(self.path, os.O_RDONLY)
        try:
            for ch in self._chunks:
                _, hlen, dlen = self._chunk_header(fd, ch)
                pos = ch.pos + 8 + hlen + dlen
                for _ in range(len(ch.conns)):
                    rec, ihlen, idlen = self._header(fd, pos)
                    if record_op(rec) != OP_INDEX:
                        break
                    (cid,) = struct.unpack("<I", rec["conn"])
                    data = self._pread(fd, idlen, pos + 8 + ihlen)
                    times = [stamp_ns(data[k:k + 8]) for k in range(0, len(data) - 11, 12)]
                    pos += 8 + ihlen + idlen
                    if times and cid in conns:
                        topic = conns[cid][0]
                        lo, hi = spans.get(topic, (times[0], times[0]))
                        spans[topic] = (min(lo, min(times)), max(hi, max(times)))
        except (OSError, RecordError, KeyError, struct.error):
            return super().topic_spans()
        finally:
            os.close(fd)
        return spans

    def details(self) -> list[tuple[str, str]]:
        """``rosbag info``'s rows: version, compression (per kind: chunks, compressed share),
        chunk count, and the message types with their md5sums."""
        kinds: dict[str, list[int]] = {}  # compression -> [chunks, compressed, uncompressed]
        fd = os.open(self.path, os.O_RDONLY)
        try:
            for ch in self._chunks:
                rec, _, dlen = self._chunk_header(fd, ch)
                kind = rec.get("compression", b"none").decode("latin-1")
                (size,) = struct.unpack("<I", rec["size"])
                entry = kinds.setdefault(kind, [0, 0, 0])
                entry[0] += 1
                entry[1] += dlen
                entry[2] += size
        except (OSError, RecordError, KeyError, struct.error):
            pass
        finally:
            os.close(fd)
        md5 = self._records.md5sums
        return ros1_details(len(self._chunks), kinds,
                            ((t, md5.get(cid, "?")) for cid, (_, t, _) in
                             self._records.connections.items()))


__all__ = ["IndexUnusable", "IndexedRos1Bag"]
