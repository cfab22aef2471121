"""RANSAC line segmentation of 2D scan points (the document's "horizontal line segmentation").

Lines are extracted one after another, as in velodyne_to_laserscan, made exact:

1. Of the ``M`` points not yet on a line, ``max_iterations`` hypotheses are drawn at once, each the
   line through a pair of distinct points (``numpy.random.Generator(seed)``: the same input and
   seed give the same lines). Uniform pairs for infinite lines; with runs (below) local pairs:
   the first point uniform, the second ``planar_points / 4`` to ``planar_points`` neighbours on in
   bearing order. A line of k % of the points then gets a hypothesis from two of its own points
   with probability about k %, not (k %)^2: a wall of 5 % of a cluttered scan is found by 200
   hypotheses with probability 1 - 0.95^200 instead of 1 - 0.9975^200 = 39 %. Measured on the
   real nebula recording (median share of the SLAM beams on lines over its 4 revolutions): with
   the bearing rule alone at planar_points 30, 40 % with uniform pairs and 38 % with local ones
   (no gain: occluders cut its walls into runs shorter than 30, whichever pairs found them);
   with the occlusion and chord rules at extract_scans' defaults, 57 % uniform, 60 % local.
2. All hypotheses are scored together from an (H, M) matrix of point-to-line distances (one float32
   matmul of homogeneous coordinates of the points centred on their median, and one compare;
   float32 keeps ~1e-5 m over a 100 m scan, far below any threshold, and is several times faster
   than float64 here; the median, not the mean, because a few absurd points, 1e20 m away, drag a
   mean so far from the others that their centred float64 coordinates lose every metre, and the
   refits and the membership tests, made on centred coordinates, with them), chunked over
   hypotheses when H*M is large. No Python loop over hypotheses. The score is the number of
   inliers within ``distance_threshold`` (or the longest qualifying run of them, below). Ties go
   to the hypothesis with more inliers, then the first drawn.
3. The best hypothesis's run (as scored; its points are checked against the hypothesis in
   float64, and taken again from the float64 inliers should float32 have been too coarse for
   the coordinates) is refit by total least squares and replaced by the run of the
   inliers of the TLS line (if that still has ``planar_points``), refitting until the TLS line
   of the run holds ``planar_points`` of its points within the threshold (one refit almost
   always; at most ``_REFITS``). The line is stored as the TLS fit of exactly the points it
   labels.
4. It is accepted if it has at least ``planar_points`` inliers; its inliers are removed, and the
   search repeats. It stops when fewer than ``nr_points_factor`` of the (finite) input points
   remain, when fewer than ``planar_points`` (or 2) remain, or when the best hypothesis has fewer
   than ``planar_points`` inliers.

Runs (``max_gap_angle``). An infinite line collects every point within the threshold, however far
from the structure that supports it: smoke points that happen to lie on the extension of a far
wall, or two collinear walls with a doorway between them, would count as one line, and the smoke
points would be taken as "not smoke". With ``max_gap_angle`` (radians) the points are taken as
a scan seen from the origin (the sensor): a line's inliers are split into runs wherever two
inliers consecutive in bearing are more than ``max_gap_angle`` apart (a run may cross the +-pi
seam), and only the longest run counts, both when hypotheses are scored and when a line is
accepted. Bearing is the natural measure of spacing along a line seen from the sensor:
consecutive beams are one angle increment apart whatever the range and incidence, so one gap rule
fits a near wall seen square-on and a far one seen obliquely. Smoke puts only a fraction of its
beams within the threshold of any line (about 2 d / depth: 20 % for a 5 cm threshold and 0.5 m of
depth), so its inliers break into short runs. Measured on a 720-beam ring of smoke 1.0-1.5 m away:
infinite lines label 55 % of it as lines at planar_points = 30, runs with gaps of at most 5
increments none. Runs cost a run-length pass over the inliers of a row; it is done only for
the rows that can still win (by decreasing inlier count, a run never being longer than its row's
count; see "Speed"). The other runs of an accepted line stay unlabelled and may become lines of
their own later. With ``max_gap_angle=None`` the lines are infinite, as the document's.

Occlusion (``occlusion=True``, with runs): a wall is occluded, never transparent. The bearing rule
alone splits a wall wherever something in front of it hides it for more than ``max_gap_angle``
(the SLAM scan, the furthest point of each column, alternates between a furnished room's walls and
the furniture 0.3 m in front of them), while a longer ``max_gap_angle`` lets smoke chain (a
12-bin rule: 54 % of the nebula room's SLAM beams on lines, but also 28 % of a ring of smoke
1.0-1.5 m away, against 0.1 % at 4 bins).
So each gap is judged by what the scan shows in it. The scan is every finite point (also those
already on lines) and every open ray (``open_bearings``: beams that returned nothing), in
bearing order. Against a line each entry is *clearly in front* (more than :data:`CLEAR_FACTOR` x
``distance_threshold`` from it on the sensor's side: an occluder), *clearly behind* (as far on
the other side: the sensor sees through the line there), or *ambiguous* (nearer the line; an
open ray). A gap between consecutive inliers joins their runs when nothing in it is clearly
behind the line, and either it spans at most ``max_gap_angle`` and holds at most
:data:`AMBIGUOUS_PER_GAP` ambiguous entries (a wall's noise outlier or a dropped return; a
wall's points miss the threshold independently, about 10 % of them at 3 cm noise and 5 cm, so
two in a row are 1 %), or every entry in it is clearly in front, the scan has no hole in it (no
two consecutive entries more than ``max_gap_angle`` apart: a gap fit_lines was given no beams of
is not known to be occluded) and the two inliers are less than pi apart (only then does every
ray between them cross the line between them). An occluded gap may be as long as the evidence:
every beam of it shows an occluder. Smoke scatters on both sides of any line through it, so its
gaps hold points behind the line, or more than one ambiguous point, and keep splitting. The same
rule scores the hypotheses and takes the accepted line's members: per row, a cumulative sum of
the entries' codes along the bearing order (0 in front, 1 ambiguous, ``AMBIGUOUS_PER_GAP + 1``
behind: a gap holding one can then never join) gives the sum over the gap between any two
inliers in O(1); it is computed for the rows whose runs are computed.

Chords (``min_chord``, with runs). A line seen edge-on, nearly through the sensor, holds every
point within its band over the bearings the band's thickness (2 ``distance_threshold``)
subtends, whatever their ranges: about 2 d / (r dtheta) consecutive beams at range r, 19 at
0.6 m and 11 at 1 m for 5 cm and 0.5 deg beams. At planar_points 30 that is nearer than a
VLP-16's minimum range; at 10, smoke within 1.15 m of the sensor makes lines whatever the rules
above. So a run counts only if it subtends, at its nearest point (range r_min), a chord
r_min x (its bearing span) of at least ``min_chord``: a run of n beams then needs
n - 1 >= min_chord / (r_min dtheta) near the sensor and planar_points further away.

Speed. At scan sizes (~720 points) a numpy call costs more than its arithmetic (0.5-3 us each),
so a search step is a few hundred of them and they are what costs; the scoring of runs is written
as few calls over whole batches of rows, and nothing is computed twice:

- Runs are scored for a batch of rows at once, on one flat list of their inliers (see
  _run_scores): each gap between consecutive inliers costs one lookup of its limit by the
  summed codes in it (_limits) and one compare; only runs longer than ``planar_points - 1``
  (no shorter one can be accepted) and the rows that may cross the seam are measured for the
  chord rule. Rows are scored by decreasing count, 16 first, then up to 8 times as many as the
  batch before that could still win (see _best): a batch costs about 22 us whatever its size.
  Rows with fewer than ``planar_points`` inliers are never scored, so the last, failing search
  step stops as soon as no row has that many.
- A point seen through the line codes ``AMBIGUOUS_PER_GAP + 1``, not more than all the others
  together: that is enough to keep any gap holding it from joining, and the codes are a uint8
  sum and one int32 cast; the cumulative sum is np.add.accumulate (np.cumsum's Python wrapper
  costs 1 us a call) over columns padded off multiples of 128 bytes (3-4x slower: cache
  aliasing); the normals are turned away from the sensor once a step for all hypotheses.
- The accepted hypothesis's run is the one scored (its points are checked in float64, and taken
  again from the float64 inliers only should float32 have been too coarse), not scored again.
- ufunc methods instead of numpy's Python-level wrappers (np.cumsum, np.repeat, ndarray.min,
  ...), and the TLS sums as products with ones (a reduction down the columns of an (M, 2) array
  is 5x slower).

Measured on one core (numpy 2.4), fit_lines per call over the samples' cut and SLAM scans, before
and after: corridor 3.1 -> 2.0 ms, fog_static 2.4 -> 1.6 ms, fog_room 2.8 -> 1.7 ms, the real
nebula and einride recordings 9.3 -> 5.4 ms and 6.3 -> 3.6 ms; extract_scans per frame: corridor
7.5-8.0 -> 5.0-5.6 ms, fog_static 5.8-6.4 -> 4.2-4.5 ms, fog_room 5.9-6.1 -> 4.0-4.1 ms.
Every scan of the samples (38 frames), of 220 more simulated frames, of the recordings (18
revolutions) and of the test suite's 201 fits gets the same labels as before (the lines differ
in their last bits: the TLS sums are added in another order). A search step costs 300 us at
720 points and 160 us at 70: half of it the scoring of runs, a fifth the refits. Fewer
hypotheses would save little and cost lines: max_iterations 120 (150) instead of 200 makes the
corridor sample's fits 16 % (10 %) faster but puts 1.1 (0.7) percentage points fewer of the
nebula recording's SLAM beams on lines (median share 58.7 % and 59.1 % against 59.8 %, means
over seeds 0-3); the corridor and fog numbers do not move beyond their seed-to-seed spread.

The line representation (:class:`LineSet`) is the Hessian normal form ``n . p = c`` with a unit
normal and ``c >= 0`` (the normal points away from the origin), plus the segment of the inliers:
the projections of the extreme inliers onto the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

# Largest distance matrix evaluated at once (elements); larger ones are chunked over hypotheses.
_CHUNK_ELEMENTS = 1 << 20


@dataclass(frozen=True, slots=True, eq=False)
class LineSet:
    """Lines found in a set of 2D points.

    labels: (N,) int32, the index of the line each input point lies on, -1 for none (and for
        non-finite points).
    lines: (K, 3) float64, one row ``(nx, ny, c)`` per line: unit normal and offset in metres,
        ``nx * x + ny * y = c`` with ``c >= 0``. Lines are in extraction order (most supported
        first, as extracted).
    segments: (K, 2, 2) float64 metres, the two endpoints ``[[x0, y0], [x1, y1]]`` of each line's
        inliers projected onto the line.
    inlier_counts: (K,) int64, points labelled with each line.
    """

    labels: npt.NDArray[np.int32]
    lines: F64
    segments: F64
    inlier_counts: I64

    def __len__(self) -> int:
        return int(self.lines.shape[0])

    @property
    def on_line(self) -> B8:
        """(N,) bool: the point lies on a line."""
        return self.labels >= 0

    @property
    def normals(self) -> F64:
        """(K, 2) unit normals."""
        return self.lines[:, :2]

    @property
    def offsets(self) -> F64:
        """(K,) offsets ``c`` in metres."""
        return self.lines[:, 2]

    @classmethod
    def empty(cls, n: int = 0) -> LineSet:
        """No lines over ``n`` points."""
        return cls(
            labels=np.full(n, -1, dtype=np.int32),
            lines=np.zeros((0, 3), dtype=np.float64),
            segments=np.zeros((0, 2, 2), dtype=np.float64),
            inlier_counts=np.zeros(0, dtype=np.int64),
        )

    def near(self, points: npt.ArrayLike, distance: float, margin: float = 0.0) -> B8:
        """(M,) bool: which of ``points`` (M, 2) metres lie on one of the segments.

        A point is on a segment when it is within ``distance`` (m) of the segment's line and its
        projection falls within the segment extended by ``margin`` (m) at both ends.
        Non-finite points are on no segment.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(self) == 0 or p.shape[0] == 0:
            return np.zeros(p.shape[0], dtype=bool)
        n = self.lines[:, :2]  # (K, 2)
        d = np.column_stack((-n[:, 1], n[:, 0]))  # (K, 2) directions along the lines
        dist = np.abs(p @ n.T - self.lines[:, 2])  # (M, K)
        t = p @ d.T  # (M, K)
        t_ends = np.einsum("kij,kj->ki", self.segments, d)  # (K, 2)
        t_lo = t_ends.min(axis=1) - margin
        t_hi = t_ends.max(axis=1) + margin
        hit = (dist <= distance) & (t >= t_lo) & (t <= t_hi)
        return np.asarray(hit.any(axis=1))


