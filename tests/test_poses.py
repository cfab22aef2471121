"""The tf buffer (scanfusion_cli.poses) against rotations and translations stated by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scanfusion_cli.poses import (
    ExtrapolationError,
    Pose2D,
    TfBuffer,
    TfLookupError,
    TfTreeError,
    TfWait,
    Transform,
    quat_to_matrix,
    reexpress_scan,
    transform_points,
)
from scanfusion_cli.types import Scan, full_circle

S = 1_000_000_000  # ns per s
IDENT = (0.0, 0.0, 0.0, 1.0)


def axis_angle(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rotation matrix by Rodrigues' formula (independent of the quaternion code)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def quat(axis: tuple[float, float, float], angle: float) -> tuple[float, float, float, float]:
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    s = math.sin(angle / 2)
    return (k[0] * s, k[1] * s, k[2] * s, math.cos(angle / 2))


def test_quaternion_matrix_matches_rodrigues() -> None:
    for axis, ang in (((1, 0, 0), 0.3), ((0, 1, 0), -1.2), ((1, 2, 3), 2.5), ((0, 0, 1), math.pi)):
        np.testing.assert_allclose(quat_to_matrix(quat(axis, ang)), axis_angle(axis, ang),
                                   atol=1e-12)


def test_interpolation_is_linear_in_translation_and_slerp_in_a_tilted_rotation() -> None:
    """A joint turning about a tilted axis at a constant rate, sampled at 0 s and 1 s: slerp
    between the samples is the rotation by the angle at that time (exact for a constant axis),
    the translation is linear."""
    axis = (1.0, -2.0, 0.5)
    buf = TfBuffer()
    buf.add_transform("base", "arm", 0, (0.0, 0.0, 0.0), quat(axis, 0.2), static=False)
    buf.add_transform("base", "arm", S, (1.0, -2.0, 0.4), quat(axis, 1.4), static=False)
    for u in (0.0, 0.25, 0.5, 0.9, 1.0):
        tr = buf.lookup("base", "arm", int(u * S))
        np.testing.assert_allclose(tr.rotation, axis_angle(axis, 0.2 + 1.2 * u), atol=1e-12)
        np.testing.assert_allclose(tr.translation, [u, -2 * u, 0.4 * u], atol=1e-12)


def test_slerp_takes_the_short_way_when_a_quaternion_flips_sign() -> None:
    buf = TfBuffer()
    buf.add_transform("a", "b", 0, (0, 0, 0), quat((0, 0, 1), 0.1), static=False)
    q = quat((0, 0, 1), 0.3)
    buf.add_transform("a", "b", S, (0, 0, 0), tuple(-v for v in q), static=False)
    assert buf.lookup("a", "b", S // 2).yaw == pytest.approx(0.2, abs=1e-12)


def test_chain_composes_through_the_common_ancestor() -> None:
    """odom -> base_footprint (/tf) -> base_link (/tf) -> velodyne (/tf_static, pitched 10 deg)
    and base_link -> radar (/tf_static): the chain equals the product of the matrices; the
    radar in the velodyne frame needs only the static mounts (valid at any stamp, even far
    outside the /tf samples), and the reverse lookup is the inverse."""
    buf = TfBuffer()
    pitch = quat((0, 1, 0), math.radians(10))
    buf.add_transform("/base_link", "velodyne", 5, (0.2, 0.0, 0.5), pitch, static=True,
                      source="/tf_static")
    buf.add_transform("base_link", "radar", 5, (0.0, 0.1, 0.3), quat((0, 0, 1), 0.5),
                      static=True, source="/tf_static")
    for k in range(3):
        buf.add_transform("odom", "base_footprint", k * S, (k * 1.0, 0.5, 0.0),
                          quat((0, 0, 1), 0.4 * k), static=False)
        buf.add_transform("base_footprint", "base_link", k * S, (0.0, 0.0, 0.1), IDENT,
                          static=False)
    t = int(1.5 * S)
    got = buf.lookup("odom", "velodyne", t).matrix()

    def m(r: np.ndarray, p: list[float]) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = r, p
        return out
    want = (m(axis_angle((0, 0, 1), 0.6), [1.5, 0.5, 0.0]) @ m(np.eye(3), [0, 0, 0.1])
            @ m(axis_angle((0, 1, 0), math.radians(10)), [0.2, 0.0, 0.5]))
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert buf.root_of("velodyne") == "odom"
    far = 1000 * S  # no /tf sample near: the static-only path does not care
    rv = buf.lookup("velodyne", "radar", far).matrix()
    want_rv = np.linalg.inv(m(axis_angle((0, 1, 0), math.radians(10)), [0.2, 0.0, 0.5])) @ m(
        axis_angle((0, 0, 1), 0.5), [0.0, 0.1, 0.3])
    np.testing.assert_allclose(rv, want_rv, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("radar", "velodyne", far).matrix(),
                               np.linalg.inv(want_rv), atol=1e-12)
    assert not buf.has_dynamic("velodyne", "radar") and buf.has_dynamic("odom", "radar")
    with pytest.raises(ExtrapolationError):
        buf.lookup("odom", "radar", far)


def test_extrapolation_bounds_are_exact() -> None:
    """Samples at 1 s and 2 s, tolerance 50 ms: stamps up to 50 ms outside take the end sample,
    1 ns further raise ExtrapolationError naming the edge and its span."""
    buf = TfBuffer(tolerance_ns=50_000_000)
    buf.add_transform("odom", "base", S, (1.0, 0, 0), IDENT, static=False)
    buf.add_transform("odom", "base", 2 * S, (2.0, 0, 0), IDENT, static=False)
    assert buf.lookup("odom", "base", 2 * S + 50_000_000).translation[0] == 2.0
    assert buf.lookup("odom", "base", S - 50_000_000).translation[0] == 1.0
    with pytest.raises(ExtrapolationError, match=r"odom -> base \(/tf\) has samples from "
                       r"1\.000 s to 2\.000 s, 0\.050 s after"):
        buf.lookup("odom", "base", 2 * S + 50_000_001)
    with pytest.raises(ExtrapolationError, match="before"):
        buf.lookup("odom", "base", S - 50_000_001)
    res = buf.lookup_many("odom", "base", [S - 50_000_001, S, 2 * S + 50_000_000,
                                           2 * S + 50_000_001])
    assert res.ok.tolist() == [False, True, True, False]
    strict = TfBuffer(tolerance_ns=0)  # tf2's rule
    strict.add_transform("odom", "base", S, (1.0, 0, 0), IDENT, static=False)
    assert strict.lookup("odom", "base", S).translation[0] == 1.0  # one sample: its stamp
    with pytest.raises(ExtrapolationError):
        strict.lookup("odom", "base", S + 1)


def test_samples_out_of_order_are_sorted_and_a_repeated_stamp_replaces() -> None:
    buf = TfBuffer()
    for t, x in ((2, 2.0), (0, 0.0), (1, 5.0), (1, 1.0)):
        buf.add_transform("a", "b", t * S, (x, 0, 0), IDENT, static=False)
    assert buf.lookup("a", "b", S // 2).translation[0] == pytest.approx(0.5)
    assert buf.lookup("a", "b", 3 * S // 2).translation[0] == pytest.approx(1.5)


def test_static_is_timeless_and_the_last_static_message_wins() -> None:
    buf = TfBuffer()
    buf.add_transform("a", "b", 10 * S, (1.0, 0, 0), IDENT, static=True)
    buf.add_transform("a", "b", 20 * S, (3.0, 0, 0), IDENT, static=True)
    assert buf.lookup("a", "b", 0).translation[0] == 3.0
    assert buf.lookup("a", "b", 10**18).translation[0] == 3.0


def test_quaternions_are_normalised_within_tf2s_bound_and_refused_beyond() -> None:
    """tf2 accepts |x^2+y^2+z^2+w^2 - 1| <= 0.01 (and normalises): 1.004^2 = 1.008 is taken,
    1.006^2 = 1.012 is a broken edge."""
    q = np.array(quat((1, 1, 0), 0.7))
    buf = TfBuffer()
    buf.add_transform("a", "b", 0, (0, 0, 0), tuple(1.004 * q), static=True)
    np.testing.assert_allclose(buf.lookup("a", "b", 0).rotation, axis_angle((1, 1, 0), 0.7),
                               atol=1e-12)
    buf.add_transform("c", "d", 0, (0, 0, 0), tuple(1.006 * q), static=True, source="/tf_static")
    with pytest.raises(TfTreeError, match=r"c -> d \(/tf_static\).*quaternion of norm 1\.01"):
        buf.lookup("c", "d", 0)
    zero = TfBuffer()
    zero.add_transform("c", "d", 0, (0, 0, 0), (0, 0, 0, 0), static=True)
    with pytest.raises(TfTreeError, match="norm 0"):
        zero.lookup("c", "d", 0)


def test_two_parents_loop_and_nan_name_the_frames_and_spare_other_lookups() -> None:
    buf = TfBuffer()
    buf.add_transform("base_link", "velodyne", 0, (0, 0, 0.5), IDENT, static=True,
                      source="/tf_static")
    buf.add_transform("base_footprint", "velodyne", 0, (0, 0, 0.5), IDENT, static=False)
    buf.add_transform("base_link", "radar", 0, (0, 0, 0.3), IDENT, static=True)
    buf.add_transform("odom", "base_link", 0, (0, 0, 0), IDENT, static=False)
    buf.add_transform("odom", "base_link", S, (math.nan, 0, 0), IDENT, static=False)
    buf.add_transform("a", "b", 0, (0, 0, 0), IDENT, static=True)
    buf.add_transform("b", "c", 0, (0, 0, 0), IDENT, static=True)
    buf.add_transform("c", "a", 0, (0, 0, 0), IDENT, static=True)
    with pytest.raises(TfTreeError) as two:
        buf.lookup("base_link", "velodyne", 0)
    assert str(two.value).startswith("frame 'velodyne' has 2 parents: 'base_link' "
                                     "(/tf_static), 'base_footprint' (/tf)")
    with pytest.raises(TfTreeError, match=r"loop: b -> c -> a -> b"):
        buf.lookup("x", "b", 0)
    with pytest.raises(TfTreeError, match=r"odom -> base_link \(/tf\) at 1\.000 s holds a NaN"):
        buf.lookup("odom", "radar", 0)
    assert buf.lookup("base_link", "radar", 0).translation[2] == pytest.approx(0.3)
    assert "\n" not in str(two.value)


def test_unlinked_frames_say_which_trees() -> None:
    buf = TfBuffer()
    buf.add_transform("odom", "base_link", 0, (0, 0, 0), IDENT, static=False)
    buf.add_transform("lidar_mount", "velodyne", 0, (0, 0, 0), IDENT, static=True)
    with pytest.raises(TfLookupError, match=r"'velodyne' to 'odom'.*'lidar_mount'.*'odom' "
                       r"are not joined"):
        buf.lookup("odom", "velodyne", 0)
    with pytest.raises(TfLookupError, match=r"'radar' \(in no transform\)"):
        buf.lookup("odom", "radar", 0)
    assert buf.relative("velodyne", "odom") is None


def test_odometry_is_a_fallback_for_a_child_without_tf() -> None:
    from scanfusion_cli.io import ros2_store

    t = ros2_store().types
    hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                   frame_id="odom")
    odom = t["nav_msgs/msg/Odometry"](
        header=hdr, child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=4.0, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))
    buf = TfBuffer()
    buf.add("nav_msgs/msg/Odometry", "/odom", odom)
    assert buf.lookup("odom", "base_link", S).translation[0] == 4.0
    buf.add_transform("odom", "base_link", S, (7.0, 0, 0), IDENT, static=False)
    assert buf.lookup("odom", "base_link", S).translation[0] == 7.0  # /tf rules


def test_max_age_bounds_a_streaming_buffer() -> None:
    """20 minutes of /tf at 100 Hz with max_age 10 s keep at most 2 x 10 s of samples, and the
    recent ones still interpolate right."""
    buf = TfBuffer(max_age_ns=10 * S)
    dt = S // 100
    for k in range(120_000):
        buf.add_transform("odom", "base", k * dt, (k * 0.01, 0, 0), IDENT, static=False)
    edge = buf.chain("base")[0]
    assert edge.n <= 2 * 10 * 100 + 1
    last = 119_999 * dt
    assert buf.lookup("odom", "base", last - 5 * S - dt // 2).translation[0] == pytest.approx(
        (119_999 - 500 - 0.5) * 0.01)
    with pytest.raises(ExtrapolationError):
        buf.lookup("odom", "base", last - 30 * S)


def test_transform_points_by_matrix_and_by_quaternion_agree() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-20, 20, (500, 3)).astype(np.float32)
    pts[7] = np.nan
    q, t = quat((0.2, 1.0, 0.1), 0.4), (0.3, -0.2, 0.5)
    by_q = transform_points(pts, (q, t))
    mat = np.eye(4)
    mat[:3, :3], mat[:3, 3] = axis_angle((0.2, 1.0, 0.1), 0.4), t
    by_m = transform_points(pts, mat)
    assert by_q.dtype == np.float32 and by_q.shape == (500, 3)
    np.testing.assert_allclose(by_q, by_m, atol=1e-5)
    want = pts.astype(np.float64) @ mat[:3, :3].T + mat[:3, 3]
    np.testing.assert_allclose(by_q[:7], want[:7], atol=1e-5)
    assert np.isnan(by_q[7]).all() and not np.isnan(pts[6]).any()
    np.testing.assert_array_equal(transform_points(pts, Transform.identity())[:7], pts[:7])


def test_reexpress_scan_moves_a_wall_into_another_frame() -> None:
    """A wall at x = 5 seen from a frame 1 m ahead (x = 1) lies at 4 m straight ahead; a pure
    rotation by whole beams keeps every range bit for bit."""
    amin, inc = full_circle(360)
    ang = amin + inc * np.arange(360)
    with np.errstate(divide="ignore"):
        r = np.where(np.abs(ang) < 0.6, 5.0 / np.cos(ang), np.inf).astype(np.float32)
    scan = Scan(0, "lidar", amin, inc, r, np.where(np.isfinite(r), 1.0, 0.0).astype(np.float32))
    moved = reexpress_scan(scan, Pose2D(-1.0, 0.0, 0.0), "base")
    assert moved.frame_id == "base"
    ahead = moved.ranges[180]
    assert ahead == pytest.approx(4.0, abs=1e-5)
    pts = moved.points()
    assert np.all(np.abs(pts[:, 0] - 4.0) < 4.0 * inc)  # every point on the wall x = 4
    turned = reexpress_scan(scan, Pose2D(0.0, 0.0, 10 * inc), "base")
    np.testing.assert_array_equal(turned.ranges, np.roll(scan.ranges, 10))
    np.testing.assert_array_equal(turned.intensities, np.roll(scan.intensities, 10))


def test_wait_holds_a_cloud_until_its_transform_arrives_bounded() -> None:
    buf = TfBuffer(tolerance_ns=0)
    buf.add_transform("base", "lidar", 0, (0, 0, 0.5), IDENT, static=True)
    buf.add_transform("odom", "base", 0, (0.0, 0, 0), IDENT, static=False)
    wait: TfWait[str] = TfWait(buf, "odom", max_wait_ns=S)
    wait.push("c1", "lidar", S // 2, S // 2 + 1)  # its /tf comes later
    assert wait.ready() == []
    buf.add_transform("odom", "base", S, (1.0, 0, 0), IDENT, static=False)
    wait.tick(S + 2)
    out = wait.ready()
    assert [p.item for p in out] == ["c1"]
    assert out[0].transform is not None
    np.testing.assert_allclose(out[0].transform.translation, [0.5, 0, 0.5])
    wait.push("c2", "lidar", 3 * S, 3 * S)  # /tf stops: released after 1 s of log time
    wait.push("c3", "base", 3 * S, 3 * S)
    wait.tick(4 * S - 1)
    assert wait.ready() == []
    wait.tick(4 * S)
    late = wait.ready()
    assert [p.item for p in late] == ["c2", "c3"]  # in order
    assert isinstance(late[0].error, ExtrapolationError) and late[0].transform is None
    assert isinstance(late[1].error, ExtrapolationError)
    static_only: TfWait[str] = TfWait(buf, "base", max_wait_ns=S)
    static_only.push("c4", "lidar", 10 * S, 0)
    assert [p.item for p in static_only.ready()] == ["c4"]
    early: TfWait[str] = TfWait(buf, "odom", max_wait_ns=S)
    early.push("c5", "lidar", -S, 0)  # before the first sample: decided at once
    assert isinstance(early.ready()[0].error, ExtrapolationError)
