"""Writers: MCAP (the output contract), ROS 1 ``.bag``, rosbag2 folders and bare ``.db3``.

Every writer

- takes messages of the ROS 2 store (:func:`scanfusion_cli.io.typestore.ros2_store`) with the
  time to stamp them with (int ns); log and publish time are that stamp, never the wall clock,
  so the same input gives a byte-identical file;
- writes through :class:`scanfusion_cli.io.outputs.Output`: a temporary beside the target,
  renamed into place only when :meth:`BagWriter.close` completes; :meth:`BagWriter.abort` (or
  an exception inside the ``with`` block) removes the temporary, so a failed run never leaves
  a half file under the requested name, and an existing output is only replaced by a complete
  one; an existing output is refused unless ``force``, an output that is one of ``inputs`` or
  anything but a regular file (a rosbag2 folder for the folder format) always; see
  :mod:`.outputs`.

MCAP: profile ``ros2``, ``ros2msg`` schemas generated from the typestore, ``cdr`` messages, zstd
chunks, metadata records (the effective parameters go into one named ``scanfusion``).
ROS 1 bag: Noetic message definitions, uncompressed or bz2 (the real ROS 1 rosbag cannot read
the LZ4 frames rosbags writes, so LZ4 is not offered).
rosbag2: a folder (metadata v8, mcap or sqlite3 storage); ``.db3``: the bare sqlite3 file of
such a folder (what ``open_bag`` reads as format ``db3``).
"""

from __future__ import annotations

import os
import shutil
import struct
import weakref
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from scanfusion_cli.contract import METRICS_SCHEMA_METADATA, OUTPUT_FORMATS
from scanfusion_cli.io.outputs import (
    NO_SPACE,
    TEMP_MARK,
    Output,
    PathLike,
    WriterError,
    check_output,
    oserror,
)
from scanfusion_cli.io.qos import TopicProfile, profile_for, ros2_qos_string, to_rosbags
from scanfusion_cli.io.typestore import ensure_ros1_type, ros1_store, ros2_store, to_ros1
from scanfusion_cli.types import Scan

__all__ = ["NO_SPACE", "BagWriter", "WriterError", "check_output", "format_for",
           "open_writer"]


def format_for(path: str | Path, fmt: str | None = None) -> str:
    """The output format: ``fmt`` if given, else by suffix (.mcap, .bag, .db3; no suffix:
    a rosbag2 folder)."""
    if fmt is not None:
        if fmt not in OUTPUT_FORMATS:
            raise WriterError(f"unknown output format '{fmt}': choose one of "
                              f"{', '.join(OUTPUT_FORMATS)}")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix == ".mcap":
        return "mcap"
    if suffix == ".bag":
        return "bag"
    if suffix == ".db3":
        return "db3"
    if suffix == "":
        return "rosbag2"
    raise WriterError(f"{path}: cannot tell the output format from '{suffix}'; use --format")


#: Header stamps (builtin_interfaces/Time, ROS 1 time) are serialised with seconds as int32 by
#: rosbags, in CDR and ROS 1 alike.
STAMP_SEC_RANGE = (-(2**31), 2**31 - 1)


class StampError(WriterError):
    """A time the output format cannot hold."""


