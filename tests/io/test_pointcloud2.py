"""PointCloud2 straight from its serialized bytes (issue 22 item 2, :mod:`scanfusion_cli.io.
pointcloud2`): equal to rosbags' deserialisation field by field, in every input format and
both CDR endiannesses; ``data`` a view of the record (no copy); a malformed record refused with
rosbags' own error and text; an unusual definition left to rosbags."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scanfusion_cli.io import cloud_from_msg, open_bag, pointcloud2
from scanfusion_cli.io.typestore import ros1_store, ros2_store, to_ros1
from tests.helpers.bagfactory import FORMATS, LIDAR_TOPIC, STAMP0, make_cloud, write_bag

PC2 = "sensor_msgs/msg/PointCloud2"
SUFFIX = {"bag": ".bag", "db3": ".db3", "mcap": ".mcap", "mcap-ros1": ".mcap"}
#: (layout, organised, bigendian, row_pad, frame_id): asymmetric clouds of every kind
CASES = [("xyzirt", False, False, 0, "velodyne"), ("pcl32", True, False, 0, "lidar_top"),
         ("izyx", True, False, 3, "v"), ("xyz64", False, True, 0, "vélo_ß"),
         ("xyzi", True, False, 5, "a_frame_id_of_some_length_17")]


def clouds(seed: int = 3) -> list[tuple[str, int, Any]]:
    rng = np.random.default_rng(seed)
    out = []
    for k, (layout, organised, big, pad, frame) in enumerate(CASES):
        t = STAMP0 + k * 300_000_000 + 123_456_789 * (k % 2)
        msg, _ = make_cloud(160 + 16 * k, rng, layout, organised=organised, bigendian=big,
                            row_pad=pad, stamp_ns=t, frame_id=frame)
        out.append((LIDAR_TOPIC, t, msg))
    return out


def plain(value: Any) -> Any:
    """A message as nested tuples (arrays as dtype, shape and bytes), with each class name."""
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__name__, tuple((f.name, plain(getattr(value, f.name)))
                                            for f in dataclasses.fields(value)))
    if isinstance(value, list | tuple):
        return tuple(plain(v) for v in value)
    return value


def read_clouds(path: Path) -> list[Any]:
    with open_bag(path) as bag:
        return [m.msg for m in bag.messages([LIDAR_TOPIC])]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_gives_rosbags_cloud_field_by_field(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    path = write_bag(tmp_path / f"run{SUFFIX.get(fmt, '')}", fmt, clouds())
    used: list[Any] = []
    real = pointcloud2.parse

    def counting(*args: Any) -> Any:
        msg = real(*args)
        used.append(msg)
        return msg

    monkeypatch.setattr(pointcloud2, "parse", counting)
    fast = read_clouds(path)
    assert len(used) == len(CASES) and all(m is not None for m in used)  # the fast path ran
    monkeypatch.setattr(pointcloud2, "parse", lambda *args: None)  # rosbags alone
    slow = read_clouds(path)
    assert len(fast) == len(slow) == len(CASES)
    for f, s, (_, t, orig) in zip(fast, slow, clouds(), strict=True):
        assert type(f).__name__ == type(s).__name__ and f.__msgtype__ == PC2
        assert plain(f) == plain(s)
        assert f.header.stamp.sec * 10**9 + f.header.stamp.nanosec == t
        assert f.header.frame_id == orig.header.frame_id
        a, b = cloud_from_msg(f), cloud_from_msg(s)
        for name in ("xyz", "intensity", "ring", "time"):
            x, y = getattr(a, name, None), getattr(b, name, None)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert a.stamp_ns == b.stamp_ns == t


def _records(msg: Any) -> dict[str, tuple[Any, bytes, bool]]:
    """The record of ``msg`` as CDR little and big endian and as ROS 1: (store, bytes, ros1)."""
    s2, s1 = ros2_store(), ros1_store()
    return {"cdr-le": (s2, bytes(s2.serialize_cdr(msg, PC2)), False),
            "cdr-be": (s2, bytes(s2.serialize_cdr(msg, PC2, little_endian=False)), False),
            "ros1": (s1, bytes(s1.serialize_ros1(to_ros1(msg, PC2), PC2)), True)}


@pytest.mark.parametrize("kind", ["cdr-le", "cdr-be", "ros1"])
def test_data_is_a_view_of_the_record(kind: str) -> None:
    (_, _, msg), = clouds()[:1]
    store, raw, ros1 = _records(msg)[kind]
    got = pointcloud2.parse(store, PC2, raw, ros1)
    assert got is not None
    assert not got.data.flags.owndata
    assert np.shares_memory(got.data, np.frombuffer(raw, np.uint8))
    np.testing.assert_array_equal(got.data, msg.data)
    # the view starts where the record's data does: its last byte is followed by is_dense
    end = got.data.ctypes.data - np.frombuffer(raw, np.uint8).ctypes.data + got.data.size
    assert raw[end] == int(msg.is_dense)


@pytest.mark.parametrize("kind", ["cdr-le", "cdr-be", "ros1"])
def test_a_malformed_record_gets_rosbags_error_and_text(kind: str) -> None:
    (_, _, msg), = clouds()[3:4]
    store, raw, ros1 = _records(msg)[kind]
    decode = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    n_data = len(msg.data)
    bad = {
        "cut in the header": raw[:14],
        "cut in the fields": raw[:60],
        "cut in the data": raw[:len(raw) - n_data // 2],
        "bytes left over": raw + b"\0" * 8,
        "a data length beyond the buffer": _bump_data_length(raw, n_data, kind),
    }
    for what, rec in bad.items():
        assert pointcloud2.parse(store, PC2, rec, ros1) is None, what
        with pytest.raises(Exception) as theirs:
            decode(rec, PC2)
        with pytest.raises(Exception) as ours:
            pointcloud2.deserialize(store, PC2, rec, ros1)
        assert type(ours.value) is type(theirs.value), what
        assert str(ours.value) == str(theirs.value), what


def _bump_data_length(raw: bytes, n: int, kind: str) -> bytes:
    """The record with its data's u32 length (just before the data) made n + 1000."""
    order = "big" if kind == "cdr-be" else "little"
    at = len(raw) - 1 - n - 4
    assert int.from_bytes(raw[at:at + 4], order) == n
    return raw[:at] + (n + 1000).to_bytes(4, order) + raw[at + 4:]


