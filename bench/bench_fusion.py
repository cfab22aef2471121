"""Benchmark of the fusion stage: milliseconds per fusion of one 720-beam LiDAR scan.

``run()`` returns ``{"heuristic": ms, "model": ms, "gridbased": ms, "fix_radar": ms,
"gridbased_new_radar": ms}``: the median wall time (over ``repeats`` calls, after one warm-up)
of each strategy fusing a 720-beam scan with a fixed 200-beam radar scan, and of ``fix_radar``
itself, with the default parameters. The strategies' calls find what they derive from the radar
scan once (S*_Radar on the LiDAR's grid, the grid-based radar layer) in its cache, as a frame's
three scans and the next frame do in ``fuse``; ``gridbased_new_radar`` is the grid-based call
with a radar scan it has not seen (a copy with an empty cache), the layer built in the call:
a 5 Hz radar's scan serves two 10 Hz frames, six grid-based calls.
Scene ``"room"``: an 8 x 7 m room with a smoke blob and an absorbed sector (beams
up to 5.3 m); ``"hall"``: a 40 x 30 m hall (beams up to 25 m at its corners, inside the default
30 m grid_radius: the grid-based strategy, whose cost grows with the beams' length, has about
four times as many samples a beam to cast as in the room).

    python bench/bench_fusion.py            # prints both scenes
"""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from scanfusion_cli.config import FusionParams
from scanfusion_cli.fusion import STRATEGIES, fix_radar
from scanfusion_cli.types import Scan, full_circle

DEG = math.pi / 180.0
N_BEAMS = 720


def _box(theta: np.ndarray, hx: float, hy: float) -> np.ndarray:
    c, s = np.abs(np.cos(theta)), np.abs(np.sin(theta))
    with np.errstate(divide="ignore"):
        return np.minimum(hx / c, hy / s)


def scene(name: str = "room", seed: int = 0) -> tuple[Scan, Scan]:
    """(LiDAR scan of N_BEAMS beams, raw radar scan of 200 bearings) of the named scene."""
    hx, hy = {"room": (4.03, 3.47), "hall": (20.03, 15.02)}[name]
    rng = np.random.default_rng(seed)
    amin, inc = full_circle(N_BEAMS)
    th = amin + inc * np.arange(N_BEAMS)
    r = _box(th, hx, hy) + rng.normal(0.0, 0.03, N_BEAMS)
    line = np.ones(N_BEAMS)
    smoke = np.abs(th) < 10 * DEG
    r[smoke], line[smoke] = 1.5, 0.0
    absorbed = (th > 60 * DEG) & (th < 90 * DEG)
    r[absorbed], line[absorbed] = np.inf, 0.0
    lidar = Scan(0, "velodyne", amin, inc, r.astype(np.float32), line.astype(np.float32))
    ramin = -math.pi + 0.7 * DEG
    tb = ramin + 1.8 * DEG * np.arange(200)
    rr = _box(tb, hx, hy) + rng.normal(0.0, 0.05, 200)
    radar = Scan(0, "mpr", ramin, 1.8 * DEG, rr.astype(np.float32), np.zeros(200, np.float32))
    return lidar, radar


def _ms(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def run(scene_name: str = "room", repeats: int = 200) -> dict[str, float]:
    """Median milliseconds per call, per strategy and for fix_radar (see the module doc)."""
    params = FusionParams()
    lidar, radar = scene(scene_name)
    fixed = fix_radar(radar, params)
    out: dict[str, float] = {}
    for name, fuse in STRATEGIES.items():
        out[name] = _ms(functools.partial(fuse, lidar, fixed, params), repeats)
    out["fix_radar"] = _ms(lambda: fix_radar(radar, params), repeats)
    grid = STRATEGIES["gridbased"]
    out["gridbased_new_radar"] = _ms(
        lambda: grid(lidar, dataclasses.replace(fixed, extra={}), params), repeats)
    return out


if __name__ == "__main__":
    for name in ("room", "hall"):
        res = run(name)
        cells = ", ".join(f"{k} {v:.3f} ms" for k, v in res.items())
        print(f"{name} ({N_BEAMS} beams): {cells}")