_ONES = np.ones(4096)


def tls_line(points: F64) -> tuple[float, float, float]:
    """Total-least-squares line ``(nx, ny, c)`` through (M, 2) points, M >= 2, with c >= 0.

    The normal is the direction of least spread of the points (closed-form principal axis of
    their 2x2 scatter matrix).
    """
    k = points.shape[0]
    # the sums as a product with ones: 5x faster than a reduction down the columns
    centre = (_ONES[:k] @ points if k <= _ONES.size else np.add.reduce(points, axis=0)) / k
    q = points - centre
    (sxx, sxy), (_, syy) = (q.T @ q).tolist()
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # direction of the major axis
    nx, ny = -math.sin(phi), math.cos(phi)
    cx, cy = centre.tolist()
    c = nx * cx + ny * cy
    if c < 0.0:
        nx, ny, c = -nx, -ny, -c
    return nx, ny, c


CLEAR_FACTOR = 3.0
"""A point more than this many ``distance_threshold`` from a line lies *clearly* off it: behind
it (on its far side from the sensor: the sensor sees through the line there) or in front of it
(between the sensor and the line: it occludes the line). With 3 cm range noise and a 5 cm
threshold that is 5 sigma: a wall's own points never lie clearly off it."""

AMBIGUOUS_PER_GAP = 1
"""With the occlusion rule, a short gap (up to ``max_gap_angle``) may hold at most this many
scan entries that are neither clearly in front of the line nor inliers (a point near the line
but beyond the threshold, or an open ray), besides any number of occluders."""

