"""The formats rosbags' AnyReader opens (ROS 1 bags, rosbag2 folders, bare .db3 and ros2
.mcap files) as a :class:`~scanfusion_cli.io.base.Bag`.

Messages are deserialised with the ROS 2 store of :mod:`.typestore` (the bag's own definitions
where it carries them). A read error mid-way raises ReaderError, or, with ``skip_bad`` and a
``resume`` reader given (the record-by-record reader of the same bag), goes on there past the
damage.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from scanfusion_cli.contract import LIDAR_TYPES, POINT_CLOUD2, RADAR_TYPES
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
from scanfusion_cli.io.typestore import ros2_store

#: Types AnyBag deserialises from a memoryview of the record: rosbags' CDR deserialiser copies
#: the bytes it is given (``rawdata[4:]``: 0.6 MB for a VLP-16 cloud, per message), a
#: memoryview's slice is no copy. The messages are the same: the arrays of these types (uint8,
#: float32) are views either way, read-only like the record, and as aligned (the view starts
#: 4 bytes into the record, so arrays of 8-byte items, as other types have, would not be).
_VIEW_TYPES = frozenset((*LIDAR_TYPES, *RADAR_TYPES))
#: The suffix rosbags needs to recognise each file format.
_SUFFIX = {"rosbag1": ".bag", "db3": ".db3", "mcap": ".mcap"}


class AnyBag(Bag):
    """Every format rosbags' AnyReader opens.

    resume: opens the record-by-record reader of the same bag (sharing our stats), to go on
    after a damaged chunk when skip_bad is set.
    """

    def __init__(self, path: Path, fmt: str, storage: str, resume: Resume | None = None
                 ) -> None:
        from rosbags.highlevel import AnyReader

        self.path = path
        self.format, self.storage = fmt, storage
        self.stats = ReadStats()
        self._resume = resume
        self._linkdir: tempfile.TemporaryDirectory[str] | None = None
        try:
            self._reader = AnyReader([self._by_suffix(path, fmt)],
                                     default_typestore=ros2_store())
            self._reader.open()
        except ImportError:
            self._cleanup_link()
            raise
        except Exception as err:
            self._cleanup_link()
            raise ReaderError(f"{path}: cannot open as {fmt} ({error_text(err)})") from err
        try:
            self.info = self._info(fmt, storage)
        except Exception as err:  # a damaged index gives values of the wrong type
            self.close()
            raise ReaderError(f"{path}: cannot open as {fmt} ({error_text(err)})") from err

    def _info(self, fmt: str, storage: str) -> BagInfo:
        r = self._reader
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        for con in r.connections:
            topic = str(con.topic)
            counts[topic] = counts.get(topic, 0) + int(con.msgcount)
            types[topic] = str(con.msgtype)
        total = sum(counts.values())
        start = int(r.start_time) if total else 0
        end = int(r.end_time) - 1 if total else 0  # rosbags: the ns after the last message
        return BagInfo(
            path=str(self.path), format=fmt, storage=storage, size_bytes=file_size(self.path),
            start_ns=start, end_ns=end, message_count=total,
            topics=tuple(TopicInfo(t, types[t], counts[t]) for t in sorted(counts)),
        )

    def profiles(self) -> dict[str, Any]:
        from scanfusion_cli.io.qos import from_connection, merge

        return merge((str(c.topic), from_connection(getattr(c, "ext", None)))
                     for c in self._reader.connections)

    #: rosbags skips what lies outside a window: ROS 1 by its index, MCAP storage by its
    #: chunk indexes, sqlite3 by the timestamp index (SQL WHERE)
    supports_ranges = True

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """See :meth:`Bag.messages`. The window goes to AnyReader (start, stop): rosbags
        orders every storage's messages by a key (time, then position) the window does not
        change, so a windowed read is the slice of the unbounded one."""
        r = self._reader
        wanted = None if topics is None else set(topics)
        cons = [c for c in r.connections if wanted is None or c.topic in wanted]
        if not cons:
            return
        # typed bytes, but it hands the record to the typestore's deserialize_cdr/_ros1,
        # which take bytes | memoryview
        deserialize: Callable[..., Any] = r.deserialize
        view_types = _VIEW_TYPES
        store, ros1 = r.typestore, not r.is2

        encoding = "ros1" if ros1 else "cdr"

        def decode(record: tuple[str, Any]) -> tuple[str, Any, Any, str]:
            msgtype, raw = record
            if msgtype == POINT_CLOUD2:  # straight from its bytes (None: rosbags reads it)
                msg = pointcloud2.parse(store, msgtype, raw, ros1)
                if msg is not None:
                    return msgtype, msg, raw, encoding
            return msgtype, deserialize(memoryview(raw) if msgtype in view_types else raw,
                                        msgtype), raw, encoding

        raw = ((con.topic, t, (con.msgtype, data))
               for con, t, data in r.messages(connections=cons, start=start_ns, stop=end_ns))
        yield from indexed_messages(self.path, raw, decode, self.stats, self._resume, topics,
                                    skip_bad, start_ns, end_ns)

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        """From the index (ROS 1), the message indexes (MCAP storage) or one SQL query per
        storage file (sqlite3); else by reading every message."""
        if self.storage == "sqlite3":
            files = [self.path] if self.path.is_file() else sorted(self.path.glob("*.db3"))
            spans = _sqlite_spans(files)
        elif self.storage == "mcap":
            from scanfusion_cli.io.mcap_bag import mcap_spans

            spans = mcap_spans([self.path] if self.path.is_file()
                               else sorted(self.path.glob("*.mcap")))
        else:
            spans = self._ros1_spans()
        return spans if spans is not None else super().topic_spans()

    def _ros1_spans(self) -> dict[str, tuple[int, int]] | None:
        spans: dict[str, tuple[int, int]] = {}
        for reader in getattr(self._reader, "readers", []):
            indexes = getattr(reader, "indexes", None)
            if not isinstance(indexes, dict):
                return None
            for con in reader.connections:
                times = [int(x.time) for x in indexes.get(con.id, ())]
                if times:
                    lo, hi = spans.get(con.topic, (times[0], times[0]))
                    spans[con.topic] = (min(lo, min(times)), max(hi, max(times)))
        return spans or None

    def _by_suffix(self, path: Path, fmt: str) -> Path:
        """Rosbags picks its reader by the file's suffix; we go by content. A file whose name
        does not say what it is (`run.BAG`, `recording`) is opened through a symlink that does."""
        suffix = _SUFFIX.get(fmt)
        if suffix is None or path.is_dir() or path.suffix == suffix:
            return path
        self._linkdir = tempfile.TemporaryDirectory(prefix="scanfusion-")
        link = Path(self._linkdir.name) / f"{path.stem or 'bag'}{suffix}"
        link.symlink_to(path.resolve())
        return link

    def _cleanup_link(self) -> None:
        if self._linkdir is not None:
            self._linkdir.cleanup()
            self._linkdir = None

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:
            pass
        self._cleanup_link()


def _sqlite_spans(files: list[Path]) -> dict[str, tuple[int, int]] | None:
    """(first, last) timestamp per topic of rosbag2 sqlite3 storage files."""
    import sqlite3

    spans: dict[str, tuple[int, int]] = {}
    for f in files:
        try:
            con = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
            try:
                rows = con.execute(
                    "SELECT topics.name, MIN(messages.timestamp), MAX(messages.timestamp) "
                    "FROM messages JOIN topics ON messages.topic_id = topics.id "
                    "GROUP BY topics.name").fetchall()
            finally:
                con.close()
        except sqlite3.Error:
            return None
        for name, lo, hi in rows:
            if lo is None:
                continue
            a, b = spans.get(name, (int(lo), int(hi)))
            spans[str(name)] = (min(a, int(lo)), max(b, int(hi)))
    return spans
