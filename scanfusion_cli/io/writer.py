"""Writers: MCAP (the output contract), ROS 1 ``.bag`` and rosbag2 folders.

Every writer

- takes messages of the ROS 2 store (:func:`scanfusion_cli.io.typestore.ros2_store`) with the
  time to stamp them with (int ns); log and publish time are that stamp, never the wall clock,
  so the same input gives a byte-identical file;
- writes to a temporary path beside the target and renames it into place only when
  :meth:`BagWriter.close` completes; :meth:`BagWriter.abort` (or an exception inside the
  ``with`` block) removes the temporary, so a failed run never leaves a half file under the
  requested name, and an existing output is only replaced by a complete one;
- refuses an existing output unless ``force``.

MCAP: profile ``ros2``, ``ros2msg`` schemas generated from the typestore, ``cdr`` messages, zstd
chunks, metadata records (the effective parameters go into one named ``scanfusion``).
ROS 1 bag: Noetic message definitions, uncompressed or bz2 (the real ROS 1 rosbag cannot read
the LZ4 frames rosbags writes, so LZ4 is not offered).
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path
from typing import Any

from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.io.typestore import ros1_store, ros2_store, to_ros1

FORMATS = ("mcap", "bag", "rosbag2")


class WriterError(ScanfusionError):
    """The output cannot be written (exists, directory missing or read-only, disk full)."""


def format_for(path: str | Path, fmt: str | None = None) -> str:
    """The output format: ``fmt`` if given, else by suffix (.mcap, .bag; otherwise rosbag2)."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise WriterError(f"unknown output format '{fmt}': choose one of {', '.join(FORMATS)}")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix == ".mcap":
        return "mcap"
    if suffix == ".bag":
        return "bag"
    if suffix in ("", ".db3"):
        return "rosbag2"
    raise WriterError(f"{path}: cannot tell the output format from '{suffix}'; use --format")


def check_output(path: Path, force: bool) -> None:
    """Raise WriterError unless ``path`` can be created (parent exists, writable, not taken)."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        if parent.exists():
            raise WriterError(f"{path}: {parent} is not a directory")
        raise WriterError(f"{path}: output directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise WriterError(f"{path}: output directory {parent} is not writable")
    if path.exists() or path.is_symlink():
        if not force:
            raise WriterError(f"{path} exists; pass --force to replace it")
        if path.is_dir() and not (path / "metadata.yaml").exists() and any(path.iterdir()):
            raise WriterError(f"{path} is a non-empty directory that is no rosbag2; not replacing")


#: errno values that mean "no room": a full disk, a quota, a file size limit (RLIMIT_FSIZE).
NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _oserror(path: Path, err: OSError) -> WriterError:
    if err.errno in NO_SPACE:
        return WriterError(f"{path}: no space left while writing ({err.strerror}); nothing was "
                           f"written, free some space or write elsewhere")
    if err.errno in (errno.EACCES, errno.EROFS, errno.EPERM):
        return WriterError(f"{path}: not writable ({err.strerror})")
    return WriterError(f"{path}: cannot write ({err.strerror or err})")


class BagWriter:
    """Base of the three writers: atomic commit, topic registry, context management."""

    def __init__(self, path: str | Path, *, force: bool = False) -> None:
        self.path = Path(path)
        check_output(self.path, force)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._cleanup_tmp()
        _remove_stale_temporaries(self.path)
        self.topics: dict[str, str] = {}
        self.count = 0
        self._closed = False

    # -------------------------------------------------------------- subclass interface
    def _add(self, topic: str, msgtype: str) -> None:
        raise NotImplementedError

    def _write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def _drop(self) -> None:
        """Release the temporary's handles without completing it."""

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A named metadata record (MCAP only; other formats ignore it)."""

    # ------------------------------------------------------------------ public API
    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic in self.topics:
            if self.topics[topic] != msgtype:
                raise WriterError(f"topic {topic} registered as {self.topics[topic]} and {msgtype}")
            return
        self.topics[topic] = msgtype
        try:
            self._add(topic, msgtype)
        except OSError as err:
            raise _oserror(self.path, err) from err

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        """Write one message (a ROS 2 store object) stamped ``stamp_ns`` (int ns)."""
        if self.topics.get(topic) != msg.__msgtype__:
            self.add_topic(topic, msg.__msgtype__)  # registers it, or refuses a type clash
        try:
            self._write(topic, int(stamp_ns), msg)
        except OSError as err:
            raise _oserror(self.path, err) from err
        self.count += 1

    def close(self) -> None:
        """Complete the file and move it into place."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish()
            _fsync(self.tmp)
            if self.path.is_dir():
                shutil.rmtree(self.path)
            os.replace(self.tmp, self.path)
        except OSError as err:
            self._cleanup_tmp()
            raise _oserror(self.path, err) from err
        except BaseException:
            self._cleanup_tmp()
            raise

    def abort(self) -> None:
        """Discard everything written: no file is left under the target or the temporary."""
        if self._closed:
            return
        self._closed = True
        try:
            self._drop()
        finally:
            self._cleanup_tmp()

    def _cleanup_tmp(self) -> None:
        if self.tmp.is_dir():
            shutil.rmtree(self.tmp, ignore_errors=True)
        elif self.tmp.exists() or self.tmp.is_symlink():
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _remove_stale_temporaries(path: Path) -> None:
    """Remove the temporaries of ``path`` left by runs that were killed (SIGKILL, power loss):
    those whose process no longer exists."""
    prefix = f".{path.name}.tmp-"
    try:
        entries = list(path.parent.glob(f"{_glob_escape(prefix)}*"))
    except OSError:
        return
    for tmp in entries:
        pid_text = tmp.name[len(prefix):]
        if not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        try:
            if tmp.is_dir() and not tmp.is_symlink():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink(missing_ok=True)
        except OSError:
            pass


