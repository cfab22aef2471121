# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=True
"""Compiled kernel of :func:`scanfusion_cli.extract.ransac.fit_lines` (sequential RANSAC).

The rules (hypotheses, runs, the occlusion and chord rules, the refits) are stated in the
ransac module's docstring; this module computes them, in float64, one search step after
another, each step a list of named steps:

1. ``_draw``: the hypotheses, lines through pairs of distinct working points;
2. ``_score``: every hypothesis's inlier count, then its longest qualifying run, by decreasing
   count until no hypothesis left can score higher;
3. ``_refit``: total least squares on the best run, and the run of its line, until stable;
4. ``_recheck``: the refit line still holds ``planar_points`` of its points;
5. ``_accept``: the line, its segment and labels; its points leave the working set.

Everything but the random draws (``numpy.random.Generator.random``, for the same sequence as
ever per seed) runs without the GIL.
"""

from libc.math cimport atan2, cos, fabs, hypot, nextafter, nextafterf, sin, sqrt, INFINITY, M_PI
from libc.stdint cimport int32_t, int64_t, uint64_t

import numpy as np

cdef extern from "_select.h":
    double sf_select(double *a, ptrdiff_t n, ptrdiff_t k) noexcept nogil
    double sf_max(const double *a, ptrdiff_t n) noexcept nogil

cdef extern from "_simd.h":
    int sf_count(const float *x, const float *y, int m, float nx, float ny, float e,
                 float thr) noexcept nogil
    void sf_count4(const float *x, const float *y, int m, const float *nx, const float *ny,
                   const float *e, float thr, int *out) noexcept nogil
    void sf_mask(const float *x, const float *y, int m, float nx, float ny, float e,
                 float thr, unsigned char *out) noexcept nogil

cdef double TWO_PI = 2.0 * M_PI

#: refits of an accepted line's members, at most (one is almost always enough)
cdef int REFITS = 4


cdef struct Line:
    double nx, ny, e  # signed distance nx qx + ny qy + e in centred coordinates


cdef struct Rules:
    # the run rule (module doc of ransac, "Runs", "Occlusion", "Chords")
    bint runs  # lines are runs of inliers (else infinite lines)
    bint occlusion  # gaps are judged by what the scan shows in them
    double max_gap  # rad
    double lim_front  # a gap of occluders only may be below this (max(pi, max_gap+))
    double chord  # m
    double thr  # m: inlier distance
    double off  # m: CLEAR_FACTOR * thr
    Py_ssize_t floor  # runs of at most this many points do not count
    Py_ssize_t need  # planar_points (>= 2)


cdef class _Fit:
    """The state of one fit: the scan (points and open rays in bearing order) and the working
    points."""

    cdef Rules R
    # the working points: all finite points in bearing order (position p)
    cdef double[::1] qx, qy  # centred coordinates
    cdef double[::1] th  # bearing (rad)
    cdef double[::1] rg  # range from the sensor (m)
    cdef int64_t[::1] key  # position in the scan
    # the scan: S entries (points and open rays) in bearing order
    cdef double[::1] ex, ey  # centred coordinates (open rays: unused)
    cdef unsigned char[::1] is_open
    cdef unsigned char[::1] hole  # the bearing gap before the entry exceeds max_gap
    cdef Py_ssize_t S
    cdef double sx, sy  # the sensor, centred
    # the alive points (positions), and scratch
    cdef int64_t[::1] alive
    cdef Py_ssize_t m
    cdef int64_t[::1] inl, runs_start, best_members, cand_members, rows
    cdef double[::1] ax, ay  # the alive points' coordinates, contiguous
    cdef float[::1] fx, fy  # the same in float32, for the vectorised bounds (_simd.h)
    cdef float thr32  # the threshold widened for float32 rounding (a bound, see _score)
    cdef unsigned char[::1] mask
    cdef int64_t[::1] counts, by_count
    cdef double[:, ::1] hyp  # (h, 3) the hypotheses (nx, ny, e)


