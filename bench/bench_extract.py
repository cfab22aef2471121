"""Benchmark of the extract stage: four virtual scans + RANSAC from one VLP-16 frame.

The frame: 16 rings (-15..15 deg, 2 deg apart) x 1800 azimuths (0.2 deg, 10 Hz) = 28,800
points, cast analytically in a 12 x 7 m room (floor 0.5 m below the sensor, ceiling 2.5 m above)
with a 1 x 1 x 0.5 m box and a smoke blob in front of one wall, 3 cm range noise, NaN for the
rays that meet nothing. Timings are per frame on one core; the RANSAC share (the cut and SLAM
line fits and the wall-beam test) is timed on the same points separately, the binning share is
the rest.

    python bench/bench_extract.py [n_frames]
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from scanfusion_cli.config import ExtractParams
from scanfusion_cli.extract import LineSet, extract_scans, fit_lines
from scanfusion_cli.extract.scans import MIN_CHORD_FACTOR, RUN_GAP_BEAMS, WALL_MARGIN_FACTOR
from scanfusion_cli.types import Cloud


def make_frame(seed: int = 0) -> Cloud:
    """One synthetic VLP-16 frame (see the module doc); the same seed gives the same frame."""
    rng = np.random.default_rng(seed)
    el = np.radians(np.arange(-15.0, 16.0, 2.0))  # 16 lasers, ring = index
    az = np.radians(np.arange(1800) * 0.2 - 180.0)
    e, a = np.meshgrid(el, az)  # (1800, 16): firing order, azimuth-major like the driver
    d = np.stack((np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)), axis=-1).reshape(-1, 3)
    ring = np.tile(np.arange(16, dtype=np.uint16), 1800)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.full(d.shape[0], np.inf)
        for axis, lo, hi in ((0, -5.0, 7.0), (1, -3.0, 4.0), (2, -0.5, 2.5)):
            for plane in (lo, hi):
                tp = plane / d[:, axis]
                t = np.where((tp > 0) & (tp < t), tp, t)
        # box [2, 3] x [-0.5, 0.5] x [-0.5, 0.0] (slab method)
        lo_b = np.array([2.0, -0.5, -0.5])
        hi_b = np.array([3.0, 0.5, 0.0])
        t1 = lo_b / d
        t2 = hi_b / d
        tn = np.nanmax(np.minimum(t1, t2), axis=1)
        tf = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tn <= tf) & (tn > 0)
        t = np.where(hit & (tn < t), tn, t)
    # smoke: a blob at bearing 90..120 deg, 2-2.5 m, intercepts 60 % of the rays through it
    brg = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    in_blob = (brg > 90) & (brg < 120) & (np.abs(d[:, 2]) < 0.3) & (rng.random(d.shape[0]) < 0.6)
    t = np.where(in_blob, rng.uniform(2.0, 2.5, d.shape[0]) / np.cos(np.arcsin(d[:, 2])), t)
    t = t + rng.normal(0.0, 0.03, t.shape)
    t[t > 100.0] = np.nan
    xyz = (d * t[:, None]).astype(np.float32)
    return Cloud(stamp_ns=1_000_000_000, frame_id="velodyne", xyz=xyz, ring=ring, width=1800,
                 height=16)


def _ms(f: Callable[[], object], n: int, cpu: list[float] | None = None) -> float:
    """Best-of-3 mean wall time (ms) of n calls of f; the best-of-3 mean CPU time of this
    process (ms) is appended to ``cpu`` if given (a cross-check on a shared machine)."""
    best = best_cpu = float("inf")
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
        best_cpu = min(best_cpu, (time.process_time() - c0) / n)
    if cpu is not None:
        cpu.append(best_cpu * 1e3)
    return best * 1e3


def run(n_frames: int = 50) -> dict[str, float]:
    """Time extract_scans on one 28,800-point frame, ``n_frames`` calls per measurement.

    Returns ms per frame: ``total_ms`` (all four scans + RANSAC), ``ransac_ms`` (the two line
    fits and the wall-beam test), ``binning_ms`` (the rest), ``total_cpu_ms`` (the total in CPU
    time of this process), plus ``points``, ``fps`` and the number of lines found.
    """
    cloud = make_frame()
    params = ExtractParams()
    scans = extract_scans(cloud, params)
    cut_pts = np.asarray(scans.cut.extra["points"])
    slam_pts = np.asarray(scans.slam.extra["points"])
    obst = scans.obstacles
    obst_pts = np.column_stack(
        (obst.ranges * np.cos(obst.angles), obst.ranges * np.sin(obst.angles))
    )[np.isfinite(obst.ranges)]
    n = params.scan_size_param
    inc = 2 * np.pi / n
    gap = (RUN_GAP_BEAMS + 1) * inc
    kw: dict[str, Any] = {
        "planar_points": params.planar_points,
        "max_iterations": params.maxIterations,
        "distance_threshold": params.distanceThreshold,
        "nr_points_factor": params.nr_points_factor,
        "seed": params.ransac_seed,
        "max_gap_angle": gap,
        "occlusion": True,
        "min_chord": MIN_CHORD_FACTOR * 2.0 * params.distanceThreshold,
    }

    def open_rays(scan: Any) -> np.ndarray:
        return -np.pi + inc * np.flatnonzero(~np.isfinite(scan.ranges))

    cut_open, slam_open = open_rays(scans.cut), open_rays(scans.slam)

    def ransac() -> None:
        fit_lines(cut_pts, **kw, open_bearings=cut_open)
        lines = fit_lines(slam_pts, **kw, open_bearings=slam_open)
        lines.near(obst_pts, params.distanceThreshold,
                   WALL_MARGIN_FACTOR * params.distanceThreshold)

    cut_lines, slam_lines = scans.cut.extra["lines"], scans.slam.extra["lines"]
    assert isinstance(cut_lines, LineSet) and isinstance(slam_lines, LineSet)
    cpu: list[float] = []
    total = _ms(lambda: extract_scans(cloud, params), n_frames, cpu)
    ransac_ms = _ms(ransac, n_frames)
    return {
        "points": float(len(cloud)),
        "total_ms": total,
        "total_cpu_ms": cpu[0],
        "ransac_ms": ransac_ms,
        "binning_ms": total - ransac_ms,
        "fps": 1e3 / total,
        "cut_lines": float(len(cut_lines)),
        "slam_lines": float(len(slam_lines)),
    }


def run_corridor(n_frames: int = 30, repeats: int = 3) -> dict[str, float]:
    """``extract_scans`` on ``n_frames`` simulated corridor frames (the whole-fuse benchmark's
    scenario from t = 10 s: 28,800-point clouds with realistic walls and clutter), one core:
    ms per frame (the mean over the frames, best of ``repeats`` passes)."""
    import tempfile
    import time
    from pathlib import Path

    from scanfusion_cli.io import cloud_from_msg, open_bag
    from scanfusion_cli.sim.simulate import simulate

    with tempfile.TemporaryDirectory(prefix="bench_extract_") as tmp:
        bag = Path(tmp) / "corridor.mcap"
        simulate("corridor", bag, frames=n_frames, seed=0, start_s=10.0, force=True)
        clouds = []
        with open_bag(bag) as b:
            lidar = b.find_topic("lidar", None)
            for m in b.messages([lidar.name]):
                c = cloud_from_msg(m.msg)
                clouds.append(Cloud(c.stamp_ns, c.frame_id, np.array(c.xyz),
                                    ring=None if c.ring is None else np.array(c.ring)))
    params = ExtractParams()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for c in clouds:
            extract_scans(c, params)
        best = min(best, (time.perf_counter() - t0) / len(clouds))
    return {"frames": float(len(clouds)), "ms": 1e3 * best}


if __name__ == "__main__":
    res = run(int(sys.argv[1]) if len(sys.argv) > 1 else 50)
    print(f"{'measure':<12} {'value':>10}")
    for key, val in res.items():
        print(f"{key:<12} {val:>10.3f}")
