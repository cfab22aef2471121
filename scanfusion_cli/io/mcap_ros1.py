"""A bare MCAP of profile ``ros1`` with its summary, as a :class:`~scanfusion_cli.io.base.Bag`:
mcap's reader, rosbags' ROS 1 deserialiser, with types built from the ``ros1msg`` schema text
the file carries (rosbags' AnyReader refuses this profile).

Without a usable summary (a file cut short) the registry of :mod:`.reader` reads the file
record by record (:mod:`.mcap_recover`) instead; a read error mid-way goes on there when
``skip_bad`` is set and a ``resume`` reader is given.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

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
    undecodable,
    wrap_read_error,
)
from scanfusion_cli.io.typestore import normalize_typename


class McapRos1Bag(Bag):
    """See the module docstring."""

    def __init__(self, path: Path, resume: Resume | None = None) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.stats = ReadStats()
        self._resume = resume
        self._file = path.open("rb")
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
            if summary is None:
                raise ReaderError("no summary")
            self._stores: dict[int, tuple[Any, str]] = {}
            counts: dict[str, int] = {}
            types: dict[str, str] = {}
            start = end = 0
            if summary.statistics is not None:
                st = summary.statistics
                for cid, n in st.channel_message_counts.items():
                    ch = summary.channels[cid]
                    sch = summary.schemas.get(ch.schema_id)
                    counts[ch.topic] = counts.get(ch.topic, 0) + int(n)
                    types[ch.topic] = normalize_typename(sch.name) if sch else "unknown"
                start, end = int(st.message_start_time), int(st.message_end_time)
            else:  # no statistics: count by reading
                first = True
                for sch, ch, m in self._iter_raw(None):
                    counts[ch.topic] = counts.get(ch.topic, 0) + 1
                    types[ch.topic] = normalize_typename(sch.name) if sch else "unknown"
                    if first:
                        start, first = m.log_time, False
                    start, end = min(start, m.log_time), max(end, m.log_time)
        except Exception as err:
            self._file.close()
            raise ReaderError(f"{path}: cannot open as MCAP ({error_text(err)})") from err
        total = sum(counts.values())
        self.info = BagInfo(
            path=str(path), format="mcap-ros1", storage="mcap", size_bytes=file_size(path),
            start_ns=start if total else 0, end_ns=end if total else 0, message_count=total,
            topics=tuple(TopicInfo(t, types[t], counts[t]) for t in sorted(counts)),
        )

    def _iter_raw(self, topics: list[str] | None) -> Iterator[Any]:
        self._file.seek(0)
        from mcap.reader import make_reader

        reader = make_reader(self._file, validate_crcs=True)  # a flipped bit must not pass
        yield from reader.iter_messages(topics=topics, log_time_order=True)

    def _typestore(self, schema: Any) -> tuple[Any, str]:
        hit = self._stores.get(schema.id)
        if hit is None:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            name = normalize_typename(schema.name)
            if schema.encoding != "ros1msg":
                raise ReaderError(
                    f"{self.path}: schema {schema.name} has encoding '{schema.encoding}', "
                    f"a ros1 MCAP needs ros1msg"
                )
            store = get_typestore(Stores.EMPTY)
            try:
                store.register(get_types_from_msg(schema.data.decode("utf-8"), name))
            except Exception as err:
                raise ReaderError(
                    f"{self.path}: schema {schema.name} cannot be parsed ({error_text(err)})"
                ) from err
            hit = (store, name)
            self._stores[schema.id] = hit
        return hit

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None) -> Iterator[Message]:
        wanted = None if topics is None else sorted(set(topics))
        it = self._iter_raw(wanted)
        stats = self.stats
        at_last: dict[str, int] = {}  # as in AnyBag.messages
        while True:
            try:
                schema, channel, m = next(it)
            except StopIteration:
                return
            except ImportError:
                raise
            except Exception as err:
                resume = self._resume(stats) if skip_bad and self._resume else None
                if resume is None:
                    raise wrap_read_error(self.path, err, stats) from err
                stats.notes.append(f"read error ({type(err).__name__}: {error_text(err)}): "
                                   f"went on record by record")
                try:
                    yield from resume.messages(topics, skip_bad=True,
                                               after=ResumePoint(stats.last_time_ns, at_last))
                finally:
                    resume.close()
                return
            try:
                if schema is None:
                    raise ReaderError(f"channel {channel.topic} has no schema")
                store, name = self._typestore(schema)
                msg = store.deserialize_ros1(m.data, name)
            except Exception as err:
                if skip_bad:
                    stats.skip_message(channel.topic, m.log_time, err)
                    continue
                raise undecodable(self.path, channel.topic, m.log_time, error_text(err)
                                  ) from err
            t = int(m.log_time)
            topic = channel.topic
            if stats.last_time_ns == t:
                at_last[topic] = at_last.get(topic, 0) + 1
            else:
                at_last.clear()
                at_last[topic] = 1
                stats.last_time_ns = t
            yield Message(topic, name, t, msg)

    def close(self) -> None:
        self._file.close()
