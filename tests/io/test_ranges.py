"""Time-windowed reads (issue 22 item 1): ``Bag.messages(start_ns=, end_ns=)``, a segment
worker's share of a bag.

For every input format (ROS 1 .bag uncompressed, bz2 and lz4 chunked; rosbag2 folders of
sqlite3 and mcap storage; a bare .db3; bare MCAPs of profiles ros2 and ros1) a bag of 36
LiDAR frames (8,000 points, 176 KB each: the writers' 1 MiB chunks hold about six), radar
scans, /tf and /odom, with messages at identical log times (a /tf, an /odom and the cloud at
each cloud's time, and every third frame a second /tf at that very time): the reads over
[t0, a), [a, b), [b, c), [c, None), with t0 the first log time and a, b, c log times that
several messages share, concatenated, are the unbounded read (topic, log time, content) in
its order. The record-by-record readers (an index-less ROS 1 bag, an MCAP without summary)
filter and give the same slices. Where the reader says it skips what lies outside
(``supports_ranges``), a window over the last two frames reads less than a third of the bytes
the whole read does (/proc/self/io's rchar, every read and pread of the process): the early
chunks are not read.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scanfusion_cli.io import open_bag
from scanfusion_cli.io.base import Bag, Message
from scanfusion_cli.io.mcap_recover import McapStreamBag
from scanfusion_cli.io.ros1_recover import RecoveredRos1Bag
from scanfusion_cli.io.typestore import ros2_store
from scanfusion_cli.io.writer import message_content
from tests.helpers.bagfactory import (
    LIDAR_TOPIC,
    RADAR_TOPIC,
    STAMP0,
    make_cloud,
    make_scan,
    write_bag,
)
from tests.helpers.radarfactory import tf_message

FRAMES = 36
POINTS = 8000
PERIOD = 100_000_000  # 10 Hz
#: (name, write_bag format, ROS 1 compression)
BAGS = [("bag", "bag", None), ("bag-bz2", "bag", "bz2"), ("bag-lz4", "bag", "lz4"),
        ("rosbag2-sqlite3", "rosbag2-sqlite3", None), ("rosbag2-mcap", "rosbag2-mcap", None),
        ("db3", "db3", None), ("mcap", "mcap", None), ("mcap-ros1", "mcap-ros1", None)]
SUFFIX = {"bag": ".bag", "db3": ".db3", "mcap": ".mcap", "mcap-ros1": ".mcap"}


def _odom(stamp_ns: int, x: float) -> Any:
    t = ros2_store().types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                               nanosec=stamp_ns % 1_000_000_000)
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=0.5 * x, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.arange(36, dtype=np.float64))
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=x, y=0.0,
                                                                               z=0.0),
                                           angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0,
                                                                                z=0.1)),
        covariance=np.zeros(36, dtype=np.float64))
    return t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
        child_frame_id="base_link", pose=pose, twist=twist)


def run() -> Iterator[tuple[str, int, Any]]:
    """The bag's messages in writing order (ties at one log time kept in this order)."""
    rng = np.random.default_rng(22)
    for i in range(FRAMES):
        t = STAMP0 + i * PERIOD
        yield "/tf", t, tf_message({"base_link": ("odom", 0.1 * i, 0.0, 0.0, 2.0 * i)}, t)
        cloud, _ = make_cloud(POINTS, rng, stamp_ns=t)
        yield LIDAR_TOPIC, t, cloud
        yield "/odom", t, _odom(t, 0.1 * i)
        if i % 3 == 0:  # a second /tf at the very same time: a tie within one topic
            yield "/tf", t, tf_message({"velodyne": ("base_link", 0.2, 0.0, 0.5, 0.0)}, t)
        yield RADAR_TOPIC, t + 30_000_000, make_scan(200, rng, stamp_ns=t + 30_000_000)
        yield "/odom", t + 50_000_000, _odom(t + 50_000_000, 0.1 * i + 0.05)


@pytest.fixture(scope="module")
def messages() -> list[tuple[str, int, Any]]:
    return list(run())