Codes = npt.NDArray[np.int32]


class _Scan(NamedTuple):
    """The scan as the sensor saw it, for the occlusion rule: every finite point and every open
    ray (a beam that saw nothing), in bearing order (S entries)."""

    qt: F32  # (S + 1, 3) homogeneous centred coordinates of the entries (open rays (0, 0, 0):
    #          near every line), then of the sensor
    sensor: F32  # (3,) those of the sensor
    sensor_xy: tuple[float, float]  # the same, as floats
    holes: npt.NDArray[np.int32] | None  # (S, 1) 1 where the bearing gap before the entry (from
    #                                      the last one for the first) exceeds max_gap; None: none
    off: np.float32  # m: CLEAR_FACTOR * distance_threshold


class _Runs(NamedTuple):
    """The run rule of one search step (the module doc, "Runs", "Occlusion", "Chords")."""

    theta: F64  # (M,) bearings of the working points, sorted
    rng: F64  # (M,) their ranges
    key: I64  # (M,) their positions in the scan (_Scan entries) + 1: the cumulative code
    #           up to and including them
    max_gap: float  # rad
    chord: float  # m: least chord of a run at its nearest point (0: any)
    scan: _Scan | None  # None: no occlusion rule, gaps are judged by their bearing only
    limits: F64  # (AMBIGUOUS_PER_GAP + 3,) see _limits
    floor: int  # runs of at most this many points do not count (planar_points - 1)


