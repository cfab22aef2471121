"""Read a ROS 1 bag whose index is missing, as ``rosbag reindex`` would.

A recorder that dies (battery, kill -9, full disk) leaves a bag whose header still says
``index_pos = 0`` or points past the end, and whose last chunk may be cut short. rosbags refuses
such a file. This reader walks the records from the start instead: every chunk is decompressed
(none, bz2 or lz4; never to more than its header's size) and its connection and message records
are read, until the file ends or a record is incomplete; of a chunk cut short, the complete
messages its prefix holds. Everything before the damage is returned; :attr:`BagInfo.damage` and
:attr:`ReadStats.damage` say where it stopped (also when nothing was lost: a bag without its
index, or whose index section alone is cut, is not intact).

A chunk that cannot be decompressed or holds a malformed record stops the walk, or, with
``skip_bad``, is skipped and counted (:attr:`ReadStats.skipped_chunks`). The same walk lets an
indexed read that met such a chunk go on (:class:`~scanfusion_cli.io.reader.ResumePoint`).

The records are parsed by :mod:`.ros1_format`. The indexed reader (:mod:`.ros1_stream`) uses
this reader's connection table and decoding (:meth:`RecoveredRos1Bag.read_connection`,
:meth:`~RecoveredRos1Bag.chunk_messages`, :meth:`~RecoveredRos1Bag.decode`) for the chunks it
loads from the index.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from scanfusion_cli.io import pointcloud2
from scanfusion_cli.io.base import (
    ROS1_MAGIC,
    Bag,
    BagInfo,
    Message,
    ReadStats,
    ResumePoint,
    TopicInfo,
    in_window,
    undecodable,
    walked_messages,
)
from scanfusion_cli.io.ros1_format import (
    OP_CHUNK,
    OP_CHUNK_INFO,
    OP_CONN,
    OP_MSG,
    RecordError,
    decompress_chunk,
    decompress_prefix,
    header_fields,
    index_pos,
    read_record,
    record_op,
    ros1_details,
)
from scanfusion_cli.io.typestore import normalize_typename

#: (topic, type, message definition) of a connection id.
Connection = tuple[str, str, str]


class RecoveredRos1Bag(Bag):
    """A ROS 1 bag read record by record, without its index (see the module docstring).

    reason: why the index was not used (for :attr:`BagInfo.damage`). stats: share the
    :class:`ReadStats` of another reader of the same bag (which goes on here after a damaged
    chunk); scan: count the messages for :attr:`info` (a pass over the whole bag).
    """

    def __init__(self, path: Path, reason: str = "", *, stats: ReadStats | None = None,
                 scan: bool = True) -> None:
        self.path = path
        self.stats = stats if stats is not None else ReadStats()
        self._reason = reason
        self._conns: dict[int, Connection] = {}
        self._md5: dict[int, str] = {}
        self._headers: dict[int, tuple[str, bytes | None, bytes | None]] = {}
        self._stores: dict[int, tuple[Any, str]] = {}
        #: compression -> [chunks, compressed bytes, uncompressed bytes] of the last walk
        self._kinds: dict[str, list[int]] = {}
        self._spans: dict[int, tuple[int, int]] = {}
        counts: dict[int, int] = {}
        start, end = None, None
        damage = None
        if scan:
            spans = self._spans
            for kind, item in self._walk(count_only=True):
                if kind == "msg":
                    cid, t, _ = item
                    counts[cid] = counts.get(cid, 0) + 1
                    start = t if start is None else min(start, t)
                    end = t if end is None else max(end, t)
                    lo, hi = spans.get(cid, (t, t))
                    spans[cid] = (min(lo, t), max(hi, t))
                elif kind == "damage":
                    damage = item
        self._scanned = scan
        topics: dict[str, list[Any]] = {}
        for cid, n in counts.items():
            topic, msgtype, _ = self._conns[cid]
            entry = topics.setdefault(topic, [msgtype, 0])
            entry[1] += n
        total = sum(counts.values())
        why = (f"the index is unusable ({reason}): read as `rosbag reindex` would" if reason
               else "no index (the recording was cut short): read as `rosbag reindex` would")
        try:
            size = path.stat().st_size
        except OSError:
            size = 0
        self.info = BagInfo(
            path=str(path), format="rosbag1", storage="rosbag1 (unindexed)",
            size_bytes=size, start_ns=start or 0, end_ns=end or 0,
            message_count=total,
            topics=tuple(TopicInfo(k, v[0], v[1]) for k, v in sorted(topics.items())),
            damage=f"{why}; {damage}" if damage else why,
        )
        if scan:
            self.stats.damage = damage

    def _walk(self, count_only: bool = False, skip_bad: bool = False
              ) -> Iterator[tuple[str, Any]]:
        """('msg'|'damage'|'skip', payload) in file order."""
        try:
            with self.path.open("rb") as f:
                if self.path.stat().st_size == 0:
                    yield "damage", "empty file"
                    return
                mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as err:
            yield "damage", f"cannot read the file ({err})"
            return
        try:
            yield from self._walk_view(memoryview(mapped), count_only, skip_bad)
        finally:
            try:
                mapped.close()
            except BufferError:  # a view still alive elsewhere: the GC closes it
                pass

    def _walk_view(self, view: memoryview, count_only: bool, skip_bad: bool
                   ) -> Iterator[tuple[str, Any]]:
        end = len(view)
        try:
            hdr, _, _, pos = read_record(view, len(ROS1_MAGIC), end)
        except RecordError as err:
            yield "damage", f"the bag header is incomplete ({err})"
            return
        index_at = index_pos(view)
        indexed = 0 < index_at < end
        self._kinds = {}
        chunk_no = 0
        n_msgs = 0
        while pos < end:
            at = pos
            try:
                hdr, d0, dlen, pos = read_record(view, pos, end)
                op = record_op(hdr)
            except RecordError as err:
                if indexed and at >= index_at:
                    yield "damage", (f"the index section is damaged at byte {at} of {end} "
                                     f"({err}); all {chunk_no} chunks ({n_msgs} messages) "
                                     f"before it read: nothing lost")
                    return
                partial = self._partial_chunk(view, at, end)
                n = 0
                if partial is not None:
                    for item in self.chunk_messages(partial, count_only, lenient=True):
                        n += item[0] == "msg"
                        yield item
                yield "damage", (f"the record at byte {at} of {end} is incomplete ({err}); "
                                 f"{chunk_no} complete chunks ({n_msgs} messages) and {n} "
                                 f"messages of a cut chunk recovered")
                return
            if op == OP_CHUNK:
                try:
                    (size,) = struct.unpack("<I", hdr["size"])
                    raw = decompress_chunk(hdr.get("compression", b"none"),
                                           bytes(view[d0:d0 + dlen]), size)
                    items = list(self.chunk_messages(raw, count_only))
                except Exception as err:
                    what = f"chunk {chunk_no + 1} at byte {at}"
                    text = str(err) if isinstance(err, RecordError) else type(err).__name__
                    if skip_bad:
                        yield "skip", f"{what} ({text})"
                        continue
                    yield "damage", (f"{what} is damaged ({text}); {chunk_no} chunks "
                                     f"({n_msgs} messages) before it recovered")
                    return
                chunk_no += 1
                entry = self._kinds.setdefault(
                    hdr.get("compression", b"none").decode("latin-1"), [0, 0, 0])
                entry[0] += 1
                entry[1] += dlen
                entry[2] += size
                n_msgs += sum(1 for it in items if it[0] == "msg")
                yield from items
            elif op == OP_CONN:
                self.read_connection(hdr, bytes(view[d0:d0 + dlen]))
            elif op == OP_MSG:
                for item in self._msg(hdr, view[d0:d0 + dlen], count_only):
                    n_msgs += 1
                    yield item
            elif op == OP_CHUNK_INFO:
                # the index section begins: everything is read
                pass
        if not indexed:
            yield "damage", (f"the bag has no index (the recording was cut short or not "
                             f"closed); all {chunk_no} chunks ({n_msgs} messages) in the file "
                             f"recovered")
        elif self._reason:
            yield "damage", (f"the index is unusable ({self._reason}); all {chunk_no} chunks "
                             f"({n_msgs} messages) read: nothing lost")

    @staticmethod
    def _partial_chunk(view: memoryview, at: int, end: int) -> bytes | None:
        """What can be decompressed of a chunk record cut short at the end of the file."""
        try:
            (hlen,) = struct.unpack_from("<I", view, at)
            hdr = header_fields(bytes(view[at + 4:at + 4 + hlen]))
            if record_op(hdr) != OP_CHUNK or at + 8 + hlen > end:
                return None
            (size,) = struct.unpack("<I", hdr["size"])
            data = bytes(view[at + 8 + hlen:end])
        except Exception:
            return None
        return decompress_prefix(hdr.get("compression", b"none"), data, size)

    def chunk_messages(self, raw: bytes, count_only: bool = False, lenient: bool = False
                       ) -> Iterator[tuple[str, Any]]:
        """('msg', (connection id, time ns, payload)) for each message of the decompressed
        chunk ``raw`` (payload None when ``count_only``), in chunk order; its connection records
        are remembered. A record that does not parse raises RecordError (a cut chunk,
        ``lenient``, just ends there)."""
        view = memoryview(raw)
        pos, end = 0, len(raw)
        while pos < end:
            try:
                hdr, d0, dlen, pos = read_record(view, pos, end)
                op = record_op(hdr)
            except RecordError as err:
                if lenient:
                    return
                raise RecordError(f"a record inside the chunk is malformed ({err})") from err
            if op == OP_CONN:
                self.read_connection(hdr, bytes(view[d0:d0 + dlen]))
            elif op == OP_MSG:
                yield from self._msg(hdr, view[d0:d0 + dlen], count_only)

    @property
    def connections(self) -> dict[int, Connection]:
        """The connections read so far: id -> (topic, type, message definition)."""
        return self._conns

    def read_connection(self, hdr: dict[str, bytes], data: bytes) -> None:
        """Remember a connection record (header fields, data); a malformed one is ignored."""
        try:
            (cid,) = struct.unpack("<I", hdr["conn"])
            f = header_fields(data)
            topic = hdr.get("topic", f.get("topic", b"")).decode()
            msgtype = normalize_typename(bytes(f["type"]).decode())
            msgdef = f.get("message_definition", b"").decode()
        except (KeyError, struct.error, RecordError, UnicodeDecodeError):
            return
        self._conns.setdefault(cid, (topic, msgtype, msgdef))
        if cid not in self._headers:  # what rosbag play latches and names the publisher by
            self._headers[cid] = (topic, f.get("callerid"), f.get("latching"))
        md5 = f.get("md5sum")
        if md5 is not None and cid not in self._md5:
            self._md5[cid] = md5.decode("latin-1")

    def profiles(self) -> dict[str, Any]:
        from scanfusion_cli.io.qos import TopicProfile, merge

        def one(callerid: bytes | None, latching: bytes | None) -> TopicProfile | None:
            if callerid is None and latching is None:
                return None
            return TopicProfile((), None if callerid is None else callerid.decode("latin-1"),
                                None if latching is None else latching.strip() in (b"1",
                                                                                     b"true"))

        return merge((topic, one(c, lat)) for topic, c, lat in self._headers.values())

    @property
    def md5sums(self) -> dict[int, str]:
        """The md5sum each connection record gives its type: connection id -> md5."""
        return self._md5

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        if not self._scanned:
            return super().topic_spans()
        out: dict[str, tuple[int, int]] = {}
        for cid, (lo, hi) in self._spans.items():
            topic = self._conns[cid][0]
            a, b = out.get(topic, (lo, hi))
            out[topic] = (min(a, lo), max(b, hi))
        return out

    def details(self) -> list[tuple[str, str]]:
        return ros1_details(sum(v[0] for v in self._kinds.values()), self._kinds,
                            ((t, self._md5.get(cid, "?")) for cid, (_, t, _) in
                             self._conns.items()))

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

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """See :meth:`Bag.messages`. A time window is filtered (the walk reads every record:
        there is no index to skip by); what lies outside is not decoded."""
        wanted = None if topics is None else set(topics)

        def message(item: tuple[int, int, bytes]) -> Message | None:
            cid, t, raw = item
            topic, msgtype, _ = self._conns[cid]
            if (wanted is not None and topic not in wanted) or \
                    not in_window(t, start_ns, end_ns) or \
                    (after is not None and after.seen(topic, t)):
                return None
            msg = self.decode(cid, t, raw, skip_bad)
            return None if msg is None else Message(topic, msgtype, t, msg, raw, "ros1")

        yield from walked_messages(self._walk(skip_bad=skip_bad), self.stats, message)

    def decode(self, cid: int, t: int, raw: bytes, skip_bad: bool) -> Any:
        """The message, or None when it cannot be decoded and skip_bad (counted)."""
        topic, msgtype, _ = self._conns[cid]
        try:
            store, name = self._typestore(cid)
            msg = pointcloud2.deserialize(store, name, raw, True)
        except Exception as err:
            if skip_bad:
                self.stats.skip_message(topic, t, err)
                return None
            raise undecodable(self.path, topic, t, f"as {msgtype}") from err
        self.stats.last_time_ns = t
        return msg
