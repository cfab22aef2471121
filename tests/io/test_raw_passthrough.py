"""Raw bytes where nothing changes (issue 22 item 2, first bullet): every indexed reader gives
each message's record (``Message.raw``, ``Message.encoding``) with no copy, and
``pipeline.work.passthrough`` copies it as it is when the output's encoding is the record's.

Every input format x every output format, /tf and /odom passed through with the readers'
raw records and written with ``BagWriter.put`` (as the frame loop does), then read back raw by
the libraries (rosbags' ROS 1 reader, mcap's reader, sqlite3's table):

- equal encodings (CDR -> .mcap / rosbag2 / .db3; ROS 1 .bag or MCAP ros1 -> .bag): OUT's
  records are byte-identical to IN's. The CDR inputs are written big-endian with two bytes of
  alignment padding (another serialiser than rosbags' little-endian, unpadded one), so a
  re-serialisation would change every byte of them: checked too;
- unequal encodings: the messages decode equal.

A bag whose type has another definition than the writer's is converted as before.
"""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scanfusion_cli.io import open_bag, open_writer
from scanfusion_cli.io.typestore import ros1_store, ros2_store
from scanfusion_cli.io.writer import encoder_for, encoding_of, raw_fits
from scanfusion_cli.pipeline.work import passthrough
from tests.helpers.bagfactory import FORMATS, STAMP0, write_bag
from tests.helpers.radarfactory import tf_message
from tests.io.test_ranges import _odom

SUFFIX = {"bag": ".bag", "db3": ".db3", "mcap": ".mcap", "mcap-ros1": ".mcap"}
OUTPUTS = {"mcap": "out.mcap", "bag": "out.bag", "rosbag2": "out_rosbag2", "db3": "out.db3"}
PASSED = ("/tf", "/odom")
CDR_INPUTS = ("rosbag2-sqlite3", "rosbag2-mcap", "db3", "mcap")


def run() -> list[tuple[str, int, Any]]:
    out = []
    for i in range(6):
        t = STAMP0 + i * 20_000_000 + 7 * i
        out.append(("/tf", t, tf_message({"base_link": ("odom", 0.3 * i, -0.1 * i, 0.0,
                                                        5.0 * i),
                                          "velodyne": ("base_link", 0.2, 0.0, 0.4, 0.0)}, t)))
        out.append(("/odom", t + 1000, _odom(t + 1000, 0.3 * i)))
    return out


