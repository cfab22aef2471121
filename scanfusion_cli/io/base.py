"""The types every reader shares: what a bag is (:class:`Bag`), what it holds (:class:`BagInfo`,
:class:`TopicInfo`), what comes out of it (:class:`Message`), what went wrong while reading
(:class:`ReadStats`), where a read that stopped can go on (:class:`ResumePoint`), and the
errors (:class:`ReaderError`, :class:`TopicError`).

Every reader module imports these from here and nothing from another reader, so the readers
form no import circle; :mod:`.reader` alone knows them all (its registry picks one by what a
path is).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

from scanfusion_cli.contract import (
    LIDAR_TOPIC,
    LIDAR_TYPES,
    RADAR_GIVEN_TYPES,
    RADAR_TOPIC,
    RADAR_TYPES,
    TRUTH_PREFIX,
)
from scanfusion_cli.errors import ScanfusionError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

def is_truth_topic(name: str) -> bool:
    """Whether ``name`` is a ground-truth topic (``/truth/...`` of `simulate --over`): a
    LaserScan that is never a sensor (no radar candidate, however its type)."""
    return name.startswith(TRUTH_PREFIX + "/")


class ReaderError(ScanfusionError):
    """A bag cannot be opened or read, or lacks what was asked of it."""


class TopicError(ReaderError):
    """A topic is absent, of the wrong type, or ambiguous."""


def error_text(err: BaseException) -> str:
    """The first line of an exception's text (its type name when it has none)."""
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def cause_text(err: BaseException) -> str:
    """:func:`error_text` of what caused ``err`` (of ``err`` itself when nothing did)."""
    return error_text(err.__cause__) if err.__cause__ is not None else error_text(err)


def file_size(path: Path) -> int:
    """Bytes of a file, or of every file under a folder (0 when it cannot be read)."""
    try:
        if path.is_dir():
            return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        return path.stat().st_size
    except OSError:
        return 0


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic: name, type (rosbags' ``pkg/msg/Name`` form), message count, and (once
    :meth:`Bag.topic_spans` was asked, see :meth:`BagInfo.with_spans`) the log times of its
    first and last message."""

    name: str
    msgtype: str
    count: int
    first_ns: int | None = None
    last_ns: int | None = None

    def rate_hz(self, duration_ns: int | None = None) -> float:
        """Mean message rate: (count - 1) over the span from the topic's own first to its last
        message; where that span is not known, over ``duration_ns`` (the bag's). 0 for a
        single message or no span."""
        span = (self.last_ns - self.first_ns if self.first_ns is not None
                and self.last_ns is not None else duration_ns)
        if self.count < 2 or span is None or span <= 0:
            return 0.0
        return (self.count - 1) / (span * 1e-9)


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
    #: what else the reader wants the user to know (channels it left out ...)
    notes: tuple[str, ...] = ()
    #: channels of no ROS message that the reader knows and leaves out of :meth:`Bag.messages`
    #: (scanfusion's own per-frame metrics, JSON): name, "json:<schema name>", count
    other_channels: tuple[TopicInfo, ...] = ()

    @property
    def duration_ns(self) -> int:
        return max(self.end_ns - self.start_ns, 0)

    def topic(self, name: str) -> TopicInfo | None:
        for t in self.topics:
            if t.name == name:
                return t
        return None

    def with_spans(self, spans: Mapping[str, tuple[int, int]]) -> BagInfo:
        """A copy whose topics carry their (first, last) log times from ``spans``."""
        topics = tuple(replace(t, first_ns=spans[t.name][0], last_ns=spans[t.name][1])
                       if t.name in spans else t for t in self.topics)
        return replace(self, topics=topics)

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "format": self.format, "storage": self.storage,
            "size_bytes": self.size_bytes, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "duration_s": self.duration_ns * 1e-9, "message_count": self.message_count,
            "damage": self.damage, "notes": list(self.notes),
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count,
                        "first_ns": t.first_ns, "last_ns": t.last_ns,
                        "rate_hz": round(t.rate_hz(self.duration_ns), 3)} for t in self.topics],
            "other_channels": [{"name": t.name, "type": t.msgtype, "count": t.count}
                               for t in self.other_channels],
        }


class Message(NamedTuple):
    """One deserialised message: ``log_time_ns`` is the recording time, not the header stamp.

    raw, encoding: the record's serialized bytes as the bag holds them (the very buffer the
    message was deserialised from: no copy) and their encoding, ``"cdr"`` or ``"ros1"``; None
    where the reader has no such record (packet captures). A message passed through to an
    output of the same encoding is copied as these bytes (pipeline.work.passthrough)."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any
    raw: bytes | memoryview | None = None
    encoding: str | None = None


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
            f"{topic} at t = {t_ns * 1e-9:.3f} s ({error_text(err)})")

    def skip_chunk(self, where: str) -> None:
        """Count a damaged chunk left out (skip_bad) and remember the first."""
        self.skipped += 1
        self.skipped_chunks += 1
        self.skipped_first = self.skipped_first or where


