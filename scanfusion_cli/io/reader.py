"""One entry point for every bag format: :func:`open_bag`.

What the path is decides how it is read:

====================  ==========================================  =========================
format                 what the path is                            read with
====================  ==========================================  =========================
``rosbag1``            a ROS 1 ``.bag`` file                        rosbags AnyReader
``rosbag2``            a rosbag2 folder (sqlite3 or mcap storage)   rosbags AnyReader
``db3``                a bare rosbag2 sqlite3 file                  rosbags AnyReader
``mcap``               a bare MCAP of profile ``ros2``              rosbags AnyReader
``mcap-ros1``          a bare MCAP of profile ``ros1``              mcap's reader + a typestore
                                                                    built from the embedded
                                                                    ``ros1msg`` schemas
``pcap``,              a Velodyne capture or raw packet file        :mod:`.packetbag`: one topic
``velodyne-raw``                                                    /velodyne_points
====================  ==========================================  =========================

Files are recognised by their first bytes, not their names. Messages come out time-ordered,
deserialised into rosbags message objects, one at a time (memory does not grow with the bag).
Bags that lack the Velodyne packet definitions get them from :mod:`.velodyne`.

Damaged bags (docs/robustness.md): a ROS 1 bag without a usable index is read record by record
(:mod:`.ros1_recover`), an MCAP (bare, or a rosbag2 folder's) without a usable summary likewise
(:mod:`.mcap_recover`); both return everything before the damage and say where it is in
:attr:`BagInfo.damage` / :attr:`ReadStats.damage`. With ``skip_bad`` an indexed read that meets
a damaged chunk goes on record by record past it. Every failure is a ReaderError.
"""

from __future__ import annotations

import heapq
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.io.typestore import normalize_typename, ros2_store

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

LIDAR_TYPES = ("sensor_msgs/msg/PointCloud2", "velodyne_msgs/msg/VelodyneScan")
RADAR_TYPES = ("sensor_msgs/msg/LaserScan",)
DEFAULT_LIDAR_TOPIC = "/velodyne_points"
DEFAULT_RADAR_TOPIC = "/mpr_scan"
#: Types AnyBag deserialises from a memoryview of the record: rosbags' CDR deserialiser copies
#: the bytes it is given (``rawdata[4:]``: 0.6 MB for a VLP-16 cloud, per message), a
#: memoryview's slice is no copy. The messages are the same: the arrays of these types (uint8,
#: float32) are views either way, read-only like the record, and as aligned (the view starts
#: 4 bytes into the record, so arrays of 8-byte items, as other types have, would not be).
_VIEW_TYPES = frozenset((*LIDAR_TYPES, *RADAR_TYPES))
#: The suffix rosbags needs to recognise each file format.
_SUFFIX = {"rosbag1": ".bag", "db3": ".db3", "mcap": ".mcap"}


class ReaderError(ScanfusionError):
    """A bag cannot be opened or read, or lacks what was asked of it."""


class TopicError(ReaderError):
    """A topic is absent, of the wrong type, or ambiguous."""


@dataclass(frozen=True, slots=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int

    def rate_hz(self, duration_ns: int) -> float:
        """Mean message rate over the bag's duration (0 for a single message)."""
        if self.count < 2 or duration_ns <= 0:
            return 0.0
        return (self.count - 1) / (duration_ns * 1e-9)


@dataclass(frozen=True, slots=True)
class BagInfo:
    """What `scanfusion info` prints."""

    path: str
    format: str
    storage: str
    size_bytes: int
    start_ns: int
    end_ns: int
    message_count: int
    topics: tuple[TopicInfo, ...]
    damage: str | None = None

    @property
    def duration_ns(self) -> int:
        return max(self.end_ns - self.start_ns, 0)

    def topic(self, name: str) -> TopicInfo | None:
        for t in self.topics:
            if t.name == name:
                return t
        return None

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "format": self.format, "storage": self.storage,
            "size_bytes": self.size_bytes, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "duration_s": self.duration_ns * 1e-9, "message_count": self.message_count,
            "damage": self.damage,
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count,
                        "rate_hz": round(t.rate_hz(self.duration_ns), 3)} for t in self.topics],
        }


