"""/mpr_scan_fixed: the radar scan rotated into the LiDAR frame, on a constant angular grid.

The MPR publishes about 200 bearings a turn whose angle_min/angle_max change from scan to scan;
gmapping and the fusion need a constant grid. :func:`fix_radar`:

1. rotates every measured bearing by ``params.radar_offset_deg`` (degrees, counter-clockwise
   positive: bearing' = bearing + offset; the offset is the MPR_Version offset, LUH 0 / ORU 180,
   plus Rotation_calibration) and wraps it to [-pi, pi);
2. resamples by NEAREST bearing (circular, with wrap-around) onto ``params.radar_beams`` beams
   over [-pi, pi): angle_min = -pi, angle_increment = 2 pi / radar_beams. Where several measured
   beams fall on one fixed beam, the one nearest in bearing is taken (ties: the smaller bearing);
3. leaves +inf on every fixed beam the radar did not cover this scan: a fixed beam is covered
   when its sector overlaps a measured beam's sector, i.e. when the nearest measured bearing is
   at most (measured increment + fixed increment) / 2 away, exactly one measured increment when
   the two grids have the same spacing (the MPR's 200 beams on the default 200).

Ranges are copied, never interpolated, so an inf never blends into a finite range. A range
beyond ``params.radar_range_max`` (m: the radar's physical reach) is no return (+inf), whatever
the scan's own range_max says (a driver may publish inf there); the fixed scan's range_max is
the smaller of the two. The stamp, range_min and scan_time of the radar scan are kept;
time_increment is 0 (the resampled beams are no longer in firing order). frame_id is
``frame_id``: the frame the rotated bearings are in, the LiDAR's (the pipeline passes it), so
that a viewer that knows /tf_static does not turn the scan a second time; without it, the
radar's own. Intensities follow their ranges (0 where the radar has none or the beam is
uncovered).
"""

from __future__ import annotations

import math

import numpy as np

from scanfusion_cli.config import FusionParams
from scanfusion_cli.fusion.common import check_increment, clean_ranges, nearest_bearing
from scanfusion_cli.types import Scan, full_circle

_ANGLE_EPS = 1e-9


def _reach(scan_max: float, reach: float) -> float:
    """The fixed scan's range_max: the scan's own, or the radar's reach when that is nearer
    (or the scan's is not a number)."""
    m = float(scan_max)
    return m if math.isfinite(m) and m <= reach else float(reach)


def fix_radar(radar: Scan, params: FusionParams, frame_id: str | None = None) -> Scan:
    """The radar scan as /mpr_scan_fixed (see the module docstring).

    radar: any number of beams (0 allowed: the result is all +inf), angle_increment > 0
    (radians), ranges float32 metres with +inf = no return.
    Returns a Scan of ``params.radar_beams`` beams, angle_min = -pi, angle_increment =
    2 pi / radar_beams, ranges float32 metres (+inf = no return or not covered).
    Raises FusionError for a non-finite or non-positive angle_increment.
    """
    nf = int(params.radar_beams)
    amin, inc = full_circle(nf)
    fixed = amin + inc * np.arange(nf, dtype=np.float64)
    m = len(radar)
    ranges = np.full(nf, np.inf, dtype=np.float32)
    intens = np.zeros(nf, dtype=np.float32)
    if m > 0:
        meas_inc = max(check_increment(radar, "radar"), 0.0)  # a 1-beam scan may say 0
        bearings = radar.angles + math.radians(params.radar_offset_deg)
        idx, dist = nearest_bearing(bearings, fixed)
        covered = dist <= 0.5 * (meas_inc + inc) + _ANGLE_EPS
        src = clean_ranges(radar.ranges)
        src[src > params.radar_range_max] = np.inf  # beyond the radar's reach: no return
        src = src.astype(np.float32)
        ranges = np.where(covered, src[idx], np.float32(np.inf)).astype(np.float32)
        src_i = np.asarray(radar.intensities, dtype=np.float32).ravel()
        if src_i.shape == (m,):
            ok = covered & np.isfinite(ranges)
            intens = np.where(ok, src_i[idx], np.float32(0.0)).astype(np.float32)
    return Scan(
        stamp_ns=radar.stamp_ns,
        frame_id=radar.frame_id if frame_id is None else frame_id,
        angle_min=amin,
        angle_increment=inc,
        ranges=ranges,
        intensities=intens,
        range_min=radar.range_min,
        range_max=_reach(radar.range_max, params.radar_range_max),
        scan_time=radar.scan_time,
        time_increment=0.0,
    )
