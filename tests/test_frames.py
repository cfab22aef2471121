"""Frames of the output: /mpr_scan_fixed is in the frame its bearings were turned into (the
LiDAR's), and ``target_frame`` puts the LiDAR scans in a frame of the user's choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bagfactory import STAMP0, make_cloud, make_scan, write_bag

from scanfusion_cli.config import RADAR_FIXED_TOPIC
from scanfusion_cli.io import open_bag
from scanfusion_cli.pipeline import fuse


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
    assert res.radar_frame == "mpr" and res.lidar_frame == "velodyne"
    with open_bag(out) as bag:
        frames = {m.msg.header.frame_id for m in bag.messages([RADAR_FIXED_TOPIC])}
        n = sum(1 for _ in bag.messages([RADAR_FIXED_TOPIC]))
    assert n == 3 and frames == {"velodyne"}
