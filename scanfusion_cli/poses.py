"""Poses from a bag's /tf, /tf_static (or /odom): where a scan's frame was at a stamp.

Planar (x, y, yaw) is enough for 2D scans: metrics and maps work in the plane of the odometry
frame. A sensor's track is the robot's track (``odom -> base_link`` from /tf, or /odom when there
is no /tf) composed with the static mount (``base_link -> sensor`` from /tf_static).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from scanfusion_cli.errors import ScanfusionError

F64 = npt.NDArray[np.float64]


class PoseError(ScanfusionError):
    """Poses asked for are not in the bag."""


def yaw_of(q: Any) -> float:
    """Yaw (rad) of a geometry_msgs/Quaternion."""
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


@dataclass(frozen=True, slots=True)
class Pose2D:
    x: float
    y: float
    yaw: float

    def compose(self, other: Pose2D) -> Pose2D:
        """self * other: ``other`` expressed in self's parent frame."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return Pose2D(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                      self.yaw + other.yaw)

    def inverse(self) -> Pose2D:
        """The parent frame's pose in this one."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)


@dataclass(frozen=True, slots=True)
class PoseTrack:
    """A time series of planar poses of ``child`` in ``parent``; stamps int64 ns, sorted."""

    parent: str
    child: str
    stamps_ns: npt.NDArray[np.int64]
    x: F64
    y: F64
    yaw: F64  # unwrapped

    def at(self, t_ns: npt.NDArray[np.int64] | int) -> tuple[F64, F64, F64]:
        """(x, y, yaw) interpolated at ``t_ns`` (held constant outside the track)."""
        t = np.asarray(t_ns, dtype=np.float64)
        s = self.stamps_ns.astype(np.float64)
        return (np.interp(t, s, self.x), np.interp(t, s, self.y), np.interp(t, s, self.yaw))

    def then(self, mount: Pose2D, child: str) -> PoseTrack:
        """The track of a frame mounted at ``mount`` on this track's child."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return PoseTrack(self.parent, child, self.stamps_ns, self.x + c * mount.x - s * mount.y,
                         self.y + s * mount.x + c * mount.y, self.yaw + mount.yaw)

    def is_static(self, tol_m: float = 0.01) -> bool:
        return bool(np.ptp(self.x) < tol_m and np.ptp(self.y) < tol_m
                    and np.ptp(self.yaw) < np.radians(0.5)) if len(self.x) else True


def to_frame(track: PoseTrack, t_ns: int, pts: F64) -> F64:
    """(m, 2) points of the track's child frame at ``t_ns`` -> the parent frame."""
    x, y, yaw = (float(v) for v in track.at(t_ns))
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty_like(pts)
    out[:, 0] = x + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = y + s * pts[:, 0] + c * pts[:, 1]
    return out


class TfCollector:
    """Collects /tf, /tf_static and /odom messages while a bag streams by."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, Pose2D]] = {}  # child -> (parent, pose)
        self.dynamic: dict[tuple[str, str], list[tuple[int, float, float, float]]] = {}
        self.odom: dict[tuple[str, str], list[tuple[int, float, float, float]]] = {}

    def add(self, msgtype: str, topic: str, msg: Any) -> None:
        if msgtype == "tf2_msgs/msg/TFMessage":
            for tr in msg.transforms:
                t = tr.transform
                child = tr.child_frame_id.lstrip("/")
                parent = tr.header.frame_id.lstrip("/")
                pose = Pose2D(float(t.translation.x), float(t.translation.y), yaw_of(t.rotation))
                if topic.endswith("tf_static"):
                    self.static[child] = (parent, pose)
                else:
                    stamp = int(tr.header.stamp.sec) * 1_000_000_000 + int(tr.header.stamp.nanosec)
                    self.dynamic.setdefault((parent, child), []).append(
                        (stamp, pose.x, pose.y, pose.yaw))
        elif msgtype == "nav_msgs/msg/Odometry":
            p = msg.pose.pose
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            key = (msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/"))
            self.odom.setdefault(key, []).append(
                (stamp, float(p.position.x), float(p.position.y), yaw_of(p.orientation)))

    @staticmethod
    def _track(key: tuple[str, str], rows: list[tuple[int, float, float, float]]) -> PoseTrack:
        arr = np.array(sorted(rows), dtype=np.float64)
        stamps = np.array([r[0] for r in sorted(rows)], dtype=np.int64)
        return PoseTrack(key[0], key[1], stamps, arr[:, 1], arr[:, 2], np.unwrap(arr[:, 3]))

    def _to_root(self, frame: str) -> tuple[str, Pose2D] | None:
        """The root of ``frame``'s /tf_static tree and its pose there (None: a loop)."""
        pose = Pose2D(0.0, 0.0, 0.0)
        cur = frame.lstrip("/")
        for _ in range(32):
            if cur not in self.static:
                return cur, pose
            parent, p = self.static[cur]
            pose = p.compose(pose)
            cur = parent
        return None

    def relative(self, frame: str, ref: str) -> Pose2D | None:
        """Static pose of ``frame`` in ``ref`` through their common /tf_static tree (the two
        may hang off one base), None when they are not linked; the identity for one frame."""
        a, b = self._to_root(frame), self._to_root(ref)
        if a is None or b is None or a[0] != b[0]:
            return None
        return b[1].inverse().compose(a[1])

    def sensor_track(self, sensor_frame: str) -> PoseTrack | None:
        """Track of ``sensor_frame`` in the odometry frame, or None when the bag has no poses."""
        sources = list(self.dynamic.items()) + list(self.odom.items())
        for key, rows in sources:
            if not rows:
                continue
            mount = self.relative(sensor_frame, key[1])
            if mount is not None:
                return self._track(key, rows).then(mount, sensor_frame)
        return None


def collect(messages: Iterable[Any]) -> TfCollector:
    tf = TfCollector()
    for m in messages:
        tf.add(m.msgtype, m.topic, m.msg)
    return tf
