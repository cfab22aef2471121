"""The four virtual 2D scans of velodyne_to_laserscan, from one LiDAR cloud.

:func:`extract_scans` returns the cut (one ring), the SLAM scan (per azimuth bin the furthest
point between the room heights), the obstacle scan (the nearest point between the object heights,
within ``max_point_range``) and the obstacle scan without the beams on walls. Every scan has
``scan_size_param`` beams over [-pi, pi) (``full_circle``), or pointcloud_to_laserscan's window
(below); ranges are float32 horizontal
distances ``sqrt(x^2 + y^2)``, +inf where a bin has no point; intensities are 1.0 on a RANSAC
line, else 0.0. Choices, and why:

Points. Non-finite points (an organised cloud's no-returns), points at the sensor (horizontal
range 0) and points with a horizontal range below ``min_point_range`` are dropped from every
scan. The cut and SLAM scans take points up to :data:`LIDAR_RANGE_MAX` (100 m, the farthest a
VLP-16 reports, their ``range_max``: a LaserScan must not carry ranges above its range_max), the
obstacle scans up to ``max_point_range``, which may be more. Ranges are float32 of the float64
``sqrt(x^2 + y^2)``.

Bins. Beam i points at ``-pi + i * inc`` (``inc = 2 pi / n``) and collects the azimuths
``atan2(y, x)`` within half an increment of it: ``[-pi + (i - 1/2) inc, -pi + (i + 1/2) inc)``.
Centred bins keep the scan unbiased (bins starting at the beam angle, as pointcloud_to_laserscan
has them, turn every scan by half a bin: 0.25 deg at 720 beams, 4 cm at 10 m). Wrap-around:
bin 0 holds [-pi, -pi + inc/2) and [pi - inc/2, pi], so both -pi and +pi; no azimuth can index
past the end (pointcloud_to_laserscan issue #14). The rule is evaluated in double precision:
bin = floor(atan2(y, x) n / (2 pi) + n / 2 + 1/2), n taken back to 0 (a real VLP-16's azimuths
lie on a 0.01 deg grid, so many points sit a hair from an edge; float32 misplaced them).

pointcloud_to_laserscan's window (``angle_increment > 0``, :func:`scan_grid`): beam i holds
the azimuths [angle_min + i inc, angle_min + (i + 1) inc), in float32 as that node's LaserScan
fields are, ceil((angle_max - angle_min) / inc) beams, points outside [angle_min, angle_max]
left out of every scan and an azimuth of exactly angle_max in the last beam. The scans report
each beam at its bin's centre (angle_min + inc / 2 for beam 0), pointcloud_to_laserscan at its
bin's start: the same points go into beam i of both, reported half a bin apart.

Per-bin selection: the SLAM scan keeps the furthest point of a bin, the obstacle scan and the
cut the nearest; of equal ranges the later point of the cloud.

Cut ring. ``cut_ring >= 0`` takes that ring; -1 the ring whose median elevation
``atan2(z, r)`` is nearest 0, where rings within :data:`RING_TIE_DEG` of the nearest count as
tied and the highest of them is taken (a VLP-16's -1 and +1 deg lasers: +1 deg, which meets the
floor nowhere while -1 deg meets it 29 m away from a sensor 0.5 m above it; the choice must not
flip from frame to frame on noise). Clouds without a ring field get rings from
:func:`infer_rings` (elevation modes). In each bin the nearest point of the ring is kept (at the
default size a ring has one point per bin; nearest is the safe choice when it has more).
A cloud may have no laser ring near horizontal: a non-repetitive scanner (Livox), rings closer
than :func:`infer_rings` resolves without a ring field, or a cloud the driver transformed into a
tilted frame. The ring found nearest 0 deg then spreads over more than
:data:`RING_MAX_SPREAD_DEG` of elevation, and with ``cut_ring = -1`` the cut takes the points
within :data:`CUT_BAND_DEG` of horizontal instead (with a :class:`CutBandWarning`): a truly
horizontal cut, where the ring's points would be every elevation at once (nearest per bin: the
floor and ceiling, metres off the walls).

Lines. RANSAC (:func:`scanfusion_cli.extract.ransac.fit_lines`) runs on the actual (x, y) of
each finite beam's point, not on ``range`` at the beam's angle (that would move points by up to
half a bin: 4 cm at 10 m, the size of the inlier threshold), separately on the cut and on the
SLAM scan, with the scan's empty beams as open rays. Lines are runs of inliers (see the ransac
module): with bearing gaps of at most :data:`RUN_GAP_BEAMS` bins (smoke that happens to be
collinear with a far wall does not count as wall), or longer where every beam of the gap shows
something in front of the line (an occluded wall stays one line); never across a beam that sees
behind the line, and a short gap holds at most one beam the line does not explain. A run must
also span :data:`MIN_CHORD_FACTOR` x 2 x ``distanceThreshold`` across the line of sight at its
nearest point (smoke near the sensor, seen edge-on, makes no lines).
(The measurements behind these rules and defaults: docs/algorithms.md.)
The obstacle scan does not get lines of its own: its intensities mark *wall beams*, whose point
lies within ``distanceThreshold`` of one of the SLAM scan's lines and within that line's segment
extended by :data:`WALL_MARGIN_FACTOR` x ``distanceThreshold`` at both ends. The SLAM scan holds
the walls (the furthest structure of each column); lines of the obstacle scan's own would also
mark the faces of large obstacles, which must stay in ``obstacles_without_walls``.
``obstacles_without_walls`` is the obstacle scan with the wall beams set to +inf (intensity 0).
``Scan.extra["lines"]`` holds the :class:`LineSet` (for the obstacle scans the SLAM scan's, with
``extra["wall_beams"]`` the (n,) bool mask); ``extra["points"]`` (m, 2) float64 the points the
LineSet's labels refer to and ``extra["beams"]`` (m,) the beam index of each.

A SLAM scan that comes out empty from a cloud with valid points raises :class:`EmptyScanWarning`
(the pointcloud_to_laserscan pitfall of height limits that do not fit the sensor's mounting).
"""