def _limits(max_gap: float) -> F64:
    """Bearing gaps below which two consecutive inliers join, by ``d`` = the summed codes of the
    scan entries between them + 1 (see _codes; d >= 1 between inliers of one line): d = 1
    (nothing in the gap but occluders): under pi, or up to max_gap; 1 < d <= 1 +
    AMBIGUOUS_PER_GAP: up to max_gap; more: never. ``limits.take(d, mode="clip")`` is the limit
    for any d (0 or less, across rows: never). One gather and one compare per gap."""
    short = float(np.nextafter(max_gap, np.inf))  # dth < short  <=>  dth <= max_gap
    lim = np.full(AMBIGUOUS_PER_GAP + 3, -np.inf)
    lim[1] = max(math.pi, short)
    lim[2 : AMBIGUOUS_PER_GAP + 2] = short
    return lim


def _classify(s: F32, scan: _Scan, out: Codes) -> None:
    """``out`` = the codes of entries at signed distances ``s`` (> 0 behind the line), then
    their cumulative sum along the first axis (see _codes)."""
    # a uint8 sum (AMBIGUOUS_PER_GAP + 1 < 256), then one cast: 1.5x faster than int32 sums
    code = (s >= -scan.off).view(np.uint8)
    behind = (s > scan.off).view(np.uint8)
    if AMBIGUOUS_PER_GAP != 1:
        behind *= AMBIGUOUS_PER_GAP
    code += behind
    out[...] = code
    if scan.holes is not None:
        out += scan.holes if out.ndim == 2 else scan.holes[:, 0]
    np.add.accumulate(out, axis=0, out=out)  # the ufunc: np.cumsum's wrapper costs 1 us


def _codes(lines: F32, scan: _Scan) -> Codes:
    """(S + 1, w) cumulative codes of the scan entries for each line of ``lines`` (b, 3), w >= b
    (columns b.. are padding): rows ``(nx, ny, e)``, signed distance ``nx qx + ny qy + e`` in
    centred coordinates, unit normals pointing away from the sensor (> 0 behind the line). An
    entry codes 0 when it lies clearly in front of the line (it occludes it),
    ``AMBIGUOUS_PER_GAP + 1`` when it lies clearly behind it (seen through it: no gap that holds
    it joins, see _limits), else 1 (near the line, or an open ray: ambiguous); a hole in the
    scan before it adds 1. [j, h] sums entries 0..j-1
    (entries along the first axis: a cumulative sum down columns is 3x faster than along rows).

    The entries strictly between scan positions i < j that are both inliers (code 1, as near
    the line) sum to ``cum[j + 1] - cum[i + 1] - 1``."""
    s = scan.qt @ lines.T  # (S + 1, b), the sensor last
    n, b = s.shape[0] - 1, s.shape[1]
    # rows of a multiple of 128 bytes make the cumulative sum 3-4x slower (cache aliasing)
    cum = np.empty((n + 1, b + 2 if b % 32 == 0 else b), dtype=np.int32)
    cum[0] = 0
    _classify(s[:n], scan, cum[1:, :b])
    return cum


def _line_codes(nx: float, ny: float, e: float, scan: _Scan) -> Codes:
    """(S + 1,) the cumulative codes (see _codes) of the line of signed distance
    ``nx qx + ny qy + e``."""
    line = np.array([[nx, ny, e]], dtype=np.float32)
    sx, sy = scan.sensor_xy
    fx, fy, fe = line[0].tolist()
    side = fx * sx + fy * sy + fe
    if side != 0.0:
        line = line if side < 0.0 else -line
    else:
        line = 0.0 * line
    s = scan.qt @ line.T  # (S + 1, 1)
    cum = np.empty(s.shape[0], dtype=np.int32)
    cum[0] = 0
    _classify(s[:-1, 0], scan, cum[1:])
    return cum


