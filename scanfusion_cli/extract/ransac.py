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
2. All hypotheses are scored together from an (H, M) matrix of point-to-line distances (one
   float32 matmul of homogeneous coordinates of the points centred on their mean, and one
   compare; float32 keeps ~1e-5 m over a 100 m scan, far below any threshold, and is several
   times faster than float64 here), chunked over hypotheses when H*M is large. No Python loop
   over hypotheses. The score is the number of inliers within ``distance_threshold`` (or the
   longest qualifying run of them, below). Ties go to the hypothesis with more inliers, then the
   first drawn.
3. The best hypothesis's run is refit by total least squares and replaced by the run of the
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
increments none. Runs cost a per-row run-length pass over the inlier matrix; it is done only for
the rows that can still win (by decreasing inlier count, a run never being longer than its row's
count). The other runs of an accepted line stay unlabelled and may become lines of their own
later. With ``max_gap_angle=None`` the lines are infinite, as the document's.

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
the entries' codes along the bearing order (0 in front, 1 ambiguous, more than all the others
together behind) gives the sum over the gap between any two inliers in O(1); it is computed for
the rows whose runs are computed.

Chords (``min_chord``, with runs). A line seen edge-on, nearly through the sensor, holds every
point within its band over the bearings the band's thickness (2 ``distance_threshold``)
subtends, whatever their ranges: about 2 d / (r dtheta) consecutive beams at range r, 19 at
0.6 m and 11 at 1 m for 5 cm and 0.5 deg beams. At planar_points 30 that is nearer than a
VLP-16's minimum range; at 10, smoke within 1.15 m of the sensor makes lines whatever the rules
above. So a run counts only if it subtends, at its nearest point (range r_min), a chord
r_min x (its bearing span) of at least ``min_chord``: a run of n beams then needs
n - 1 >= min_chord / (r_min dtheta) near the sensor and planar_points further away.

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


def tls_line(points: F64) -> tuple[float, float, float]:
    """Total-least-squares line ``(nx, ny, c)`` through (M, 2) points, M >= 2, with c >= 0.

    The normal is the direction of least spread of the points (closed-form principal axis of
    their 2x2 scatter matrix).
    """
    centre = np.add.reduce(points, axis=0) / points.shape[0]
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


class _Scan(NamedTuple):
    """The scan as the sensor saw it, for the occlusion rule: every finite point and every open
    ray (a beam that saw nothing), in bearing order (S entries)."""

    qt: F32  # (S + 1, 3) homogeneous centred coordinates of the entries (open rays (0, 0, 0):
    #          near every line), then of the sensor
    holes: npt.NDArray[np.int32] | None  # (S, 1) 1 where the bearing gap before the entry (from
    #                                      the last one for the first) exceeds max_gap; None: none
    off: float  # m: CLEAR_FACTOR * distance_threshold
    through: int  # code of an entry seen through a line: more than S + S holes (see _codes)


class _Runs(NamedTuple):
    """The run rule of one search step (the module doc, "Runs", "Occlusion", "Chords")."""

    theta: F64  # (M,) bearings of the working points, sorted
    rng: F64  # (M,) their ranges
    key: I64  # (M,) their positions in the scan (_Scan entries) + 1: the cumulative code
    #           up to and including them
    max_gap: float  # rad
    chord: float  # m: least chord of a run at its nearest point (0: any)
    scan: _Scan | None  # None: no occlusion rule, gaps are judged by their bearing only


Codes = npt.NDArray[np.int32] | npt.NDArray[np.int64]


def _codes(lines: npt.NDArray[np.floating], scan: _Scan) -> Codes:
    """(S + 1, b) cumulative codes of the scan entries for each line of ``lines`` (b, 3): rows
    ``(nx, ny, e)``, signed distance ``nx qx + ny qy + e`` in centred coordinates, unit normals
    of either sign. An entry codes 0 when it lies clearly in front of the line (it occludes it),
    ``scan.through`` when it lies clearly behind it (seen through it), else 1 (near the line, or
    an open ray: ambiguous); a hole in the scan before it adds 1. [j, h] sums entries 0..j-1
    (entries along the first axis: a cumulative sum down columns is 3x faster than along rows).

    The entries strictly between scan positions i < j that are both inliers (code 1, as near
    the line) sum to ``cum[j + 1] - cum[i + 1] - 1``."""
    s = scan.qt @ np.asarray(lines, dtype=np.float32).T  # (S + 1, b), the sensor last
    s *= -np.sign(s[-1:])  # > 0: the far side of each line from the sensor
    n = s.shape[0] - 1
    cum = np.empty((n + 1, s.shape[1]), dtype=np.int32 if scan.through < 2**31 // (n + 1)
                   else np.int64)
    cum[0] = 0
    x = cum[1:]
    np.greater_equal(s[:n], np.float32(-scan.off), out=x, casting="unsafe")
    if scan.holes is not None:
        x += scan.holes
    np.putmask(x, s[:n] > np.float32(scan.off), scan.through)
    np.cumsum(x, axis=0, out=x)
    return cum