from __future__ import annotations

import math
import threading
import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from scanfusion_cli.config import ConfigError, ExtractParams
from scanfusion_cli.extract import _binning
from scanfusion_cli.extract.ransac import LineSet, fit_lines
from scanfusion_cli.types import F32, F64, Cloud, Scan, full_circle

IDX = npt.NDArray[np.intp]

LIDAR_RANGE_MAX = 100.0
"""m: the farthest range a VLP-16 reports; ``range_max`` of the cut and SLAM scans."""

RUN_GAP_BEAMS = 4
"""Largest gap, in bins, between consecutive points of one line (3 empty or off-line bins),
unless every bin of the gap shows an occluder (the ransac module, "Occlusion").
Why 4: docs/algorithms.md."""

MIN_CHORD_FACTOR = 2.0
"""A line's run must subtend, at its nearest point, a chord of at least this many thicknesses of
its inlier band (2 x distanceThreshold each; the ransac module, "Chords"): 20 cm at 5 cm; a
run needs 47 beams at 0.5 m, 24 at 1 m and planar_points = 10 from 2.6 m on (at 720 beams). At
one thickness a line's direction is not determined by its points (any direction within +-45 deg
fits them), at two to +-27 deg. Why 2: docs/algorithms.md."""

WALL_MARGIN_FACTOR = 2.0
"""A wall beam may lie this many ``distanceThreshold`` beyond the end of a SLAM line's segment."""

RING_TIE_DEG = 0.5
"""deg: rings whose median elevations are this close to the nearest-horizontal one tie."""

RING_MEAN_SLACK_DEG = 1.0
"""deg: a ring's mean elevation may differ this much from its median (outliers) and it is still
considered for the cut (:func:`_nearest_horizontal_ring`)."""

RING_BIN_DEG = 0.25
"""deg: histogram bin of the elevation modes that make up rings (:func:`infer_rings`)."""

RING_MODE_FLOOR = 0.01
"""Elevation histogram bins with fewer points than this fraction of the fullest bin separate
rings (:func:`infer_rings`): jittered elevations between two lasers do not join them."""

RING_MINOR_FRAC = 0.25
"""An elevation mode with fewer points than this fraction of the median mode is minor
(:func:`infer_rings`)."""

RING_MAX_SPREAD_DEG = 1.5
"""deg: the central 90 % of a laser ring's elevations (5th to 95th percentile) span less than
this: a VLP-16 smears a laser by up to 0.7 deg, and only near the sensor (its lasers sit a few mm
off the optical centre). A ring nearest horizontal that spans more is no laser ring (see "Cut
ring" in the module doc)."""

CUT_BAND_DEG = 0.5
"""deg: without a laser ring near horizontal, the 2D cut takes the points whose elevation is
within this of 0 (+-8.7 cm at 10 m; a VLP-16's +-1 deg lasers lie outside it)."""

RING_MERGE_SPACING = 0.35
"""A minor elevation mode at most this fraction of the median ring spacing from a major one
belongs to it (:func:`infer_rings`): a laser's smear is 0.25-0.5 deg from it on a VLP-16, the
gap to the next laser (2 deg spacing) about 1.5 deg."""


class ScanWarning(UserWarning):
    """Something about a cloud's virtual scans a user should know (`fuse` counts them)."""


class EmptyScanWarning(ScanWarning):
    """A virtual scan came out without a single return from a cloud that has points."""


class InvalidPointsWarning(ScanWarning):
    """Points with an infinite coordinate (beyond float32 in the message) were left out."""


class PlaneInBandWarning(ScanWarning):
    """The floor or the ceiling plane lies inside a height band: that scan sees the plane."""


