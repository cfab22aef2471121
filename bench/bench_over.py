"""Benchmark of ``simulate --over``: smoke over a recording, frames per second on one core.

The recording: a simulated closed room (12 m x 10 m, ceiling at 3 m, a static robot) at the
VLP-16's 0.2 deg azimuth step, so that every one of the 1800 x 16 = 28,800 rays returns: a
28,800-point cloud a frame (XYZIRT + label), with /tf, /tf_static, /odom and a radar. The
smoke: a fog sphere of radius 1 m, sigma 1 1/m, 3 m ahead in ``odom`` (the bag's transforms
place it at every point's time), so about a tenth of the rays cross it. Two measurements:

- ``frame``: :func:`scanfusion_cli.sim.over.smoke_cloud` + :func:`~.over.rewrite_cloud` of one
  cloud message (decode, placing, the smoke model, the new message), best of 3 passes;
- ``over``: :func:`scanfusion_cli.sim.over.simulate_over` end to end into an MCAP (read, smoke,
  the four truth scans, serialisation, zstd, fsync), frames per second of wall time; the
  target's measure: >= 20 frames/s.

    python bench/bench_over.py [n_frames]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_sim import best_per_call, one_core

TARGET_FPS = 20.0

ROOM: dict[str, Any] = {
    "name": "bench_room", "duration_s": 3600.0, "ceiling": {"z": 3.0},
    "walls": [{"polyline": [[-4, -5], [8, -5], [8, 5], [-4, 5]], "closed": True}],
    "robot": {"static": {"x": 0, "y": 0, "yaw_deg": 0}},
    "sensors": {"lidar": {"xyz": [0, 0, 0.5]}, "radar": {"xyz": [0, 0, 0.3]}},
}
SMOKE: dict[str, Any] = {
    "frame": "odom",
    "smoke": [{"name": "fog", "sphere": {"center": [3.0, 0.5, 0.5], "radius": 1.0},
               "sigma": 1.0}],
}


def run(n_frames: int = 40) -> dict[str, float]:
    """Keys ``frame_fps``, ``over_fps`` (the target's), ``points`` per frame, ``smoky_share``
    (rays through smoke), ``target_fps``."""
    import numpy as np

    from scanfusion_cli.io import cloud_from_msg, open_bag
    from scanfusion_cli.poses import collect
    from scanfusion_cli.sim import smoke as smk
    from scanfusion_cli.sim.over import _Placer, rewrite_cloud, simulate_over, smoke_cloud
    from scanfusion_cli.sim.scenario import scenario_from_dict
    from scanfusion_cli.sim.simulate import simulate
    from scanfusion_cli.sim.smokefile import smoke_from_dict

    spec = smoke_from_dict(SMOKE, "bench")
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "room.mcap"
        simulate(scenario_from_dict(ROOM), bag, seed=0, frames=n_frames)
        with open_bag(bag) as b:
            tf = collect(b.messages(["/tf", "/tf_static", "/odom"]))
            msgs = [m.msg for m in b.messages(["/velodyne_points"])]
        placer = _Placer(spec, tf, bag)
        k = [0]

        def one() -> None:
            msg = msgs[k[0] % len(msgs)]
            k[0] += 1
            cloud = cloud_from_msg(msg)
            to_world, bins, _ = placer.place(cloud)
            field = smk.SmokeField.at(spec.volumes, 0.0)
            res = smoke_cloud(cloud, field, to_world, bins, spec, np.random.default_rng(k[0]))
            rewrite_cloud(msg, res)

        out["frame_fps"] = 1.0 / best_per_call(one, len(msgs))
        t0 = time.perf_counter()
        res = simulate_over(bag, spec, Path(tmp) / "over.mcap", seed=0)
        out["over_fps"] = res.frames / (time.perf_counter() - t0)
        out["points"] = res.points / res.frames
        out["smoky_share"] = res.smoky / res.points
        out["frames"] = float(res.frames)
    out["target_fps"] = TARGET_FPS
    return out


if __name__ == "__main__":
    one_core()
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    res = run(n)
    for key, val in res.items():
        print(f"{key:28s} {val:10.2f}")
    ok = res["over_fps"] >= TARGET_FPS
    print(f"target >= {TARGET_FPS:g} frames/s: {'met' if ok else 'NOT met'}")
