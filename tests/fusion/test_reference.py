"""The fusion's output is byte for byte the one of the implementation before issue 22's
speed-up (tests/fusion/_reference.py, git ca07fba): fused ranges, source codes, R_F and the
scan's fields, for every strategy, on asymmetric random rooms and geometric scenes (a room with
smoke and an absorbed sector, a long corridor, a hall reaching beyond the grid), under every
parameter set the fusion tests use, on first calls and on the calls that find the radar's
layers cached. fix_radar likewise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from scanfusion_cli.config import FusionParams
from scanfusion_cli.fusion import STRATEGIES, fix_radar
from scanfusion_cli.types import Scan, full_circle
from tests.fusion import _reference as ref

DEG = math.pi / 180.0

#: Every parameter set of the fusion tests (and a few more: a wide band, coarse and fine grids).
PARAMS = [
    FusionParams(),
    FusionParams(gridbased_range="cell"),
    FusionParams(alpha=0.0), FusionParams(alpha=1.0), FusionParams(alpha=1.0, dF=0.25),
    FusionParams(gridbasedFusion_weight=0), FusionParams(gridbasedFusion_weight=30),
    FusionParams(gridbasedFusion_weight=50), FusionParams(gridbasedFusion_weight=100),
    FusionParams(gridbasedFusion_weight=50, gridbased_range="cell"),
    FusionParams(grid_radius=20.0), FusionParams(res=0.25, grid_radius=12.0),
    FusionParams(res=0.05, grid_radius=6.0, sigma_radar=0.2),
    FusionParams(res=0.01, grid_radius=250.0), FusionParams(res=0.033, grid_radius=7.3),
    FusionParams(p=math.log(9.0) / 0.3), FusionParams(dF=0.3, p=0.0), FusionParams(c=5.0),
    FusionParams(p=1e6, b=1e6, d=1e6, a=1e6, c=0.0),
    FusionParams(b=1e4, d=1e4, a=1e4, p=math.log(9.0) / 0.3, dF=0.3),
    FusionParams(radar_beams=360), FusionParams(radar_range_max=5.0),
    FusionParams(Rotation_calibration=90.0), FusionParams(MPR_Version="ORU"),
    FusionParams(Rotation_calibration=-45.0, sigma_lidar=0.1),
]


def _box(theta: np.ndarray, cx: float, cy: float, hx: float, hy: float) -> np.ndarray:
    """Range from (cx, cy) inside the box |x| <= hx, |y| <= hy along the bearings theta."""
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (hx - cx) / c, np.where(c < 0, (-hx - cx) / c, np.inf))
        ty = np.where(s > 0, (hy - cy) / s, np.where(s < 0, (-hy - cy) / s, np.inf))
    return np.minimum(tx, ty)


def scene(seed: int, kind: str) -> tuple[Scan, Scan]:
    """(LiDAR scan, raw radar scan) of a seeded scene: ``room`` (random box, smoke, an absorbed
    sector, stray NaN and far returns), ``corridor`` (2.4 m wide, 60 m long), ``hall``
    (45 x 31 m: corners beyond a 30 m grid), ``fov`` (a 270 deg LiDAR with an odd grid)."""
    rng = np.random.default_rng(seed)
    n = int(rng.choice([720, 360, 1000, 97])) if kind == "room" else 720
    amin, inc = full_circle(n)
    if kind == "fov":
        n, amin, inc = 811, -2.3562 + 0.0011, 0.0058177
    th = amin + inc * np.arange(n)
    cx, cy = rng.uniform(-0.7, 0.9), rng.uniform(-0.5, 0.6)
    hx, hy = {"room": (rng.uniform(2.0, 9.0), rng.uniform(1.5, 7.0)), "corridor": (30.07, 1.21),
              "hall": (22.53, 15.49), "fov": (5.11, 3.37)}[kind]
    r = _box(th, cx, cy, hx, hy) + rng.normal(0.0, 0.03, n)
    line = (rng.random(n) < 0.8).astype(np.float64)
    a0 = rng.uniform(-math.pi, math.pi)
    smoke = np.abs(((th - a0 + math.pi) % (2 * math.pi)) - math.pi) < rng.uniform(3, 25) * DEG
    r[smoke] = rng.uniform(0.3, 2.0, int(smoke.sum()))
    line[smoke] = 0.0
    a1 = rng.uniform(-math.pi, math.pi)
    absorbed = np.abs(((th - a1 + math.pi) % (2 * math.pi)) - math.pi) < rng.uniform(0, 20) * DEG
    r[absorbed] = np.inf
    line[absorbed] = 0.0
    stray = rng.random(n) < 0.01
    r[stray] = np.where(rng.random(int(stray.sum())) < 0.5, np.nan, rng.uniform(30, 400))
    r[rng.integers(0, n)] = 0.0
    lidar = Scan(int(rng.integers(1, 10**12)), "velodyne", float(amin), float(inc),
                 r.astype(np.float32), line.astype(np.float32), range_min=0.9,
                 range_max=130.0)
    m = 200
    ramin = -math.pi + rng.uniform(0.0, 1.8) * DEG
    tb = ramin + 1.8 * DEG * np.arange(m)
    rr = _box(tb, cx, cy, hx, hy) + rng.normal(0.0, 0.05, m)
    rr[rng.random(m) < 0.08] = np.inf
    rr[rng.random(m) < 0.02] = rng.uniform(31, 60)
    radar = Scan(int(rng.integers(1, 10**12)), "mpr", float(ramin), 1.8 * DEG,
                 rr.astype(np.float32), rng.uniform(0, 50, m).astype(np.float32),
                 range_min=0.2, range_max=float(rng.choice([40.0, np.inf])))
    return lidar, radar


SCENES = [(s, "room") for s in range(10)] + [(11, "corridor"), (12, "hall"), (13, "fov")]


def _same(got: Scan, exp: Scan) -> None:
    assert got.ranges.dtype == exp.ranges.dtype == np.float32
    assert got.ranges.tobytes() == exp.ranges.tobytes()
    assert got.intensities.tobytes() == exp.intensities.tobytes()
    for f in ("stamp_ns", "frame_id", "angle_min", "angle_increment", "range_min", "range_max",
              "scan_time", "time_increment"):
        assert getattr(got, f) == getattr(exp, f), f
    assert got.extra.get("R_F") == exp.extra.get("R_F")


@pytest.mark.parametrize("seed,kind", SCENES)
def test_every_strategy_is_the_reference_byte_for_byte(seed: int, kind: str) -> None:
    lidar, raw = scene(seed, kind)
    for params in PARAMS:
        exp_fixed = ref.fix_radar(raw, params, frame_id="velodyne")
        fixed = fix_radar(raw, params, frame_id="velodyne")
        _same(fixed, exp_fixed)
        assert fixed.intensities.tobytes() == exp_fixed.intensities.tobytes()
        for name, fuse in STRATEGIES.items():
            exp = ref.STRATEGIES[name](lidar, exp_fixed, params)
            # a fresh radar scan (nothing cached), then the same again (its layers cached),
            # then a copy of it (dataclasses.replace: the copy shares the cache dict)
            for radar in (fixed, fixed, dataclasses.replace(fixed)):
                _same(fuse(lidar, radar, params), exp)


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_a_cache_keyed_by_everything_the_layers_depend_on(seed: int) -> None:
    """One radar scan fused with LiDAR scans of other grids, other parameters, and copies
    whose ranges differ (a moved radar shares the original's ``extra``): every result is the
    reference's, none is served from another's cache."""
    lidar, raw = scene(seed, "room")
    base = fix_radar(raw, FusionParams(), frame_id="velodyne")
    rng = np.random.default_rng(seed)
    half = dataclasses.replace(lidar, angle_min=lidar.angle_min + 0.5 * lidar.angle_increment)
    coarse = Scan(lidar.stamp_ns, "velodyne", *full_circle(360),
                  lidar.ranges[: 2 * (len(lidar) // 2): 2].copy()[:360] if len(lidar) >= 720
                  else np.resize(lidar.ranges, 360), np.zeros(360, np.float32))
    moved = dataclasses.replace(
        base, ranges=(base.ranges + rng.uniform(-0.04, 0.04, len(base))).astype(np.float32))
    for params in (FusionParams(), FusionParams(res=0.25), FusionParams(sigma_radar=0.3),
                   FusionParams(grid_radius=4.0), FusionParams(alpha=0.2)):
        for li in (lidar, half, coarse):
            for radar in (base, moved, base):
                for name, fuse in STRATEGIES.items():
                    _same(fuse(li, radar, params), ref.STRATEGIES[name](li, radar, params))


def test_scenes_exercise_every_source_and_measured_range_case() -> None:
    """The scenes above are not degenerate: the reference gives every source code, and the
    grid-based 'measurement' ranges come from the own LiDAR return, the radar and cell means."""
    codes: set[int] = set()
    for seed, kind in SCENES:
        lidar, raw = scene(seed, kind)
        fixed = ref.fix_radar(raw, FusionParams())
        for name in ref.STRATEGIES:
            codes |= set(ref.STRATEGIES[name](lidar, fixed, FusionParams()).intensities.tolist())
    assert codes == {0.0, 1.0, 2.0, 3.0}
    own = radar = means = 0
    for seed, kind in SCENES:
        lidar, raw = scene(seed, kind)
        fixed = ref.fix_radar(raw, FusionParams())
        rr = ref.radar_on_lidar_grid(lidar, fixed).astype(np.float32)
        cell = ref.fuse_gridbased(lidar, fixed, FusionParams(gridbased_range="cell"))
        meas = ref.fuse_gridbased(lidar, fixed, FusionParams())
        fin = np.isfinite(meas.ranges)
        is_own = fin & (meas.ranges == lidar.ranges)
        is_radar = fin & ~is_own & (meas.ranges == rr)
        own += int(is_own.sum())
        radar += int(is_radar.sum())
        means += int((fin & ~is_own & ~is_radar & (meas.ranges != cell.ranges)).sum())
    assert own > 2000 and radar > 500 and means > 1000, (own, radar, means)


def _degenerate(case: str) -> tuple[Scan, Scan]:
    lidar, raw = scene(5, "room")
    if case in ("lidar_none", "both_none"):
        lidar = dataclasses.replace(lidar, ranges=np.full(len(lidar), np.inf, np.float32))
    if case in ("radar_none", "both_none"):
        raw = dataclasses.replace(raw, ranges=np.full(len(raw), np.inf, np.float32))
    if case == "radar_one":
        rr = np.full(len(raw), np.inf, np.float32)
        rr[17] = 6.25
        raw = dataclasses.replace(raw, ranges=rr)
    if case == "lidar_one_beam":
        lidar = Scan(5, "velodyne", 0.3, 0.01, np.array([2.5], np.float32),
                     np.ones(1, np.float32))
    if case == "at_the_sensor":  # returns inside the sensor's own cell, and one at 0 m
        r = lidar.ranges.copy()
        r[::7] = np.float32(0.03)
        r[3] = 0.0
        lidar = dataclasses.replace(lidar, ranges=r)
    return lidar, raw


@pytest.mark.parametrize("case", ["lidar_none", "radar_none", "both_none", "radar_one",
                                  "lidar_one_beam", "at_the_sensor"])
def test_degenerate_scans_are_the_reference_byte_for_byte(case: str) -> None:
    lidar, raw = _degenerate(case)
    for params in (FusionParams(), FusionParams(gridbased_range="cell"),
                   FusionParams(gridbasedFusion_weight=30), FusionParams(res=0.25)):
        fixed = fix_radar(raw, params)
        _same(fixed, ref.fix_radar(raw, params))
        for name, fuse in STRATEGIES.items():
            _same(fuse(lidar, fixed, params), ref.STRATEGIES[name](lidar, fixed, params))


def test_nearest_bearing_and_fusion_range_are_the_reference_on_random_inputs() -> None:
    """The two helpers every strategy and fix_radar call, against their numpy statements:
    bearings far outside [-pi, pi) (the remainder's slow path), exact ties, duplicates at
    +-pi; R_F of 0 to 20,000 ranges (numpy's pairwise sum switches blocks at 8 and 128),
    float32 and float64, with inf and NaN."""
    from scanfusion_cli.fusion.common import fusion_range, nearest_bearing

    rng = np.random.default_rng(31)
    for t in range(400):
        m, n = int(rng.integers(1, 700)), int(rng.integers(0, 700))
        src = [rng.uniform(-40.0, 40.0, m),
               -math.pi + (2 * math.pi / m) * np.arange(m) + math.radians(rng.uniform(-180, 180)),
               np.round(rng.uniform(-4.0, 4.0, m), 2),
               np.where(np.arange(m) % 2 == 0, math.pi, -math.pi)][t % 4]
        dst = np.concatenate((rng.uniform(-13.0, 13.0, n), [math.pi, -math.pi, 0.0, -0.0,
                                                              5 * math.pi, -9 * math.pi]))
        idx, dist = nearest_bearing(src, dst)
        e_idx, e_dist = ref.nearest_bearing(src, dst)
        assert idx.tolist() == e_idx.tolist()
        assert dist.tobytes() == e_dist.tobytes()
    for t in range(600):
        n = int(rng.integers(0, 300)) if t % 5 else int(rng.integers(0, 20000))
        r = rng.uniform(0.0, 30.0, n) * rng.choice([1.0, 1e-3, 1e3], n)
        r[rng.random(n) < 0.1] = np.inf
        r[rng.random(n) < 0.02] = np.nan
        r = r.astype(np.float32) if t % 2 else r
        alpha = float(rng.uniform(0.0, 1.0))
        assert fusion_range(r, alpha) == ref.fusion_range(r, alpha)