#: A horizontal plane (floor, ceiling) in a cloud: a sharp peak of the points' heights, at
#: least PLANE_MIN_SHARE of the points within +-PLANE_HALF_M of it and PLANE_PEAK_RATIO times
#: as many as in the slabs of that width 10-30 cm above and below it (a wall puts points at
#: every height: no sharp peak; a floor puts a whole laser's ring at one height).
PLANE_MIN_SHARE = 0.03
PLANE_HALF_M = 0.03
PLANE_PEAK_RATIO = 2.5
PLANE_BIN_M = 0.1  # the margin a fix keeps from the plane
#: m: a plane's points spread over at least this much horizontal distance (10th to 90th
#: percentile): several lasers hit a floor at several distances; one laser's ring on a
#: cylinder (all at one distance) is no plane
PLANE_MIN_SPREAD_M = 0.3
#: m: only points within this height of the LiDAR are searched for a floor or ceiling (a robot's
#: floor and ceiling lie within metres of it; a point at 1e30 m would otherwise make a histogram
#: of 1e31 bins, or overflow its int64 index)
PLANE_MAX_HEIGHT_M = 100.0


#: bins of 2 cm: the slabs a plane's peak is compared with (10-30 cm away, both sides)
PLANE_NEAR_BINS = np.arange(5, 16, 3, dtype=np.int64)


PLANE_RADIUS_SLACK = 1e-6
"""The radii the plane search bounds its spread with may differ from the exact ones (numpy's
hypot) by this fraction (float32 sqrt against hypotf: 1.5 float32 ulps, 1.8e-7); a bound within
it of PLANE_MIN_SPREAD_M is decided by the exact radii."""


def plane_heights(z: npt.ArrayLike, origin_z: float = 0.0,
                  r: npt.ArrayLike | None = None) -> dict[str, float]:
    """m: {"floor": z, "ceiling": z}: the lowest plane below ``origin_z`` (the LiDAR's height)
    and the highest above it among the points' heights ``z`` (see PLANE_*), with ``r`` (their
    horizontal distances) the planes spread over PLANE_MIN_SPREAD_M; the planes not found are
    left out."""
    zz = np.ascontiguousarray(z, dtype=np.float64).reshape(-1)
    if r is None:
        return _planes(zz, origin_z, None, None)
    rr = np.ascontiguousarray(r, dtype=np.float64).reshape(-1)
    return _planes(zz, origin_z, rr, lambda idx: rr[idx])


def _planes(z: F32 | F64, origin_z: float, r: F32 | F64 | None,
            radius: Callable[[npt.NDArray[np.int64]], F64] | None,
            buffers: _binning.PassBuffers | None = None) -> dict[str, float]:
    """:func:`plane_heights` of the heights ``z`` (contiguous), ``r`` their horizontal distances
    (m, the dtype of z, within PLANE_RADIUS_SLACK of the exact ones) and ``radius(idx)`` the
    exact ones (float64) of the points idx (None, None: no spread rule). The kernel finds the
    histogram's peaks (exact integer counts) and, for the peaks that can be the answer (the
    lowest below, the highest above), bounds of the spread and the median; the exact radii's
    percentiles decide only a bound too near PLANE_MIN_SPREAD_M. buffers: the kernels' scratch
    (None: new arrays)."""
    half, top = PLANE_HALF_M, PLANE_MAX_HEIGHT_M
    _, below, above = _binning.plane_peaks(z, origin_z, top, half, PLANE_MIN_SHARE,
                                           PLANE_PEAK_RATIO, PLANE_BIN_M, PLANE_NEAR_BINS,
                                           buffers)
    out: dict[str, float] = {}
    for name, heights in (("floor", below.tolist()), ("ceiling", above.tolist()[::-1])):
        for h in heights:
            n_on, d_lo, d_hi, n_sel, med = _binning.plane_candidate(
                z, z if r is None else r, r is not None, h, half, half * 1.5, origin_z, top,
                0.1, 0.9, PLANE_RADIUS_SLACK, buffers)
            if r is not None and not _spreads(z, h, origin_z, n_on, d_lo, d_hi, radius):
                continue
            out[name] = med if n_sel else h
            break
    return out


def _spreads(z: F32 | F64, h: float, origin_z: float, n_on: int, d_lo: float, d_hi: float,
             radius: Callable[[npt.NDArray[np.int64]], F64] | None) -> bool:
    """The plane at h spreads over PLANE_MIN_SPREAD_M (10th to 90th percentile of its points'
    horizontal distances), from the kernel's bounds (d_lo, d_hi) of that spread, or where they
    do not decide it, from the exact radii."""
    if n_on == 0:
        return False
    if d_lo >= PLANE_MIN_SPREAD_M or d_hi < PLANE_MIN_SPREAD_M or radius is None:
        return d_lo >= PLANE_MIN_SPREAD_M
    on = _binning.plane_members(z, h, PLANE_HALF_M, origin_z, PLANE_MAX_HEIGHT_M)
    lo_r, hi_r = np.percentile(radius(on), [10, 90])
    return bool(hi_r - lo_r >= PLANE_MIN_SPREAD_M)