def _longest_run(members: I64, runs: _Runs | None, codes: Codes | None) -> I64:
    """The longest run of ``members`` (indices of working points, sorted by bearing) of those
    that subtend at least ``runs.chord``, under the line whose cumulative codes are ``codes``
    (S + 1,) (None without the occlusion rule); a run crossing the +-pi seam first on ties, then
    the earliest; none (empty) if no run qualifies, or none longer than ``runs.floor`` (the
    caller wants no shorter one). Without ``runs``: all of them."""
    n = members.size
    if runs is None or n < 2:
        return members
    th = runs.theta[members]
    brk = np.empty(n, dtype=bool)  # a run starts at the member
    brk[0] = True
    dth = th[1:] - th[:-1]
    if codes is None:
        np.greater(dth, runs.max_gap, out=brk[1:])
    else:
        kc = codes[runs.key[members]]
        np.greater_equal(dth, runs.limits.take(kc[1:] - kc[:-1], mode="clip"), out=brk[1:])
    starts = brk.nonzero()[0]
    r = runs.rng[members]
    th0, th1 = th[[0, -1]].tolist()
    if starts.size == 1:  # one run: it cannot wrap
        return members if (th1 - th0) * float(np.minimum.reduce(r)) >= runs.chord else members[:0]
    ends = np.empty_like(starts)  # exclusive
    ends[:-1] = starts[1:]
    ends[-1] = n
    lengths = ends - starts
    seam = th0 + 2.0 * np.pi - th1
    if codes is None:
        wraps = seam <= runs.max_gap
    else:
        d = int(codes[-1]) - int(kc[-1]) + int(kc[0])
        wraps = seam < float(runs.limits.take(d, mode="clip"))
    if wraps:  # the last run continues into the first: one run, at index 0
        lengths[0] += lengths[-1]
        lengths[-1] = 0
    cand = (lengths > runs.floor).nonzero()[0]  # only these can be returned
    if cand.size == 0:
        return members[:0]
    near = np.minimum.reduceat(r, starts)[cand]
    s0, e0 = starts[cand], ends[cand]
    span = th[e0 - 1] - th[s0]
    if wraps and cand[0] == 0:
        near[0] = min(near[0], np.minimum.reduce(r[starts[-1] :]))
        span[0] = th[ends[0] - 1] + 2.0 * np.pi - th[starts[-1]]
    lengths = lengths[cand]
    lengths[span * near < runs.chord] = 0
    k = int(lengths.argmax())
    if lengths[k] == 0:
        return members[:0]
    if wraps and cand[k] == 0:
        return np.concatenate((members[starts[-1] :], members[: ends[0]]))
    return members[s0[k] : e0[k]]


def _count(inl: B8) -> I64:
    """(H,) inliers per row of an (H, M) bool matrix (a uint8 sum: 4x faster than count_nonzero)."""
    acc = np.uint16 if inl.shape[1] < 65536 else np.int64
    return np.add.reduce(inl.view(np.uint8), axis=1, dtype=acc).astype(np.int64)


class _Scored(NamedTuple):
    """The runs of a batch of rows (see _run_scores), to take one row's best run from."""

    mm: I64  # (nnz,) working point of each inlier, row by row, by bearing
    rs: I64  # (k,) first inlier (into mm) of each run
    run_len: I64  # (k,) its points
    rows: I64  # (k,) its row
    good: B8  # (k,) it qualifies (and is longer than runs.floor)
    wraps: tuple[I64, I64, I64]  # rows whose seam-crossing run qualifies; their last and first
    #                              runs

    def members(self, row: int) -> I64:
        """The longest qualifying run of a row (as _longest_run: a seam-crossing one first on
        ties, then the earliest) as working points; empty if it has none."""
        rs, ln = self.rs, self.run_len
        w, rl, rf = self.wraps
        mine = (self.good & (self.rows == row)).nonzero()[0]
        at = (w == row).nonzero()[0]
        if at.size:
            a, b = int(rl[at[0]]), int(rf[at[0]])
            if mine.size == 0 or int(ln[a] + ln[b]) >= int(np.maximum.reduce(ln[mine])):
                return np.concatenate((self.mm[rs[a] : rs[a] + ln[a]],
                                       self.mm[rs[b] : rs[b] + ln[b]]))
        if mine.size == 0:
            return self.mm[:0]
        k = int(mine[ln[mine].argmax()])
        return self.mm[rs[k] : rs[k] + ln[k]]


