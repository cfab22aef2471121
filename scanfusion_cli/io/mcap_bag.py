"""A bare MCAP with its summary, read with mcap's reader, as a
:class:`~scanfusion_cli.io.base.Bag`: types are built from the schemas the file carries
(:mod:`.mcap_schema`), messages deserialised by rosbags (ROS 1 or CDR).

The registry of :mod:`.reader` reads every bare MCAP whose summary it could read with it (the
probe that recognised the file hands over its open file and that summary: the file is opened
once before its first message): profile ``ros1`` (rosbags' AnyReader refuses that profile) and
``ros2``, also with channels of other encodings (protobuf, json: AnyReader refuses the whole
file then), which are left out with one note in :attr:`BagInfo.notes` and
:attr:`ReadStats.notes`. Without a usable summary (a file cut short) the registry reads the file
record by record (:mod:`.mcap_recover`) instead; a read error mid-way goes on there when
``skip_bad`` is set and a ``resume`` reader is given.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from scanfusion_cli.contract import LIDAR_TYPES, METRICS_SCHEMA_NAME, RADAR_TYPES
from scanfusion_cli.io import pointcloud2
from scanfusion_cli.io.base import (
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    Resume,
    ResumePoint,
    TopicInfo,
    error_text,
    file_size,
    indexed_messages,
)
from scanfusion_cli.io.mcap_schema import (
    foreign_note,
    is_own_channel,
    is_ros_channel,
    schema_store,
)
from scanfusion_cli.io.typestore import normalize_typename

#: Types deserialised from a memoryview of the record (no copy of a cloud's bytes; see anybag).
_VIEW_TYPES = frozenset((*LIDAR_TYPES, *RADAR_TYPES))


class McapBag(Bag):
    """See the module docstring. fmt: :attr:`BagInfo.format`. file, summary: the file opened by
    the probe and the summary it read (both taken over); by default opened and read here."""

    def __init__(self, path: Path, fmt: str = "mcap", resume: Resume | None = None, *,
                 file: BinaryIO | None = None, summary: Any = None) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.stats = ReadStats()
        self._resume = resume
        self._file = file if file is not None else path.open("rb")
        try:
            if summary is None:
                summary = make_reader(self._file).get_summary()
            if summary is None:
                raise ReaderError("no summary")
            self._stores: dict[int, tuple[Any, str, bool]] = {}
            foreign = {}
            for ch in summary.channels.values():
                sch = summary.schemas.get(ch.schema_id)
                if not is_ros_channel(ch.message_encoding, sch.encoding if sch else None):
                    foreign[ch.id] = (ch.topic, sch.encoding if sch else ch.message_encoding)
            self._foreign = set(foreign)
            self._channel_meta = [(ch.topic, dict(ch.metadata or {}))
                                  for ch in summary.channels.values() if ch.id not in foreign]
            self._topics = sorted({ch.topic for ch in summary.channels.values()
                                   if ch.id not in self._foreign})
            counts, types, start, end = self._counts(summary)
        except Exception as err:
            self._file.close()
            raise ReaderError(f"{path}: cannot open as MCAP ({error_text(err)})") from err
        own = {cid for cid, (topic, enc) in foreign.items() if is_own_channel(topic, enc)}
        others = _own_channels(summary, own)
        note = foreign_note(v for cid, v in foreign.items() if cid not in own)
        if note:
            self.stats.notes.append(note)
        total = sum(counts.values())
        self.info = BagInfo(
            path=str(path), format=fmt, storage="mcap", size_bytes=file_size(path),
            start_ns=start if total else 0, end_ns=end if total else 0, message_count=total,
            topics=tuple(TopicInfo(t, types[t], counts[t]) for t in sorted(counts)),
            notes=(note,) if note else (), other_channels=others,
        )

    def _counts(self, summary: Any) -> tuple[dict[str, int], dict[str, str], int, int]:
        """(messages per topic, type per topic, first and last log time) of the ROS channels:
        from the summary's statistics, or, without them, by reading."""
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        start = end = 0
        if summary.statistics is not None:
            st = summary.statistics
            for cid, n in st.channel_message_counts.items():
                if cid in self._foreign or cid not in summary.channels:
                    continue
                ch = summary.channels[cid]
                sch = summary.schemas.get(ch.schema_id)
                counts[ch.topic] = counts.get(ch.topic, 0) + int(n)
                types[ch.topic] = normalize_typename(sch.name) if sch else "unknown"
            return counts, types, int(st.message_start_time), int(st.message_end_time)
        first = True
        for sch, ch, m in self._iter_raw(self._topics):
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            types[ch.topic] = normalize_typename(sch.name) if sch else "unknown"
            if first:
                start, first = m.log_time, False
            start, end = min(start, m.log_time), max(end, m.log_time)
        return counts, types, start, end

    def profiles(self) -> dict[str, Any]:
        from scanfusion_cli.io.qos import from_mcap_metadata, merge

        return merge((t, from_mcap_metadata(m)) for t, m in self._channel_meta)

    def _iter_raw(self, topics: list[str] | None, start_ns: int | None = None,
                  end_ns: int | None = None) -> Iterator[Any]:
        """(schema, channel, message) of ``topics`` in [start_ns, end_ns), in log-time order.
        mcap reads only the chunks whose [start, end] overlaps the window (its chunk index)
        and orders messages by (log time, chunk offset, position in the chunk): a key the
        window does not change, so the windowed read is the slice of the unbounded one."""
        self._file.seek(0)
        from mcap.reader import make_reader

        reader = make_reader(self._file, validate_crcs=True)  # a flipped bit must not pass
        if start_ns is not None and end_ns is not None and start_ns >= end_ns:
            return  # (mcap refuses start > end)
        yield from reader.iter_messages(topics=topics, log_time_order=True,
                                        **_bounds(start_ns, end_ns))

    def _typestore(self, schema: Any, channel: Any) -> tuple[Any, str, bool]:
        hit = self._stores.get(channel.id)
        if hit is None:
            hit = schema_store(str(self.path), channel.topic, schema.name, schema.encoding,
                               schema.data, channel.message_encoding)
            self._stores[channel.id] = hit
        return hit

    #: mcap's chunk index: chunks outside a window are not read
    supports_ranges = True

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        wanted = sorted(set(self._topics) if topics is None else set(topics) & set(self._topics))
        if not wanted:
            return
        foreign = self._foreign
        view_types = _VIEW_TYPES

        def decode(record: tuple[Any, Any, Any]) -> tuple[str, Any, Any, str]:
            schema, channel, m = record
            if schema is None:
                raise ReaderError(f"channel {channel.topic} has no schema")
            store, name, ros1 = self._typestore(schema, channel)
            data = memoryview(m.data) if name in view_types else m.data
            return (name, pointcloud2.deserialize(store, name, data, ros1), m.data,
                    "ros1" if ros1 else "cdr")

        raw = ((channel.topic, m.log_time, (schema, channel, m))
               for schema, channel, m in self._iter_raw(wanted, start_ns, end_ns)
               if channel.id not in foreign)  # a topic shared by a ROS and a foreign channel
        yield from indexed_messages(self.path, raw, decode, self.stats, self._resume, topics,
                                    skip_bad, start_ns, end_ns)

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        spans = mcap_spans([self.path])
        if spans is None:
            return super().topic_spans()
        return {t: v for t, v in spans.items() if t in self._topics}

    def close(self) -> None:
        self._file.close()