def _plane_warning(z: npt.ArrayLike, params: ExtractParams, origin_z: float,
                   frame: str, r: npt.ArrayLike | None = None) -> PlaneInBandWarning | None:
    """One line when the floor or the ceiling plane lies in the SLAM or the obstacle band:
    the plane, its height, the bands and the parameters to change."""
    return _plane_message(plane_heights(z, origin_z, r), params, frame)


def _plane_message(planes: dict[str, float], params: ExtractParams,
                   frame: str) -> PlaneInBandWarning | None:
    """The warning of :func:`_plane_warning` for the planes found (None: none in a band)."""
    bands = (("SLAM scan's", "room_height", params.room_height_min, params.room_height_max),
             ("obstacle scans'", "object_height", params.object_height_min,
              params.object_height_max))
    found = []
    for plane, h in planes.items():
        hit = [(scan, name, lo, hi) for scan, name, lo, hi in bands if lo <= h <= hi]
        if not hit:
            continue
        where = " and ".join(f"the {scan} band [{lo:g}, {hi:g}] m" for scan, _, lo, hi in hit)
        names = " and ".join(f"{name}_{'min' if plane == 'floor' else 'max'}"
                             for _, name, _, _ in hit)
        fix = (f"above {h + PLANE_BIN_M:.2f} m" if plane == "floor"
               else f"below {h - PLANE_BIN_M:.2f} m")
        found.append(f"the {plane} plane at z = {h:.2f} m lies in {where}: set {names} {fix}")
    if not found:
        return None
    return PlaneInBandWarning(
        f"{'; '.join(found)} (heights are z in {frame}, as in pointcloud_to_laserscan)")


class CutBandWarning(ScanWarning):
    """The cloud has no laser ring near horizontal: the 2D cut is a band of elevations."""


class Grid(NamedTuple):
    """The beams of the virtual scans: ``n`` beams, beam i at ``angle_min + i * increment``
    (its bin's centre, radians). ``window`` is pointcloud_to_laserscan's (lo, hi) when its
    parameters are given (beam i then holds the azimuths [lo + i inc, lo + (i + 1) inc), as
    float32 values like that node's LaserScan fields), else None: the full circle, bins centred
    on the beams, wrapping at +-pi."""

    n: int
    angle_min: float
    increment: float
    window: tuple[float, float] | None


def scan_grid(params: ExtractParams) -> Grid:
    """The virtual scans' beams for ``params`` (see :class:`Grid` and the module doc, "Bins")."""
    inc_p = float(params.angle_increment)
    if inc_p <= 0.0:
        n = int(params.scan_size_param)
        if n < 1:
            raise ConfigError(f"scan_size_param must be at least 1, got {n}")
        return Grid(n, *full_circle(n), None)
    lo, hi, inc = (np.float32(params.angle_min), np.float32(params.angle_max),
                   np.float32(inc_p))
    if not hi > lo:
        raise ConfigError(f"angle_max ({params.angle_max:g}) must be above angle_min "
                          f"({params.angle_min:g})")
    n = int(np.ceil(np.float32(hi - lo) / inc))  # as pointcloud_to_laserscan, in float32
    if not 1 <= n <= MAX_BEAMS:
        raise ConfigError(f"(angle_max - angle_min) / angle_increment gives {n} beams; "
                          f"at most {MAX_BEAMS} (a coarser angle_increment)")
    lo64, hi64, inc64 = float(lo), float(hi), float(inc)
    return Grid(n, lo64 + 0.5 * inc64, inc64, (lo64, hi64))


MAX_BEAMS = 100_000
"""The most beams a virtual scan may have (as scan_size_param's range)."""


class VirtualScans(NamedTuple):
    """The four LiDAR scans of one cloud (topics in DESIGN.md, "Output contract")."""

    cut: Scan
    slam: Scan
    obstacles: Scan
    obstacles_without_walls: Scan


def azimuth_bins(x: npt.ArrayLike, y: npt.ArrayLike, n: int) -> IDX:
    """(N,) bin index in [0, n) of the azimuth ``atan2(y, x)`` of every point (see module doc).

    Bin i is centred on ``-pi + i * 2 pi / n``; +pi and -pi both belong to bin 0. x, y: (N,)
    metres, finite, not both 0; taken as float32 (the clouds' precision), the rule evaluated in
    double precision.
    """
    xs = np.ascontiguousarray(x, dtype=np.float32).reshape(-1)
    ys = np.ascontiguousarray(y, dtype=np.float32).reshape(-1)
    return _binning.azimuth_bins(xs, ys, int(n)).astype(np.intp)


