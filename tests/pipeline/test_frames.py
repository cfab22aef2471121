"""Frames of the output: /mpr_scan_fixed is in the frame its bearings were turned into (the
LiDAR's), and ``target_frame`` puts the LiDAR scans in a frame of the user's choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from scanfusion_cli.contract import RADAR_FIXED_TOPIC
from scanfusion_cli.io import open_bag
from scanfusion_cli.pipeline import fuse
from tests.helpers.bagfactory import STAMP0, make_cloud, make_scan, write_bag


def _radar_first(frames: int = 3) -> list[tuple[str, int, object]]:
    """Clouds in frame 'velodyne' at 10 Hz, each 30 ms after a radar scan in frame 'mpr' (so
    the first radar scan comes before any cloud)."""
    rng = np.random.default_rng(4)
    out: list[tuple[str, int, object]] = []
    for i in range(frames):
        t = STAMP0 + 100_000_000 * i + 30_000_000
        out.append(("/mpr_scan", t - 30_000_000, make_scan(200, rng, stamp_ns=t - 30_000_000)))
        out.append(("/velodyne_points", t, make_cloud(2000, rng, "xyzirt", stamp_ns=t)[0]))
    return out


@pytest.mark.parametrize("fmt_in", ["bag", "mcap"])
@pytest.mark.parametrize("out_name", ["out.mcap", "out.bag"])
def test_mpr_scan_fixed_is_in_the_lidar_frame(tmp_path: Path, fmt_in: str,
                                              out_name: str) -> None:
    src = write_bag(tmp_path / f"in.{fmt_in}", fmt_in, _radar_first())
    out = tmp_path / out_name
    res = fuse(src, out, algorithms=("heuristic",))
    assert res.mount.radar_frame == "mpr" and res.mount.lidar_frame == "velodyne"
    with open_bag(out) as bag:
        frames = {m.msg.header.frame_id for m in bag.messages([RADAR_FIXED_TOPIC])}
        n = sum(1 for _ in bag.messages([RADAR_FIXED_TOPIC]))
    assert n == 3 and frames == {"velodyne"}


# ------------------------------------------------------------------------------ target_frame
def room_scenario(path: Path, pitch_deg: float) -> Path:
    """A closed room, walls x = 5 (front), y = 4, x = -3 (back), y = -2.5, floor 0, ceiling
    2.8 m; the robot static at the origin; the VLP-16 0.5 m up, pitched by ``pitch_deg``
    (nose down); no smoke."""
    d = {"name": f"room_pitch{pitch_deg:g}", "duration_s": 1.0,
         "floor": {"z": 0.0, "reflectivity": 0.25}, "ceiling": {"z": 2.8, "reflectivity": 0.6},
         "wall_defaults": {"z_min": 0.0, "z_max": 2.8, "reflectivity": 0.5},
         "walls": [{"polyline": [[5, -2.5], [5, 4], [-3, 4], [-3, -2.5]], "closed": True}],
         "smoke": [], "robot": {"static": {"x": 0, "y": 0, "yaw_deg": 0}, "odom_rate_hz": 20},
         "sensors": {"base_frame": "base_link", "odom_frame": "odom",
                     "lidar": {"frame_id": "velodyne", "xyz": [0, 0, 0.5],
                               "rpy_deg": [0, pitch_deg, 0], "rate_hz": 10},
                     "radar": {"frame_id": "radar", "xyz": [0, 0, 0.3], "rate_hz": 5}}}
    path.write_text(yaml.safe_dump(d))
    return path


def wall_fits(scan_pts: np.ndarray, segments: np.ndarray) -> list[tuple[int, float, float, float]]:
    """Per true wall (x0 y0 x1 y1): (points, RMS residual of a total-least-squares line through
    the points within 0.5 m of the wall's middle 90 %, the line's offset from the wall along the
    wall's normal (m; negative: beyond it, seen from the room), the angle between them (deg))."""
    out = []
    for x0, y0, x1, y1 in segments:
        a, d = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        t = (scan_pts - a) @ d / (d @ d)
        sel = (np.abs((scan_pts - a) @ n) < 0.5) & (t > 0.05) & (t < 0.95)
        p = scan_pts[sel]
        c = p.mean(axis=0)
        normal = np.linalg.svd(p - c)[2][1]
        rms = float(np.sqrt(np.mean(((p - c) @ normal) ** 2)))
        angle = float(np.degrees(np.arccos(min(1.0, abs(float(normal @ n))))))
        out.append((int(sel.sum()), rms, float((c - a) @ n), angle))
    return out


@pytest.fixture(scope="module")
def rooms(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    from scanfusion_cli.sim import simulate

    tmp = tmp_path_factory.mktemp("rooms")
    out = {}
    for pitch in (0.0, 10.0):
        sc = room_scenario(tmp / f"room{pitch:g}.yaml", pitch)
        bag = tmp / f"room{pitch:g}.mcap"
        simulate(sc, bag, seed=3, frames=3)
        out[f"{pitch:g}"] = (sc, bag)
    return out


def _slam_points(path: Path) -> tuple[str, np.ndarray]:
    from scanfusion_cli.io import scan_from_msg

    with open_bag(path) as bag:
        scans = [scan_from_msg(m.msg) for m in bag.messages(["/laser_scan_with_ransac"])]
    assert len(scans) == 3
    return scans[-1].frame_id, np.concatenate([s.points() for s in scans])


def test_target_frame_levels_a_pitched_lidar(rooms: dict[str, tuple[Path, Path]],
                                             tmp_path: Path) -> None:
    """VLP-16 pitched 10 deg, target_frame=base_link (heights 0.6-2.0 m above the floor): the
    SLAM scan's walls are straight lines at the true distances, as those of a level VLP-16.

    Bounds: the 3 cm range noise leaves 1.4-1.8 cm RMS about each fitted line (the SLAM scan
    keeps one point per bin); its furthest-point rule puts the lines 5.1-5.6 cm beyond the
    walls for the level LiDAR too (the furthest of a column's noisy points; 3.9-5.3 cm for the
    pitched one, docs/poses.md): so RMS < 2.5 cm,
    the offset within -7.5..+1 cm (2.5 sigma beyond, never inside), the angle < 0.5 deg, and
    each wall within 2 cm of where the level LiDAR puts it. Without target_frame the tilted
    frame's x = x cos 10 - (z - 0.5) sin 10 moves the back wall's high points (z 1.3-1.9 m)
    10-25 cm beyond it: the back wall is then > 15 cm off."""
    from scanfusion_cli.config import load_config
    from scanfusion_cli.pipeline import extract
    from scanfusion_cli.sim.truth import scenario_truth

    sc, bag = rooms["10"]
    segments = scenario_truth(sc).segments
    level = tmp_path / "level.mcap"
    extract(rooms["0"][1], level)
    ref = wall_fits(_slam_points(level)[1], segments)
    moved = tmp_path / "moved.mcap"
    res = extract(bag, moved, config=load_config(overrides=[
        "target_frame=base_link", "room_height_min=0.6", "room_height_max=2.0"]))
    s = res.scans
    assert s.frames == 3 and s.untransformed == 0 and s.target_frame == "base_link"
    frame, pts = _slam_points(moved)
    assert frame == "base_link"
    fits = wall_fits(pts, segments)
    for (n, rms, off, ang), (_, _, ref_off, _) in zip(fits, ref, strict=True):
        assert n > 100
        assert rms < 0.025 and -0.075 < off < 0.01 and ang < 0.5, (n, rms, off, ang)
        assert abs(off - ref_off) < 0.02
    raw = tmp_path / "raw.mcap"
    extract(bag, raw)
    frame, pts = _slam_points(raw)
    assert frame == "velodyne"
    back = wall_fits(pts, segments)[2]  # x = -3
    assert back[2] < -0.15, back


def test_fuse_with_target_frame_puts_every_scan_in_it(rooms: dict[str, tuple[Path, Path]],
                                                      tmp_path: Path) -> None:
    """The LiDAR and fused scans are in target_frame; /mpr_scan_fixed stays in the LiDAR's
    frame (its bearings were turned into that one); every frame is paired and fused."""
    from scanfusion_cli.config import load_config

    out = tmp_path / "fused.mcap"
    res = fuse(rooms["10"][1], out, algorithms=("heuristic",), config=load_config(overrides=[
        "target_frame=base_link", "room_height_min=0.6", "room_height_max=2.0"]))
    assert res.scans.frames == 3 and res.pairing.paired == 3
    with open_bag(out) as bag:
        frames: dict[str, set[str]] = {}
        for m in bag.messages():
            if m.msgtype == "sensor_msgs/msg/LaserScan":
                frames.setdefault(m.topic, set()).add(m.msg.header.frame_id)
    assert frames.pop(RADAR_FIXED_TOPIC) == {"velodyne"}
    assert set(frames) >= {"/laser_scan_with_ransac", "/fused_scan_slam"}
    assert all(f == {"base_link"} for f in frames.values()), frames


def _relog_tf(src: Path, dst: Path, late_ns: int) -> Path:
    """``src`` with every /tf and /odom message logged ``late_ns`` after its stamp (the header
    keeps the stamp), as a lagging pose publisher leaves them in a bag."""
    from scanfusion_cli.io import open_writer

    with open_bag(src) as bag, open_writer(dst) as w:
        msgs = [(m.log_time_ns + (late_ns if m.topic in ("/tf", "/odom") else 0), i, m)
                for i, m in enumerate(bag.messages())]
        for log, _, m in sorted(msgs, key=lambda e: (e[0], e[1])):
            w.write(m.topic, log, m.msg)
    return dst


def test_target_frame_on_tf_waits_for_the_transform_at_the_clouds_stamp(tmp_path: Path) -> None:
    """target_frame=odom on the moving corridor sample: each cloud needs odom -> base_link from
    /tf at its stamp. Logged on time, or 30 ms late (the cloud waits for it), the scans are the
    same to the bit, and they lie on the corridor's true walls in odom (the SLAM scan's
    furthest point of a column sits up to ~8 cm beyond a wall: 3 cm noise, see above). Logged
    1.5 s late, past the 1 s a cloud waits, no cloud can be placed: one line, no output."""
    import subprocess
    import sys

    from scanfusion_cli.config import load_config
    from scanfusion_cli.evaluate.maps import distance_to_segments
    from scanfusion_cli.io import scan_from_msg
    from scanfusion_cli.pipeline import extract
    from scanfusion_cli.sim.truth import scenario_truth

    samples = Path(__file__).resolve().parents[2] / "data_samples"
    sets = ["target_frame=odom", "room_height_min=0.7", "room_height_max=2.3"]
    cfg = load_config(overrides=sets)
    runs = {}
    for name, late in (("on_time", 0), ("late", 30_000_000)):
        src = _relog_tf(samples / "corridor.bag", tmp_path / f"{name}.mcap", late)
        out = tmp_path / f"{name}_scans.mcap"
        res = extract(src, out, config=cfg)
        assert res.scans.frames == 8 and res.scans.untransformed == 0
        with open_bag(out) as bag:
            runs[name] = [scan_from_msg(m.msg) for m in bag.messages(["/laser_scan_with_ransac"])]
    assert [s.frame_id for s in runs["late"]] == ["odom"] * 8
    for a, b in zip(runs["on_time"], runs["late"], strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.ranges, b.ranges)
    pts = np.concatenate([s.points() for s in runs["late"]])
    d = distance_to_segments(pts, scenario_truth("corridor").segments)
    assert len(pts) > 8 * 300 and np.median(d) < 0.05 and np.mean(d < 0.15) > 0.99
    too_late = _relog_tf(samples / "corridor.bag", tmp_path / "too_late.mcap", 1_500_000_000)
    out = tmp_path / "too_late_scans.mcap"
    r = subprocess.run([sys.executable, "-m", "scanfusion_cli", "extract", str(too_late), "-o",
                        str(out), *[a for s in sets for a in ("--set", s)]],
                       capture_output=True, text=True)
    assert r.returncode == 1 and not out.exists()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "target_frame 'odom'" in lines[0], r.stderr
    assert "not joined" in lines[0]  # no /tf at all had come within the second


def _offset_room(tmp: Path, frames: int, azimuth_step: float = 0.2) -> Path:
    """The pitched room with both sensors 0.6 m ahead, 0.3 m left, turned 30 deg on the robot
    (the radar under the LiDAR: fix_radar's bearings are then the LiDAR frame's)."""
    from scanfusion_cli.sim import simulate

    sc = room_scenario(tmp / "offset_room.yaml", 10.0)
    d = yaml.safe_load(sc.read_text())
    d["duration_s"] = frames / 10 + 0.5
    d["sensors"]["lidar"].update(xyz=[0.6, 0.3, 0.5], rpy_deg=[0, 10, 30],
                                 azimuth_step_deg=azimuth_step)
    # the ideal radar: the fused share measures the re-expression's geometry, not radar errors
    d["sensors"]["radar"].update(xyz=[0.6, 0.3, 0.3], rpy_deg=[0, 0, 30],
                                 yaw_misalignment_deg=0.0, model="ideal")
    sc.write_text(yaml.safe_dump(d))
    bag = tmp / "offset_room.mcap"
    simulate(sc, bag, seed=3, frames=frames)
    return bag


TARGET = ["target_frame=base_link", "room_height_min=0.6", "room_height_max=2.0"]


def test_target_frame_re_expresses_the_radar_for_the_fusion(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """LiDAR and radar 0.67 m off base_link, turned 30 deg: the LiDAR scans are in base_link,
    so the radar (in the LiDAR frame) must be moved there too before the two are compared.
    Re-expressed, 66 % of the SLAM scan's beams agree within dF and are fused; left in the
    LiDAR frame (re-expression switched off) the walls lie up to 0.67 m + 30 deg apart and only
    23 % do (measured, 3 frames)."""
    from dataclasses import replace

    import scanfusion_cli.poses as poses
    from scanfusion_cli.config import load_config
    from scanfusion_cli.io import scan_from_msg

    bag = _offset_room(tmp_path, 3)
    cfg = load_config(overrides=TARGET)

    def fused_share(out: Path) -> float:
        fuse(bag, out, algorithms=("heuristic",), config=cfg)
        with open_bag(out) as b:
            codes = np.concatenate([scan_from_msg(m.msg).intensities
                                    for m in b.messages(["/fused_scan_slam"])])
        return float(np.mean(codes == 3))

    assert fused_share(tmp_path / "re.mcap") > 0.55
    monkeypatch.setattr(poses, "reexpress_scan", lambda s, p, f: replace(s, frame_id=f))
    assert fused_share(tmp_path / "not.mcap") < 0.35


def test_target_frame_with_jobs_is_byte_identical(tmp_path: Path) -> None:
    """target_frame with pieces: 220 frames (two processes from 100 frames each; pieces of
    22 frames, whose clouds wait for their transforms across the pieces' boundaries) fused
    with --jobs 2 give the bytes of --jobs 1."""
    from scanfusion_cli.config import load_config

    bag = _offset_room(tmp_path, 220, azimuth_step=0.8)
    cfg = load_config(overrides=TARGET)
    one = fuse(bag, tmp_path / "j1.mcap", algorithms=("heuristic",), config=cfg, jobs=1)
    two = fuse(bag, tmp_path / "j2.mcap", algorithms=("heuristic",), config=cfg, jobs=2)
    assert one.scans.frames == two.scans.frames == 220 and two.timing.jobs == 2
    assert (tmp_path / "j1.mcap").read_bytes() == (tmp_path / "j2.mcap").read_bytes()
