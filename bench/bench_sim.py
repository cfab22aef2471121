"""Benchmark of the simulator: VLP-16 frames per second on one core.

Three measurements per scenario (corridor: 32 walls, 6 boxes, no smoke; fog_static: 4 smoke
spheres; fog_room: a moving robot, a smoke box and a sphere), all at the VLP-16's 0.2 deg
azimuth step (1800 columns x 16 lasers = 28,800 rays a frame):

- ``cast``: the scene ray casting alone (:func:`scanfusion_cli.sim.geometry.cast_fan`);
- ``frame``: one whole LiDAR frame (casting, smoke, noise, intensity, the Cloud);
- ``simulate``: end to end through :func:`scanfusion_cli.sim.simulate` into an MCAP file
  (radar, /tf, /odom, serialisation and zstd included), frames per second of wall time.

numpy's element-wise operations run on one core; run with OMP_NUM_THREADS=1 (the ``__main__``
sets it, and pins the process to one CPU) to keep any BLAS call there too. The target is
>= 20 frames/s for ``frame``.

    python bench/bench_sim.py [n_frames]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

SCENARIOS = ("corridor", "fog_static", "fog_room")
TARGET_FPS = 20.0


def best_per_call(f: object, n: int, repeat: int = 3) -> float:
    """Best-of-``repeat`` seconds per call of f over n calls."""
    assert callable(f)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def run(n_frames: int = 20) -> dict[str, float]:
    """Frames/s per scenario: keys ``<scenario>_cast_fps``, ``_frame_fps``, ``_simulate_fps``,
    plus ``rays`` per frame, ``min_frame_fps`` and ``target_fps``."""
    import numpy as np

    from scanfusion_cli.sim.geometry import Scene, cast_fan
    from scanfusion_cli.sim.lidar import VLP16
    from scanfusion_cli.sim.scenario import find_scenario, load_scenario
    from scanfusion_cli.sim.simulate import frame_rng, simulate
    from scanfusion_cli.sim.smoke import SmokeField

    out: dict[str, float] = {}
    for name in SCENARIOS:
        sc = load_scenario(find_scenario(name))
        scene = Scene.from_scenario(sc)
        lidar = VLP16(sc.lidar, scene)
        t = 20.0 if sc.duration_s > 21 else 0.0
        field = SmokeField.at(sc.smoke, t)
        org, yaw = lidar._columns(sc.robot, t)
        head = yaw + lidar.col_yaw
        hd = np.column_stack((np.cos(head), np.sin(head)))
        out[f"{name}_cast_fps"] = 1.0 / best_per_call(
            lambda s=scene, o=org, h=hd, e=lidar.elevations: cast_fan(s, o, h, e), n_frames)
        k = [0]

        def one(sc=sc, lidar=lidar, field=field, t=t, k=k) -> None:
            k[0] += 1
            lidar.frame(sc.robot, field, t, 0, frame_rng(0, 1, k[0]))

        out[f"{name}_frame_fps"] = 1.0 / best_per_call(one, n_frames)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = simulate(sc, Path(tmp) / "b.mcap", seed=0, frames=n_frames, start_s=t)
            out[f"{name}_simulate_fps"] = res.frames / (time.perf_counter() - t0)
        out["rays"] = float(lidar.n)
    out["min_frame_fps"] = min(out[f"{n}_frame_fps"] for n in SCENARIOS)
    out["target_fps"] = TARGET_FPS
    return out


def one_core() -> None:
    """Run the rest of this process on one CPU with one BLAS thread (a one-core figure)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


if __name__ == "__main__":
    one_core()
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    res = run(n)
    for key, val in res.items():
        print(f"{key:28s} {val:10.1f}")
    ok = res["min_frame_fps"] >= TARGET_FPS
    print(f"target >= {TARGET_FPS:g} frames/s: {'met' if ok else 'NOT met'}")