def infer_rings(elevation: npt.ArrayLike, bin_deg: float = RING_BIN_DEG) -> npt.NDArray[np.int32]:
    """(N,) ring number of each point from its elevation angle (radians), -1 where not finite.

    Each laser of a multi-beam LiDAR keeps one elevation, so the elevations pile up in modes
    (a VLP-16: 16 modes 2 deg apart). The elevations are histogrammed in ``bin_deg`` bins; runs
    of bins holding at least :data:`RING_MODE_FLOOR` of the fullest bin are modes. A real VLP-16
    smears a laser's elevation by up to 0.7 deg near the sensor (each laser sits a few mm off the
    optical centre), and the smear can come out as a small mode of its own beside the laser's: a
    mode with less than :data:`RING_MINOR_FRAC` of the median mode's points, within
    :data:`RING_MERGE_SPACING` of the median mode spacing of a larger mode, joins that mode.
    The modes are the rings, numbered from the lowest elevation up (as the ROS Velodyne driver
    numbers them); points in the sparse bins between go to the nearest ring. The numbers are
    ranks among the rings that returned points: if the lowest lasers see nothing, the numbers
    shift (``cut_ring = -1`` does not care). Works for any number of rings; 0 or 1 points are
    fine.
    """
    el = np.asarray(elevation, dtype=np.float64).reshape(-1)
    out = np.full(el.shape[0], -1, dtype=np.int32)
    ok = np.flatnonzero(np.isfinite(el))
    if ok.size == 0:
        return out
    k = np.floor(np.degrees(el[ok]) / bin_deg).astype(np.int64)
    k -= k.min()
    counts = np.bincount(k)
    occupied = counts >= max(1.0, RING_MODE_FLOOR * float(counts.max()))
    occ = np.flatnonzero(occupied)  # never empty: the fullest bin
    first = occupied & ~np.r_[False, occupied[:-1]]
    mode_of_occ = (np.cumsum(first) - 1)[occ]
    n_modes = int(mode_of_occ[-1]) + 1
    # merge minor modes into an adjacent major one (the smear of a laser, see above)
    mass = np.bincount(mode_of_occ, weights=counts[occ], minlength=n_modes)
    lo_bin = occ[np.r_[0, np.flatnonzero(np.diff(mode_of_occ)) + 1]]
    hi_bin = occ[np.r_[np.flatnonzero(np.diff(mode_of_occ)), occ.size - 1]]
    major = mass >= RING_MINOR_FRAC * np.median(mass)
    ring_of_mode = np.arange(n_modes)
    if np.count_nonzero(major) >= 2:
        centre = np.bincount(mode_of_occ, weights=counts[occ] * occ, minlength=n_modes) / mass
        reach = RING_MERGE_SPACING * float(np.median(np.diff(centre[major])))
        big = np.flatnonzero(major)
        for m in np.flatnonzero(~major):
            gaps = np.where(big > m, lo_bin[big] - hi_bin[m], lo_bin[m] - hi_bin[big])
            j = int(np.argmin(gaps))
            if gaps[j] <= reach:
                ring_of_mode[m] = big[j]
    ring_of_mode = np.unique(ring_of_mode, return_inverse=True)[1]  # renumber 0..R-1
    ring_of_occ = ring_of_mode[mode_of_occ]
    # every bin takes the ring of the nearest occupied bin
    bins = np.arange(counts.size)
    pos = np.searchsorted(occ, bins)
    below = np.clip(pos - 1, 0, occ.size - 1)
    above = np.clip(pos, 0, occ.size - 1)
    nearest = np.where(np.abs(occ[above] - bins) <= np.abs(bins - occ[below]), above, below)
    out[ok] = ring_of_occ[nearest][k].astype(np.int32)
    return out


def _deg(t: float) -> float:
    """The elevation in degrees of a point whose z / r is ``t``."""
    return math.degrees(math.atan(t))


def _median_deg(lower: float, upper: float) -> float:
    """The median elevation (deg) from the two middle tangents (equal for an odd count): arctan
    is monotonic, so the median of the tangents gives the median of the elevations."""
    return _deg(lower) if lower == upper else 0.5 * (_deg(lower) + _deg(upper))


class _Kept(NamedTuple):
    """The kept points of a cloud (the kernel's scan_pass): K points."""

    point: npt.NDArray[np.int64]  # (K,) input index
    bins: npt.NDArray[np.int32]  # (K,) azimuth bin
    r: F32  # (K,) m
    t: F64  # (K,) z / r
    ring: npt.NDArray[np.int32]  # (K,) ring (-1: none)
    cut_ok: npt.NDArray[np.uint8]  # (K,) 1: within the cut's range
    ring_count: npt.NDArray[np.int64]  # (R,) cut_ok points per ring value
    ring_tsum: F64  # (R,) their sum of t
    #: (R,) int32 head and (K,) int32 next of each ring's list of cut_ok points (the ring
    #: field's; None for inferred rings)
    ring_lists: tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]] | None = None


_Pick = tuple[npt.NDArray[np.int64], F32]  # (n,) input index (-1 none), (n,) range (inf)