class Message(NamedTuple):
    """One deserialised message: ``log_time_ns`` is the recording time, not the header stamp."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


@dataclass
class ReadStats:
    """What went wrong while reading, for the summary (filled as messages are read)."""

    skipped: int = 0  # messages and chunks left out (skip_bad)
    skipped_chunks: int = 0  # of which whole chunks (their messages are not counted)
    skipped_first: str | None = None
    damage: str | None = None  # set when the read stopped early: what and where
    last_time_ns: int | None = None
    notes: list[str] = field(default_factory=list)

    def skip_message(self, topic: str, t_ns: int, err: BaseException) -> None:
        """Count a message left out (skip_bad) and remember the first."""
        self.skipped += 1
        self.skipped_first = self.skipped_first or (
            f"{topic} at t = {t_ns * 1e-9:.3f} s ({_msg(err)})")

    def skip_chunk(self, where: str) -> None:
        """Count a damaged chunk left out (skip_bad) and remember the first."""
        self.skipped += 1
        self.skipped_chunks += 1
        self.skipped_first = self.skipped_first or where


def undecodable(path: Path, topic: str, t_ns: int, what: str) -> ReaderError:
    """The error for a message that cannot be deserialised (``what``: its type or the cause)."""
    return ReaderError(f"{path}: message on {topic} at t = {t_ns * 1e-9:.3f} s cannot be "
                       f"decoded ({what}); --keep-going skips such messages")


class ResumePoint:
    """Where a time-ordered read stopped: messages up to ``time_ns`` were returned (at that very
    time, ``at_time[topic]`` of them). A re-read from the start skips what :meth:`seen` says."""

    def __init__(self, time_ns: int | None, at_time: Mapping[str, int] | None = None) -> None:
        self.time_ns = time_ns
        self.left: Counter[str] = Counter(at_time or {})

    def seen(self, topic: str, t: int) -> bool:
        if self.time_ns is None or t > self.time_ns:
            return False
        if t < self.time_ns:
            return True
        if self.left[topic] > 0:
            self.left[topic] -= 1
            return True
        return False


class Bag:
    """An open bag. Use as a context manager; iterate with :meth:`messages`."""

    info: BagInfo
    stats: ReadStats

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None) -> Iterator[Message]:
        """Messages of ``topics`` (all by default), deserialised, in log-time order.

        skip_bad: skip (and count in :attr:`stats`) undecodable messages and, where the format
        allows, damaged chunks, instead of raising ReaderError. after: only the messages a read
        stopped at that point had not returned (record-by-record readers only).
        """
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ topic selection
    def find_topic(self, role: str, given: str | None) -> TopicInfo:
        """The topic of ``role`` ('lidar' or 'radar'): ``given`` checked, or found by type."""
        types = LIDAR_TYPES if role == "lidar" else RADAR_TYPES
        option = f"--{role}-topic"
        if given is not None:
            t = self.info.topic(given)
            if t is None:
                have = ", ".join(f"{x.name} ({x.msgtype})" for x in self.info.topics) or "none"
                raise TopicError(f"{self.info.path}: no topic '{given}'; topics: {have}")
            if t.msgtype not in types:
                raise TopicError(
                    f"{self.info.path}: topic '{given}' is {t.msgtype}, a {role} topic must be "
                    + " or ".join(types)
                )
            return t
        cands = [t for t in self.info.topics if t.msgtype in types]
        if len(cands) == 1:
            return cands[0]
        default = DEFAULT_LIDAR_TOPIC if role == "lidar" else DEFAULT_RADAR_TOPIC
        for t in cands:
            if t.name == default:
                return t
        if not cands:
            if self.info.message_count == 0 and self.info.damage:
                raise ReaderError(f"{self.info.path}: damaged, no complete message could be "
                                  f"read ({self.info.damage})")
            raise TopicError(
                f"{self.info.path}: no {role} topic (no message of type {' or '.join(types)})"
            )
        names = ", ".join(t.name for t in cands)
        raise TopicError(
            f"{self.info.path}: {len(cands)} candidate {role} topics ({names}); choose one "
            f"with {option}"
        )


def sniff(path: Path) -> tuple[str, str]:
    """(format, storage) of a path, by its content. Raises ReaderError when it is no bag."""
    fmt, storage, _ = _sniff(path)
    return fmt, storage


def _load_yaml(text: str) -> Any:
    """``yaml.safe_load``, through libyaml where PyYAML has it (about 10x faster; the same
    constructor makes the same objects). Whatever libyaml refuses goes to the pure-Python
    parser, so what is accepted and the errors raised are safe_load's."""
    import yaml

    loader = getattr(yaml, "CSafeLoader", None)
    if loader is not None:
        try:
            return yaml.load(text, Loader=loader)  # CSafeLoader: a safe loader
        except Exception:
            pass
    return yaml.safe_load(text)