cdef inline Line _oriented(_Fit F, Line L) noexcept nogil:
    """The line with its normal pointing away from the sensor (a zero line if the sensor is on
    it: every entry is then ambiguous)."""
    cdef double side = L.nx * F.sx + L.ny * F.sy + L.e
    cdef Line o
    cdef double s = -1.0 if side > 0.0 else (1.0 if side < 0.0 else 0.0)
    o.nx = s * L.nx
    o.ny = s * L.ny
    o.e = s * L.e
    return o


cdef inline int _code(_Fit F, Line o, Py_ssize_t k) noexcept nogil:
    """0: the scan entry k lies clearly in front of the line (it occludes it), 2: clearly
    behind it (seen through it), 1: near it, or an open ray (ambiguous); plus 1 for a hole in
    the scan before it."""
    cdef double s
    cdef int c
    if F.is_open[k]:
        c = 1
    else:
        s = o.nx * F.ex[k] + o.ny * F.ey[k] + o.e
        c = (s >= -F.R.off) + (s > F.R.off)
    return c + F.hole[k]


cdef inline bint _joins(_Fit F, Line o, Py_ssize_t a, Py_ssize_t b, bint seam
                        ) noexcept nogil:
    """Two inliers consecutive in bearing (positions a before b, across the +-pi seam if
    ``seam``) belong to one run (module doc of ransac, "Occlusion")."""
    cdef double dth = F.th[b] - F.th[a]
    if seam:
        dth += TWO_PI
    if not F.R.occlusion:
        return dth <= F.R.max_gap
    if dth >= F.R.lim_front:
        return False
    cdef bint short_gap = dth <= F.R.max_gap
    cdef Py_ssize_t ka = F.key[a], kb = F.key[b], k
    cdef int total = F.hole[kb]  # entry b itself is an inlier (near the line): only its hole
    if total and not short_gap:
        return False
    k = ka + 1
    while True:
        if k == F.S:
            if not seam:
                break
            k = 0
        if k == kb:
            break
        total += _code(F, o, k)
        if total >= 2 or (total and not short_gap):
            return False
        k += 1
    return True  # total 0: occluders only (under lim_front); 1: one ambiguous, a short gap


cdef inline double _min(double a, double b) noexcept nogil:
    return a if a < b else b


