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

import numpy as np
import numpy.typing as npt

from scanfusion_cli.extract import _ransac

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
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        if len(self) == 0 or p.shape[0] == 0:
            return np.zeros(p.shape[0], dtype=bool)
        return _ransac.near(p, np.ascontiguousarray(self.lines),
                            np.ascontiguousarray(self.segments), float(distance), float(margin))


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
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    need = max(int(planar_points), 2)
    n0 = int(np.count_nonzero(np.isfinite(pts).all(axis=1)))
    min_left = max(float(nr_points_factor) * n0, float(need))
    ob = np.zeros(0)
    if occlusion and max_gap_angle is not None and open_bearings is not None:
        ob = np.asarray(open_bearings, dtype=np.float64).reshape(-1)
        ob = np.ascontiguousarray(ob[np.isfinite(ob)])
    labels, lines, segments, counts = _ransac.fit(
        pts, need, max(int(max_iterations), 1), float(distance_threshold), min_left,
        np.random.default_rng(seed), -1.0 if max_gap_angle is None else float(max_gap_angle),
        bool(occlusion), float(min_chord), CLEAR_FACTOR, ob)
    return LineSet(labels=labels, lines=lines, segments=segments, inlier_counts=counts)
