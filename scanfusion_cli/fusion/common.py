"""Pieces the three fusion strategies share.

- bearings on the circle: :func:`wrap_angle`, :func:`nearest_bearing`;
- nearest-bearing resampling of a scan onto another angular grid (S*_Radar):
  :func:`resample_to`, :func:`resample_nearest`;
- the fusion range R_F (:func:`fusion_range`);
- a LiDAR scan's ranges and intensities as the kernels take them, and the fused :class:`Scan`.

Conventions: ranges are metres, +inf = no return (never NaN); angles are radians, wrapped to
[-pi, pi). The per-beam rules, the nearest-bearing search and R_F are compiled (_kernels.pyx),
each the same floating-point operations as the numpy statement it replaced (R_F's mean is
numpy's pairwise sum), so the fused output is byte for byte that of the numpy code
(tests/fusion/test_reference.py).
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import numpy.typing as npt

from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.fusion import _kernels
from scanfusion_cli.types import F32, F64, Scan, full_circle

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

TWO_PI = 2.0 * math.pi

# Two bearings closer than this (radians) count as equal when testing coverage: guards the
# coverage test against the rounding of angle_min + i * angle_increment.
_ANGLE_EPS = 1e-9


class FusionError(ScanfusionError):
    """A scan handed to the fusion cannot be used (e.g. a non-positive angle increment)."""


def wrap_angle(a: npt.ArrayLike) -> F64:
    """Angles (radians, any shape) wrapped to [-pi, pi), as float64.

    ``np.mod`` can return exactly 2 pi for tiny negative arguments, which would give +pi: that
    value is folded to -pi so the result is always inside the half-open interval.
    """
    w = np.mod(np.asarray(a, dtype=np.float64) + math.pi, TWO_PI) - math.pi
    return np.where(w >= math.pi, w - TWO_PI, w)


def nearest_bearing(src: npt.ArrayLike, dst: npt.ArrayLike) -> tuple[I64, F64]:
    """For every bearing of ``dst`` the index of the nearest bearing of ``src``, on the circle.

    src: (m,) radians, any order, any range (wrapped internally), m >= 1.
    dst: (n,) radians.
    Returns (idx (n,) int64 into ``src``, dist (n,) float64 radians in [0, pi]): the circular
    distance to that nearest bearing. Wrap-around at +-pi is handled (a bearing just below +pi
    is next to one just above -pi). Ties go to the smaller wrapped bearing. O((m + n) log m).
    Finite bearings go through one kernel call (_kernels.nearest_bearing), the same
    operations as the numpy statement below, which takes the others (NaN, inf).
    """
    s = np.ascontiguousarray(src, dtype=np.float64).reshape(-1)
    d = np.ascontiguousarray(dst, dtype=np.float64).reshape(-1)
    if s.size == 0:
        raise FusionError("nearest_bearing: the source scan has no beams")
    if np.isfinite(s).all() and np.isfinite(d).all():  # the kernel: the same operations
        return _kernels.nearest_bearing(s, d, TWO_PI)
    s = wrap_angle(s)
    d = wrap_angle(d)
    m = s.size
    order = np.argsort(s, kind="stable")
    ss = s[order]
    j = np.searchsorted(ss, d)  # ss[j-1] <= d < ss[j] (indices taken modulo m: wrap-around)
    lo = (j - 1) % m
    hi = j % m
    dlo = np.abs(wrap_angle(d - ss[lo]))
    dhi = np.abs(wrap_angle(d - ss[hi]))
    take_hi = dhi < dlo
    idx = order[np.where(take_hi, hi, lo)].astype(np.int64)
    return idx, np.where(take_hi, dhi, dlo)


def clean_ranges(ranges: npt.ArrayLike) -> F64:
    """(n,) float64 copy of ``ranges`` with NaN (never expected, but harmless) mapped to +inf."""
    r = np.array(ranges, dtype=np.float64, copy=True).ravel()
    r[np.isnan(r)] = np.inf
    return r


def check_increment(scan: Scan, what: str) -> float:
    """The scan's angle_increment (radians), which must be finite and > 0 when it has > 1 beam."""
    inc = float(scan.angle_increment)
    if not math.isfinite(inc) or (inc <= 0.0 and len(scan) > 1):
        raise FusionError(
            f"{what} scan (frame '{scan.frame_id}', stamp {scan.stamp_ns} ns) has angle_increment "
            f"{inc!r}; it must be finite and > 0 (the reader normalises reversed scans)"
        )
    return inc


def resample_to(scan: Scan, angles: npt.ArrayLike, increment: float) -> tuple[F64, I64]:
    """The scan's ranges at the bearings ``angles`` by nearest bearing, with wrap-around.

    angles: (n,) radians of the target grid; increment: its spacing (radians), used only for the
    coverage test. A target bearing is covered when its sector (width ``increment``) overlaps a
    source beam's sector (width ``scan.angle_increment``), i.e. when the nearest source bearing
    is at most (scan.angle_increment + increment) / 2 away (one source increment when the two
    grids have the same spacing); uncovered target beams are +inf. Values are copied, never
    interpolated, so an inf is never blended with a finite range.
    Returns (ranges (n,) float64 metres, idx (n,) int64 source index, -1 where uncovered).
    """
    a = np.asarray(angles, dtype=np.float64).ravel()
    n = a.size
    if len(scan) == 0 or n == 0:
        return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
    src_inc = check_increment(scan, "source")
    idx, dist = nearest_bearing(scan.angles, a)
    reach = 0.5 * (max(src_inc, 0.0) + abs(float(increment))) + _ANGLE_EPS
    covered = dist <= reach
    out = clean_ranges(scan.ranges)[idx]
    out[~covered] = np.inf
    idx[~covered] = -1
    return out, idx