def _joins(dth: F64, between: Codes | None, runs: _Runs) -> B8:
    """Whether consecutive inliers ``dth`` (rad) apart in bearing belong to one run,
    ``between`` the summed codes of the scan entries between them (None without the occlusion
    rule: by the bearing gap alone)."""
    short = dth <= runs.max_gap
    if between is None:
        return np.asarray(short)
    # an occluded gap: every entry clearly in front of the line, no hole in the scan; only for
    # points less than pi apart do all rays between them cross the line between them
    return np.asarray((short & (between <= AMBIGUOUS_PER_GAP)) | ((between == 0) & (dth < np.pi)))


def _longest_run(members: I64, runs: _Runs | None, codes: Codes | None) -> I64:
    """The longest run of ``members`` (indices of working points, sorted by bearing) of those
    that subtend at least ``runs.chord``, under the line whose cumulative codes are ``codes``
    (S + 1,) (None without the occlusion rule); a run crossing the +-pi seam first on ties, then
    the earliest; none (empty) if no run qualifies. Without ``runs``: all of them."""
    if runs is None or members.size < 2:
        return members
    th = runs.theta[members]
    between = seam = None
    if codes is not None:
        kc = codes[runs.key[members]]
        between = kc[1:] - kc[:-1] - 1
        seam = codes[-1:] - kc[-1:] + kc[:1] - 1
    starts = np.flatnonzero(~_joins(th[1:] - th[:-1], between, runs)) + 1
    bounds = np.concatenate(([0], starts, [members.size]))
    first, last = bounds[:-1], bounds[1:] - 1
    lengths = bounds[1:] - bounds[:-1]
    near = np.minimum.reduceat(runs.rng[members], first)
    span = th[last] - th[first]
    wraps = starts.size > 0 and bool(_joins(th[:1] + 2.0 * np.pi - th[-1:], seam, runs)[0])
    if wraps:  # the last run continues into the first: one run, at index 0
        lengths[0] += lengths[-1]
        near[0] = min(near[0], near[-1])
        span[0] = th[last[0]] + 2.0 * np.pi - th[first[-1]]
        lengths[-1] = 0
    lengths[span * near < runs.chord] = 0
    k = int(np.argmax(lengths))
    if lengths[k] == 0:
        return members[:0]
    if wraps and k == 0:
        return np.concatenate((members[first[-1] :], members[: last[0] + 1]))
    return members[first[k] : last[k] + 1]


def _count(inl: B8) -> I64:
    """(H,) inliers per row of an (H, M) bool matrix (a uint8 sum: 4x faster than count_nonzero)."""
    acc = np.uint16 if inl.shape[1] < 65536 else np.int64
    return inl.view(np.uint8).sum(axis=1, dtype=acc).astype(np.int64)