def write_input(path: Path, fmt: str, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The bag, its CDR records big-endian and padded by two zero bytes."""
    store = ros2_store()
    real = store.serialize_cdr

    def other_serialiser(msg: Any, msgtype: str, little_endian: bool = True) -> bytes:
        return bytes(real(msg, msgtype, little_endian=False)) + b"\0\0"

    with monkeypatch.context() as m:
        if fmt in CDR_INPUTS:
            m.setattr(store, "serialize_cdr", other_serialiser)
        return write_bag(path, fmt, run())


def raw_records(path: Path) -> list[tuple[str, bytes]]:
    """(topic, record bytes) of a bag in log-time order, by the libraries alone."""
    if path.suffix == ".bag":
        from rosbags.rosbag1 import Reader

        with Reader(path) as r:
            return [(c.topic, bytes(d)) for c, _, d in r.messages()]
    files = [path] if path.is_file() else sorted(path.glob("*.mcap")) + \
        sorted(path.glob("*.db3"))
    out: list[tuple[int, str, bytes]] = []
    for f in files:
        if f.read_bytes()[:4] == b"SQLi":
            con = sqlite3.connect(f)
            rows = con.execute("SELECT t.name, m.timestamp, m.data FROM messages m JOIN topics t"
                               " ON m.topic_id = t.id ORDER BY m.timestamp, m.id").fetchall()
            con.close()
            out += [(int(ts), str(n), bytes(d)) for n, ts, d in rows]
        else:
            from mcap.reader import make_reader

            with f.open("rb") as fh:
                out += [(m.log_time, c.topic, bytes(m.data)) for _, c, m in
                        make_reader(fh).iter_messages(log_time_order=True)]
    return [(topic, data) for _, topic, data in sorted(out, key=lambda x: x[0])]


def content(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return tuple((f.name, content(getattr(value, f.name)))
                     for f in dataclasses.fields(value) if f.name != "seq")
    if isinstance(value, list | tuple):
        return tuple(content(v) for v in value)
    return value


def pass_through(src: Path, out: Path, raw: bool = True) -> list[Any]:
    """/tf and /odom of ``src`` written to ``out`` by passthrough + put; the messages read."""
    got = []
    with open_bag(src) as bag, open_writer(out) as w:
        encode = encoder_for(w.kind)
        for m in bag.messages(list(PASSED)):
            assert m.raw is not None and m.encoding in ("cdr", "ros1")
            stamp, wtype, data = passthrough(m.topic, m.msgtype, m.msg, m.log_time_ns, encode,
                                             raw=m.raw if raw else None,
                                             encoding=m.encoding)
            w.put(m.topic, wtype, stamp, data)
            got.append(m)
    return got


@pytest.mark.parametrize("out_kind", list(OUTPUTS))
@pytest.mark.parametrize("fmt", FORMATS)
def test_passed_through_records_are_the_input_bytes_where_encodings_agree(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str, out_kind: str) -> None:
    src = write_input(tmp_path / f"in{SUFFIX.get(fmt, '')}", fmt, monkeypatch)
    out = tmp_path / OUTPUTS[out_kind]
    read = pass_through(src, out)
    assert [m.topic for m in read] == [t for t, _, _ in run()]
    ins, outs = raw_records(src), raw_records(out)
    assert [t for t, _ in outs] == [t for t, _ in ins]
    in_enc = "cdr" if fmt in CDR_INPUTS else "ros1"
    out_enc = "ros1" if out_kind == "bag" else "cdr"
    assert {m.encoding for m in read} == {in_enc}
    # the reader's raw is the record itself
    assert [bytes(m.raw) for m in read] == [d for _, d in ins]
    if in_enc == out_enc:
        assert outs == ins
    else:
        with open_bag(out) as bag:
            back = [content(m.msg) for m in bag.messages(list(PASSED))]
        assert back == [content(m.msg) for m in read]
        assert all(a != b for (_, a), (_, b) in zip(ins, outs, strict=True))


@pytest.mark.parametrize("fmt", CDR_INPUTS)
def test_without_the_raw_record_the_cdr_is_serialised_anew(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    """What the raw copy spares: re-serialised, the big-endian padded records change (rosbags
    writes little-endian, unpadded) though the messages are the same."""
    src = write_input(tmp_path / f"in{SUFFIX.get(fmt, '')}", fmt, monkeypatch)
    out = tmp_path / "out.mcap"
    read = pass_through(src, out, raw=False)
    ins, outs = raw_records(src), raw_records(out)
    assert all(a[1] != b[1] and a[1][1] == 0 and b[1][1] == 1 for a, b in zip(ins, outs,
                                                                             strict=True))
    with open_bag(out) as bag:
        assert [content(m.msg) for m in bag.messages()] == [content(m.msg) for m in read]


def test_a_type_of_another_definition_is_converted() -> None:
    """A record of a bag whose Odometry-named type has other fields: the writer's definition
    cannot read it as the message, so raw_fits says no (and passthrough converts)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    name = "nav_msgs/msg/Odometry"
    store.register(get_types_from_msg("float64 x\nfloat64 y\n", name))
    msg = store.types[name](x=1.5, y=-2.0)
    raw = bytes(store.serialize_cdr(msg, name))
    assert not raw_fits(encoder_for("mcap"), msg, name, raw, "cdr")
    # and the standard definition, read back by the writer's own store, fits
    std = _odom(STAMP0, 1.0)
    assert raw_fits(encoder_for("mcap"), std, name, bytes(ros2_store().serialize_cdr(std, name)),
                    "cdr")
    assert not raw_fits(encoder_for("bag"), std, name,
                        bytes(ros2_store().serialize_cdr(std, name)), "cdr")
    assert encoding_of(encoder_for("bag")) == "ros1" and encoding_of(ros1_store) is None


@pytest.mark.parametrize(("fmt", "out_kind"), [("bag", "bag"), ("mcap-ros1", "bag"),
                                               ("mcap", "mcap"), ("rosbag2-sqlite3", "db3"),
                                               ("rosbag2-mcap", "rosbag2")])
def test_rosbags_written_inputs_give_the_outputs_of_today(
        tmp_path: Path, fmt: str, out_kind: str) -> None:
    """Records rosbags serialised (ROS 1, or little-endian unpadded CDR) come out the same
    whether copied raw or serialised anew, as before the raw copy."""
    src = write_bag(tmp_path / f"in{SUFFIX.get(fmt, '')}", fmt, run())
    a, b = tmp_path / f"raw_{OUTPUTS[out_kind]}", tmp_path / f"new_{OUTPUTS[out_kind]}"
    pass_through(src, a, raw=True)
    pass_through(src, b, raw=False)
    assert raw_records(a) == raw_records(b) == raw_records(src)