def resample_nearest(scan: Scan, n: int) -> F64:
    """S*_Radar: ``scan`` (normally /mpr_scan_fixed) on the n-beam grid over [-pi, pi).

    The target grid is :func:`full_circle` (n): beam i at -pi + i 2 pi / n. Nearest bearing with
    wrap-around, no interpolation (see :func:`resample_to`). Returns (n,) float64 metres, +inf
    where the scan has no return or does not cover the bearing.
    """
    if n < 1:
        raise FusionError(f"resample_nearest: n must be >= 1, got {n}")
    amin, inc = full_circle(n)
    return resample_to(scan, amin + inc * np.arange(n, dtype=np.float64), inc)[0]


def fusion_range(radar_ranges: npt.ArrayLike, alpha: float) -> float:
    """R_F = mean + alpha (max - mean) of the radar's finite ranges (metres).

    radar_ranges: (m,) metres, +inf = no return. alpha in [0, 1] (the document's beta).
    A radar scan without any finite range gives R_F = 0: every LiDAR return is then "outside
    the fusion range" and only the LiDAR contributes. Computed in one kernel call; the mean is
    ``np.mean``'s to the last bit (the same pairwise summation).
    """
    r = np.ascontiguousarray(radar_ranges, dtype=np.float64).reshape(-1)
    return float(_kernels.fusion_range(r, float(alpha)))


def lidar_arrays(lidar: Scan) -> tuple[F64, F32]:
    """(ranges (n,) float64 m, intensities float32) of a LiDAR scan, contiguous, as the fusion
    kernels take them (NaN is no return; intensities > 0.5 mark a line; intensities of another
    length carry no line evidence)."""
    return (np.ascontiguousarray(lidar.ranges, dtype=np.float64).reshape(-1),
            np.ascontiguousarray(lidar.intensities, dtype=np.float32).reshape(-1))


def scan_key(scan: Scan) -> tuple[object, ...]:
    """What a value computed from ``scan``'s beams depends on: its angular grid (size,
    angle_min, angle_increment) and a digest of its ranges (bytes and dtype).

    The key of every cache kept in a scan's ``extra``: a copy of a scan (``dataclasses.replace``,
    e.g. the radar re-expressed at each frame's pose with a moving target_frame) shares the
    original's ``extra`` dict, so a cache keyed by anything less would hand one frame's values
    to another (issue 24.1)."""
    r = np.ascontiguousarray(scan.ranges)
    digest = hashlib.blake2b(r.tobytes(), digest_size=16).digest()
    return (len(scan), float(scan.angle_min), float(scan.angle_increment), r.dtype.str, digest)


def radar_on_lidar_grid(lidar: Scan, radar_fixed: Scan, key: tuple[object, ...] | None = None
                        ) -> F64:
    """S*_Radar on the LiDAR scan's own bearings: (n,) float64 metres, +inf = no return.

    Cached in ``radar_fixed.extra``, keyed by the LiDAR grid and the radar scan itself
    (:func:`scan_key`; ``key``, when given, is that key, computed once by the caller): a
    frame's three scans and the frames a slow radar's scan serves share it (read-only)."""
    inc = check_increment(lidar, "LiDAR")
    tag = (len(lidar), float(lidar.angle_min), inc,
           scan_key(radar_fixed) if key is None else key)
    hit = radar_fixed.extra.get("_on_lidar_grid")
    if isinstance(hit, tuple) and hit[0] == tag:
        return np.asarray(hit[1], dtype=np.float64)
    out = resample_to(radar_fixed, lidar.angles, inc)[0]
    out.flags.writeable = False
    radar_fixed.extra["_on_lidar_grid"] = (tag, out)
    return out


def fused_scan(
    lidar: Scan, radar_fixed: Scan, ranges: npt.ArrayLike, codes: npt.ArrayLike, r_f: float
) -> Scan:
    """The fused Scan on the LiDAR's grid: its stamp, frame_id, angle_min and increment.

    ranges: (n,) metres (+inf no return); codes: (n,) source codes (:class:`Source`), written
    into ``intensities`` as float32. range_min/range_max span both sensors, so consumers that
    drop values outside [range_min, range_max] keep the radar's ranges. ``extra["R_F"]`` holds
    the fusion range (metres) of this cycle.
    """
    r = np.array(ranges, dtype=np.float32).reshape(-1)  # a copy
    nan = np.isnan(r)
    if nan.any():  # unreachable by construction; the contract forbids NaN
        r[nan] = np.inf
    return Scan(
        stamp_ns=lidar.stamp_ns,
        frame_id=lidar.frame_id,
        angle_min=lidar.angle_min,
        angle_increment=lidar.angle_increment,
        ranges=r,
        intensities=np.array(codes, dtype=np.float32).reshape(-1),
        range_min=float(min(lidar.range_min, radar_fixed.range_min)),
        range_max=float(max(lidar.range_max, radar_fixed.range_max)),
        scan_time=lidar.scan_time,
        time_increment=lidar.time_increment,
        extra={"R_F": float(r_f)},
    )
