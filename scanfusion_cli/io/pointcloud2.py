"""sensor_msgs/PointCloud2 straight from its serialized bytes (issue 22 item 2).

The readers hand a LiDAR record to :func:`parse` instead of rosbags' generic deserialiser: the
header (stamp, frame_id; a ROS 1 header's seq), height and width, the PointField list,
is_bigendian, point_step, row_step and is_dense are read with ``struct`` from the record, and
``data`` becomes a numpy uint8 VIEW into the record's buffer (no copy, no Python object per
point or byte). The result is an instance of the typestore's own PointCloud2 class (its Header,
Time and PointField classes inside), equal field by field to what rosbags gives, so
:func:`~scanfusion_cli.io.messages.cloud_from_msg`, the writers and the rest of the pipeline
take it unchanged.

Wire formats (both from the ROS definitions; CDR aligns each primitive to its size, counted
from after the 4-byte encapsulation header, whose second byte says the endianness: 0 big,
1 little):

- CDR: sec:i32 nanosec:u32 frame_id:string | height:u32 width:u32 | fields:u32 count, each
  name:string offset:u32 datatype:u8 count:u32 | is_bigendian:u8 | point_step:u32
  row_step:u32 | data:u32 length + bytes | is_dense:u8; a string is u32 length (with its NUL)
  and the bytes.
- ROS 1 (little endian, unaligned): seq:u32 sec:u32 nsec:u32 frame_id:string (u32 length, no
  NUL), then as CDR.

Where the parser does not apply, :func:`parse` returns None and the caller deserialises with
rosbags as before: another type, a typestore whose PointCloud2 (or Header, Time, PointField)
is not the standard definition, and every record the parser finds malformed (truncated, a
length beyond the buffer, bytes left over, text that is no UTF-8): rosbags then raises its own
error for it, so a damaged record gives the same error class and text, and --keep-going the
same skip, as before.

Mind: ``data`` views the reader's record buffer. The readers make a new buffer per record
(bytes of the chunk or row), so a cloud's view keeps its record alive and stays valid; nothing
reuses a buffer in place.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from scanfusion_cli.contract import POINT_CLOUD2

_U32 = struct.Struct("<I")
_U32_BE = struct.Struct(">I")
_2U32 = struct.Struct("<II")
_2U32_BE = struct.Struct(">II")
_3U32 = struct.Struct("<III")
_3U32_BE = struct.Struct(">III")
_HEAD_LE = struct.Struct("<iII")  # stamp sec, nanosec, frame_id's length
_HEAD_BE = struct.Struct(">iII")
#: a ROS 1 header: seq, stamp sec, nsec (sec signed as the stores' Time has it), frame_id's
#: length
_ROS1_HEAD = struct.Struct("<IiII")

#: The standard definitions the parser reads: (field name, rosbags' field type) per type.
_EXPECTED: dict[str, tuple[tuple[str, Any], ...]] = {
    POINT_CLOUD2: (
        ("header", ("name", "std_msgs/msg/Header")), ("height", ("uint32",)),
        ("width", ("uint32",)), ("fields", ("seq", "sensor_msgs/msg/PointField")),
        ("is_bigendian", ("bool",)), ("point_step", ("uint32",)), ("row_step", ("uint32",)),
        ("data", ("seq", "uint8")), ("is_dense", ("bool",))),
    "sensor_msgs/msg/PointField": (
        ("name", ("string",)), ("offset", ("uint32",)), ("datatype", ("uint8",)),
        ("count", ("uint32",))),
    "builtin_interfaces/msg/Time": (("sec", ("int32",)), ("nanosec", ("uint32",))),
}
_HEADER_ROS2 = (("stamp", ("name", "builtin_interfaces/msg/Time")), ("frame_id", ("string",)))
_HEADER_ROS1 = (("seq", ("uint32",)), *_HEADER_ROS2)


class _Unparsed(Exception):
    """The record is not one the parser takes (rosbags reads it instead)."""


def _shape(store: Any, name: str) -> tuple[tuple[str, Any], ...] | None:
    """A type's fields in :data:`_EXPECTED`'s form (None: unknown to the store)."""
    try:
        _, fields = store.fielddefs[name]
    except (KeyError, AttributeError, TypeError, ValueError):
        return None
    out: list[tuple[str, Any]] = []
    for fname, (node, spec) in fields:
        kind = int(node)
        if kind == 1:  # BASE: (type, string bound)
            out.append((fname, (spec[0],)))
        elif kind == 2:  # NAME
            out.append((fname, ("name", spec)))
        elif kind == 4 and spec[1] == 0:  # unbounded SEQUENCE
            inner_node, inner = spec[0]
            out.append((fname, ("seq", inner[0] if int(inner_node) == 1 else inner)))
        else:
            out.append((fname, ("other",)))
    return tuple(out)


class _Classes:
    """The typestore classes a parsed cloud is built from, or why the store does not fit."""

    def __init__(self, store: Any) -> None:
        self.fits = False
        self.seq = False
        #: the fields' bytes of the last record, its PointField objects, their byte count
        self.layout: tuple[bytes, tuple[Any, ...], int] | None = None
        try:
            types = store.types
            self.cloud = types[POINT_CLOUD2]
            self.header = types["std_msgs/msg/Header"]
            self.time = types["builtin_interfaces/msg/Time"]
            self.field = types["sensor_msgs/msg/PointField"]
        except (KeyError, AttributeError, TypeError):
            return
        header = _shape(store, "std_msgs/msg/Header")
        if header == _HEADER_ROS1:
            self.seq = True
        elif header != _HEADER_ROS2:
            return
        self.fits = all(_shape(store, name) == want for name, want in _EXPECTED.items())


#: id(store) -> (the store, kept alive so its id is not reused; its classes)
_STORES: dict[int, tuple[Any, _Classes]] = {}


def _classes(store: Any) -> _Classes:
    hit = _STORES.get(id(store))
    if hit is None or hit[0] is not store:
        hit = (store, _Classes(store))
        _STORES[id(store)] = hit
    return hit[1]


def parse(store: Any, name: str, raw: bytes | memoryview, ros1: bool) -> Any | None:
    """The PointCloud2 of record ``raw`` (CDR, or ROS 1 when ``ros1``) as an object of
    ``store``'s classes with ``data`` a view of ``raw``; None where the parser does not apply
    (see the module docstring: the caller then deserialises with rosbags)."""
    if name != POINT_CLOUD2:
        return None
    cls = _classes(store)
    if not cls.fits or cls.seq != ros1:
        return None
    try:
        return _parse_ros1(cls, raw) if ros1 else _parse_cdr(cls, raw)
    except (_Unparsed, struct.error, UnicodeDecodeError, ValueError, IndexError):
        return None


def deserialize(store: Any, name: str, raw: bytes | memoryview, ros1: bool) -> Any:
    """``store.deserialize_ros1`` / ``deserialize_cdr`` of ``raw``, PointCloud2 by
    :func:`parse` (rosbags' error for a record the parser refuses)."""
    msg = parse(store, name, raw, ros1)
    if msg is not None:
        return msg
    return store.deserialize_ros1(raw, name) if ros1 else store.deserialize_cdr(raw, name)


def _fields(cls: _Classes, buf: memoryview, pos: int, size: int, u32: struct.Struct,
            cdr: bool) -> tuple[list[Any], int]:
    """The PointField list that starts at ``pos`` (its u32 count), and the position after it.
    A bag's clouds share one layout: the fields of the last record whose bytes are the same
    are taken again (the PointField objects shared, the list new)."""
    hit = cls.layout
    if hit is not None:
        key, fields, n = hit
        if pos + n <= size and buf[pos:pos + n] == key:
            return list(fields), pos + n
    start = pos
    (count,) = u32.unpack_from(buf, pos)
    pos += 4
    if count * 13 > size - pos:  # a field takes at least 13 bytes
        raise _Unparsed("fields")
    out = []
    for _ in range(count):
        (n,) = u32.unpack_from(buf, pos)
        pos += 4
        if cdr:
            if n < 1 or pos + n > size:
                raise _Unparsed("string")
            name = bytes(buf[pos:pos + n - 1]).decode("utf-8")
            pos += n + (-(pos + n) % 4)  # (pos - 4 is aligned as pos is)
            (offset,) = u32.unpack_from(buf, pos)
            datatype = buf[pos + 4]
            (cnt,) = u32.unpack_from(buf, pos + 8)
            pos += 12
        else:
            if pos + n > size:
                raise _Unparsed("string")
            name = bytes(buf[pos:pos + n]).decode("utf-8")
            pos += n
            (offset,) = u32.unpack_from(buf, pos)
            datatype = buf[pos + 4]
            (cnt,) = u32.unpack_from(buf, pos + 5)
            pos += 9
        out.append(cls.field(name=name, offset=offset, datatype=datatype, count=cnt))
    cls.layout = (bytes(buf[start:pos]), tuple(out), pos - start)
    return out, pos


def _parse_cdr(cls: _Classes, raw: bytes | memoryview) -> Any:
    buf = memoryview(raw)
    size = len(buf)
    if size < 8 or buf[0] != 0 or buf[1] not in (0, 1):
        raise _Unparsed("encapsulation")
    u32, head = (_U32, _HEAD_LE) if buf[1] == 1 else (_U32_BE, _HEAD_BE)
    # (alignment counts from after the 4-byte encapsulation header: pos 4 is aligned, and a
    # position p is aligned to 4 when p is)
    sec, nanosec, n = head.unpack_from(buf, 4)
    if n < 1 or 16 + n > size:
        raise _Unparsed("frame_id")
    frame_id = bytes(buf[16:15 + n]).decode("utf-8")
    pos = 16 + n
    pos += -pos % 4
    height, width = (_2U32 if u32 is _U32 else _2U32_BE).unpack_from(buf, pos)
    fields, pos = _fields(cls, buf, pos + 8, size, u32, True)
    if pos >= size:
        raise _Unparsed("is_bigendian")
    is_bigendian = buf[pos]
    pos += 1 + (-(pos + 1) % 4)
    point_step, row_step, n = (_3U32 if u32 is _U32 else _3U32_BE).unpack_from(buf, pos)
    pos += 12
    if pos + n + 1 > size or pos + n + 1 + 3 < size:  # rosbags allows 3 bytes of padding
        raise _Unparsed("data")
    is_dense = buf[pos + n]
    if is_bigendian > 1 or is_dense > 1:
        raise _Unparsed("bool")
    return cls.cloud(header=cls.header(stamp=cls.time(sec=sec, nanosec=nanosec),
                                       frame_id=frame_id),
                     height=height, width=width, fields=fields, is_bigendian=bool(is_bigendian),
                     point_step=point_step, row_step=row_step,
                     data=np.frombuffer(raw, np.uint8, count=n, offset=pos),
                     is_dense=bool(is_dense))


def _parse_ros1(cls: _Classes, raw: bytes | memoryview) -> Any:
    buf = memoryview(raw)
    size = len(buf)
    seq, sec, nsec, n = _ROS1_HEAD.unpack_from(buf, 0)
    if 16 + n > size:
        raise _Unparsed("frame_id")
    frame_id = bytes(buf[16:16 + n]).decode("utf-8")
    pos = 16 + n
    height, width = _2U32.unpack_from(buf, pos)
    fields, pos = _fields(cls, buf, pos + 8, size, _U32, False)
    is_bigendian = buf[pos]
    point_step, row_step, n = _3U32.unpack_from(buf, pos + 1)
    pos += 13
    if pos + n + 1 != size:
        raise _Unparsed("data")
    is_dense = buf[pos + n]
    if is_bigendian > 1 or is_dense > 1:
        raise _Unparsed("bool")
    return cls.cloud(header=cls.header(seq=seq, stamp=cls.time(sec=sec, nanosec=nsec),
                                       frame_id=frame_id),
                     height=height, width=width, fields=fields, is_bigendian=bool(is_bigendian),
                     point_step=point_step, row_step=row_step,
                     data=np.frombuffer(raw, np.uint8, count=n, offset=pos),
                     is_dense=bool(is_dense))