cdef Py_ssize_t _best_run(_Fit F, Line L, int64_t[::1] members, Py_ssize_t *n_inliers
                          ) noexcept nogil:
    """The longest qualifying run of the working points' inliers of line L (a seam-crossing one
    first on ties, then the earliest), into ``members`` (positions, in run order); its length,
    0 if no run qualifies (or none is longer than R.floor). Without runs: all inliers."""
    cdef Py_ssize_t j, p, c = 0, nr = 0, t, s0, s1, ln, best = 0, best_s = -1, i
    cdef double d, near, span
    cdef Line o = _oriented(F, L)
    cdef int64_t[::1] inl = F.inl, st = F.runs_start
    cdef const double *ax = &F.ax[0]
    cdef const double *ay = &F.ay[0]
    cdef unsigned char *mask = &F.mask[0]
    # the candidates by the float32 bound (vectorised), then the inliers in float64
    sf_mask(&F.fx[0], &F.fy[0], <int>F.m, <float>L.nx, <float>L.ny, <float>L.e, F.thr32, mask)
    cdef Py_ssize_t w, jend
    for w in range(0, F.m, 8):  # eight mask bytes at a time: most are 0
        jend = min(w + 8, F.m)
        if jend == w + 8 and (<uint64_t*>(mask + w))[0] == 0:
            continue
        for j in range(w, jend):
            if mask[j]:
                d = L.nx * ax[j] + L.ny * ay[j] + L.e
                if fabs(d) <= F.R.thr:
                    inl[c] = F.alive[j]
                    c += 1
    n_inliers[0] = c
    if c == 0:
        return 0
    if not F.R.runs:
        for t in range(c):
            members[t] = inl[t]
        return c
    # runs: starts of runs in the inlier list
    st[0] = 0
    nr = 1
    for t in range(1, c):
        if not _joins(F, o, inl[t - 1], inl[t], False):
            st[nr] = t
            nr += 1
    st[nr] = c  # sentinel
    # the seam: the last run continues into the first one
    cdef bint wraps = nr >= 2 and _joins(F, o, inl[c - 1], inl[0], True)
    cdef Py_ssize_t first_run = 1 if wraps else 0, last_run = nr - 1 if wraps else nr
    cdef Py_ssize_t best_len = 0
    cdef bint best_wraps = False
    if wraps:  # one run: the last run, then the first (runs are judged whole)
        s0 = st[nr - 1]
        s1 = st[1]
        ln = (c - s0) + s1
        if ln > F.R.floor:
            near = INFINITY
            for t in range(s0, c):
                near = _min(near, F.rg[inl[t]])
            for t in range(0, s1):
                near = _min(near, F.rg[inl[t]])
            span = F.th[inl[s1 - 1]] + TWO_PI - F.th[inl[s0]]
            if span * near >= F.R.chord:
                best_len = ln
                best_wraps = True
    for i in range(first_run, last_run):
        s0 = st[i]
        s1 = st[i + 1]
        ln = s1 - s0
        if ln <= F.R.floor or ln <= best_len:
            continue
        near = INFINITY
        for t in range(s0, s1):
            near = _min(near, F.rg[inl[t]])
        span = F.th[inl[s1 - 1]] - F.th[inl[s0]]
        if span * near >= F.R.chord:
            best_len = ln
            best_s = s0
            best_wraps = False
    if best_len == 0:
        return 0
    if best_wraps:
        s0 = st[nr - 1]
        s1 = st[1]
        j = 0
        for t in range(s0, c):
            members[j] = inl[t]
            j += 1
        for t in range(0, s1):
            members[j] = inl[t]
            j += 1
    else:
        for t in range(best_len):
            members[t] = inl[best_s + t]
    return best_len


cdef Line _tls(_Fit F, int64_t[::1] members, Py_ssize_t k) noexcept nogil:
    """The total-least-squares line of k working points (k >= 2) (see _tls_xy)."""
    return _tls_xy(&F.qx[0], &F.qy[0], &members[0], k)


cdef Line _tls_xy(const double *qx, const double *qy, const int64_t *members, Py_ssize_t k
                  ) noexcept nogil:
    """The total-least-squares line of the k points (qx, qy)[members] (k >= 2), as a
    signed-distance line ``n . q - c`` with c >= 0: the normal is the direction of least
    spread (closed-form principal axis of the 2x2 scatter matrix)."""
    cdef double cx = 0.0, cy = 0.0, sxx = 0.0, sxy = 0.0, syy = 0.0, dx, dy, phi, nx, ny, c
    cdef Py_ssize_t t, p
    for t in range(k):
        p = members[t]
        cx += qx[p]
        cy += qy[p]
    cx /= k
    cy /= k
    for t in range(k):
        p = members[t]
        dx = qx[p] - cx
        dy = qy[p] - cy
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
    phi = 0.5 * atan2(2.0 * sxy, sxx - syy)  # the direction of the major axis
    nx = -sin(phi)
    ny = cos(phi)
    c = nx * cx + ny * cy
    if c < 0.0:
        nx, ny, c = -nx, -ny, -c
    cdef Line L
    L.nx = nx
    L.ny = ny
    L.e = -c
    return L


def tls(const double[::1] x, const double[::1] y):
    """The total-least-squares line ``(nx, ny, c)``, c >= 0, of the points (x, y), k >= 2."""
    cdef Py_ssize_t k = x.shape[0]
    members_np = np.arange(k, dtype=np.int64)
    cdef int64_t[::1] members = members_np
    cdef Line L = _tls_xy(&x[0], &y[0], &members[0], k)
    return L.nx, L.ny, -L.e