def _nearest_horizontal_ring(kept: _Kept, n: int) -> tuple[int, tuple[float, float], _Pick]:
    """The ring (>= 0) whose median elevation is nearest 0 deg; of rings within RING_TIE_DEG
    of that, the highest (see the module doc); the 5th and 95th percentiles of its elevations
    (deg), and its cut pick.

    Medians are exact but computed only for candidates picked by the per-ring mean (the
    elevation of the mean tangent), those within RING_TIE_DEG + RING_MEAN_SLACK_DEG of the mean
    nearest 0 (their order statistics, and picks if the pass did not keep them, in one pass).
    """
    cnt = kept.ring_count
    present = np.flatnonzero(cnt)
    mean = np.degrees(np.arctan(kept.ring_tsum[present] / cnt[present]))
    mag = np.abs(mean)
    cand = present[mag <= mag.min() + RING_TIE_DEG + RING_MEAN_SLACK_DEG].astype(np.int32)
    if kept.ring_lists is not None:  # only the candidates' points
        stats, picks, ranges = _binning.ring_picks_linked(*kept.ring_lists, kept.bins, kept.r,
                                                          kept.point, kept.t, cand, cnt[cand], n)
    else:
        stats, any_picks, any_ranges = _binning.ring_picks(
            kept.bins, kept.r, kept.point, kept.ring, kept.cut_ok, kept.t, cand, cnt[cand], n,
            True)
        assert any_picks is not None and any_ranges is not None
        picks, ranges = any_picks, any_ranges
    med = np.array([_median_deg(lo, hi) for lo, hi in stats[:, :2].tolist()])
    mag = np.abs(med)
    tied = np.flatnonzero(mag <= mag.min() + RING_TIE_DEG)
    best = int(tied[np.argmax(med[tied])])
    ring = int(cand[best])
    spread = (_deg(float(stats[best, 2])), _deg(float(stats[best, 3])))
    return ring, spread, (picks[best], ranges[best])


class _Beams(NamedTuple):
    ranges: F32  # (n,) m, +inf for none
    pick: IDX  # (n,) input index of each beam's point, -1 none
    beams: IDX  # (m,) beams with a point
    xy: F64  # (m, 2) their points
    open: F64  # (n - m,) rad: the bearings of the beams without a point (open rays)


def _beams(pick: npt.NDArray[np.int64], ranges: F32, xyz: F32, grid: Grid) -> _Beams:
    beams, xy, open_rays = _binning.beam_points(pick, xyz, grid.angle_min, grid.increment)
    return _Beams(ranges, pick, beams, xy, open_rays)


def _cut_points(kept: _Kept, has_ring: bool, n: int, cut_ring: int
                ) -> tuple[_Pick, ScanWarning | None]:
    """The cut's pick, and a warning if the cut ring has no point, or if the cloud has no ring
    near horizontal and the cut is a band (module doc)."""
    if kept.point.size == 0:
        return (np.full(n, -1, dtype=np.int64), np.full(n, np.inf, dtype=np.float32)), None
    source = "ring field" if has_ring else "rings inferred from elevation"
    if not has_ring:
        rings = infer_rings(np.arctan(kept.t))  # all finite here
        on = kept.cut_ok.view(bool)
        kept = kept._replace(ring=rings, ring_lists=None,
                             ring_count=np.bincount(rings[on], minlength=1),
                             ring_tsum=np.bincount(rings[on], weights=kept.t[on],
                                                   minlength=1).astype(np.float64))
    if not kept.ring_count.any():  # no point within the cut's range
        return _binning.pick_band(kept.bins, kept.r, kept.point, kept.t, kept.cut_ok, -1.0, n), None
    if cut_ring >= 0:
        pick = _binning.pick_ring(kept.bins, kept.r, kept.point, kept.ring, kept.cut_ok,
                                  int(cut_ring), n)
        if int(cut_ring) >= kept.ring_count.size or not kept.ring_count[cut_ring]:
            present = np.flatnonzero(kept.ring_count)
            return pick, EmptyScanWarning(
                f"cut_ring = {cut_ring} has no point in the cloud ({source}: rings "
                f"{int(present.min())}..{int(present.max())}); the 2D cut scan is empty"
            )
        return pick, None
    _, (lo, hi), pick = _nearest_horizontal_ring(kept, n)
    if hi - lo <= RING_MAX_SPREAD_DEG:
        return pick, None
    t_max = math.tan(math.radians(CUT_BAND_DEG))
    in_band = int(np.count_nonzero((np.abs(kept.t) <= t_max) & (kept.cut_ok != 0)))
    return _binning.pick_band(kept.bins, kept.r, kept.point, kept.t, kept.cut_ok, t_max, n), \
        CutBandWarning(
            f"the cloud has no laser ring near horizontal ({source}: the one nearest 0 deg "
            f"spreads over {lo:.1f}..{hi:.1f} deg of elevation, a laser's over less than "
            f"{RING_MAX_SPREAD_DEG:g}); the 2D cut takes the {in_band} points within "
            f"+-{CUT_BAND_DEG:g} deg of horizontal (set cut_ring to take one ring)"
        )