def _run_scores(inl: B8, counts: I64, runs: _Runs, codes: Codes | None
                ) -> tuple[I64, _Scored]:
    """(R,) longest qualifying run (see _longest_run) of the inliers of each row of ``inl``
    (R, M), points sorted by bearing, or 0 if none is longer than ``runs.floor``, and the runs;
    ``counts`` (R,) >= 1 the rows' inlier counts; ``codes`` (S + 1, >= R) the rows' cumulative
    codes (None without the occlusion rule).

    All rows at once, on the flat list of their inliers (row by row, by bearing): a run starts
    at each row's first inlier and wherever two consecutive inliers do not join; only the runs
    longer than ``runs.floor`` (and the seam-crossing ones) are measured for the chord rule."""
    r, m = inl.shape
    flat = inl.ravel().nonzero()[0]  # sorted by row, then by bearing
    hh = (_ROWS[:r] if r <= _ROWS.size else np.arange(r)).repeat(counts)
    mm = flat - hh * m
    th = runs.theta[mm]
    nnz = flat.size
    brk = np.empty(nnz, dtype=bool)  # a run starts at the inlier
    dth = th[1:] - th[:-1]
    kc = None
    if codes is None:
        np.greater(dth, runs.max_gap, out=brk[1:])
    else:  # garbage across rows, which split anyway
        kc = codes.ravel()[runs.key[mm] * codes.shape[1] + hh]
        np.greater_equal(dth, runs.limits.take(kc[1:] - kc[:-1], mode="clip"), out=brk[1:])
    row_end = np.add.accumulate(counts)  # exclusive
    row_first = row_end - counts
    brk[row_first] = True
    rs = brk.nonzero()[0]  # run starts
    run_len = np.empty_like(rs)
    run_len[:-1] = rs[1:] - rs[:-1]
    run_len[-1] = nnz - rs[-1]
    run_h = hh[rs]
    score = np.zeros(r, dtype=np.int64)
    good = run_len > runs.floor
    near = None
    if np.count_nonzero(good):
        near = np.minimum.reduceat(runs.rng[mm], rs)
        good &= (th[rs + run_len - 1] - th[rs]) * near >= runs.chord
        np.maximum.at(score, run_h[good], run_len[good])
    # a run crossing the +-pi seam appears as the row's last and first runs: merge them
    seam = th[row_first] + 2.0 * np.pi - th[row_end - 1]
    w = (seam < runs.limits[1]).nonzero()[0]  # rows that may wrap
    rl = rf = w
    if w.size:  # only the rows whose first and last runs together could score as high
        rf = rs.searchsorted(row_first[w])  # the row's first run
        rl = rs.searchsorted(row_end[w] - 1, side="right") - 1  # and last
        merged = run_len[rf] + run_len[rl]
        ok = (rf != rl) & (merged > runs.floor) & (merged >= score[w])  # ties: the merged
        w, rl, rf, merged = w[ok], rl[ok], rf[ok], merged[ok]
    if w.size:
        if kc is not None and codes is not None:
            d = codes[-1, w] - kc[row_end[w] - 1] + kc[row_first[w]]
            ok = seam[w] < runs.limits.take(d, mode="clip")
        else:
            ok = seam[w] <= runs.max_gap
        if near is None:
            near = np.minimum.reduceat(runs.rng[mm], rs)
        m_span = th[rs[rf] + run_len[rf] - 1] + 2.0 * np.pi - th[rs[rl]]
        ok &= m_span * np.minimum(near[rf], near[rl]) >= runs.chord
        w, rl, rf = w[ok], rl[ok], rf[ok]
        np.maximum.at(score, w, merged[ok])
    return score, _Scored(mm, rs, run_len, run_h, good, (w, rl, rf))


# Hypotheses whose runs are scored at once first, in order of decreasing inlier count; each
# further batch takes up to _GROWTH times as many of those that could still win.
_BATCH = 16
_GROWTH = 8
_ROWS = np.arange(4096)  # row numbers, for the rows' inlier lists


def _best(inl: B8, lines: F32, runs: _Runs | None) -> tuple[int, int, I64 | None]:
    """(row, score, members) of the best hypothesis of an (H, M) inlier matrix ``inl``: score -1
    when no row has more than ``runs.floor`` inliers, 0 when none has a qualifying run longer
    than that; members, with ``runs``, the working points of the row's run (None: its
    inliers).

    The score is the inlier count, or with ``runs`` the longest qualifying run of inliers
    (points sorted by bearing; ``lines`` (H, 3) the hypotheses as signed-distance rows, normals
    away from the sensor, for the occlusion rule). Ties go to the row with more inliers, then to
    the lower row. A run is never longer than its row's count, so runs are computed in batches
    of rows by decreasing count, :data:`_BATCH` rows first, then up to :data:`_GROWTH` times as
    many as the batch before, until no row left could score higher than the best run found (or
    than ``runs.floor``). A batch costs about 22 us (some 50 numpy calls) whatever its size, plus
    0.6 us a row and 8 ns an inlier: a first batch of 16 settles two thirds of the corridor
    sample's steps and 84 % of fog_static's, a second one of up to 128 nearly all the others;
    in dense smoke many hypotheses hold many scattered inliers, and the pruning by the second
    batch's best run pays (fog_room 14 % faster than scoring all the rest at once).
    """
    counts = _count(inl)
    if runs is None:
        row = int(counts.argmax())
        return row, int(counts[row]), None
    by_count = (-counts).argsort(kind="stable")
    sorted_counts = counts[by_count]
    neg = -sorted_counts  # non-decreasing: searchsorted finds the rows above a count
    best_row, best, found = int(by_count[0]), -1, None
    start, stop = 0, _BATCH
    while True:
        stop = min(stop, int(neg.searchsorted(-max(best, runs.floor))))
        if stop <= start:
            break
        rows = by_count[start:stop]
        codes = _codes(lines[rows], runs.scan) if runs.scan is not None else None
        scores, scored = _run_scores(inl[rows], sorted_counts[start:stop], runs, codes)
        k = int(scores.argmax())
        if scores[k] > best:
            best_row, best, found = int(rows[k]), int(scores[k]), (scored, k)
        start, stop = stop, stop + _GROWTH * (stop - start)
    members = None if found is None else found[0].members(found[1])
    return best_row, best, members