@pytest.fixture(scope="module", params=[b[0] for b in BAGS])
def bag_path(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
             messages: list[tuple[str, int, Any]]) -> Path:
    name, fmt, compression = next(b for b in BAGS if b[0] == request.param)
    out = tmp_path_factory.mktemp(name) / f"run{SUFFIX.get(fmt, '')}"
    return write_bag(out, fmt, messages, compression=compression)


content = message_content  # (the writer's: field names and values as plain tuples)


def read(bag: Bag, topics: list[str] | None = None, start: int | None = None,
         end: int | None = None, skip_bad: bool = False) -> list[tuple[str, int, Any]]:
    return [(m.topic, m.log_time_ns, content(m.msg))
            for m in bag.messages(topics, start_ns=start, end_ns=end, skip_bad=skip_bad)]


def cuts(whole: list[tuple[str, int, Any]]) -> tuple[int, int, int, int]:
    """t0 (the first log time), and a, b, c: log times shared by several messages (a cloud,
    its /tf and /odom; at a and c a second /tf too)."""
    t0 = whole[0][1]
    a, b, c = STAMP0 + 9 * PERIOD, STAMP0 + 17 * PERIOD, STAMP0 + 30 * PERIOD
    return t0, a, b, c


def test_windows_concatenated_are_the_unbounded_read(bag_path: Path) -> None:
    with open_bag(bag_path) as bag:
        whole = read(bag)
        t0, a, b, c = cuts(whole)
        assert len(whole) == FRAMES * 5 + FRAMES // 3
        times = [t for _, t, _ in whole]
        assert times == sorted(times)
        for cut, ties in ((a, 4), (b, 3), (c, 4)):  # boundaries at shared log times
            assert times.count(cut) == ties
        parts = [read(bag, None, t0, a), read(bag, None, a, b), read(bag, None, b, c),
                 read(bag, None, c, None)]
        assert all(parts)
        assert [x for p in parts for x in p] == whole
        assert parts[1][0][1] == a and parts[0][-1][1] < a  # [a, b): a in, b out
        # a topic subset: the windows are the slices of its own unbounded read
        some = [LIDAR_TOPIC, "/tf"]
        sub = read(bag, some)
        assert sub == [x for x in whole if x[0] in some]
        assert read(bag, some, None, b) + read(bag, some, b, None) == sub
        # an empty window and one between two messages
        assert read(bag, None, a, a) == []
        assert read(bag, None, a + 1, a + 30_000_000) == []


def test_ties_come_in_writing_order(bag_path: Path, messages: list[tuple[str, int, Any]]
                                    ) -> None:
    """The order at one log time is the file's (the order written): a /tf before the cloud
    before the /odom; at every third frame the second /tf after the /odom."""
    a = STAMP0 + 9 * PERIOD
    with open_bag(bag_path) as bag:
        got = [(m.topic, m.log_time_ns) for m in bag.messages(start_ns=a, end_ns=a + 1)]
    assert got == [(topic, t) for topic, t, _ in messages if t == a]


@pytest.mark.parametrize("which", ["ros1", "mcap"])
def test_record_by_record_readers_filter_windows(
        tmp_path: Path, messages: list[tuple[str, int, Any]], which: str) -> None:
    """The walks of an index-less ROS 1 bag and an MCAP without summary (here opened on
    intact files) read everything and filter: the same slices, supports_ranges False."""
    few = [m for m in messages if m[1] < STAMP0 + 12 * PERIOD]
    if which == "ros1":
        path = write_bag(tmp_path / "run.bag", "bag", few)
        bag: Bag = RecoveredRos1Bag(path)
    else:
        path = write_bag(tmp_path / "run.mcap", "mcap", few)
        bag = McapStreamBag([path], shown=path, fmt="mcap")
    with bag:
        assert bag.supports_ranges is False
        whole = read(bag)
        a, b = STAMP0 + 3 * PERIOD, STAMP0 + 9 * PERIOD
        assert len(whole) == len(few)
        assert read(bag, None, None, a) + read(bag, None, a, b) + read(bag, None, b) == whole
        assert read(bag, None, a, b)[0][1] == a


