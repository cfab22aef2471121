"""One entry point for every bag format: :func:`open_bag`.

What the path is decides how it is read:

====================  ==========================================  =========================
format                 what the path is                            read with
====================  ==========================================  =========================
``rosbag1``            a ROS 1 ``.bag`` file                        rosbags AnyReader
``rosbag2``            a rosbag2 folder (sqlite3 or mcap storage)   rosbags AnyReader
``db3``                a bare rosbag2 sqlite3 file                  rosbags AnyReader
``mcap``               a bare MCAP of profile ``ros2``              mcap's reader + typestores
``mcap-ros1``          a bare MCAP of profile ``ros1``              built from the embedded
                                                                    schemas (:mod:`.mcap_bag`)
``pcap``,              a Velodyne capture or raw packet file        :mod:`.packetbag`: one topic
``velodyne-raw``                                                    /velodyne_points
====================  ==========================================  =========================

Files are recognised by their first bytes, not their names. A bare MCAP is opened once before
its first message is read: the read that recognises it also reads its header and summary
(:class:`McapProbe`); the summary decides the reader (with one: :mod:`.mcap_bag` on that open
file; without a usable one: record by record), with no exception as control flow. Messages
come out time-ordered, deserialised into rosbags message objects, one at a time (memory does
not grow with the bag). A read may be limited to a time window (``messages(start_ns=,
end_ns=)``): it gives the slice of the whole read, and where :attr:`Bag.supports_ranges` the
reader skips, unread, what lies outside (ROS 1 and MCAP chunks, sqlite3 rows).
Bags that lack the Velodyne packet definitions get them from :mod:`.velodyne`.

How each kind is read is declared in one table, :data:`READERS` (as rosbags' STORAGE_PLUGINS
and mcap's ``make_reader`` choose a reader): for each kind of bag the readers that use its index
or summary, tried in order (a ReaderError passes to the next), and the record-by-record reader
that reads it when none of them can.

Damaged bags (docs/robustness.md): a ROS 1 bag without a usable index is read record by record
(:mod:`.ros1_recover`), an MCAP (bare, or a rosbag2 folder's) without a usable summary likewise
(:mod:`.mcap_recover`); both return everything before the damage and say where it is in
:attr:`BagInfo.damage` / :attr:`ReadStats.damage`. With ``skip_bad`` an indexed read that meets
a damaged chunk goes on record by record past it. Every failure is a ReaderError.

The types (:class:`Bag`, :class:`BagInfo`, :class:`Message`, ...) live in :mod:`.base`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from scanfusion_cli.io.base import (
    MCAP_MAGIC,
    ROS1_MAGIC,
    SQLITE_MAGIC,
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    Resume,
    ResumePoint,
    TopicError,
    TopicInfo,
    cause_text,
    error_text,
)
from scanfusion_cli.safeyaml import load_yaml_text

__all__ = [
    "READERS", "Bag", "BagInfo", "Message", "ReadStats", "ReaderEntry", "ReaderError",
    "ResumePoint", "Source", "TopicError", "TopicInfo", "open_bag", "sniff",
]


class Source(NamedTuple):
    """What a path is: the key of its reader in :data:`READERS`, and what the readers need."""

    path: Path
    kind: str  # the key of READERS
    format: str  # BagInfo.format
    storage: str  # BagInfo.storage
    meta: Any  # a rosbag2 folder's parsed metadata.yaml, a bare MCAP's McapProbe, else None
    lidar_model: str | None  # for packet captures: decode as this model


#: Opens a bag with its index or summary; ``resume`` opens the record-by-record reader of the
#: same bag, for a read that meets a damaged chunk with skip_bad. ReaderError: cannot.
Opener = Callable[[Source, Resume | None], Bag]


@dataclass(frozen=True, slots=True)
class ReaderEntry:
    """How one kind of bag is read.

    readers: tried in order; a ReaderError passes to the next. recover(source, error): the
    record-by-record reader when every reader failed (``error``: the last one's, the reason
    given in BagInfo.damage; None when ``intact`` said the index is missing); it raises when
    it recovers nothing. resume(source, stats): the same reader, without counting, sharing a
    reader's stats (for skip_bad). intact(source): False sends the bag to ``recover`` at once.
    """

    readers: tuple[Opener, ...]
    recover: Callable[[Source, ReaderError | None], Bag] | None = None
    resume: Callable[[Source, ReadStats], Bag | None] | None = None
    intact: Callable[[Source], bool] | None = None


@dataclass(frozen=True, slots=True)
class McapProbe:
    """What a bare MCAP's first read found: its open file (handed to the reader), its profile,
    and its summary, or why there is none (then the file is read record by record)."""

    file: BinaryIO
    profile: str
    summary: Any  # mcap's Summary, or None
    problem: str | None = None  # why the summary cannot be used


def sniff(path: Path) -> tuple[str, str]:
    """(format, storage) of a path, by its content. Raises ReaderError when it is no bag."""
    fmt, storage, _ = _sniff(path)
    return fmt, storage


def _probe_mcap(path: Path, f: BinaryIO) -> McapProbe:
    """Header and summary of a bare MCAP, read from ``f`` (left open: the reader takes it)."""
    from mcap.reader import make_reader

    try:
        f.seek(0)
        reader = make_reader(f)
        profile = str(reader.get_header().profile)
    except Exception as err:
        f.close()
        raise ReaderError(f"{path}: damaged MCAP header ({error_text(err)})") from err
    try:
        summary = reader.get_summary()
    except Exception as err:  # a summary cut or corrupt
        return McapProbe(f, profile, None, f"cannot open as MCAP ({error_text(err)})")
    if summary is None:
        return McapProbe(f, profile, None, "cannot open as MCAP (no summary)")
    return McapProbe(f, profile, summary)


def _sniff(path: Path, probe: bool = False) -> tuple[str, str, Any]:
    """:func:`sniff`, and a rosbag2 folder's parsed metadata.yaml (with ``probe``, a bare
    MCAP's :class:`McapProbe`, its file left open; None for the others)."""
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
            data = load_yaml_text(text)
            storage = str(data["rosbag2_bagfile_information"].get("storage_identifier", ""))
        except Exception as err:
            raise ReaderError(f"{meta}: not a valid rosbag2 metadata file "
                              f"({error_text(err)})") from err
        return "rosbag2", storage or "sqlite3", data
    if not path.is_file():
        raise ReaderError(f"{path}: not a regular file (a bag is a file or a rosbag2 folder)")
    try:
        f = path.open("rb")
    except OSError as err:
        raise ReaderError(f"{path}: cannot read ({err.strerror})") from err
    try:
        head = f.read(16)
        if probe and head.startswith(MCAP_MAGIC):
            return "mcap", "mcap", _probe_mcap(path, f)  # the one open of a bare MCAP
    except OSError as err:
        f.close()
        raise ReaderError(f"{path}: cannot read ({err.strerror})") from err
    f.close()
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