# TLS refits of an accepted line's members, at most (one is almost always enough).
_REFITS = 4


def _holds(qm: F64, nx: float, ny: float, c: float, thr: float, need: int) -> bool:
    """At least ``need`` of the points ``qm`` (k, 2) lie within ``thr`` of the line."""
    return bool(np.count_nonzero(np.abs(qm[:, 0] * nx + qm[:, 1] * ny - c) <= thr) >= need)


def fit_lines(
    points: npt.ArrayLike,
    *,
    planar_points: int,
    max_iterations: int,
    distance_threshold: float,
    nr_points_factor: float,
    seed: int = 0,
    max_gap_angle: float | None = None,
    occlusion: bool = False,
    min_chord: float = 0.0,
    open_bearings: npt.ArrayLike | None = None,
) -> LineSet:
    """Extract lines from (N, 2) points (metres) by sequential RANSAC (see the module doc).

    planar_points: least inliers of a line (>= 2). max_iterations: hypotheses per line (>= 1).
    distance_threshold: greatest inlier distance from a line (m). nr_points_factor: stop once
    fewer than this fraction of the finite input points is left (0..1). seed: of the sampler.
    max_gap_angle: radians; None for infinite lines, else lines are runs of inliers seen from the
    origin with bearing gaps of at most this. With runs: occlusion judges every gap by what the
    scan shows in it ("Occlusion" in the module doc; open_bearings, radians, are the bearings of
    rays that saw nothing, a scan's empty beams); min_chord (m): a run counts only if it
    subtends at least this chord at its nearest point ("Chords").
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n_in = pts.shape[0]
    labels = np.full(n_in, -1, dtype=np.int32)
    finite_idx = np.flatnonzero(np.isfinite(pts).all(axis=1))
    n0 = finite_idx.size
    need = max(int(planar_points), 2)
    min_left = max(float(nr_points_factor) * n0, float(need))
    h_count = max(int(max_iterations), 1)
    thr = float(distance_threshold)
    occluding = bool(occlusion) and max_gap_angle is not None

    # The scan: the finite points and the open rays sorted by bearing (spos: the working points'
    # positions in it). The working points are the finite points in bearing order, centred for
    # float32 scoring.
    theta_all = np.arctan2(pts[finite_idx, 1], pts[finite_idx, 0])
    ob = np.zeros(0)
    if occluding and open_bearings is not None:
        ob = np.asarray(open_bearings, dtype=np.float64).reshape(-1)
        ob = ob[np.isfinite(ob)]
        ob = np.arctan2(np.sin(ob), np.cos(ob))
    seq_theta = np.concatenate((theta_all, ob))
    seq_order = np.argsort(seq_theta, kind="stable")
    is_pt = seq_order < n0
    spos = is_pt.nonzero()[0]
    order = seq_order[is_pt]
    idx = finite_idx[order]  # input index of every working point
    theta = theta_all[order]
    p = pts[idx]
    rng_all = np.hypot(p[:, 0], p[:, 1])
    centre = np.median(p, axis=0) if n0 else np.zeros(2)  # robust: see step 2 of the doc
    cx, cy = centre.tolist()
    q = p - centre
    # (3, M) homogeneous float32 coordinates: one matmul gives n.q - c + thr for every pair
    q32 = np.ones((3, n0), dtype=np.float32)
    q32[:2] = q.T
    band = np.float32(2.0 * thr).view(np.uint32)
    thr32 = np.float32(thr)
    scan = None
    if occluding and max_gap_angle is not None and n0:
        s_th = seq_theta[seq_order]
        s_q = np.zeros((s_th.size + 1, 3), dtype=np.float32)
        s_q[spos] = q32.T
        s_q[-1, :2] = -centre  # the sensor
        s_q[-1, 2] = 1.0
        before = np.empty(s_th.size)  # bearing gap before each entry, the first across the seam
        before[1:] = s_th[1:] - s_th[:-1]
        before[0] = s_th[0] + 2.0 * np.pi - s_th[-1]
        holes = (before > max_gap_angle).astype(np.int32)[:, None]
        sensor = s_q[-1].copy()
        scan = _Scan(qt=s_q, sensor=sensor, sensor_xy=(float(sensor[0]), float(sensor[1])),
                     holes=holes if holes.any() else None, off=np.float32(CLEAR_FACTOR * thr))
    key_all = spos + 1
    limits = _limits(float(max_gap_angle)) if max_gap_angle is not None else np.zeros(0)

    rng = np.random.default_rng(seed)
    free = np.ones(n0, dtype=bool)  # the points not on a line yet
    alive = np.arange(n0)  # their positions (into p), bearing order
    lines: list[tuple[float, float, float]] = []
    segments: list[tuple[float, float, float, float]] = []
    counts: list[int] = []

    while alive.size >= min_left and alive.size >= 2:
        m = alive.size
        qa = q32[:, alive]
        runs = None
        if max_gap_angle is not None:
            runs = _Runs(theta=theta[alive], rng=rng_all[alive], key=key_all[alive],
                         max_gap=float(max_gap_angle), chord=float(min_chord), scan=scan,
                         limits=limits, floor=need - 1)
        # pairs of distinct points: the first uniform, the second 1 to m - 1 on (uniform
        # pairs), or with runs planar_points / 4 to planar_points on in bearing (local pairs)
        lo, hi = 1, m - 1
        if runs is not None and m > 2:
            hi = min(need, m - 1)
            lo = max(1, hi // 4)
        u = rng.random((2, h_count))
        u *= np.array([[m], [hi - lo + 1]], dtype=np.float64)
        pair = u.astype(np.intp)
        pair[1] += pair[0] + lo
        pair[1] %= m
        (xa, xb), (ya, yb) = qa[0].take(pair), qa[1].take(pair)
        sd = np.empty((h_count, 3), dtype=np.float32)  # rows (nx, ny, -c): signed distances
        nx32, ny32 = ya - yb, xb - xa
        norm = np.hypot(nx32, ny32)
        norm[norm == 0.0] = np.nan  # a coincident pair: a NaN line, inlier of nothing
        nx32 /= norm
        ny32 /= norm
        sd[:, 0] = nx32
        sd[:, 1] = ny32
        nx32 *= xa
        ny32 *= ya
        nx32 += ny32
        np.negative(nx32, out=sd[:, 2])
        hyp = sd.copy()  # rows (nx, ny, thr - c), for the inlier test
        hyp[:, 2] += thr32
        away = sd  # the hypotheses with normals away from the sensor, for the occlusion rule
        if scan is not None:
            away = sd * -np.sign(sd @ scan.sensor)[:, None]
        step = max(1, _CHUNK_ELEMENTS // m)
        best, score, members = 0, -1, None
        for s in range(0, h_count, step):
            # |n.q - c| <= thr  <=>  0 <= n.q - c + thr <= 2 thr. Non-negative float32 sort like
            # their bit patterns, negatives and NaN have higher patterns: one uint32 compare.
            inl = (hyp[s : s + step] @ qa).view(np.uint32) <= band
            row, sc, run = _best(inl, away[s : s + step], runs)
            if sc > score:
                best, score, members = s + row, sc, run
                if run is None:
                    members = inl[row].nonzero()[0]
        if score < need or members is None:
            break
        qa64 = q[alive]
        # the best hypothesis's run as scored (float32), unless one of its points lies beyond
        # the threshold in float64 (coordinates so large that float32 is not enough): then its
        # run among the float64 inliers
        qx, qy = qa64[:, 0], qa64[:, 1]
        nx, ny, e = sd[best].astype(np.float64).tolist()
        pm = qa64[members]
        if np.count_nonzero(np.abs(pm[:, 0] * nx + pm[:, 1] * ny + e) > thr):
            members = (np.abs(qx * nx + qy * ny + e) <= thr).nonzero()[0]
            if runs is not None:
                members = _longest_run(members, runs,
                                       None if scan is None else _line_codes(nx, ny, e, scan))
            if members.size < need:
                break
            pm = qa64[members]
        # TLS refits: the run of the inliers of the TLS line of the members, until the TLS line
        # of the members holds planar_points of them within the threshold
        nx, ny, c = tls_line(pm)  # invariant: the TLS line of the members
        held = None
        for _ in range(_REFITS):
            d = np.abs(qx * nx + qy * ny - c)
            refined = _longest_run((d <= thr).nonzero()[0], runs,
                                   None if scan is None else _line_codes(nx, ny, -c, scan))
            if refined.size < need:
                held = None
                break
            if refined.size == members.size and np.array_equal(refined, members):
                # (half the refits) the same points: the same TLS line, which holds them all,
                # as refined holds only points within thr of it
                held = True
                break
            members = refined
            pm = qa64[members]
            nx, ny, c = tls_line(pm)
            held = _holds(pm, nx, ny, c, thr, need)
            if held:
                break
        if held is None:
            held = _holds(pm, nx, ny, c, thr, need)
        if not held:
            break
        sel = alive[members]
        c += nx * cx + ny * cy  # the TLS line of the members, uncentred
        if c < 0.0:
            nx, ny, c = -nx, -ny, -c
        t = p[sel] @ np.array([-ny, nx])
        t0, t1 = float(np.minimum.reduce(t)), float(np.maximum.reduce(t))
        fx, fy = c * nx, c * ny
        segments.append((fx + t0 * -ny, fy + t0 * nx, fx + t1 * -ny, fy + t1 * nx))
        lines.append((nx, ny, c))
        counts.append(int(sel.size))
        labels[idx[sel]] = len(lines) - 1
        free[sel] = False
        alive = free.nonzero()[0]

    if not lines:
        return LineSet.empty(n_in)
    return LineSet(
        labels=labels,
        lines=np.array(lines, dtype=np.float64).reshape(-1, 3),
        segments=np.array(segments, dtype=np.float64).reshape(-1, 2, 2),
        inlier_counts=np.array(counts, dtype=np.int64),
    )