def _rchar() -> int:
    """Bytes this process has read (read, pread ... of any file) so far."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    raise AssertionError("no rchar in /proc/self/io")


def _bytes_read(bag: Bag, start: int | None) -> tuple[int, list[Message]]:
    before = _rchar()
    got = list(bag.messages(start_ns=start))
    return _rchar() - before, got


def test_a_late_window_does_not_read_the_early_chunks(bag_path: Path) -> None:
    late = STAMP0 + (FRAMES - 2) * PERIOD  # the last two frames: 2 of the 36 clouds
    with open_bag(bag_path) as bag:
        assert bag.supports_ranges is True
        list(bag.messages())  # warm: imports and type stores are built on the first read
        whole, all_msgs = _bytes_read(bag, None)
        part, late_msgs = _bytes_read(bag, late)
        size = bag.info.size_bytes
    assert len(all_msgs) == FRAMES * 5 + FRAMES // 3
    assert len(late_msgs) == 2 * 5 and late_msgs[0].log_time_ns == late
    assert whole >= 0.8 * size  # the whole read reads (nearly) the whole file
    # the late window reads the chunk or two that hold it (<= 2 MiB of chunks) and no more
    assert part < whole / 3, (part, whole)


def test_the_base_class_filters_its_unbounded_read() -> None:
    """A reader that only defines ``_all_messages`` gets windows by filtering, in order."""
    times = [5, 7, 7, 7, 9, 12]

    class Listed(Bag):
        def _all_messages(self, topics: Any, *, skip_bad: bool, after: Any
                          ) -> Iterator[Message]:
            for k, t in enumerate(times):
                yield Message(f"/t{k}", "std_msgs/msg/Empty", t, None)

    bag = Listed()
    assert bag.supports_ranges is False
    got = [(m.topic, m.log_time_ns) for m in bag.messages(start_ns=7, end_ns=9)]
    assert got == [("/t1", 7), ("/t2", 7), ("/t3", 7)]
    assert [m.log_time_ns for m in bag.messages(end_ns=7)] == [5]
    assert [m.log_time_ns for m in bag.messages(start_ns=9)] == [9, 12]


@pytest.mark.parametrize("fmt", ["mcap", "bag-bz2"])
def test_a_window_that_meets_a_damaged_chunk_keeps_to_its_window(
        tmp_path: Path, messages: list[tuple[str, int, Any]], fmt: str) -> None:
    """Bytes flipped in the third chunk: with skip_bad the windowed reads (McapBag going on
    record by record, the ROS 1 reader skipping the chunk) still are the slices of the
    unbounded skip_bad read, and none returns a message outside its window."""
    from tests.test_robust_damage import _flip, damaged, mcap_layout, ros1_layout

    if fmt == "mcap":
        src = write_bag(tmp_path / "src.mcap", "mcap", messages)
        start, length = mcap_layout(src)["chunks"][2]
    else:
        src = write_bag(tmp_path / "src.bag", "bag", messages, compression="bz2")
        chunks = ros1_layout(src)[1]
        start, length = chunks[2], chunks[3] - chunks[2]
    bad = damaged(src, tmp_path / f"bad{src.suffix}", patch=_flip(src, start + length // 2))
    with open_bag(bad) as bag:
        whole = read(bag, skip_bad=True)
        went_on = any("record by record" in n for n in bag.stats.notes)
        assert went_on == (fmt == "mcap") and bag.stats.skipped >= 1
    assert 0 < len(whole) < len(messages)  # the damaged chunk's messages are lost
    t0, a, b, c = cuts(whole)
    parts = []
    for lo, hi in ((t0, a), (a, b), (b, c), (c, None)):
        with open_bag(bad) as bag:  # a fresh reader per window, as a segment worker has
            part = read(bag, None, lo, hi, skip_bad=True)
        assert all(lo <= t and (hi is None or t < hi) for _, t, _ in part)
        parts.append(part)
    assert [x for p in parts for x in p] == whole