def undecodable(path: Path, topic: str, t_ns: int, what: str) -> ReaderError:
    """The error for a message that cannot be deserialised (``what``: its type or the cause)."""
    return ReaderError(f"{path}: message on {topic} at t = {t_ns * 1e-9:.3f} s cannot be "
                       f"decoded ({what}); --keep-going skips such messages")


def wrap_read_error(path: Path, err: BaseException, stats: ReadStats) -> ReaderError:
    """The error for a read that failed mid-way (after the last message returned)."""
    at = ""
    if stats.last_time_ns is not None:
        at = f" after the message at t = {stats.last_time_ns * 1e-9:.3f} s"
    return ReaderError(f"{path}: damaged data{at}: {type(err).__name__}: {error_text(err)}")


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


def in_window(t_ns: int, start_ns: int | None, end_ns: int | None) -> bool:
    """Whether log time ``t_ns`` lies in the half-open window [start_ns, end_ns) (None:
    unbounded on that side)."""
    return (start_ns is None or t_ns >= start_ns) and (end_ns is None or t_ns < end_ns)


class Bag:
    """An open bag. Use as a context manager; iterate with :meth:`messages`.

    Time windows (a segment worker's share of a bag): ``messages(start_ns=a, end_ns=b)`` gives
    the messages with a <= log time < b, in exactly the order the unbounded read gives them
    (ties at one log time included), so reads over [a, b), [b, c), [c, None) concatenated are
    the unbounded read. :attr:`supports_ranges` says whether the reader skips what lies outside
    without reading it (by its index: chunks, SQL); where False the reader reads everything and
    filters (the record-by-record readers, packet files, and this class's default).
    """

    info: BagInfo
    stats: ReadStats
    #: True where a time-windowed read leaves out what lies outside without reading it
    supports_ranges: bool = False

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """Messages of ``topics`` (all by default), deserialised, in log-time order.

        skip_bad: skip (and count in :attr:`stats`) undecodable messages and, where the format
        allows, damaged chunks, instead of raising ReaderError. after: only the messages a read
        stopped at that point had not returned (record-by-record readers only). start_ns,
        end_ns: only the messages with start_ns <= log time < end_ns (None: unbounded), in the
        order of the unbounded read. This default filters what :meth:`_all_messages` gives.
        """
        for m in self._all_messages(topics, skip_bad=skip_bad, after=after):
            if in_window(m.log_time_ns, start_ns, end_ns):
                yield m

    def _all_messages(self, topics: Iterable[str] | None, *, skip_bad: bool,
                      after: ResumePoint | None) -> Iterator[Message]:
        """The unbounded read of a reader that filters time windows with the default
        :meth:`messages` (readers that override :meth:`messages` need not define it)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        """(first, last) log time of every topic, ns. Readers with an index or summary answer
        from it; this default reads every message once."""
        spans: dict[str, tuple[int, int]] = {}
        for m in self.messages(skip_bad=True):
            lo, hi = spans.get(m.topic, (m.log_time_ns, m.log_time_ns))
            spans[m.topic] = (min(lo, m.log_time_ns), max(hi, m.log_time_ns))
        return spans

    def profiles(self) -> dict[str, Any]:
        """Topic -> :class:`~scanfusion_cli.io.qos.TopicProfile`: how the bag offered its
        topics (ROS 2 QoS profiles, ROS 1 callerid and latching), for the topics it says it
        for; readers that cannot tell give {} (the outputs then write the defaults)."""
        return {}

    def details(self) -> list[tuple[str, str]]:
        """Rows of what this format has to say beyond :attr:`info` (``scanfusion info``: a
        ROS 1 bag's version, compression and message types, as ``rosbag info`` gives them)."""
        return []

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ topic selection
    def find_topic(self, role: str, given: str | None, exclude: tuple[str, ...] = ()
                   ) -> TopicInfo:
        """The topic of ``role`` ('lidar' or 'radar'): ``given`` checked, or found by type
        among the topics not in ``exclude`` (the radars named, when the LiDAR is sought)."""
        types = LIDAR_TYPES if role == "lidar" else RADAR_TYPES
        option = f"--{role}-topic"
        if given is not None:
            t = self.info.topic(given)
            if t is None:
                have = ", ".join(f"{x.name} ({x.msgtype})" for x in self.info.topics) or "none"
                raise TopicError(f"{self.info.path}: no topic '{given}'; topics: {have}")
            if role == "radar":
                types = RADAR_GIVEN_TYPES
            if t.msgtype not in types:
                raise TopicError(
                    f"{self.info.path}: topic '{given}' is {t.msgtype}, a {role} topic must be "
                    + " or ".join(types)
                )
            if is_truth_topic(given):
                raise TopicError(f"{self.info.path}: topic '{given}' is a ground-truth scan of "
                                 f"`simulate --over`, not a {role}; choose a sensor's topic")
            return t
        cands = [t for t in self.info.topics if t.msgtype in types and t.name not in exclude
                 and not is_truth_topic(t.name)]  # a truth scan is no sensor
        if len(cands) == 1:
            return cands[0]
        default = LIDAR_TOPIC if role == "lidar" else RADAR_TOPIC
        for t in cands:
            if t.name == default:
                return t
        if not cands:
            if self.info.message_count == 0 and self.info.damage:
                raise ReaderError(f"{self.info.path}: damaged, no complete message could be "
                                  f"read ({self.info.damage})")
            truth = [t.name for t in self.info.topics if t.msgtype in types
                     and is_truth_topic(t.name)]
            beyond = (f" outside {TRUTH_PREFIX}/, whose {len(truth)} scans are the ground "
                      f"truth of `simulate --over`") if truth else ""
            raise TopicError(
                f"{self.info.path}: no {role} topic (no message of type "
                f"{' or '.join(types)}{beyond})"
            )
        names = ", ".join(t.name for t in cands)
        raise TopicError(
            f"{self.info.path}: {len(cands)} candidate {role} topics ({names}); choose one "
            f"with {option}"
        )


#: Opens the record-by-record reader of the bag a reader is reading, sharing its ReadStats,
#: without counting (the reader goes on there after a damaged chunk when skip_bad is set);
#: None when the bag has none.
Resume = Callable[[ReadStats], "Bag | None"]


#: (topic, log time ns, the record) of a bag's reader, time-ordered, before decoding.
RawMessages = Iterator[tuple[str, int, Any]]
#: The record -> (its message type, the message, its serialized bytes, their encoding: "cdr"
#: or "ros1"); raises when it cannot be decoded.
Decode = Callable[[Any], tuple[str, Any, Any, str]]


def indexed_messages(path: Path, raw: RawMessages, decode: Decode, stats: ReadStats,
                     resume: Resume | None, topics: Iterable[str] | None, skip_bad: bool,
                     start_ns: int | None = None, end_ns: int | None = None
                     ) -> Iterator[Message]:
    """The message loop of the readers that use a bag's index or summary (AnyBag, McapBag).
    ``raw`` holds the messages of the time window [start_ns, end_ns) already; a read that goes
    on record by record after damage keeps to the same window.

    A read error mid-way (a damaged chunk) raises ReaderError, or, with ``skip_bad`` and a
    ``resume`` reader, goes on record by record past the damage (the messages already
    returned are skipped there: :class:`ResumePoint`). A message that cannot be decoded raises
    ReaderError naming it, or with ``skip_bad`` is skipped and counted. Per message as little
    Python as may be: the error handling costs nothing until an error.
    """
    at_last: dict[str, int] = {}  # messages returned at stats.last_time_ns, per topic
    while True:
        try:
            topic, t, record = next(raw)
        except StopIteration:
            return
        except ImportError:
            raise
        except Exception as err:
            bag = resume(stats) if skip_bad and resume is not None else None
            if bag is None:
                raise wrap_read_error(path, err, stats) from err
            stats.notes.append(f"read error ({type(err).__name__}: {error_text(err)}): "
                               f"went on record by record")
            try:
                yield from bag.messages(topics, skip_bad=True,
                                        after=ResumePoint(stats.last_time_ns, at_last),
                                        start_ns=start_ns, end_ns=end_ns)
            finally:
                bag.close()
            return
        try:
            msgtype, msg, data, encoding = decode(record)
        except ImportError:
            raise
        except Exception as err:
            if skip_bad:
                stats.skip_message(topic, t, err)
                continue
            raise undecodable(path, topic, t, error_text(err)) from err
        t = int(t)
        if stats.last_time_ns == t:
            at_last[topic] = at_last.get(topic, 0) + 1
        else:
            at_last.clear()
            at_last[topic] = 1
            stats.last_time_ns = t
        yield Message(topic, msgtype, t, msg, data, encoding)


def walked_messages(walk: Iterable[tuple[str, Any]], stats: ReadStats,
                    message: Callable[[Any], Message | None]) -> Iterator[Message]:
    """The message loop of the record-by-record readers (ros1_recover, mcap_recover), and their
    one rule after damage: the walk's ('damage', text) ends the read. Everything before it is
    returned, nothing after it, in every format (the damage is in ``stats.damage``); with
    skip_bad the walk reports what it could skip as ('skip', text) instead and goes on.
    ``message(payload)`` turns a ('msg', payload) into a Message, or None to leave it out."""
    for kind, item in walk:
        if kind == "msg":
            m = message(item)
            if m is not None:
                yield m
        elif kind == "skip":
            stats.skip_chunk(item)
        elif kind == "damage":
            stats.damage = item
            return