def test_an_unusual_definition_is_left_to_rosbags() -> None:
    """A store whose PointCloud2 has another field list (a damaged bag's own definition):
    parse declines, rosbags reads it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    text = ("std_msgs/Header header\nuint32 height\nuint32 width\nuint8[] data\n"
            "================================================================================\n"
            "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n")
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, PC2))
    msg = store.types[PC2](
        header=store.types["std_msgs/msg/Header"](
            seq=4, stamp=store.types["builtin_interfaces/msg/Time"](sec=5, nanosec=6),
            frame_id="x"),
        height=1, width=3, data=np.arange(3, dtype=np.uint8))
    raw = bytes(store.serialize_ros1(msg, PC2))
    assert pointcloud2.parse(store, PC2, raw, True) is None
    got = pointcloud2.deserialize(store, PC2, raw, True)
    assert got.width == 3 and list(got.data) == [0, 1, 2]


def test_a_shared_layout_is_parsed_again_when_it_changes() -> None:
    """Consecutive records of different field lists each get their own fields."""
    store = ros2_store()
    got = []
    for _, _, msg in clouds():
        raw = bytes(store.serialize_cdr(msg, PC2))
        got.append(pointcloud2.parse(store, PC2, raw, False))
    assert [[f.name for f in g.fields] for g in got] == \
        [[f.name for f in m.fields] for _, _, m in clouds()]
    assert [g.point_step for g in got] == [m.point_step for _, _, m in clouds()]
