"""PointCloud2 radars, mounts from tf and several radars (issue 25).

The scenes: a LiDAR 'velodyne' on base_link at (0.1, 0, 0.5) facing +x; a mmWave radar
'radar_front' on base_link at (0.4, -0.15, 0.3) turned by -25 deg (so at (0.3, -0.15, -0.2)
in the LiDAR's frame, turned -25 deg) publishing ti_mmwave_rospkg's layout; a LaserScan radar
'radar_rear' at (-0.3, 0.1, 0.3) facing backwards (yaw 180 deg). The radar points are made
from targets placed in the LiDAR's frame at beam centres of /mpr_scan_fixed's 200-beam grid,
so the beam each lands in, and its range, follow from the geometry alone.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scanfusion_cli.config import FusionParams, load_config
from scanfusion_cli.fusion.radarcloud import bin_radar_points, merge_radar_scans
from scanfusion_cli.io import open_bag, ros2_store, scan_from_msg
from scanfusion_cli.pipeline import PipelineError, fuse
from scanfusion_cli.types import Scan, full_circle
from tests.helpers.bagfactory import FORMATS, STAMP0, make_cloud, write_bag
from tests.helpers.radarfactory import beam_point, into_mount, radar_cloud, tf_message

LIDAR = ("base_link", 0.1, 0.0, 0.5, 0.0)
FRONT = ("base_link", 0.4, -0.15, 0.3, -25.0)
REAR = ("base_link", -0.3, 0.1, 0.3, 180.0)
FRONT_IN_LIDAR = (0.3, -0.15, -0.2, -25.0)  # FRONT relative to LIDAR (same yaw of LIDAR: 0)
REAR_IN_LIDAR = (-0.4, 0.1, -0.2, 180.0)
PERIOD = 100_000_000


# ------------------------------------------------------------------------ the binning rules
def _bin(xyz: Any, **kw: Any) -> Scan:
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    return bin_radar_points(p, p[:, 2], stamp_ns=1, frame_id="velodyne", params=FusionParams(),
                            range_min=0.4, **kw)


def test_height_band_and_range_limits_are_inclusive_and_exact() -> None:
    f = FusionParams()
    lo, hi, reach = f.radar_height_min, f.radar_height_max, f.radar_range_max
    pts = [beam_point(10, 5.0, lo), beam_point(11, 5.0, np.nextafter(lo, -1.0)),
           beam_point(12, 5.0, hi), beam_point(13, 5.0, np.nextafter(hi, 2.0)),
           (0.4, 0.0, 0.0), (np.nextafter(0.4, 0.0), 0.0, 0.0),  # beam 100: range_min
           (0.0, reach, 0.0), (0.0, np.nextafter(reach, 99.0), 0.0)]  # beam 150: the reach
    sc = _bin(pts[:6])
    assert np.isfinite(sc.ranges[[10, 12, 100]]).all()
    assert np.isinf(sc.ranges[[11, 13]]).all()
    assert sc.ranges[100] == np.float32(0.4)
    assert _bin(pts[6:7]).ranges[150] == np.float32(reach)
    assert np.isinf(_bin(pts[7:8]).ranges).all()
    assert len(sc) == 200 and sc.angle_min == -math.pi


def test_bins_wrap_at_pi_the_nearest_wins_and_intensity_and_velocity_follow_it() -> None:
    # bearings +pi and -pi (just below: atan2 of -0.0) are both beam 0; half an increment
    # either side of beam 5's centre: beam 5 holds [c - inc/2, c + inc/2)
    inc = 2 * math.pi / 200
    c5 = -math.pi + 5 * inc
    edge_in = (3.0 * math.cos(c5 - inc / 2), 3.0 * math.sin(c5 - inc / 2), 0.0)
    pts = [(-2.0, 0.0, 0.0), (-3.0, -0.0, 0.0), edge_in, beam_point(40, 4.0, 0.2),
           beam_point(40, 2.5, 0.1), beam_point(40, 2.5, 0.3)]
    sc = _bin(pts, intensity=[1, 2, 3, 4, 5, 6], velocity=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert sc.ranges[0] == np.float32(2.0) and sc.intensities[0] == 1
    assert sc.ranges[5] == np.float32(3.0)
    # of two points at the nearest range the later one of the cloud (the LiDAR scans' rule)
    assert sc.ranges[40] == np.float32(2.5) and sc.intensities[40] == 6
    vel = sc.extra["velocity"]
    assert isinstance(vel, np.ndarray) and vel[40] == np.float32(0.6) and np.isnan(vel[41])
    assert int(np.isfinite(sc.ranges).sum()) == 3


def test_an_empty_cloud_gives_a_scan_without_returns() -> None:
    sc = _bin(np.empty((0, 3)))
    assert len(sc) == 200 and np.isinf(sc.ranges).all() and not sc.intensities.any()


def test_merging_keeps_per_beam_the_nearest_return_of_all_radars() -> None:
    amin, inc = full_circle(8)
    inf = np.inf

    def scan(r: list[float], i: list[float]) -> Scan:
        return Scan(5, "velodyne", amin, inc, np.array(r, np.float32), np.array(i, np.float32))

    a = scan([1, inf, 3, inf, 2, 2, inf, 7], [1, 0, 1, 0, 1, 1, 0, 1])
    b = scan([2, 4, inf, inf, 1, 2, 5, 6], [2, 2, 0, 0, 2, 2, 2, 2])
    m = merge_radar_scans([a, b], stamp_ns=9)
    assert m.ranges.tolist() == [1, 4, 3, inf, 1, 2, 5, 6]
    assert m.intensities.tolist() == [1, 2, 1, 0, 2, 1, 2, 2]  # a tie: the first radar
    assert m.stamp_ns == 9 and merge_radar_scans([a]) is a


# ------------------------------------------------------------------------------- the bags
def _front_targets() -> tuple[np.ndarray, dict[int, float]]:
    """Targets in the LiDAR frame and the fixed ranges they must give: a sector of beams
    85..115 (bearings -27..+27 deg) at 4.0 + 0.02 (k - 85) m, beam 80 seen twice (3.0 and
    5.0 m: 3.0 wins), beam 195 (behind, 171 deg) at 2.0 m; left out: the floor (z -0.45,
    beam 120), beyond the reach (31 m, beam 118), nearer than min_point_range (0.3 m, 117)."""
    pts, want = [], {}
    for k in range(85, 116):
        r = 4.0 + 0.02 * (k - 85)
        pts.append(beam_point(k, r, 0.0))
        want[k] = r
    pts += [beam_point(80, 5.0, 0.1), beam_point(80, 3.0, 0.2), beam_point(195, 2.0, 0.0)]
    want[80], want[195] = 3.0, 2.0
    pts += [beam_point(120, 4.0, -0.45), beam_point(118, 31.0, 0.0), beam_point(117, 0.3, 0.0)]
    return np.array(pts), want


def _rear_scan(stamp: int) -> Any:
    """The rear LaserScan: 91 beams over -45..+45 deg of its own frame, all at 3.0 m."""
    t = ros2_store().types
    inc = math.radians(1.0)
    return t["sensor_msgs/msg/LaserScan"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
            frame_id="radar_rear"),
        angle_min=-math.radians(45.0), angle_max=math.radians(45.0), angle_increment=inc,
        time_increment=0.0, scan_time=0.1, range_min=0.2, range_max=15.0,
        ranges=np.full(91, 3.0, np.float32), intensities=np.full(91, 7.0, np.float32))


def _run(frames: int = 10, *, front: bool = True, rear_until: int = -1, tf: str = "static",
         empty_from: int | None = None, front_frame: str = "radar_front",
         layout: str = "ti") -> Iterator[tuple[str, int, Any]]:
    """(topic, stamp, msg) in time order: the mounts (on /tf_static, or the front radar's on
    /tf at 20 Hz with ``tf='dynamic'``), 10 Hz clouds, the front radar 20 ms after each cloud,
    the rear one 30 ms after the clouds before ``rear_until``; front clouds from
    ``empty_from`` on hold no point."""
    rng = np.random.default_rng(3)
    targets, _ = _front_targets()
    local = into_mount(targets, FRONT_IN_LIDAR)
    static = {"velodyne": LIDAR, "radar_rear": REAR}
    if tf == "static":
        static["radar_front"] = FRONT
    out: list[tuple[int, int, tuple[str, int, Any]]] = [
        (STAMP0 - 1, 0, ("/tf_static", STAMP0 - 1, tf_message(static, STAMP0 - 1)))]
    if tf == "dynamic":
        for j in range(-1, 2 * frames + 2):
            t = STAMP0 + j * PERIOD // 2
            out.append((t, 1, ("/tf", t, tf_message({"radar_front": FRONT}, t))))
    for i in range(frames):
        t = STAMP0 + i * PERIOD
        msg, _ = make_cloud(40, rng, "xyzirt", stamp_ns=t)
        out.append((t, 2, ("/velodyne_points", t, msg)))
        if front:
            tr = t + 20_000_000
            pts = local if empty_from is None or i < empty_from else np.empty((0, 3))
            out.append((tr, 3, ("/radar_front", tr, radar_cloud(
                pts, tr, front_frame, layout, intensity=np.arange(len(pts)) % 100,
                velocity=np.full(len(pts), -0.5)))))
        if i < rear_until:
            tr = t + 30_000_000
            out.append((tr, 4, ("/radar_rear", tr, _rear_scan(tr))))
    for _, _, item in sorted(out, key=lambda x: (x[0], x[1])):
        yield item


def _fixed(path: Path) -> list[Scan]:
    with open_bag(path) as bag:
        return [scan_from_msg(m.msg) for m in bag.messages(["/mpr_scan_fixed"])]


def _check_front(scan: Scan) -> None:
    _, want = _front_targets()
    finite = set(np.flatnonzero(np.isfinite(scan.ranges)).tolist())
    assert finite == set(want), sorted(finite ^ set(want))
    got = {k: float(scan.ranges[k]) for k in want}
    assert got == pytest.approx(want, abs=2e-6)
    assert scan.frame_id == "velodyne"


TOL = {"sync_tolerance": 0.05}


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_pointcloud2_radar_on_a_turned_offset_mount_lands_on_the_true_bearings(
        tmp_path: Path, fmt: str) -> None:
    """In every input format: each fixed scan holds exactly the targets' beams and ranges
    (the sector of its field of view, nothing else), and the fused scans take the radar where
    the sparse LiDAR cloud has no return (Type II)."""
    bag = write_bag(tmp_path / f"in.{fmt}", fmt, _run(6))
    res = fuse(bag, tmp_path / "out.mcap", algorithms=("heuristic",), radar_topic="/radar_front",
               config=load_config(overrides=TOL))
    assert res.pairing.paired == 6 and res.pairing.unpaired == 0
    (st,) = res.radars
    assert (st.topic, st.kind, st.mount, st.scans, st.served, st.missed) == (
        "/radar_front", "PointCloud2", "tf", 6, 6, 0)
    fixed = _fixed(tmp_path / "out.mcap")
    assert len(fixed) == 6
    for sc in fixed:
        _check_front(sc)
    with open_bag(tmp_path / "out.mcap") as b:
        fused = [scan_from_msg(m.msg) for m in b.messages(["/fused_scan_2D"])]
    _, want = _front_targets()
    amin, inc = fused[0].angle_min, fused[0].angle_increment
    k_l = round((0.0 - amin) / inc)  # the LiDAR beam at bearing 0
    assert fused[0].intensities[k_l] == 2  # radar (beam 100 of the fixed grid: 4.3 m)
    assert fused[0].ranges[k_l] == pytest.approx(want[100], abs=2e-6)


def test_the_ars_layout_rcs_and_doppler_and_a_mount_on_tf_only(tmp_path: Path) -> None:
    """A Continental-like cloud (rcs int8, doppler) whose mount is only on /tf (20 Hz, the
    radar's stamps between its samples) gives the same fixed scans as the /tf_static mount;
    the rcs rides in the intensities."""
    a = write_bag(tmp_path / "a.mcap", "mcap", _run(5, layout="ars"))
    b = write_bag(tmp_path / "b.mcap", "mcap", _run(5, layout="ars", tf="dynamic"))
    for bag, out in ((a, "a_out.mcap"), (b, "b_out.mcap")):
        res = fuse(bag, tmp_path / out, algorithms=("heuristic",), radar_topic="/radar_front",
                   config=load_config(overrides=TOL))
        assert res.pairing.paired == 5 and res.radars[0].mount == "tf"
    fa, fb = _fixed(tmp_path / "a_out.mcap"), _fixed(tmp_path / "b_out.mcap")
    for x, y in zip(fa, fb, strict=True):
        _check_front(y)
        assert x.ranges.tolist() == y.ranges.tolist()
    # point i carries rcs i % 100: beam 100 is target 15 (beams 85.. in order)
    assert fb[0].intensities[100] == 15.0


def test_two_radars_one_silent_for_half_the_run_are_counted_and_merged(tmp_path: Path) -> None:
    """The front cloud radar throughout, the rear LaserScan radar for the first 5 of 10
    frames: every frame is fused; the rear one served 5 and missed 5 (no error); where both
    see a beam the nearer return is kept; the rear scan's endpoints lie on its 3 m circle."""
    from click.testing import CliRunner

    from scanfusion_cli.cli import main

    bag = write_bag(tmp_path / "two.mcap", "mcap", _run(10, rear_until=5))
    cfg = load_config(overrides=TOL)
    res = fuse(bag, tmp_path / "out.mcap", algorithms=("heuristic",),
               radar_topic=("/radar_front", "/radar_rear"), config=cfg)
    assert res.pairing.paired == 10 and res.pairing.unpaired == 0
    assert [(r.topic, r.kind, r.mount, r.scans, r.served, r.missed) for r in res.radars] == [
        ("/radar_front", "PointCloud2", "tf", 10, 10, 0),
        ("/radar_rear", "LaserScan", "tf", 5, 5, 5)]
    merged = _fixed(tmp_path / "out.mcap")
    assert len(merged) == 10  # one merged scan per fused frame, at the frame's stamp
    assert [m.stamp_ns for m in merged] == [STAMP0 + i * PERIOD for i in range(10)]
    for m in merged[5:]:
        _check_front(m)  # the rear radar silent: the front one alone
    rear = fuse(bag, tmp_path / "rear.mcap", algorithms=("heuristic",),
                radar_topic="/radar_rear", config=cfg)
    assert rear.radars[0].mount == "tf"
    r_scan = _fixed(tmp_path / "rear.mcap")[0]
    ok = np.isfinite(r_scan.ranges)
    pts = r_scan.points()
    # the beams' centres lie within half a beam (0.9 deg, 5 cm at 3 m) of the true points
    dist = np.hypot(pts[:, 0] - REAR_IN_LIDAR[0], pts[:, 1] - REAR_IN_LIDAR[1])
    assert ok.sum() >= 45 and np.abs(dist - 3.0).max() < 0.06
    bearings = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    assert (np.abs(bearings) > 125).all()  # behind the LiDAR
    front0 = _fixed(tmp_path / "out.mcap")[0]
    both = np.isfinite(r_scan.ranges) & np.isfinite(merged[0].ranges)
    _, want = _front_targets()
    assert merged[0].ranges[195] == pytest.approx(want[195], abs=2e-6)  # front's 2 m wins
    assert np.isfinite(r_scan.ranges[195]) and r_scan.ranges[195] > 3.0
    assert both.sum() > 40 and front0 is not None
    r = CliRunner().invoke(main, ["metrics", str(tmp_path / "out.mcap")],
                           catch_exceptions=False)
    assert r.exit_code == 0
    assert "radar /radar_front: 10 scans, served 10 frames, missed 0" in r.output
    assert "radar /radar_rear: 5 scans, served 5 frames, missed 5" in r.output
    r = CliRunner().invoke(main, ["fuse", str(bag), "-o", str(tmp_path / "cli.mcap"),
                                  "--radar-topic", "/radar_front", "--radar-topic",
                                  "/radar_rear", "--set", "sync_tolerance=0.05"],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert ("/radar_rear (LaserScan, frame 'radar_rear', mount from tf): 5 scans, served 5 "
            "frames, missed 5") in r.stdout


def test_empty_radar_clouds_are_served_without_returns(tmp_path: Path) -> None:
    """From frame 3 on the front radar's clouds hold no point: its fixed scans have no return
    and the fused scans of those frames take nothing from the radar; nothing fails."""
    bag = write_bag(tmp_path / "e.mcap", "mcap", _run(6, empty_from=3))
    res = fuse(bag, tmp_path / "out.mcap", algorithms=("heuristic",), radar_topic="/radar_front",
               config=load_config(overrides=TOL))
    assert res.pairing.paired == 6 and res.radars[0].served == 6
    fixed = _fixed(tmp_path / "out.mcap")
    assert all(np.isinf(f.ranges).all() for f in fixed[3:])
    _check_front(fixed[2])
    with open_bag(tmp_path / "out.mcap") as b:
        codes = [scan_from_msg(m.msg).intensities for m in b.messages(["/fused_scan_2D"])]
    assert all((c[:] != 2).all() for c in codes[3:]) and (codes[2] == 2).any()


def test_a_radar_cloud_without_a_tf_link_is_one_line_naming_both_frames(tmp_path: Path
                                                                        ) -> None:
    from click.testing import CliRunner

    from scanfusion_cli.cli import main

    bag = write_bag(tmp_path / "n.mcap", "mcap", _run(3, front_frame="mmwave_unlinked"))
    with pytest.raises(PipelineError, match=r"'mmwave_unlinked'.*'velodyne'"):
        fuse(bag, tmp_path / "out.mcap", algorithms=("heuristic",), radar_topic="/radar_front")
    r = CliRunner().invoke(main, ["fuse", str(bag), "-o", str(tmp_path / "cli.mcap"),
                                  "--radar-topic", "/radar_front"])
    assert r.exit_code != 0 and not (tmp_path / "cli.mcap").exists()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "mmwave_unlinked" in lines[0] and "velodyne" in lines[0]
    # with a second radar that can be placed, the run goes on and counts what it left out
    both = write_bag(tmp_path / "b.mcap", "mcap", _run(3, front_frame="mmwave_unlinked",
                                                       rear_until=3))
    res = fuse(both, tmp_path / "b_out.mcap", algorithms=("heuristic",),
               radar_topic=("/radar_front", "/radar_rear"), config=load_config(overrides=TOL))
    assert res.radars[0].unplaced == 3 and res.radars[0].served == 0
    assert res.radars[1].served == 3 and res.pairing.paired == 3
    assert any("radar /radar_front: 3 clouds left out" in x for x in res.report()[1])


def test_a_radar_topic_of_another_type_is_refused_naming_both_types(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "t.mcap", "mcap", _run(2))
    with pytest.raises(Exception, match="a radar topic must be sensor_msgs/msg/LaserScan or "
                                        "sensor_msgs/msg/PointCloud2"):
        fuse(bag, tmp_path / "o.mcap", algorithms=("heuristic",), radar_topic="/tf_static")


def test_jobs_give_the_same_bytes_with_two_radars(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """--jobs 2 (this small bag cut in pieces of 3 frames; the rear radar stops in the second)
    writes the file --jobs 1 writes."""
    import filecmp

    from scanfusion_cli.pipeline import segments

    monkeypatch.setattr(segments, "MIN_FRAMES_PER_WORKER", 1)
    monkeypatch.setattr(segments, "MIN_PIECE_FRAMES", 2)
    monkeypatch.setattr(segments, "PIECE_FRAMES", 3)
    bag = write_bag(tmp_path / "two.mcap", "mcap", _run(12, rear_until=6))
    kw: dict[str, Any] = {"radar_topic": ("/radar_front", "/radar_rear"),
                          "config": load_config(overrides=TOL)}
    r1 = fuse(bag, tmp_path / "j1.mcap", jobs=1, **kw)
    r2 = fuse(bag, tmp_path / "j2.mcap", jobs=2, **kw)
    assert r1.timing.jobs == 1 and r2.timing.jobs == 2
    assert filecmp.cmp(tmp_path / "j1.mcap", tmp_path / "j2.mcap", shallow=False)
    assert r1.radars == r2.radars and r1.radars[1].missed == 6


def test_with_target_frame_the_height_band_is_in_it(tmp_path: Path) -> None:
    """target_frame base_link: the band applies to z in base_link (the LiDAR is 0.5 m up), so
    the point at z -0.45 in the LiDAR's frame (0.05 m above base_link) is kept; the fixed scan
    stays in the LiDAR's frame with the same ranges."""
    bag = write_bag(tmp_path / "t.mcap", "mcap", _run(3))
    res = fuse(bag, tmp_path / "out.mcap", algorithms=("heuristic",), radar_topic="/radar_front",
               config=load_config(overrides={**TOL, "target_frame": "base_link"}))
    assert res.pairing.paired == 3
    _, want = _front_targets()
    sc = _fixed(tmp_path / "out.mcap")[0]
    assert set(np.flatnonzero(np.isfinite(sc.ranges)).tolist()) == set(want) | {120}
    assert sc.ranges[120] == pytest.approx(4.0, abs=2e-6)
    with open_bag(tmp_path / "out.mcap") as b:
        fused = [scan_from_msg(m.msg) for m in b.messages(["/fused_scan_2D"])]
    assert fused[0].frame_id == "base_link"


def test_sweep_and_batch_take_pointcloud2_radars(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from scanfusion_cli.cli import main

    bags = tmp_path / "bags"
    bags.mkdir()
    write_bag(bags / "a.mcap", "mcap", _run(6, rear_until=3))
    write_bag(bags / "b.bag", "bag", _run(5, rear_until=5))
    radars = ["--radar-topic", "/radar_front", "--radar-topic", "/radar_rear"]
    r = CliRunner().invoke(main, ["batch", str(bags), "-o", str(tmp_path / "batch"),
                                  "--algorithm", "heuristic", "--jobs", "2",
                                  "--set", "sync_tolerance=0.05", *radars],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    for name, frames in (("a", 6), ("b", 5)):
        out = next((tmp_path / "batch").glob(f"{name}*.mcap"))
        assert len(_fixed(out)) == frames  # merged, one per fused frame
    r = CliRunner().invoke(main, ["sweep", str(bags / "a.mcap"), "--param", "dF",
                                  "--values", "0.2,0.4", "-o", str(tmp_path / "sweep"),
                                  "--algorithm", "heuristic", "--jobs", "1", *radars,
                                  "--set", "sync_tolerance=0.05"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    import pandas as pd

    t = pd.read_csv(tmp_path / "sweep" / "sweep.csv")
    fused = t[t["topic"] == "/fused_scan_2D"]  # (one strategy: the plain names)
    assert sorted(fused["dF"]) == [0.2, 0.4] and (fused["frames"] == 6).all()


def test_the_doppler_gate_keeps_the_points_that_move_as_the_static_scene(tmp_path: Path
                                                                         ) -> None:
    """The robot drives at 0.5 m/s along +x (odom -> base_link on /tf at 20 Hz). On the even
    beams of the front radar's sector the radial velocity is a static point's, -(v . u) with v
    the radar's velocity in its frame (turned -25 deg: Rz(25 deg) (0.5, 0, 0)); on the odd
    ones 1 m/s more (something moving). With radar_doppler_gate 0.3 m/s the odd beams are
    left out; with the default 0 every point is kept."""
    targets, want = _front_targets()
    local = into_mount(targets[:31], FRONT_IN_LIDAR)  # beams 85..115, in the sector
    a = math.radians(25.0)
    v = np.array([0.5 * math.cos(a), 0.5 * math.sin(a), 0.0])
    u = local / np.linalg.norm(local, axis=1)[:, None]
    beams = np.arange(85, 116)
    vel = -(u @ v) + np.where(beams % 2 == 1, 1.0, 0.0)

    def msgs() -> Iterator[tuple[str, int, Any]]:
        rng = np.random.default_rng(9)
        out = [(STAMP0 - 1, 0, ("/tf_static", STAMP0 - 1,
                                tf_message({"velodyne": LIDAR, "radar_front": FRONT},
                                           STAMP0 - 1)))]
        for j in range(-2, 14):
            t = STAMP0 + j * PERIOD // 2
            x = 0.5 * (t - STAMP0) * 1e-9
            out.append((t, 1, ("/tf", t, tf_message({"base_link": ("odom", x, 0, 0, 0)}, t))))
        for i in range(5):
            t = STAMP0 + i * PERIOD
            out.append((t, 2, ("/velodyne_points", t, make_cloud(40, rng, stamp_ns=t)[0])))
            tr = t + 20_000_000
            out.append((tr, 3, ("/radar_front", tr, radar_cloud(local, tr, "radar_front",
                                                                velocity=vel))))
        for _, _, item in sorted(out, key=lambda x: (x[0], x[1])):
            yield item

    bag = write_bag(tmp_path / "d.mcap", "mcap", msgs())
    for gate, kept in ((0.3, [k for k in beams if k % 2 == 0]), (0.0, list(beams))):
        out = tmp_path / f"g{gate}.mcap"
        fuse(bag, out, algorithms=("heuristic",), radar_topic="/radar_front",
             config=load_config(overrides={**TOL, "radar_doppler_gate": gate}))
        for sc in _fixed(out):
            assert np.flatnonzero(np.isfinite(sc.ranges)).tolist() == kept
            assert sc.ranges[kept] == pytest.approx([want[k] for k in kept], abs=2e-6)


READ_ROS1 = r'''
import json, sys
import rosbag
bag = rosbag.Bag(sys.argv[1])
out = {}
for topic, msg, t in bag.read_messages(topics=["/mpr_scan_fixed", "/fused_scan_2D"]):
    out.setdefault(topic, []).append([msg.header.stamp.to_nsec(),
                                      sum(1 for r in msg.ranges if r < float("inf"))])
print(json.dumps(out))
'''


@pytest.mark.parametrize("suffix", [".mcap", ".bag", "", ".db3"])
def test_two_radars_into_every_output_format(tmp_path: Path, suffix: str) -> None:
    """The merged /mpr_scan_fixed (one per fused frame, at the frame's stamp) and the fused
    scans in every output format; a ROS 1 bag read back by Debian's rosbag when present."""
    import json
    import shutil
    import subprocess

    bag = write_bag(tmp_path / "two.mcap", "mcap", _run(6, rear_until=3))
    out = tmp_path / f"out{suffix}"
    res = fuse(bag, out, algorithms=("heuristic",), radar_topic=("/radar_front", "/radar_rear"),
               config=load_config(overrides=TOL))
    assert res.pairing.paired == 6
    fixed = _fixed(out)
    assert [f.stamp_ns for f in fixed] == [STAMP0 + i * PERIOD for i in range(6)]
    for f in fixed[3:]:  # the rear radar silent: the front one alone
        _check_front(f)
    if suffix == ".bag" and shutil.which("/usr/bin/python3"):
        p = subprocess.run(["/usr/bin/python3", "-c", READ_ROS1, str(out)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        got = json.loads(p.stdout)
        assert [s for s, _ in got["/mpr_scan_fixed"]] == [f.stamp_ns for f in fixed]
        assert [n for _, n in got["/mpr_scan_fixed"]] == [
            int(np.isfinite(f.ranges).sum()) for f in fixed]
        assert len(got["/fused_scan_2D"]) == 6