def describe_time(t_ns: int, prefix: str = "t = ") -> str:
    """``t = 1700000000.000 s (2023-11-14 22:13:20 UTC)``; the date where it exists."""
    from datetime import datetime, timezone

    text = f"{prefix}{t_ns * 1e-9:.3f} s" if t_ns >= 0 else f"{prefix}{t_ns} ns"
    try:
        when = datetime.fromtimestamp(t_ns // 1_000_000_000, tz=timezone.utc)
    except (OverflowError, ValueError, OSError):
        return text
    return f"{text} ({when:%Y-%m-%d %H:%M:%S} UTC)"


def _header_stamps(msg: Any) -> Iterator[tuple[str, int]]:
    """(field, seconds) of the stamps a message carries in its headers (also those of a
    TFMessage's transforms)."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is not None:
        yield "header.stamp", int(getattr(stamp, "sec", 0))
    for k, tr in enumerate(getattr(msg, "transforms", None) or ()):
        st = getattr(getattr(tr, "header", None), "stamp", None)
        if st is not None:
            yield f"transforms[{k}].header.stamp", int(getattr(st, "sec", 0))


def _encode_cdr(msg: Any, msgtype: str) -> bytes:
    return bytes(ros2_store().serialize_cdr(msg, msgtype))


def _encode_ros1(msg: Any, msgtype: str) -> bytes:
    ensure_ros1_type(msgtype)
    return bytes(ros1_store().serialize_ros1(to_ros1(msg, msgtype), msgtype))


def encoding_of(encode: Callable[[Any, str], bytes]) -> str | None:
    """The encoding (``"cdr"`` / ``"ros1"``, as :attr:`Message.encoding
    <scanfusion_cli.io.base.Message.encoding>` names it) of the bytes an encoder of
    :func:`encoder_for` makes; None for any other function."""
    return "ros1" if encode is _encode_ros1 else "cdr" if encode is _encode_cdr else None


#: message class -> encoding -> whether its records may be copied as they are (raw_fits)
_RAW_FITS: weakref.WeakKeyDictionary[type, dict[str, bool]] = weakref.WeakKeyDictionary()


def raw_fits(encode: Callable[[Any, str], bytes], msg: Any, msgtype: str,
             raw: bytes | memoryview | None, encoding: str | None) -> bool:
    """Whether the record ``raw`` (of ``encoding``) that ``msg`` was read from may be written
    as it is by the writer whose encoder is ``encode``: the encodings agree, and the writer's
    own definition of ``msgtype`` reads that record as ``msg`` (checked once per message class:
    a bag's type of another definition, fields in another order or of another size, fails it
    and is converted as before)."""
    if raw is None or encoding is None or encoding_of(encode) != encoding:
        return False
    cls = type(msg)
    known = _RAW_FITS.get(cls)
    hit = None if known is None else known.get(encoding)
    if hit is None:
        try:
            if encoding == "ros1":
                ensure_ros1_type(msgtype)
                mine = ros1_store().deserialize_ros1(raw, msgtype)
            else:
                mine = ros2_store().deserialize_cdr(raw, msgtype)
            hit = message_content(mine) == message_content(msg)
        except Exception:  # the writer's definition cannot read it
            hit = False
        try:
            _RAW_FITS.setdefault(cls, {})[encoding] = hit
        except TypeError:  # a class that takes no weak reference: check every time
            pass
    return hit


def message_content(value: Any) -> Any:
    """A message's field names and values as nested tuples (arrays: dtype, shape, bytes): two
    messages of any typestores are equal when these are."""
    import dataclasses

    import numpy as np

    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return tuple((f.name, message_content(getattr(value, f.name)))
                     for f in dataclasses.fields(value))
    if isinstance(value, list | tuple):
        return tuple(message_content(v) for v in value)
    return value


def encoder_for(kind: str) -> Callable[[Any, str], bytes]:
    """How the writer of format ``kind`` (:data:`OUTPUT_FORMATS`) serialises ``(msg, msgtype)``: the
    bytes it stores (CDR; ROS 1 for "bag"). Pure, so another process can serialise for it:
    :meth:`BagWriter.write_bytes` stores the result as :meth:`BagWriter.write` would. A stamp
    the message cannot hold raises struct.error or OverflowError (``write`` says which)."""
    return _encode_ros1 if kind == "bag" else _encode_cdr


class BagWriter:
    """Base of the writers: atomic commit (:class:`~scanfusion_cli.io.outputs.Output`), topic
    registry, context management.

    Times a format cannot hold (a log time outside :attr:`LOG_TIME_RANGE`; a header stamp
    outside int32 seconds, 1901-12-13 to 2038-01-19) raise :class:`StampError`, one line."""

    #: the output is a folder (rosbag2)
    directory = False
    #: log times the format holds, ns (MCAP: uint64; rosbag2: int64 >= 0)
    LOG_TIME_RANGE = (0, 2**63 - 1)
    LOG_TIME_TEXT = "log times from 1970 on"
    #: the writer creates the temporary itself (rosbags' writers refuse an existing path)
    creates_tmp = False
    #: the format (OUTPUT_FORMATS) it writes, for encoder_for
    kind = "mcap"

    def __init__(self, path: str | Path, *, force: bool = False,
                 inputs: Iterable[PathLike] = ()) -> None:
        self.path = Path(path)
        self._out = Output(self.path, force=force, inputs=inputs, directory=self.directory,
                           create=not self.creates_tmp)
        self.tmp = self._out.tmp
        self.topics: dict[str, str] = {}
        #: topic -> how the input offered it (see :mod:`.qos`); the others get the defaults
        self.profiles: dict[str, TopicProfile] = {}
        self.count = 0
        self._closed = False

    # -------------------------------------------------------------- subclass interface
    def _add(self, topic: str, msgtype: str) -> None:
        raise NotImplementedError

    def _write_bytes(self, topic: str, stamp_ns: int, data: bytes) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def _drop(self) -> None:
        """Release the temporary's handles without completing it."""

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A named metadata record (MCAP only; other formats ignore it)."""

    #: the format holds channels of JSON messages (MCAP only)
    holds_json = False

    def write_json(self, topic: str, schema_name: str, schema: bytes, stamp_ns: int,
                   data: bytes) -> None:
        """One JSON message on a schemaless channel of message encoding ``json``; its JSON
        schema ``schema`` goes into the record ``contract.METRICS_SCHEMA_METADATA`` with the
        first message; formats that hold no such channel (:attr:`holds_json` False) ignore
        it."""

    # ------------------------------------------------------------------ public API
    def use_profiles(self, profiles: dict[str, TopicProfile]) -> None:
        """The input's QoS profiles / ROS 1 headers of the topics copied from it (before
        those topics are added): they keep them in the output (:mod:`.qos`)."""
        self.profiles.update(profiles)

    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic in self.topics:
            if self.topics[topic] != msgtype:
                raise WriterError(f"topic {topic} registered as {self.topics[topic]} and {msgtype}")
            return
        if msgtype not in ros2_store().types:
            raise WriterError(f"{self.path}: cannot write {topic}: its type {msgtype} is not "
                              f"one scanfusion knows (ROS 2 Humble, velodyne_msgs)")
        self.topics[topic] = msgtype
        try:
            self._add(topic, msgtype)
        except OSError as err:
            raise oserror(self.path, err) from err

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        """Write one message (a ROS 2 store object) stamped ``stamp_ns`` (int ns)."""
        if self.topics.get(topic) != msg.__msgtype__:
            self.add_topic(topic, msg.__msgtype__)  # registers it, or refuses a type clash
        stamp_ns = self._log_time(topic, stamp_ns)
        try:
            data = encoder_for(self.kind)(msg, self.topics[topic])
        except (struct.error, OverflowError) as err:
            raise self._stamp_error(topic, stamp_ns, msg, err) from err
        self.write_bytes(topic, msg.__msgtype__, stamp_ns, data)

    def put(self, topic: str, msgtype: str, stamp_ns: int, data: Any) -> None:
        """Write one message of ``msgtype`` given as its bytes (serialised by
        ``encoder_for(self.kind)``), a :class:`~scanfusion_cli.types.Scan`, or a ROS 2 store
        message: the last two go through :meth:`write`, which says (StampError, one line) when
        a stamp does not fit the format."""
        if isinstance(data, bytes | bytearray | memoryview):
            self.write_bytes(topic, msgtype, stamp_ns, bytes(data))
        elif isinstance(data, Scan):
            from scanfusion_cli.io.messages import scan_to_msg

            self.write(topic, stamp_ns, scan_to_msg(data, ros2_store()))
        else:
            self.write(topic, stamp_ns, data)

    def write_bytes(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """Write one message of ``msgtype`` serialised by ``encoder_for(self.kind)``."""
        if self.topics.get(topic) != msgtype:
            self.add_topic(topic, msgtype)
        stamp_ns = self._log_time(topic, stamp_ns)
        try:
            self._write_bytes(topic, stamp_ns, data)
        except OSError as err:
            raise oserror(self.path, err) from err
        self.count += 1

    def _log_time(self, topic: str, stamp_ns: int) -> int:
        stamp_ns = int(stamp_ns)
        lo, hi = self.LOG_TIME_RANGE
        if not lo <= stamp_ns <= hi:
            raise StampError(f"{self.path}: the {topic} message at {describe_time(stamp_ns)} "
                             f"cannot be stored: this format holds {self.LOG_TIME_TEXT}")
        return stamp_ns

    def _stamp_error(self, topic: str, stamp_ns: int, msg: Any, err: Exception) -> WriterError:
        lo, hi = STAMP_SEC_RANGE
        for name, sec in _header_stamps(msg):
            if not lo <= sec <= hi:
                return StampError(
                    f"{self.path}: the {topic} message at {describe_time(stamp_ns)} has "
                    f"{name} = {describe_time(sec * 1_000_000_000, '')}, which cannot be stored: "
                    f"ROS message stamps hold seconds as a 32-bit integer (1901-12-13 to "
                    f"2038-01-19 UTC)")
        return WriterError(f"{self.path}: the {topic} message at {describe_time(stamp_ns)} "
                           f"cannot be serialised ({type(err).__name__}: {err})")

    def close(self) -> None:
        """Complete the file and move it into place."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish()
        except OSError as err:
            self._out.abort()
            raise oserror(self.path, err) from err
        except BaseException:
            self._out.abort()
            raise
        self._out.commit()

    def abort(self) -> None:
        """Discard everything written: no file is left under the target or the temporary."""
        if self._closed:
            return
        self._closed = True
        try:
            self._drop()
        finally:
            self._out.abort()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class McapWriter(BagWriter):
    """MCAP, profile ros2, cdr messages, ros2msg schemas, zstd chunks."""

    LOG_TIME_RANGE = (0, 2**64 - 1)
    LOG_TIME_TEXT = "log times from 1970 to 2554 (unsigned 64-bit nanoseconds)"

    def __init__(self, path: str | Path, *, force: bool = False,
                 inputs: Iterable[PathLike] = (), compression: str = "zstd",
                 chunk_size: int = 4 * 1024 * 1024) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        super().__init__(path, force=force, inputs=inputs)
        self._store = ros2_store()
        self._file = self._out.open("wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
            self._writer.start(profile="ros2", library="scanfusion")
        except BaseException as err:
            self._out.abort()
            if isinstance(err, OSError):
                raise oserror(self.path, err) from err
            raise
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._json: dict[str, int] = {}
        self._seq: dict[str, int] = {}

    def _add(self, topic: str, msgtype: str) -> None:
        sid = self._schemas.get(msgtype)
        if sid is None:
            text, _ = self._store.generate_msgdef(msgtype, ros_version=2)
            sid = self._writer.register_schema(name=msgtype, encoding="ros2msg",
                                               data=text.encode("utf-8"))
            self._schemas[msgtype] = sid
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=sid,
            metadata={"offered_qos_profiles": ros2_qos_string(topic,
                                                              self.profiles.get(topic))},
        )
        self._seq[topic] = 0

    def _write_bytes(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=stamp_ns, publish_time=stamp_ns,
            data=data, sequence=self._seq[topic],
        )
        self._seq[topic] += 1

    holds_json = True

    def write_json(self, topic: str, schema_name: str, schema: bytes, stamp_ns: int,
                   data: bytes) -> None:
        stamp_ns = self._log_time(topic, stamp_ns)
        try:
            cid = self._json.get(topic)
            if cid is None:  # schemaless, the schema in a record (contract.METRICS_SCHEMA_...)
                cid = self._json[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=0,  # (every channel: QoS)
                    metadata={"offered_qos_profiles": ros2_qos_string(topic, None)})
                self._writer.add_metadata(METRICS_SCHEMA_METADATA, {
                    "topic": topic, "name": schema_name, "encoding": "jsonschema",
                    "schema": schema.decode("utf-8")})
                self._seq[topic] = 0
            self._writer.add_message(channel_id=cid, log_time=stamp_ns,
                                     publish_time=stamp_ns, data=data,
                                     sequence=self._seq[topic])
        except OSError as err:
            raise oserror(self.path, err) from err
        self._seq[topic] += 1
        self.count += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        except OSError as err:
            raise oserror(self.path, err) from err

    def _finish(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]  # mcap's Writer is untyped