def source(path: str | Path, *, lidar_model: str | None = None) -> Source:
    """What ``path`` is (see the module docstring). Raises ReaderError when it is no bag."""
    path = Path(path)
    fmt, storage, meta = _sniff(path, probe=True)
    if storage == "packets":
        kind = fmt
    elif fmt == "mcap":
        profile = meta.profile
        if profile == "ros1":
            fmt = kind = "mcap-ros1"
        elif profile in ("ros2", ""):
            kind = "mcap-ros2"
        else:
            meta.file.close()
            raise ReaderError(f"{path}: MCAP profile '{profile}' is neither ros1 nor ros2")
    elif fmt == "rosbag2":
        kind = "rosbag2-mcap" if storage == "mcap" else "rosbag2-sqlite3"
    else:
        kind = fmt
    return Source(path, kind, fmt, storage, meta, lidar_model)


def open_bag(path: str | Path, *, lidar_model: str | None = None) -> Bag:
    """Open any supported bag (see the module docstring). Raises ReaderError.

    lidar_model: decode raw Velodyne packets as this model whatever their model byte says
    (see :mod:`.velodyne`); only used for packet captures.
    """
    src = source(path, lidar_model=lidar_model)
    entry = READERS[src.kind]
    if entry.intact is not None and entry.recover is not None and not entry.intact(src):
        problem = src.meta.problem if isinstance(src.meta, McapProbe) else None
        return entry.recover(src, ReaderError(problem) if problem else None)
    resume = functools.partial(entry.resume, src) if entry.resume is not None else None
    error: ReaderError | None = None
    for opener in entry.readers:
        try:
            return opener(src, resume)
        except ReaderError as err:
            error = err
    assert error is not None
    if entry.recover is None:
        raise error
    return entry.recover(src, error)


# ---------------------------------------------------------------------------- the readers
def _any_reader(src: Source, resume: Resume | None) -> Bag:
    from scanfusion_cli.io.anybag import AnyBag

    return AnyBag(src.path, src.format, src.storage, resume=resume)


def _indexed_ros1(src: Source, resume: Resume | None) -> Bag:
    """Bounded memory: chunk by chunk from the index (see ros1_stream)."""
    from scanfusion_cli.io.ros1_stream import IndexedRos1Bag

    return IndexedRos1Bag(src.path)


