"""RANSAC line segmentation of 2D scan points (the document's "horizontal line segmentation").

Lines are extracted one after another, as in velodyne_to_laserscan, made exact:

1. Of the ``M`` points not yet on a line, ``max_iterations`` hypotheses are drawn at once, each the
   line through a pair of distinct points (uniform pairs, ``numpy.random.Generator(seed)``: the
   same input and seed give the same lines).
2. All hypotheses are scored together from an (H, M) matrix of point-to-line distances (one
   float32 matmul of homogeneous coordinates of the points centred on their mean, and one
   compare; float32 keeps ~1e-5 m over a 100 m scan, far below any threshold, and is several
   times faster than float64 here), chunked over hypotheses when H*M is large. No Python loop
   over hypotheses. The score is the number of inliers within ``distance_threshold`` (or the
   longest run of them, below). Ties go to the hypothesis with more inliers, then the first drawn.
3. The best hypothesis's inliers are refit by total least squares, the inliers of the refit line
   are recomputed (kept if still >= ``planar_points``), and the line is stored as the TLS fit of
   exactly the points it labels.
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

The line representation (:class:`LineSet`) is the Hessian normal form ``n . p = c`` with a unit
normal and ``c >= 0`` (the normal points away from the origin), plus the segment of the inliers:
the projections of the extreme inliers onto the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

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


def _longest_run(members: I64, theta: F64, max_gap: float | None) -> I64:
    """The longest run of ``members`` (indices of points sorted by bearing ``theta``), a run
    crossing the +-pi seam first on ties, then the earliest. Without ``max_gap``: all of them."""
    if max_gap is None or members.size < 2:
        return members
    th = theta[members]
    starts = np.flatnonzero(th[1:] - th[:-1] > max_gap) + 1
    if starts.size == 0:
        return members
    bounds = np.concatenate(([0], starts, [members.size]))
    lengths = bounds[1:] - bounds[:-1]
    if th[0] + 2.0 * np.pi - th[-1] <= max_gap:  # the last run continues into the first
        wrap_len = int(lengths[0] + lengths[-1])
        k = int(np.argmax(lengths[1:-1])) + 1 if lengths.size > 2 else -1
        if k < 0 or wrap_len >= lengths[k]:
            return np.concatenate((members[bounds[-2] :], members[: bounds[1]]))
        return members[bounds[k] : bounds[k + 1]]
    k = int(np.argmax(lengths))
    return members[bounds[k] : bounds[k + 1]]


def _count(inl: B8) -> I64:
    """(H,) inliers per row of an (H, M) bool matrix (a uint8 sum: 4x faster than count_nonzero)."""
    acc = np.uint16 if inl.shape[1] < 65536 else np.int64
    return inl.view(np.uint8).sum(axis=1, dtype=acc).astype(np.int64)


def _run_scores(inl: B8, theta: F64, max_gap: float) -> I64:
    """(H,) longest run of inliers of each row of ``inl`` (H, M), points sorted by bearing."""
    h = inl.shape[0]
    hh, mm = np.nonzero(inl)  # sorted by row, then by bearing
    score = np.zeros(h, dtype=np.int64)
    if hh.size == 0:
        return score
    th = theta[mm]
    new_run = np.empty(hh.size, dtype=bool)
    new_run[0] = True
    np.not_equal(hh[1:], hh[:-1], out=new_run[1:])
    new_run[1:] |= th[1:] - th[:-1] > max_gap
    run_start = np.flatnonzero(new_run)
    run_len = np.empty(run_start.size, dtype=np.int64)
    run_len[:-1] = run_start[1:] - run_start[:-1]
    run_len[-1] = hh.size - run_start[-1]
    run_h = hh[run_start]
    # the runs of one row are consecutive: group them
    grp = np.empty(run_h.size, dtype=bool)
    grp[0] = True
    np.not_equal(run_h[1:], run_h[:-1], out=grp[1:])
    grp_first = np.flatnonzero(grp)
    grp_last = np.empty_like(grp_first)
    grp_last[:-1] = grp_first[1:] - 1
    grp_last[-1] = run_h.size - 1
    best = np.maximum.reduceat(run_len, grp_first)
    # a run crossing the +-pi seam appears as the row's last and first runs: merge them
    first_entry = run_start[grp_first]
    last_entry = run_start[grp_last] + run_len[grp_last] - 1
    wraps = (grp_first != grp_last) & (th[first_entry] + 2.0 * np.pi - th[last_entry] <= max_gap)
    merged = run_len[grp_first] + run_len[grp_last]
    score[run_h[grp_first]] = np.where(wraps, np.maximum(best, merged), best)
    return score


# Hypotheses whose runs are scored at once, in order of decreasing inlier count.
_BATCH = 8


def _best(inl: B8, theta: F64, max_gap: float | None) -> tuple[int, int]:
    """(row, score) of the best hypothesis of an (H, M) inlier matrix ``inl``.

    The score is the inlier count, or with ``max_gap`` the longest run of inliers (points sorted
    by bearing ``theta``). Ties go to the row with more inliers, then to the lower row. A run is
    never longer than its row's count, so runs are computed in batches of rows by decreasing
    count, until no row left could score higher than the best run found.
    """
    counts = _count(inl)
    if max_gap is None:
        row = int(np.argmax(counts))
        return row, int(counts[row])
    by_count = np.argsort(-counts, kind="stable")
    best_row, best = int(by_count[0]), -1
    for s in range(0, by_count.size, _BATCH):
        rows = by_count[s : s + _BATCH]
        rows = rows[counts[rows] > best]
        if rows.size == 0:
            break
        runs = _run_scores(inl[rows], theta, max_gap)
        k = int(np.argmax(runs))
        if runs[k] > best:
            best_row, best = int(rows[k]), int(runs[k])
    return best_row, best


def fit_lines(
    points: npt.ArrayLike,
    *,
    planar_points: int,
    max_iterations: int,
    distance_threshold: float,
    nr_points_factor: float,
    seed: int = 0,
    max_gap_angle: float | None = None,
) -> LineSet:
    """Extract lines from (N, 2) points (metres) by sequential RANSAC (see the module doc).

    planar_points: least inliers of a line (>= 2). max_iterations: hypotheses per line (>= 1).
    distance_threshold: greatest inlier distance from a line (m). nr_points_factor: stop once
    fewer than this fraction of the finite input points is left (0..1). seed: of the sampler.
    max_gap_angle: radians; None for infinite lines, else lines are runs of inliers seen from the
    origin with bearing gaps of at most this.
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

    # Work on the finite points sorted by bearing (for the runs), centred for float32 scoring.
    theta_all = np.arctan2(pts[finite_idx, 1], pts[finite_idx, 0])
    order = np.argsort(theta_all, kind="stable")
    idx = finite_idx[order]  # input index of every working point
    theta = theta_all[order]
    p = pts[idx]
    centre = p.mean(axis=0) if n0 else np.zeros(2)
    q = p - centre
    # (3, M) homogeneous float32 coordinates: one matmul gives n.q - c + thr for every pair
    q32 = np.ones((3, n0), dtype=np.float32)
    q32[:2] = q.T
    band = np.float32(2.0 * thr).view(np.uint32)

    rng = np.random.default_rng(seed)
    alive = np.arange(n0)  # positions (into p) of the points not on a line yet, bearing order
    lines: list[tuple[float, float, float]] = []
    segments: list[F64] = []
    counts: list[int] = []

    while alive.size >= min_left and alive.size >= 2:
        m = alive.size
        qa = q32[:, alive]
        ta = theta[alive]
        first = rng.integers(0, m, size=h_count)
        second = (first + rng.integers(1, m, size=h_count)) % m  # distinct from first
        a, b = qa[:2, first], qa[:2, second]
        hyp = np.empty((h_count, 3), dtype=np.float32)  # rows (nx, ny, thr - c)
        hyp[:, 0] = a[1] - b[1]
        hyp[:, 1] = b[0] - a[0]
        with np.errstate(invalid="ignore", divide="ignore"):
            hyp[:, :2] /= np.hypot(hyp[:, 0], hyp[:, 1])[:, None]  # coincident pair: NaN
        hyp[:, 2] = thr - (hyp[:, 0] * a[0] + hyp[:, 1] * a[1])
        step = max(1, _CHUNK_ELEMENTS // m)
        best, score = 0, -1
        for s in range(0, h_count, step):
            # |n.q - c| <= thr  <=>  0 <= n.q - c + thr <= 2 thr. Non-negative float32 sort like
            # their bit patterns, negatives and NaN have higher patterns: one uint32 compare.
            shifted = hyp[s : s + step] @ qa
            row, sc = _best(shifted.view(np.uint32) <= band, ta, max_gap_angle)
            if sc > score:
                best, score = s + row, sc
        if score < need:
            break
        # the best hypothesis's inliers, then TLS refinement (in float64, centred)
        qa64 = q[alive]
        nb = hyp[best].astype(np.float64)
        d0 = np.abs(qa64 @ nb[:2] + (nb[2] - thr))
        members = _longest_run(np.flatnonzero(d0 <= thr), ta, max_gap_angle)
        nx, ny, c = tls_line(qa64[members])
        d1 = np.abs(qa64[:, 0] * nx + qa64[:, 1] * ny - c)
        refined = _longest_run(np.flatnonzero(d1 <= thr), ta, max_gap_angle)
        if refined.size >= need:
            members = refined
        if members.size < need:
            break
        sel = alive[members]
        pm = p[sel]
        nx, ny, c = tls_line(pm)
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