def _sniff(path: Path) -> tuple[str, str, Any]:
    """:func:`sniff`, and a rosbag2 folder's parsed metadata.yaml (None for the others)."""
    try:
        exists, is_dir = path.exists(), path.is_dir()
    except OSError as err:  # e.g. a parent directory that may not be searched
        raise ReaderError(f"{path}: cannot access ({err.strerror})") from err
    if not exists:
        raise ReaderError(f"{path}: no such file or directory")
    if is_dir:
        meta = path / "metadata.yaml"
        try:
            if not meta.is_file():
                inner = sorted(p.name for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
                hint = f" (pass the file itself: {path / inner[0]})" if inner else ""
                raise ReaderError(f"{path}: a directory without metadata.yaml is no rosbag2"
                                  f"{hint}")
            text = meta.read_text(encoding="utf-8")
        except OSError as err:
            raise ReaderError(f"{path}: cannot read the directory ({err.strerror})") from err
        try:
            data = _load_yaml(text)
            storage = str(data["rosbag2_bagfile_information"].get("storage_identifier", ""))
        except Exception as err:
            raise ReaderError(f"{meta}: not a valid rosbag2 metadata file ({_msg(err)})") from err
        return "rosbag2", storage or "sqlite3", data
    if not path.is_file():
        raise ReaderError(f"{path}: not a regular file (a bag is a file or a rosbag2 folder)")
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise ReaderError(f"{path}: cannot read ({err.strerror})") from err
    if head.startswith(ROS1_MAGIC[:12]):
        return "rosbag1", "rosbag1", None
    if head.startswith(MCAP_MAGIC):
        return "mcap", "mcap", None
    if head.startswith(SQLITE_MAGIC):
        return "db3", "sqlite3", None
    if len(head) == 0:
        raise ReaderError(f"{path}: empty file")
    from scanfusion_cli.io.packetbag import looks_like_packets

    packets = looks_like_packets(path, head)
    if packets:
        return packets, "packets", None
    raise ReaderError(
        f"{path}: unknown format (not a ROS 1 bag, rosbag2 folder, .db3, .mcap, or a Velodyne "
        f".pcap / raw packet file)"
    )


def _mcap_profile(path: Path) -> str:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            return str(make_reader(f).get_header().profile)
    except Exception as err:
        raise ReaderError(f"{path}: damaged MCAP header ({_msg(err)})") from err


def open_bag(path: str | Path, *, lidar_model: str | None = None) -> Bag:
    """Open any supported bag (see the module docstring). Raises ReaderError.

    lidar_model: decode raw Velodyne packets as this model whatever their model byte says
    (see :mod:`.velodyne`); only used for packet captures.
    """
    path = Path(path)
    fmt, storage, meta = _sniff(path)
    if storage == "packets":
        from scanfusion_cli.io.packetbag import PacketFileBag

        return PacketFileBag(path, fmt, model=lidar_model)
    if fmt == "mcap":
        profile = _mcap_profile(path)
        if profile == "ros1":
            try:
                return McapRos1Bag(path)
            except ReaderError as err:
                return _recovered_mcap([path], path, "mcap-ros1", err)
        if profile not in ("ros2", ""):
            raise ReaderError(f"{path}: MCAP profile '{profile}' is neither ros1 nor ros2")
        return _mcap_bag([path], path, "mcap")
    if fmt == "rosbag1":
        from scanfusion_cli.io.ros1_recover import RecoveredRos1Bag, index_is_usable

        if not index_is_usable(path):
            return RecoveredRos1Bag(path)
        from scanfusion_cli.io.ros1_stream import IndexedRos1Bag, IndexUnusable

        try:  # bounded memory: chunk by chunk from the index (see ros1_stream)
            return IndexedRos1Bag(path)
        except IndexUnusable:
            pass
        try:
            return AnyBag(path, fmt, storage,
                          fallback=lambda st: RecoveredRos1Bag(path, stats=st, scan=False))
        except ReaderError as err:  # a damaged index: read the chunks instead
            bag = RecoveredRos1Bag(path, reason=_cause(err))
            if bag.info.message_count == 0:
                raise err from None
            return bag
    if fmt == "rosbag2" and storage == "mcap":
        return _mcap_bag(_storage_files(path, ".mcap", meta), path, "rosbag2")
    return AnyBag(path, fmt, storage)


def _cause(err: BaseException) -> str:
    return _msg(err.__cause__) if err.__cause__ is not None else _msg(err)


def _mcap_bag(files: list[Path], path: Path, fmt: str) -> Bag:
    """A ros2 MCAP (bare, or a rosbag2 folder's storage files) through AnyReader; when that
    refuses it (a file cut short has no summary), read record by record."""
    from scanfusion_cli.io.mcap_recover import McapStreamBag

    try:
        return AnyBag(path, fmt, "mcap", fallback=lambda st: McapStreamBag(
            files, shown=path, fmt=fmt, stats=st, scan=False) if files else None)
    except ReaderError as err:
        if not files:
            raise
        return _recovered_mcap(files, path, fmt, err)


def _recovered_mcap(files: list[Path], path: Path, fmt: str, err: ReaderError) -> Bag:
    from scanfusion_cli.io.mcap_recover import McapStreamBag

    bag = McapStreamBag(files, shown=path, fmt=fmt, reason=_cause(err))
    if bag.info.message_count == 0:
        raise ReaderError(f"{path}: damaged MCAP, no complete message could be read "
                          f"({bag.info.damage})") from err
    return bag


def _storage_files(folder: Path, suffix: str, meta: Any = None) -> list[Path]:
    """The storage files of a rosbag2 folder, in recording order (``meta``: its metadata.yaml
    as :func:`_sniff` parsed it, read again when not given)."""
    files: list[Path] = []
    try:
        if meta is None:
            meta = _load_yaml((folder / "metadata.yaml").read_text(encoding="utf-8"))
        for rel in meta["rosbag2_bagfile_information"].get("relative_file_paths") or []:
            f = folder / str(rel)
            if f.is_file() and f.suffix == suffix:
                files.append(f)
    except Exception:
        files = []
    return files or sorted(folder.glob(f"*{suffix}"))


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def wrap_read_error(path: Path, err: BaseException, stats: ReadStats) -> ReaderError:
    at = ""
    if stats.last_time_ns is not None:
        at = f" after the message at t = {stats.last_time_ns * 1e-9:.3f} s"
    return ReaderError(f"{path}: damaged data{at}: {type(err).__name__}: {_msg(err)}")


class AnyBag(Bag):
    """Every format rosbags' AnyReader opens."""

    def __init__(self, path: Path, fmt: str, storage: str,
                 fallback: Callable[[ReadStats], Bag | None] | None = None) -> None:
        from rosbags.highlevel import AnyReader

        self.path = path
        self.stats = ReadStats()
        #: a record-by-record reader of the same bag (sharing our stats), to go on after a
        #: damaged chunk when skip_bad is set
        self._fallback = fallback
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
            raise ReaderError(f"{path}: cannot open as {fmt} ({_msg(err)})") from err
        try:
            self.info = self._info(fmt, storage)
        except Exception as err:  # a damaged index gives values of the wrong type
            self.close()
            raise ReaderError(f"{path}: cannot open as {fmt} ({_msg(err)})") from err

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
            path=str(self.path), format=fmt, storage=storage, size_bytes=_size(self.path),
            start_ns=start, end_ns=end, message_count=total,
            topics=tuple(TopicInfo(t, types[t], counts[t]) for t in sorted(counts)),
        )

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None) -> Iterator[Message]:
        r = self._reader
        wanted = None if topics is None else set(topics)
        cons = [c for c in r.connections if wanted is None or c.topic in wanted]
        if not cons:
            return
        it = r.messages(connections=cons)
        # typed bytes, but it hands the record to the typestore's deserialize_cdr/_ros1,
        # which take bytes | memoryview
        deserialize: Callable[..., Any] = r.deserialize
        view_types = _VIEW_TYPES
        stats = self.stats
        # per message: as little Python as may be (the per-message cost is the whole overhead
        # over a bare AnyReader loop); the error handling costs nothing until an error
        at_last: dict[str, int] = {}  # messages returned at stats.last_time_ns, per topic
        while True:
            try:
                con, t, raw = next(it)
            except StopIteration:
                return
            except ImportError:
                raise
            except Exception as err:
                fallback = self._fallback(stats) if skip_bad and self._fallback else None
                if fallback is None:
                    raise wrap_read_error(self.path, err, stats) from err
                # go on record by record: the damaged chunk is skipped (and counted) there
                stats.notes.append(f"read error ({type(err).__name__}: {_msg(err)}): "
                                   f"went on record by record")
                after = ResumePoint(stats.last_time_ns, at_last)
                try:
                    yield from fallback.messages(topics, skip_bad=True, after=after)
                finally:
                    fallback.close()
                return
            msgtype = con.msgtype
            try:
                msg = deserialize(memoryview(raw) if msgtype in view_types else raw, msgtype)
            except ImportError:
                raise
            except Exception as err:
                if skip_bad:
                    self._skip(con.topic, t, err)
                    continue
                raise ReaderError(
                    f"{self.path}: message on {con.topic} at t = {t * 1e-9:.3f} s cannot be "
                    f"decoded as {con.msgtype} ({_msg(err)}); --keep-going skips such messages"
                ) from err
            t = int(t)
            topic = con.topic
            if stats.last_time_ns == t:
                at_last[topic] = at_last.get(topic, 0) + 1
            else:
                at_last.clear()
                at_last[topic] = 1
                stats.last_time_ns = t
            yield Message(topic, msgtype, t, msg)

    def _skip(self, topic: str, t: int, err: BaseException) -> None:
        self.stats.skip_message(topic, t, err)

    def _by_suffix(self, path: Path, fmt: str) -> Path:
        """rosbags picks its reader by the file's suffix; we go by content. A file whose name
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


def _msg(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


class McapRos1Bag(Bag):
    """A bare MCAP of profile ros1 with its summary: mcap's reader, rosbags' ROS 1 deserialiser,
    with types built from the schema text the file carries. Without a usable summary (a file
    cut short) :func:`open_bag` reads it record by record (:mod:`.mcap_recover`) instead."""

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.stats = ReadStats()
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
            raise ReaderError(f"{path}: cannot open as MCAP ({_msg(err)})") from err
        total = sum(counts.values())
        self.info = BagInfo(
            path=str(path), format="mcap-ros1", storage="mcap", size_bytes=_size(path),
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
                    f"{self.path}: schema {schema.name} cannot be parsed ({_msg(err)})"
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
                if not skip_bad:
                    raise wrap_read_error(self.path, err, stats) from err
                from scanfusion_cli.io.mcap_recover import McapStreamBag

                stats.notes.append(f"read error ({type(err).__name__}: {_msg(err)}): "
                                   f"went on record by record")
                fallback = McapStreamBag([self.path], fmt="mcap-ros1", stats=stats,
                                         scan=False)
                yield from fallback.messages(topics, skip_bad=True,
                                             after=ResumePoint(stats.last_time_ns, at_last))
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
                raise undecodable(self.path, channel.topic, m.log_time, _msg(err)) from err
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


def merge_by_time(*streams: Iterator[Message]) -> Iterator[Message]:
    """Merge several time-ordered message streams into one."""
    return heapq.merge(*streams, key=lambda m: m.log_time_ns)