def _run_scores(inl: B8, runs: _Runs, codes: Codes | None) -> I64:
    """(H,) longest qualifying run (see _longest_run) of the inliers of each row of ``inl``
    (H, M), points sorted by bearing; ``codes`` (S + 1, H) the rows' cumulative codes (None
    without the occlusion rule)."""
    h, m = inl.shape
    flat = np.flatnonzero(inl)  # sorted by row, then by bearing (faster than a 2D nonzero)
    score = np.zeros(h, dtype=np.int64)
    if flat.size == 0:
        return score
    hh = flat // m
    mm = flat - hh * m
    th = runs.theta[mm]
    between = kc = None
    if codes is not None:  # garbage across rows, which split anyway
        kc = codes.ravel()[runs.key[mm] * h + hh]
        between = kc[1:] - kc[:-1] - 1
    new_run = np.empty(hh.size, dtype=bool)
    new_run[0] = True
    np.not_equal(hh[1:], hh[:-1], out=new_run[1:])
    new_run[1:] |= ~_joins(th[1:] - th[:-1], between, runs)
    run_start = np.flatnonzero(new_run)
    run_end = np.empty_like(run_start)
    run_end[:-1] = run_start[1:] - 1
    run_end[-1] = hh.size - 1
    run_len = run_end - run_start + 1
    near = np.minimum.reduceat(runs.rng[mm], run_start)
    wide = (th[run_end] - th[run_start]) * near >= runs.chord
    run_h = hh[run_start]
    # the runs of one row are consecutive: group them
    grp = np.empty(run_h.size, dtype=bool)
    grp[0] = True
    np.not_equal(run_h[1:], run_h[:-1], out=grp[1:])
    rf = np.flatnonzero(grp)  # each row's first run
    rl = np.empty_like(rf)  # and last
    rl[:-1] = rf[1:] - 1
    rl[-1] = run_h.size - 1
    best = np.maximum.reduceat(np.where(wide, run_len, 0), rf)
    # a run crossing the +-pi seam appears as the row's last and first runs: merge them
    fe, le = run_start[rf], run_end[rl]
    seam = None
    if codes is not None and kc is not None:
        seam = codes[-1, run_h[rf]] - kc[le] + kc[fe] - 1
    wraps = (rf != rl) & _joins(th[fe] + 2.0 * np.pi - th[le], seam, runs)
    m_span = th[run_end[rf]] + 2.0 * np.pi - th[run_start[rl]]
    wraps &= m_span * np.minimum(near[rf], near[rl]) >= runs.chord
    merged = run_len[rf] + run_len[rl]
    score[run_h[rf]] = np.where(wraps, np.maximum(best, merged), best)
    return score


# Hypotheses whose runs are scored at once first, in order of decreasing inlier count.
_BATCH = 8