cdef bint _holds(_Fit F, int64_t[::1] members, Py_ssize_t k, Line L) noexcept nogil:
    """At least R.need of the k points lie within R.thr of L."""
    cdef Py_ssize_t t, p, c = 0
    for t in range(k):
        p = members[t]
        c += fabs(L.nx * F.qx[p] + L.ny * F.qy[p] + L.e) <= F.R.thr
    return c >= F.R.need


cdef void _draw(_Fit F, const double *u, Py_ssize_t h) noexcept nogil:
    """The h hypotheses of a step from 2 h uniform draws u (the first h for the first points,
    the next h for the second ones, as ``Generator.random((2, h))``): a first point uniform over the m
    working points, the second 1 to m - 1 on (infinite lines), or with runs planar_points / 4
    to planar_points on in bearing order (local pairs); a coincident pair is a NaN line (inlier
    of nothing)."""
    cdef Py_ssize_t m = F.m, lo = 1, hi = m - 1, i, a, b
    if F.R.runs and m > 2:
        hi = min(F.R.need, m - 1)
        lo = max(1, hi // 4)
    cdef double xa, ya, xb, yb, nx, ny, nn
    for i in range(h):
        a = <Py_ssize_t>(u[i] * m)
        b = (<Py_ssize_t>(u[h + i] * (hi - lo + 1)) + a + lo) % m
        xa = F.ax[a]
        ya = F.ay[a]
        xb = F.ax[b]
        yb = F.ay[b]
        nx = ya - yb
        ny = xb - xa
        nn = hypot(nx, ny)
        if nn == 0.0:
            nn = 0.0 / nn  # NaN
        nx /= nn
        ny /= nn
        F.hyp[i, 0] = nx
        F.hyp[i, 1] = ny
        F.hyp[i, 2] = -(nx * xa + ny * ya)


cdef inline Line _hyp(_Fit F, Py_ssize_t i) noexcept nogil:
    cdef Line L
    L.nx = F.hyp[i, 0]
    L.ny = F.hyp[i, 1]
    L.e = F.hyp[i, 2]
    return L


cdef Py_ssize_t _score(_Fit F, Py_ssize_t h, Py_ssize_t *winner) noexcept nogil:
    """The best hypothesis of a step, into ``winner``, its run in F.best_members; returns its
    score (-1: no hypothesis has more than R.floor inliers). The score is the longest qualifying
    run (or the inlier count of infinite lines); ties go to the one with more inliers, then to
    the first drawn. Hypotheses are scored by decreasing inlier count and the search stops when
    no hypothesis left can beat the best (a run is never longer than its line's count)."""
    cdef Py_ssize_t i, j, c, m = F.m, k, n_inl
    cdef const float *fx = &F.fx[0]
    cdef const float *fy = &F.fy[0]
    # a bound of every hypothesis's inlier count (float32, vectorised, four hypotheses a pass
    # over the points; see _set_alive)
    cdef float qa[4]
    cdef float qb[4]
    cdef float qe[4]
    cdef int q4[4]
    cdef Py_ssize_t q
    for i in range(0, h - h % 4, 4):
        for q in range(4):
            qa[q] = <float>F.hyp[i + q, 0]
            qb[q] = <float>F.hyp[i + q, 1]
            qe[q] = <float>F.hyp[i + q, 2]
        sf_count4(fx, fy, <int>m, qa, qb, qe, F.thr32, q4)
        for q in range(4):
            F.counts[i + q] = q4[q]
    for i in range(h - h % 4, h):
        F.counts[i] = sf_count(fx, fy, <int>m, <float>F.hyp[i, 0], <float>F.hyp[i, 1],
                               <float>F.hyp[i, 2], F.thr32)
    # rows by decreasing count, then in draw order (a stable counting sort over 0..m)
    cdef int64_t[::1] start = F.by_count, rows = F.rows
    for c in range(m + 2):
        start[c] = 0
    for i in range(h):
        start[m - F.counts[i] + 1] += 1
    for c in range(1, m + 2):
        start[c] += start[c - 1]
    for i in range(h):
        c = m - F.counts[i]
        rows[start[c]] = i
        start[c] += 1
    # by decreasing bound: the hypotheses whose bound is below the best score (or at most
    # R.floor) cannot win, nor tie (score <= inliers <= bound)
    cdef Py_ssize_t best = -1, best_n = -1
    winner[0] = rows[0]
    for k in range(h):
        i = rows[k]
        if F.counts[i] < best or F.counts[i] <= F.R.floor:
            break
        c = _best_run(F, _hyp(F, i), F.cand_members, &n_inl)
        if not F.R.runs and c <= F.R.floor:
            c = -1  # infinite lines score their inlier count, counted only above the floor
        if c > best or (c == best and (n_inl > best_n or (n_inl == best_n and i < winner[0]))):
            best = c
            best_n = n_inl
            winner[0] = i
            for j in range(c):
                F.best_members[j] = F.cand_members[j]
    return best


cdef void _set_alive(_Fit F, const unsigned char[::1] free_, Py_ssize_t n0) noexcept nogil:
    """The working points: those not on a line yet (bearing order), their coordinates in float64
    and float32, and the float32 threshold widened to a bound: float32 puts a point's distance
    from a line within 12.3 u R of the true one (u = 2^-24, R the largest |coordinate|, |e| <=
    sqrt(2) R for a line through two of the points), so thr + 2e-6 R counts every true inlier."""
    cdef Py_ssize_t p, j = 0
    cdef double big = 0.0
    for p in range(n0):
        if free_[p]:
            F.alive[j] = p
            F.ax[j] = F.qx[p]
            F.ay[j] = F.qy[p]
            F.fx[j] = <float>F.qx[p]
            F.fy[j] = <float>F.qy[p]
            big = max(big, max(fabs(F.qx[p]), fabs(F.qy[p])))
            j += 1
    F.m = j
    F.thr32 = nextafterf(<float>(F.R.thr + 2e-6 * big), INFINITY)


cdef Py_ssize_t _refit(_Fit F, Py_ssize_t k, Line *out) noexcept nogil:
    """TLS refits of the k members (F.best_members): the run of the inliers of the TLS line of
    the members replaces them, until the TLS line of the members holds R.need of them within
    the threshold (at most REFITS times). Returns the members' count (0: rejected), their TLS
    line in ``out``."""
    cdef Line L = _tls(F, F.best_members, k)
    cdef int held = -1  # -1 undecided, 0 no, 1 yes
    cdef Py_ssize_t r, t, n_inl, kk
    cdef bint same
    for r in range(REFITS):
        kk = _best_run(F, L, F.cand_members, &n_inl)
        if kk < F.R.need:
            held = -1
            break
        same = kk == k
        if same:
            for t in range(k):
                if F.cand_members[t] != F.best_members[t]:
                    same = False
                    break
        if same:  # the same points: the same TLS line, which holds them all
            held = 1
            break
        k = kk
        for t in range(k):
            F.best_members[t] = F.cand_members[t]
        L = _tls(F, F.best_members, k)
        held = _recheck(F, k, L)
        if held:
            break
    if held == -1:
        held = _recheck(F, k, L)
    out[0] = L
    return k if held else 0


cdef inline bint _recheck(_Fit F, Py_ssize_t k, Line L) noexcept nogil:
    """The line still holds planar_points of its k members within the threshold."""
    return _holds(F, F.best_members, k, L)


cdef double _median(const double[:, ::1] pts, const int64_t[::1] idx, Py_ssize_t n, int col):
    """np.median of column ``col`` of the n points idx (n >= 1): the middle value, or the mean
    of the two middle ones."""
    buf_np = np.empty(n)
    cdef double[::1] buf = buf_np
    cdef Py_ssize_t i
    cdef double lo, hi
    for i in range(n):
        buf[i] = pts[idx[i], col]
    with nogil:
        hi = sf_select(&buf[0], n, n // 2)
        if n % 2:
            return hi
        lo = sf_max(&buf[0], n // 2)  # the largest of the lower half
    return (lo + hi) / 2.0


def max_draws(Py_ssize_t n_points, Py_ssize_t need, Py_ssize_t h):
    """The uniform draws a fit of n_points (finite) points can consume at most: 2 h a step,
    and every step but the last removes at least ``need`` points."""
    return 2 * h * (n_points // max(need, 1) + 2)


cdef tuple _finite(const double[:, ::1] pts):
    """(input indices of the finite points (n0,) int64, n0)."""
    cdef Py_ssize_t n_in = pts.shape[0], i, n0 = 0
    fin_np = np.empty(n_in, dtype=np.int64)
    cdef int64_t[::1] fin = fin_np
    for i in range(n_in):
        if pts[i, 0] == pts[i, 0] and pts[i, 1] == pts[i, 1] and fabs(pts[i, 0]) != INFINITY \
                and fabs(pts[i, 1]) != INFINITY:
            fin[n0] = i
            n0 += 1
    return fin_np, n0


cdef _Fit _scan(const double[:, ::1] pts, const int64_t[::1] fin, Py_ssize_t n0,
                const double[::1] open_bearings, bint with_rays, double max_gap,
                int64_t[::1] idx):
    """Step 0, the scan: the n0 finite points and (with_rays) the open rays (bearings taken to
    [-pi, pi)) in bearing order; the working points centred on their median (robust to absurd
    points); the holes (a bearing gap of more than max_gap before an entry, the first's across
    the seam). idx: (n0,) receives the input index of each working point."""
    cdef Py_ssize_t n_open = open_bearings.shape[0] if with_rays else 0, i, j, p = 0
    bearing_np = np.empty(n0 + n_open, dtype=np.float64)
    cdef double[::1] bearing = bearing_np
    cdef double b
    for i in range(n0):
        bearing[i] = atan2(pts[fin[i], 1], pts[fin[i], 0])
    for i in range(n_open):
        b = open_bearings[i]
        while b >= M_PI:
            b -= TWO_PI
        while b < -M_PI:
            b += TWO_PI
        bearing[n0 + i] = b
    seq = np.argsort(bearing_np, kind="stable")
    cdef int64_t[::1] sq = seq
    cdef Py_ssize_t S = n0 + n_open
    F = _Fit()
    cdef double[::1] dp = np.empty(4 * n0, dtype=np.float64)  # views of one array each
    cdef double[::1] ez = np.zeros(2 * S, dtype=np.float64)
    cdef unsigned char[::1] uz = np.zeros(2 * S, dtype=np.uint8)
    F.qx, F.qy, F.th, F.rg = dp[:n0], dp[n0:2 * n0], dp[2 * n0:3 * n0], dp[3 * n0:]
    F.key = np.empty(n0, dtype=np.int64)
    F.ex, F.ey = ez[:S], ez[S:]
    F.is_open, F.hole = uz[:S], uz[S:]
    F.S = S
    for j in range(S):
        i = sq[j]
        if i < n0:
            idx[p] = fin[i]
            F.th[p] = bearing[i]
            F.key[p] = j
            p += 1
        else:
            F.is_open[j] = 1
    cdef double cx = _median(pts, idx, n0, 0), cy = _median(pts, idx, n0, 1)
    for p in range(n0):
        F.rg[p] = hypot(pts[idx[p], 0], pts[idx[p], 1])
        F.qx[p] = pts[idx[p], 0] - cx
        F.qy[p] = pts[idx[p], 1] - cy
        F.ex[F.key[p]] = F.qx[p]
        F.ey[F.key[p]] = F.qy[p]
    F.sx, F.sy = -cx, -cy
    cdef double prev
    if with_rays:
        for j in range(S):
            prev = bearing[sq[j - 1]] if j else bearing[sq[S - 1]] - TWO_PI
            F.hole[j] = (bearing[sq[j]] - prev) > max_gap
    return F


cdef void _rules(_Fit F, Py_ssize_t need, Py_ssize_t h, double thr, double max_gap,
                 bint occlusion, double chord, double clear_factor):
    """The rules of the search, and its scratch for n0 working points and h hypotheses."""
    cdef Py_ssize_t n0 = F.qx.shape[0]
    F.R.runs = max_gap >= 0.0
    F.R.occlusion = occlusion and max_gap >= 0.0
    F.R.max_gap = max_gap
    F.R.lim_front = max(M_PI, nextafter(max_gap, INFINITY)) if max_gap >= 0.0 else 0.0
    F.R.chord = chord
    F.R.thr = thr
    F.R.off = clear_factor * thr
    F.R.need = need
    F.R.floor = need - 1
    # the scratch in one array per type, cut into views (an allocation each costs more than
    # a fit's setup otherwise)
    cdef int64_t[::1] ip = np.empty(6 * n0 + 4 + 2 * h, dtype=np.int64)
    cdef double[::1] dp = np.empty(2 * n0, dtype=np.float64)
    cdef float[::1] fp = np.empty(2 * n0, dtype=np.float32)
    F.alive = ip[:n0]
    F.inl = ip[n0:2 * n0 + 1]
    F.runs_start = ip[2 * n0 + 1:3 * n0 + 2]
    F.best_members = ip[3 * n0 + 2:4 * n0 + 2]
    F.cand_members = ip[4 * n0 + 2:5 * n0 + 2]
    F.by_count = ip[5 * n0 + 2:6 * n0 + 4]
    F.rows = ip[6 * n0 + 4:6 * n0 + 4 + h]
    F.counts = ip[6 * n0 + 4 + h:]
    F.hyp = np.empty((h, 3), dtype=np.float64)
    F.ax, F.ay = dp[:n0], dp[n0:]
    F.fx, F.fy = fp[:n0], fp[n0:]
    F.mask = np.empty(n0, dtype=np.uint8)


cdef tuple _accept(_Fit F, const double[:, ::1] pts, const int64_t[::1] idx, Py_ssize_t k,
                   Line L, int32_t line_no, int32_t[::1] labels, unsigned char[::1] free_):
    """Step 5, accept: the line of the k members uncentred (c >= 0), its segment (the
    projections of its extreme members), the members' labels; the members leave the working
    set. Returns ((nx, ny, c), (x0, y0, x1, y1))."""
    cdef double c = -L.e + L.nx * (-F.sx) + L.ny * (-F.sy), nx = L.nx, ny = L.ny, t
    cdef double t0 = INFINITY, t1 = -INFINITY
    cdef Py_ssize_t j, p
    if c < 0.0:
        nx, ny, c = -nx, -ny, -c
    for j in range(k):
        p = F.best_members[j]
        t = -ny * pts[idx[p], 0] + nx * pts[idx[p], 1]
        t0 = min(t0, t)
        t1 = max(t1, t)
        labels[idx[p]] = line_no
        free_[p] = 0
    cdef double fx = c * nx, fy = c * ny
    return (nx, ny, c), (fx + t0 * -ny, fy + t0 * nx, fx + t1 * -ny, fy + t1 * nx)


def fit(const double[:, ::1] pts, Py_ssize_t need, Py_ssize_t h, double thr,
        double nr_points_factor, const double[::1] draws, double max_gap, bint occlusion,
        double chord, double clear_factor, const double[::1] open_bearings):
    """Sequential RANSAC over (N, 2) float64 points (see the ransac module); max_gap < 0: no
    runs (infinite lines). ``draws``: the uniform draws of the seed's generator, at least
    :func:`max_draws` of them. Stops when fewer than max(nr_points_factor * finite points,
    need) points are left. Returns (labels (N,) int32, lines (K, 3) float64 (nx, ny, c) with
    c >= 0, segments (K, 2, 2) float64, inlier counts (K,) int64)."""
    labels = np.full(pts.shape[0], -1, dtype=np.int32)
    fin, n0 = _finite(pts)
    if n0 < 2:
        return labels, np.zeros((0, 3)), np.zeros((0, 2, 2)), np.zeros(0, dtype=np.int64)
    if draws.shape[0] < max_draws(n0, need, h):
        raise ValueError("fewer uniform draws than a fit can consume")
    idx = np.empty(n0, dtype=np.int64)
    F = _scan(pts, fin, n0, open_bearings, occlusion and max_gap >= 0.0, max_gap, idx)
    _rules(F, need, h, thr, max_gap, occlusion, chord, clear_factor)
    free_np = np.ones(n0, dtype=np.uint8)
    _set_alive(F, free_np, n0)
    cdef double min_left = max(nr_points_factor * n0, <double>need)
    lines, segments, counts = [], [], []
    cdef Py_ssize_t winner = 0, score, k, step = 0
    cdef Line L
    while F.m >= min_left and F.m >= 2:
        with nogil:
            _draw(F, &draws[2 * h * step], h)  # 1. draw
            step += 1
            score = _score(F, h, &winner)  # 2. score
            k = _refit(F, score, &L) if score >= need else 0  # 3. refit, 4. recheck
        if k == 0:
            break
        line, seg = _accept(F, pts, idx, k, L, len(lines), labels, free_np)  # 5. accept
        lines.append(line)
        segments.append(seg)
        counts.append(k)
        _set_alive(F, free_np, n0)
    if not lines:
        return labels, np.zeros((0, 3)), np.zeros((0, 2, 2)), np.zeros(0, dtype=np.int64)
    return (labels, np.array(lines, dtype=np.float64).reshape(-1, 3),
            np.array(segments, dtype=np.float64).reshape(-1, 2, 2),
            np.array(counts, dtype=np.int64))


def near(const double[:, ::1] points, const double[:, ::1] lines,
         const double[:, :, ::1] segments, double distance, double margin):
    """(M,) bool: which of the (M, 2) points (m) lie on one of the K segments: within
    ``distance`` of the segment's line (rows (nx, ny, c): nx x + ny y = c) and with a projection
    onto it within the segment (K, 2, 2) extended by ``margin`` at both ends. Non-finite points
    lie on none."""
    cdef Py_ssize_t m = points.shape[0], kk = lines.shape[0], i, k
    out = np.zeros(m, dtype=bool)
    cdef unsigned char[::1] o = out.view(np.uint8)
    lo_np = np.empty(kk)
    hi_np = np.empty(kk)
    cdef double[::1] lo = lo_np, hi = hi_np
    cdef double nx, ny, t0, t1, x, y, t
    with nogil:
        for k in range(kk):
            nx = lines[k, 0]
            ny = lines[k, 1]
            t0 = -ny * segments[k, 0, 0] + nx * segments[k, 0, 1]
            t1 = -ny * segments[k, 1, 0] + nx * segments[k, 1, 1]
            lo[k] = (t0 if t0 < t1 else t1) - margin
            hi[k] = (t1 if t0 < t1 else t0) + margin
        for i in range(m):
            x = points[i, 0]
            y = points[i, 1]
            for k in range(kk):
                nx = lines[k, 0]
                ny = lines[k, 1]
                if fabs(nx * x + ny * y - lines[k, 2]) <= distance:
                    t = -ny * x + nx * y
                    if t >= lo[k] and t <= hi[k]:
                        o[i] = 1
                        break
    return out