def _scan(
    cloud: Cloud,
    grid: Grid,
    ranges: F32,
    intensities: F32,
    range_min: float,
    range_max: float,
    extra: dict[str, object],
    scan_time: float,
) -> Scan:
    return Scan(
        stamp_ns=cloud.stamp_ns,
        frame_id=cloud.frame_id,
        angle_min=grid.angle_min,
        angle_increment=grid.increment,
        ranges=ranges,
        intensities=intensities,
        range_min=range_min,
        range_max=range_max,
        scan_time=scan_time,
        # the time between beams of a LiDAR turning once a scan_time
        time_increment=scan_time * grid.increment / (2.0 * math.pi),
        extra=extra,
    )


def _fit(b: _Beams, params: ExtractParams, grid: Grid) -> LineSet:
    """RANSAC lines of one scan's points (module doc, "Lines"): runs with gaps of at most
    RUN_GAP_BEAMS bins, or longer where occluded (the empty beams are open rays), spanning
    MIN_CHORD_FACTOR band thicknesses. Two points k bins apart are (k - 1) to (k + 1) increments
    apart in bearing, hence the + 1."""
    inc = grid.increment
    return fit_lines(
        b.xy,
        planar_points=params.planar_points,
        max_iterations=params.maxIterations,
        distance_threshold=params.distanceThreshold,
        nr_points_factor=params.nr_points_factor,
        seed=params.ransac_seed,
        max_gap_angle=(RUN_GAP_BEAMS + 1) * inc,
        occlusion=True,
        min_chord=MIN_CHORD_FACTOR * 2.0 * params.distanceThreshold,
        open_bearings=b.open,
    )


def _line_intensities(b: _Beams, lines: LineSet) -> F32:
    out = np.zeros(b.ranges.shape[0], dtype=np.float32)
    out[b.beams[lines.on_line]] = 1.0
    return out


def obstacle_range_max(params: ExtractParams) -> float:
    """m: where the obstacle scans stop, and their range_max: the smaller of max_point_range
    (ours) and range_max (pointcloud_to_laserscan's, which bounds every scan it makes)."""
    return float(min(params.max_point_range, params.range_max))