def _best(inl: B8, lines: F32, runs: _Runs | None, floor: int = 0
          ) -> tuple[int, int, Codes | None]:
    """(row, score, codes) of the best hypothesis of an (H, M) inlier matrix ``inl``: score -1
    when no row has more than ``floor`` inliers; codes (S + 1,) the row's cumulative codes with
    the occlusion rule, else None.

    The score is the inlier count, or with ``runs`` the longest qualifying run of inliers
    (points sorted by bearing; ``lines`` (H, 3) the hypotheses as signed-distance rows, for the
    occlusion rule). Ties go to the row with more inliers, then to the lower row. A run is never
    longer than its row's count, so runs are computed in batches of rows by decreasing count
    (doubling in size), until no row left could score higher than the best run found (or than
    ``floor``).
    """
    counts = _count(inl)
    if runs is None:
        row = int(np.argmax(counts))
        return row, int(counts[row]), None
    by_count = np.argsort(-counts, kind="stable")
    best_row, best, best_codes = int(by_count[0]), -1, None
    start, size = 0, _BATCH
    while start < by_count.size:
        rows = by_count[start : start + size]
        rows = rows[counts[rows] > max(best, floor)]
        if rows.size == 0:
            break
        codes = _codes(lines[rows], runs.scan) if runs.scan is not None else None
        scores = _run_scores(inl[rows], runs, codes)
        k = int(np.argmax(scores))
        if scores[k] > best:
            best_row, best = int(rows[k]), int(scores[k])
            best_codes = None if codes is None else codes[:, k]
        start += size
        size *= 2
    return best_row, best, best_codes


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
    spos = np.flatnonzero(is_pt)
    order = seq_order[is_pt]
    idx = finite_idx[order]  # input index of every working point
    theta = theta_all[order]
    p = pts[idx]
    rng_all = np.hypot(p[:, 0], p[:, 1])
    centre = p.mean(axis=0) if n0 else np.zeros(2)
    q = p - centre
    # (3, M) homogeneous float32 coordinates: one matmul gives n.q - c + thr for every pair
    q32 = np.ones((3, n0), dtype=np.float32)
    q32[:2] = q.T
    band = np.float32(2.0 * thr).view(np.uint32)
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
        scan = _Scan(qt=s_q, holes=holes if holes.any() else None, off=CLEAR_FACTOR * thr,
                     through=2 * s_th.size + 1)

    def codes_of(nx: float, ny: float, e: float) -> Codes | None:
        """The cumulative codes of one line (signed distance nx qx + ny qy + e)."""
        return None if scan is None else _codes(np.array([[nx, ny, e]]), scan)[:, 0]

    rng = np.random.default_rng(seed)
    alive = np.arange(n0)  # positions (into p) of the points not on a line yet, bearing order
    lines: list[tuple[float, float, float]] = []
    segments: list[F64] = []
    counts: list[int] = []

    while alive.size >= min_left and alive.size >= 2:
        m = alive.size
        qa = q32[:, alive]
        runs = None
        if max_gap_angle is not None:
            runs = _Runs(theta=theta[alive], rng=rng_all[alive], key=spos[alive] + 1,
                         max_gap=float(max_gap_angle), chord=float(min_chord), scan=scan)
        # pairs of distinct points: the first uniform, the second 1 to m - 1 on (uniform
        # pairs), or with runs planar_points / 4 to planar_points on in bearing (local pairs)
        lo, hi = 1, m - 1
        if runs is not None and m > 2:
            hi = min(need, m - 1)
            lo = max(1, hi // 4)
        u = rng.random((2, h_count)) * np.array([[m], [hi - lo + 1]])
        pair = u.astype(np.intp)
        pair[1] += pair[0] + lo
        pair[1] %= m
        ab = qa[:2, pair.ravel()].reshape(2, 2, h_count)  # (coordinate, point, hypothesis)
        sd = np.empty((h_count, 3), dtype=np.float32)  # rows (nx, ny, -c): signed distances
        sd[:, 0] = ab[1, 0] - ab[1, 1]
        sd[:, 1] = ab[0, 1] - ab[0, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            sd[:, :2] /= np.hypot(sd[:, 0], sd[:, 1])[:, None]  # coincident pair: NaN
        sd[:, 2] = -(sd[:, 0] * ab[0, 0] + sd[:, 1] * ab[1, 0])
        hyp = sd.copy()  # rows (nx, ny, thr - c), for the inlier test
        hyp[:, 2] += np.float32(thr)
        step = max(1, _CHUNK_ELEMENTS // m)
        best, score, best_codes = 0, -1, None
        for s in range(0, h_count, step):
            # |n.q - c| <= thr  <=>  0 <= n.q - c + thr <= 2 thr. Non-negative float32 sort like
            # their bit patterns, negatives and NaN have higher patterns: one uint32 compare.
            shifted = hyp[s : s + step] @ qa
            row, sc, cds = _best(shifted.view(np.uint32) <= band, sd[s : s + step], runs,
                                 need - 1)
            if sc > score:
                best, score, best_codes = s + row, sc, cds
        if score < need:
            break
        # the best hypothesis's run (float64, centred)
        qa64 = q[alive]
        nx, ny, e = sd[best].astype(np.float64).tolist()
        d = np.abs(qa64[:, 0] * nx + qa64[:, 1] * ny + e)
        members = _longest_run(np.flatnonzero(d <= thr), runs, best_codes)
        if members.size < need:
            break
        # TLS refits: the run of the inliers of the TLS line of the members, until the TLS line
        # of the members holds planar_points of them within the threshold
        nx, ny, c = tls_line(qa64[members])  # invariant: the TLS line of the members
        for _ in range(_REFITS):
            d = np.abs(qa64[:, 0] * nx + qa64[:, 1] * ny - c)
            refined = _longest_run(np.flatnonzero(d <= thr), runs, codes_of(nx, ny, -c))
            if refined.size < need:
                break
            members = refined
            nx, ny, c = tls_line(qa64[members])
            if _holds(qa64[members], nx, ny, c, thr, need):
                break
        if not _holds(qa64[members], nx, ny, c, thr, need):
            break
        sel = alive[members]
        pm = p[sel]
        c += nx * centre[0] + ny * centre[1]  # the TLS line of the members, uncentred
        if c < 0.0:
            nx, ny, c = -nx, -ny, -c
        dvec = np.array([-ny, nx])
        t = pm @ dvec
        foot = c * np.array([nx, ny])
        segments.append(np.stack((foot + t.min() * dvec, foot + t.max() * dvec)))
        lines.append((nx, ny, c))
        counts.append(int(sel.size))
        labels[idx[sel]] = len(lines) - 1
        keep = np.ones(m, dtype=bool)
        keep[members] = False
        alive = alive[keep]

    if not lines:
        return LineSet.empty(n_in)
    return LineSet(
        labels=labels,
        lines=np.array(lines, dtype=np.float64).reshape(-1, 3),
        segments=np.array(segments, dtype=np.float64).reshape(-1, 2, 2),
        inlier_counts=np.array(counts, dtype=np.int64),
    )
