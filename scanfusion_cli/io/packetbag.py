"""A raw Velodyne capture (``.pcap``, or a file of back-to-back 1206-byte data packets) read as
if it were a bag with one topic, ``/velodyne_points`` (PointCloud2, one message per
revolution), so that `info`, `extract` and the library treat it like any recording.

The capture holds no radar, no poses and no frame name: the frame is ``velodyne``. Revolutions
are decoded twice (once to count them for :attr:`Bag.info`, once to stream them); the decoder
runs at several hundred revolutions a second, so this costs little.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from scanfusion_cli.contract import LIDAR_TOPIC, POINT_CLOUD2
from scanfusion_cli.io.base import (
    Bag,
    BagInfo,
    Message,
    ReaderError,
    ReadStats,
    ResumePoint,
    TopicInfo,
    in_window,
)
from scanfusion_cli.io.messages import cloud_to_msg
from scanfusion_cli.io.typestore import ros2_store
from scanfusion_cli.io.velodyne import PACKET_SIZE, PacketError, read_packet_file

PCAP_MAGICS = (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\xa1\xb2\x3c\x4d")


def looks_like_packets(path: Path, head: bytes) -> str | None:
    """'pcap' or 'velodyne-raw' when the file is a packet capture, else None."""
    if head[:4] in PCAP_MAGICS:
        return "pcap"
    try:
        size = path.stat().st_size
    except OSError:
        return None
    if size and size % PACKET_SIZE == 0 and head[:2] == b"\xff\xee":
        return "velodyne-raw"
    return None


#: A full revolution covers at least this share of the 360 one-degree azimuth sectors (a
#: mount or the robot hides some: the einride recording's turns cover 0.89-0.91) ...
FULL_REVOLUTION = 0.8
#: ... and a cloud covering less than this fraction of the file's fullest turn is a partial
#: revolution (the einride recording's last cloud: 0.10; its others 0.89-0.91).
PARTIAL_SHARE = 0.75


def revolution_share(xyz: Any) -> float:
    """The share (0..1) of the 360 one-degree azimuth sectors that hold a point of ``xyz``
    ((N, 3) m, NaN for no return)."""
    import numpy as np

    pts = np.asarray(xyz, dtype=np.float64)
    ok = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1])
    if not np.any(ok):
        return 0.0
    az = np.degrees(np.arctan2(pts[ok, 1], pts[ok, 0])) % 360.0
    return float(np.unique(np.minimum(az.astype(np.int64), 359)).size) / 360.0


class PacketFileBag(Bag):
    """See the module docstring."""

    def __init__(self, path: Path, fmt: str, *, model: str | None = None) -> None:
        self.path = path
        self.model = model
        self.stats = ReadStats()
        count, start, end = 0, 0, 0
        shares: list[float] = []  # per cloud: the share of the azimuth sectors it covers
        try:
            for cloud in read_packet_file(path, model=model):
                if count == 0:
                    start = cloud.stamp_ns
                end = cloud.stamp_ns
                count += 1
                shares.append(revolution_share(cloud.xyz))
        except PacketError as err:
            raise ReaderError(str(err)) from err
        full = max([*shares, FULL_REVOLUTION])  # a full turn's cover (a mount may hide some)
        partial = [i + 1 for i, sh in enumerate(shares) if sh < PARTIAL_SHARE * full]
        notes: tuple[str, ...] = ()
        if partial:  # (issue 24.21: they were frames like any other, and made the rate odd)
            which = ", ".join(map(str, partial[:6])) + (", ..." if len(partial) > 6 else "")
            notes = (f"{len(partial)} of the {count} clouds are partial revolutions (cloud "
                     f"{which}: the capture starts or ends, or packets are missing, in the "
                     f"middle of a turn): they become frames like the others, and the "
                     f"rate counts them",)
        self.stats.notes.extend(notes)  # (the summaries of fuse and extract say it too)
        self.info = BagInfo(
            path=str(path), format=fmt, storage="packets", size_bytes=path.stat().st_size,
            start_ns=start, end_ns=end, message_count=count,
            topics=(TopicInfo(LIDAR_TOPIC, POINT_CLOUD2, count),) if count else (),
            notes=notes,
        )

    def topic_spans(self) -> dict[str, tuple[int, int]]:
        i = self.info
        return {LIDAR_TOPIC: (i.start_ns, i.end_ns)} if i.message_count else {}

    def messages(self, topics: Iterable[str] | None = None, *, skip_bad: bool = False,
                 after: ResumePoint | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[Message]:
        """See :meth:`Bag.messages`. A time window is filtered: every packet is read and
        decoded (a cloud's time is known once its revolution is), only the clouds in the
        window become messages."""
        if topics is not None and LIDAR_TOPIC not in set(topics):
            return
        store = ros2_store()
        try:
            for cloud in read_packet_file(self.path, model=self.model):
                if not in_window(cloud.stamp_ns, start_ns, end_ns):
                    continue
                self.stats.last_time_ns = cloud.stamp_ns
                yield Message(LIDAR_TOPIC, POINT_CLOUD2, cloud.stamp_ns,
                              cloud_to_msg(cloud, store))
        except PacketError as err:
            raise ReaderError(str(err)) from err