def _bounds(start_ns: int | None, end_ns: int | None) -> dict[str, Any]:
    """iter_messages' keywords of the window [start_ns, end_ns): ``starting_at`` /
    ``ending_before`` where mcap has them (>= 1.6: ``start_time`` / ``end_time``, the same
    bounds, are deprecated there), else the older names."""
    if _has_starting_at():
        return {"starting_at": start_ns, "ending_before": end_ns}
    return {"start_time": start_ns, "end_time": end_ns}


@functools.cache
def _has_starting_at() -> bool:
    import inspect

    from mcap.reader import SeekingReader

    return "starting_at" in inspect.signature(SeekingReader.iter_messages).parameters


def mcap_spans(paths: Iterable[Path]) -> dict[str, tuple[int, int]] | None:
    """(first, last) log time per topic of MCAP files, from their summaries' chunk indexes and
    the message index records they point to (a few bytes per message; no chunk is read).
    None when a file lacks a summary or message indexes (the caller then reads the messages)."""
    import struct

    from mcap.reader import make_reader

    spans: dict[str, tuple[int, int]] = {}
    for path in paths:
        try:
            with path.open("rb") as f:
                summary = make_reader(f).get_summary()
                if summary is None or not summary.chunk_indexes:
                    return None
                counted = 0
                for ci in summary.chunk_indexes:
                    if not ci.message_index_offsets:
                        return None
                    for cid, offset in ci.message_index_offsets.items():
                        f.seek(offset)
                        op, _length, ch, size = struct.unpack("<BQHI", f.read(15))
                        if op != 0x07 or ch != cid or size % 16:
                            return None
                        times = struct.unpack(f"<{size // 8}Q", f.read(size))[::2]
                        if not times:
                            continue
                        counted += len(times)
                        topic = summary.channels[cid].topic
                        lo, hi = spans.get(topic, (times[0], times[0]))
                        spans[topic] = (min(lo, min(times)), max(hi, max(times)))
                stats = summary.statistics
                if stats is not None and counted != stats.message_count:
                    return None  # messages outside chunks: not indexed
        except (OSError, struct.error, KeyError, ValueError):
            return None
        except Exception:  # mcap's own errors: a damaged summary
            return None
    return spans


def _own_channels(summary: Any, own: set[int]) -> tuple[TopicInfo, ...]:
    counts: dict[str, int] = {}
    names: dict[str, str] = {}
    st = summary.statistics
    for cid in own:
        ch = summary.channels[cid]
        sch = summary.schemas.get(ch.schema_id)
        n = int(st.channel_message_counts.get(cid, 0)) if st is not None else 0
        counts[ch.topic] = counts.get(ch.topic, 0) + n
        # (the metrics channel is schemaless: its schema is a record, METRICS_SCHEMA_METADATA)
        names[ch.topic] = f"{ch.message_encoding}:{sch.name if sch else METRICS_SCHEMA_NAME}"
    return tuple(TopicInfo(t, names[t], counts[t]) for t in sorted(counts))