def _ros1_intact(src: Source) -> bool:
    from scanfusion_cli.io.ros1_format import index_is_usable

    return index_is_usable(src.path)


def _recover_ros1(src: Source, error: ReaderError | None) -> Bag:
    from scanfusion_cli.io.ros1_recover import RecoveredRos1Bag

    if error is None:
        return RecoveredRos1Bag(src.path)
    bag = RecoveredRos1Bag(src.path, reason=cause_text(error))
    if bag.info.message_count == 0:
        raise error from None
    return bag


def _resume_ros1(src: Source, stats: ReadStats) -> Bag:
    from scanfusion_cli.io.ros1_recover import RecoveredRos1Bag

    return RecoveredRos1Bag(src.path, stats=stats, scan=False)


def _mcap_bag(src: Source, resume: Resume | None) -> Bag:
    """A bare MCAP with its summary: on the file and summary the probe read."""
    from scanfusion_cli.io.mcap_bag import McapBag

    probe: McapProbe = src.meta
    return McapBag(src.path, src.format, resume=resume, file=probe.file, summary=probe.summary)


def _mcap_intact(src: Source) -> bool:
    """A bare MCAP whose summary the probe could read (else: record by record)."""
    probe: McapProbe = src.meta
    if probe.summary is None:
        probe.file.close()
        return False
    return True


def _mcap_files(src: Source) -> list[Path]:
    """The MCAP files of a source: the file itself, or a rosbag2 folder's storage files."""
    if src.kind == "rosbag2-mcap":
        return _storage_files(src.path, ".mcap", src.meta)
    return [src.path]


def _recover_mcap(src: Source, error: ReaderError | None) -> Bag:
    from scanfusion_cli.io.mcap_recover import McapStreamBag

    files = _mcap_files(src)
    if not files:
        if error is not None:
            raise error
        raise ReaderError(f"{src.path}: no .mcap storage file")
    bag = McapStreamBag(files, shown=src.path, fmt=src.format,
                        reason=cause_text(error) if error is not None else None)
    if bag.info.message_count == 0:
        raise ReaderError(f"{src.path}: damaged MCAP, no complete message could be read "
                          f"({bag.info.damage})") from error
    return bag


def _resume_mcap(src: Source, stats: ReadStats) -> Bag | None:
    from scanfusion_cli.io.mcap_recover import McapStreamBag

    files = _mcap_files(src)
    if not files:
        return None
    return McapStreamBag(files, shown=src.path, fmt=src.format, stats=stats, scan=False)


def _packets(src: Source, resume: Resume | None) -> Bag:
    from scanfusion_cli.io.packetbag import PacketFileBag

    return PacketFileBag(src.path, src.format, model=src.lidar_model)


_MCAP = ReaderEntry((_any_reader,), recover=_recover_mcap, resume=_resume_mcap)

#: Every kind of bag scanfusion reads (the ``kind`` of :func:`source`) and how.
READERS: dict[str, ReaderEntry] = {
    "rosbag1": ReaderEntry((_indexed_ros1, _any_reader), recover=_recover_ros1,
                           resume=_resume_ros1, intact=_ros1_intact),
    "rosbag2-sqlite3": ReaderEntry((_any_reader,)),
    "rosbag2-mcap": _MCAP,
    "db3": ReaderEntry((_any_reader,)),
    "mcap-ros2": ReaderEntry((_mcap_bag,), recover=_recover_mcap, resume=_resume_mcap,
                             intact=_mcap_intact),
    "mcap-ros1": ReaderEntry((_mcap_bag,), recover=_recover_mcap, resume=_resume_mcap,
                             intact=_mcap_intact),
    "pcap": ReaderEntry((_packets,)),
    "velodyne-raw": ReaderEntry((_packets,)),
}


def _storage_files(folder: Path, suffix: str, meta: Any = None) -> list[Path]:
    """The storage files of a rosbag2 folder, in recording order (``meta``: its metadata.yaml
    as :func:`_sniff` parsed it, read again when not given)."""
    files: list[Path] = []
    try:
        if meta is None:
            meta = load_yaml_text((folder / "metadata.yaml").read_text(encoding="utf-8"))
        for rel in meta["rosbag2_bagfile_information"].get("relative_file_paths") or []:
            f = folder / str(rel)
            if f.is_file() and f.suffix == suffix:
                files.append(f)
    except Exception:
        files = []
    return files or sorted(folder.glob(f"*{suffix}"))