def extract_scans(cloud: Cloud, params: ExtractParams, origin_z: float = 0.0,
                  frame_label: str | None = None) -> VirtualScans:
    """The four virtual 2D scans of ``cloud`` (see the module doc for every rule).

    Never fails on an empty or all-NaN cloud: the scans then have no return (all +inf).
    Warns with :class:`EmptyScanWarning` when the SLAM scan is empty although the cloud has valid
    points (height limits that miss the cloud), and when ``cut_ring`` is not in the cloud;
    with :class:`PlaneInBandWarning` when the floor or ceiling plane lies in a height band.

    origin_z: m, the LiDAR's height in the cloud's frame (a cloud moved into target_frame):
    the 2D cut's ring nearest horizontal is chosen by elevation seen from the LiDAR, not from
    the frame's origin (a base_link on the floor would make it a floor ring). frame_label: how
    the warnings name the cloud's frame (default: "the LiDAR frame '<frame_id>'").
    """
    buffers = _take_buffers(int(np.asarray(cloud.xyz).size // 3))
    try:
        return _extract(cloud, params, origin_z, frame_label, buffers)
    finally:
        _give_buffers(buffers)


#: points: the largest cloud whose kernel buffers a thread keeps for the next one (78 bytes a
#: point: 78 MB); a larger cloud's are freed after it
POOL_MAX_POINTS = 1_000_000

_POOL = threading.local()


def _take_buffers(m: int) -> _binning.PassBuffers:
    """The thread's kernel buffers for a cloud of m points (new ones if they are in use, by an
    extract_scans further up this thread's stack, or too small). Reusing them spares the
    allocator: a cloud's arrays (1.4 MB at 28,800 points) came from fresh pages every frame
    once other allocations moved the heap's top (page faults, bench/bench_extract.py's
    corridor frames)."""
    buf: _binning.PassBuffers | None = getattr(_POOL, "buffers", None)
    _POOL.buffers = None
    if buf is None or buf.capacity < m:
        buf = _binning.PassBuffers(m)
    return buf


def _give_buffers(buf: _binning.PassBuffers) -> None:
    if buf.capacity <= POOL_MAX_POINTS:
        _POOL.buffers = buf


def _extract(cloud: Cloud, params: ExtractParams, origin_z: float, frame_label: str | None,
             buffers: _binning.PassBuffers) -> VirtualScans:
    """:func:`extract_scans` with the kernels' buffers (nothing returned is a view of them)."""
    grid = scan_grid(params)
    n = grid.n
    xyz = np.asarray(cloud.xyz, dtype=np.float32).reshape(-1, 3)
    ring = None if cloud.ring is None else np.asarray(cloud.ring, dtype=np.uint16).reshape(-1)
    if ring is not None and ring.shape[0] != xyz.shape[0]:
        raise ConfigError(f"the cloud has {xyz.shape[0]} points but {ring.shape[0]} rings")
    lo, hi = grid.window or (0.0, 0.0)
    obst_max = obstacle_range_max(params)
    k = _binning.scan_pass(
        xyz, ring, n, float(params.min_point_range), float(params.range_max),
        obst_max, float(params.room_height_min),
        float(params.room_height_max), float(params.object_height_min),
        float(params.object_height_max), lo, hi, grid.increment if grid.window else 0.0,
        buffers)
    kept = _Kept(k["index"], k["bin"], k["r"], k["t"], k["ring"], k["cut_ok"],
                 k["ring_count"], k["ring_tsum"],
                 None if ring is None else (k["ring_head"], k["ring_next"]))
    if k["infinite"]:
        warnings.warn(InvalidPointsWarning(
            f"{k['infinite']} of the cloud's {xyz.shape[0]} points have an infinite coordinate "
            f"(beyond float32 in the message): left out of every scan"), stacklevel=3)
    if origin_z != 0.0 and kept.point.size:  # elevation from the LiDAR: (z - z0) / r
        t = kept.t - origin_z / np.maximum(kept.r.astype(np.float64), 1e-9)
        on = kept.cut_ok.view(bool)
        rings = np.maximum(kept.ring, 0)
        kept = kept._replace(t=t, ring_tsum=np.bincount(
            rings[on], weights=t[on], minlength=kept.ring_count.size).astype(np.float64))
    frame = frame_label or f"the LiDAR frame '{cloud.frame_id}'"
    kx: F32 = k["x"]  # (K,) m, the kept points
    ky: F32 = k["y"]
    kz: F32 = k["z"]

    def radius(idx: npt.NDArray[np.int64]) -> F64:
        return np.hypot(kx[idx], ky[idx]).astype(np.float64)

    plane = _plane_message(_planes(kz, origin_z, kept.r, radius, buffers), params, frame)
    if plane is not None:
        warnings.warn(plane, stacklevel=3)
    cut_pick, cut_problem = _cut_points(kept, ring is not None, n, params.cut_ring)
    if cut_problem is not None:
        warnings.warn(cut_problem, stacklevel=3)
    cut = _beams(cut_pick[0], cut_pick[1], xyz, grid)
    slam = _beams(k["slam"][0], k["slam"][1], xyz, grid)
    obst = _beams(k["obst"][0], k["obst"][1], xyz, grid)

    if kept.point.size and slam.beams.size == 0:
        z = kz
        warnings.warn(
            f"the SLAM scan is empty: none of the cloud's {kept.point.size} valid points lies "
            f"between room_height_min = {params.room_height_min:g} m and room_height_max = "
            f"{params.room_height_max:g} m; the cloud's z range is [{float(z.min()):.3f}, "
            f"{float(z.max()):.3f}] m (LiDAR frame). Set the room heights for the sensor's "
            "mounting height.",
            EmptyScanWarning,
            stacklevel=3,
        )

    cut_lines = _fit(cut, params, grid)
    slam_lines = _fit(slam, params, grid)
    wall_at = slam_lines.near(
        obst.xy, params.distanceThreshold, WALL_MARGIN_FACTOR * params.distanceThreshold
    )
    wall_beams = np.zeros(n, dtype=bool)
    wall_beams[obst.beams[wall_at]] = True

    obst_int = wall_beams.astype(np.float32)
    free_ranges = obst.ranges.copy()
    free_ranges[wall_beams] = np.inf
    obst_extra: dict[str, object] = {
        "lines": slam_lines,
        "beams": slam.beams,
        "points": slam.xy,
        "wall_beams": wall_beams,
    }
    rmax = float(params.range_max)
    st = float(params.scan_time)
    return VirtualScans(
        cut=_scan(
            cloud, grid, cut.ranges, _line_intensities(cut, cut_lines),
            params.min_point_range, rmax,
            {"lines": cut_lines, "beams": cut.beams, "points": cut.xy}, st,
        ),
        slam=_scan(
            cloud, grid, slam.ranges, _line_intensities(slam, slam_lines),
            params.min_point_range, rmax,
            {"lines": slam_lines, "beams": slam.beams, "points": slam.xy}, st,
        ),
        obstacles=_scan(
            cloud, grid, obst.ranges, obst_int,
            params.min_point_range, obst_max, obst_extra, st,
        ),
        obstacles_without_walls=_scan(
            cloud, grid, free_ranges, np.zeros(n, dtype=np.float32),
            params.min_point_range, obst_max, dict(obst_extra), st,
        ),
    )