def _glob_escape(text: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _fsync(path: Path) -> None:
    if path.is_file():
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class McapWriter(BagWriter):
    """MCAP, profile ros2, cdr messages, ros2msg schemas, zstd chunks."""

    def __init__(self, path: str | Path, *, force: bool = False, compression: str = "zstd",
                 chunk_size: int = 4 * 1024 * 1024) -> None:
        super().__init__(path, force=force)
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._store = ros2_store()
        try:
            self._file = self.tmp.open("wb")
        except OSError as err:
            raise _oserror(self.path, err) from err
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="ros2", library="scanfusion")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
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
            metadata={"offered_qos_profiles": ""},
        )
        self._seq[topic] = 0

    def _write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        data = self._store.serialize_cdr(msg, self.topics[topic])
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=stamp_ns, publish_time=stamp_ns,
            data=bytes(data), sequence=self._seq[topic],
        )
        self._seq[topic] += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        except OSError as err:
            raise _oserror(self.path, err) from err

    def _finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def _drop(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass


class _RosbagsWriter(BagWriter):
    """The writers that wrap a rosbags writer (ROS 1 bag, rosbag2): open, connections, close."""

    def _open(self, writer: Any, store: Any) -> None:
        self._writer = writer
        self._store = store
        self._conns: dict[str, Any] = {}
        try:
            writer.open()
        except OSError as err:
            raise _oserror(self.path, err) from err
        except Exception as err:  # rosbags' own WriterError
            raise WriterError(f"{self.path}: {err}") from err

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
    """ROS 1 bag v2.0 (Noetic definitions), uncompressed or bz2."""

    def __init__(self, path: str | Path, *, force: bool = False, compression: str = "none"
                 ) -> None:
        super().__init__(path, force=force)
        from rosbags.rosbag1 import Writer

        if compression not in ("none", "bz2"):
            raise WriterError(
                f"ROS 1 bag compression '{compression}' not offered: use none or bz2 (the real "
                f"ROS 1 rosbag cannot read the LZ4 that rosbags writes)"
            )
        writer = Writer(self.tmp)
        if compression == "bz2":
            writer.set_compression(Writer.CompressionFormat.BZ2)
        self._open(writer, ros1_store())

    def _write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        msgtype = self.topics[topic]
        data = self._store.serialize_ros1(to_ros1(msg, msgtype), msgtype)
        self._writer.write(self._conns[topic], stamp_ns, bytes(data))


class Rosbag2Writer(_RosbagsWriter):
    """A rosbag2 folder (metadata v9) with mcap or sqlite3 storage."""

    def __init__(self, path: str | Path, *, force: bool = False, storage: str = "mcap") -> None:
        super().__init__(path, force=force)
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        self._open(Writer(self.tmp, version=9, storage_plugin=plugin), ros2_store())

    def _write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        data = self._store.serialize_cdr(msg, self.topics[topic])
        self._writer.write(self._conns[topic], stamp_ns, bytes(data))

    def _finish(self) -> None:
        super()._finish()
        # rosbags names the storage file after the (temporary) folder: give it the final name
        meta = self.tmp / "metadata.yaml"
        text = meta.read_text(encoding="utf-8")
        for f in sorted(self.tmp.iterdir()):
            if f.name.startswith(self.tmp.name):
                new = self.path.name + f.name[len(self.tmp.name):]
                f.rename(self.tmp / new)
                text = text.replace(f.name, new)
        meta.write_text(text, encoding="utf-8")


def open_writer(path: str | Path, fmt: str | None = None, *, force: bool = False,
                compression: str | None = None, storage: str = "mcap") -> BagWriter:
    """A writer for ``path`` in ``fmt`` (default: by suffix). Use as a context manager."""
    kind = format_for(path, fmt)
    if kind == "mcap":
        return McapWriter(path, force=force, compression=compression or "zstd")
    if kind == "bag":
        return Ros1BagWriter(path, force=force, compression=compression or "none")
    return Rosbag2Writer(path, force=force, storage=storage)