class _RosbagsWriter(BagWriter):
    """The writers that wrap a rosbags writer (ROS 1 bag, rosbag2): open, connections, close."""

    creates_tmp = True

    def _open(self, make: Any, store: Any) -> None:
        """Open the rosbags writer ``make()`` on the temporary (the Output is discarded when
        that fails)."""
        try:
            self._writer = make()
            self._store = store
            self._conns: dict[str, Any] = {}
            self._writer.open()
        except BaseException as err:
            self._out.abort()
            if isinstance(err, OSError):
                raise oserror(self.path, err) from err
            if isinstance(err, Exception):  # rosbags' own WriterError
                raise self._out.error(err) from err
            raise

    def _add(self, topic: str, msgtype: str) -> None:
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)

    def _finish(self) -> None:
        self._writer.close()

    def _drop(self) -> None:
        try:
            self._writer.close()
        except Exception:  # closing what failed must not mask the cause
            pass


class Ros1BagWriter(_RosbagsWriter):
    """ROS 1 bag v2.0 (Noetic definitions), uncompressed or bz2. Types the Noetic store lacks
    (tf2_msgs/TFMessage) are registered from their ROS 2 definitions (see :mod:`.typestore`)."""

    LOG_TIME_RANGE = (0, 2**32 * 1_000_000_000 - 1)  # record time: uint32 s, uint32 ns
    LOG_TIME_TEXT = "log times from 1970 to 2106-02-07 (ROS 1 time: unsigned 32-bit seconds)"

    def __init__(self, path: str | Path, *, force: bool = False,
                 inputs: Iterable[PathLike] = (), compression: str = "none") -> None:
        from rosbags.rosbag1 import Writer

        if compression not in ("none", "bz2"):
            raise WriterError(
                f"ROS 1 bag compression '{compression}' not offered: use none or bz2 (the real "
                f"ROS 1 rosbag cannot read the LZ4 that rosbags writes)"
            )
        super().__init__(path, force=force, inputs=inputs)

        def make() -> Any:
            writer = Writer(self.tmp)
            if compression == "bz2":
                writer.set_compression(Writer.CompressionFormat.BZ2)
            return writer

        self._open(make, ros1_store())

    def _add(self, topic: str, msgtype: str) -> None:
        ensure_ros1_type(msgtype)
        p = profile_for(topic, self.profiles.get(topic))
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._store, callerid=p.callerid,
            latching=1 if p.latching else None)

    kind = "bag"

    def _write_bytes(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self._writer.write(self._conns[topic], stamp_ns, data)


class Rosbag2Writer(_RosbagsWriter):
    """A rosbag2 folder (metadata v8, see .qos) with mcap or sqlite3 storage."""

    directory = True

    def __init__(self, path: str | Path, *, force: bool = False,
                 inputs: Iterable[PathLike] = (), storage: str = "mcap") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in ("mcap", "sqlite3"):
            raise WriterError(f"rosbag2 storage '{storage}' not offered: use mcap or sqlite3")
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        super().__init__(path, force=force, inputs=inputs)

        # metadata version 8: its QoS profiles are the integers Humble's `ros2 bag play`
        # reads (Humble cannot read version 9's names; Jazzy reads both), see .qos
        def make() -> Any:
            self._prepare()
            return Writer(self._folder, version=8, storage_plugin=plugin)

        self._open(make, ros2_store())

    def _prepare(self) -> None:
        self.tmp.mkdir()

    def _add(self, topic: str, msgtype: str) -> None:
        qos = to_rosbags(profile_for(topic, self.profiles.get(topic)).qos)
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store,
                                                         offered_qos_profiles=qos)

    @property
    def _folder(self) -> Path:
        """Where rosbags writes the folder: inside the temporary, under the output's own name
        (shortened so that its storage file's name fits NAME_MAX), so that what rosbags
        records of it (metadata.yaml, the storage file's own rosbag2 record) names the output,
        never the temporary: the same run gives the same bytes (issue 24.17)."""
        try:
            name_max = os.pathconf(self.tmp.parent, "PC_NAME_MAX")
        except (OSError, ValueError):
            name_max = 255
        stem = self.path.name
        while len(os.fsencode(stem + "_0.mcap.db3")) > name_max:
            stem = stem[:-1]
        return self.tmp / stem

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Kept in metadata.yaml's ``custom_data`` (and a .db3's own metadata table), as
        ``<name>.<key>: value``."""
        try:
            for k, v in data.items():
                self._writer.set_custom_data(f"{name}.{k}", str(v))
        except Exception as err:  # rosbags' WriterError
            raise self._out.error(err) from err

    kind = "rosbag2"

    def _write_bytes(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self._writer.write(self._conns[topic], stamp_ns, data)

    def _finish(self) -> None:
        super()._finish()
        # rosbags names the storage file after the (temporary) folder: give it the final name
        folder = self._folder
        meta = folder / "metadata.yaml"
        text = meta.read_text(encoding="utf-8")
        try:
            name_max = os.pathconf(folder, "PC_NAME_MAX")
        except (OSError, ValueError):
            name_max = 255
        renamed = {}
        for f in sorted(folder.iterdir()):
            if f.name.startswith(folder.name):
                rest = f.name[len(folder.name):]
                stem = self.path.name
                while len(os.fsencode(stem + rest)) > name_max:  # a name near NAME_MAX
                    stem = stem[:-1]
                new = stem + rest
                f.rename(folder / new)
                renamed[f.name] = new
        for old, new in renamed.items():
            text = text.replace(old, new)
            if new.endswith(".db3"):
                _rename_in_db3(folder / new, renamed)
        meta.write_text(text, encoding="utf-8")
        if folder.parent == self.tmp:  # the folder's files become the output's
            for f in sorted(folder.iterdir()):
                f.rename(self.tmp / f.name)
            folder.rmdir()


class Db3Writer(Rosbag2Writer):
    """A bare rosbag2 sqlite3 file: a sqlite3 rosbag2 folder is written inside the temporary
    folder, and its storage file becomes the output."""

    directory = False

    def __init__(self, path: str | Path, *, force: bool = False,
                 inputs: Iterable[PathLike] = ()) -> None:
        super().__init__(path, force=force, inputs=inputs, storage="sqlite3")

    def _prepare(self) -> None:
        pass  # rosbags makes the folder beside the temporary (see _folder)

    @property
    def _folder(self) -> Path:  # a temporary's name too (removed if this process is killed)
        return self.tmp.with_name(self.tmp.name.replace(TEMP_MARK, "d" + TEMP_MARK))

    def _finish(self) -> None:
        super()._finish()
        folder = self._folder
        (db3,) = [f for f in folder.iterdir() if f.suffix == ".db3"]
        # the name it had in the folder: the file's own metadata table lists it
        _rename_in_db3(db3, {db3.name: self.path.name})
        db3.rename(self.tmp)
        shutil.rmtree(folder)

    def _drop(self) -> None:
        super()._drop()
        shutil.rmtree(self._folder, ignore_errors=True)


def _rename_in_db3(db3: Path, renamed: dict[str, str]) -> None:
    """The copy of metadata.yaml a sqlite3 storage file keeps in its ``metadata`` table names
    the storage files too: give them their final names."""
    import sqlite3

    con = sqlite3.connect(db3)
    try:
        rows = con.execute("SELECT id, metadata FROM metadata").fetchall()
        for rid, text in rows:
            for old, new in renamed.items():
                text = text.replace(old, new)
            con.execute("UPDATE metadata SET metadata = ? WHERE id = ?", (text, rid))
        con.commit()
    except sqlite3.Error as err:
        raise WriterError(f"{db3.name}: cannot complete the storage file ({err})") from err
    finally:
        con.close()


def open_writer(path: str | Path, fmt: str | None = None, *, force: bool = False,
                inputs: Iterable[PathLike] = (), compression: str | None = None,
                storage: str = "mcap") -> BagWriter:
    """A writer for ``path`` in ``fmt`` (default: by suffix). Use as a context manager.

    inputs: the files (or folders) the output is made from: an output that is one of them,
    however spelled, is refused (see :mod:`.outputs`)."""
    kind = format_for(path, fmt)
    if kind == "mcap":
        return McapWriter(path, force=force, inputs=inputs, compression=compression or "zstd")
    if kind == "bag":
        return Ros1BagWriter(path, force=force, inputs=inputs,
                             compression=compression or "none")
    if kind == "db3":
        return Db3Writer(path, force=force, inputs=inputs)
    return Rosbag2Writer(path, force=force, inputs=inputs, storage=storage)
