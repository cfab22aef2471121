# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=True
"""Compiled kernels of the virtual scans: one pass over a cloud's points, the cut's picks and
the floor/ceiling plane search.

Contract (the rules are those of :mod:`scanfusion_cli.extract.scans`, whose docstring states
them; this module only computes them):

- A point is *kept* when x, y, z are finite and its squared horizontal range
  ``r2 = x^2 + y^2`` (float64) satisfies ``r2 > 0``, ``r2 >= min_range^2`` and
  ``r2 <= max(cut_max, obst_max)^2``. Its range is ``r = float32(sqrt(r2))``.
- Its azimuth bin is the bin rule in double precision:
  ``floor(atan2(y, x) * n / (2 pi) + n / 2 + 1/2)``, with ``n`` taken back to 0 (bin 0 holds
  both -pi and +pi), where ``atan2`` is the C library's. A polynomial arctangent (error below
  :data:`ATAN_ERR` rad) gives the bin of every point farther than that from a bin edge; the
  points nearer an edge (1-2 % of a real VLP-16 cloud, whose azimuths lie on a 0.01 deg grid)
  get the library's atan2, so every bin is the one the double-precision rule gives.
- Per bin the SLAM scan keeps the furthest kept point with ``room_lo <= z <= room_hi`` and
  ``r2 <= cut_max^2``; the obstacle scan the nearest with ``obj_lo <= z <= obj_hi`` and
  ``r2 <= obst_max^2``; of equal ranges the later point (input order) wins.
- The cut's picks (:func:`pick_ring`, :func:`pick_band`) keep the nearest point of a bin among
  the kept points with ``r2 <= cut_max^2`` of one ring, or with ``|z / r| <= t_max``; the pass
  links each ring's points so that the cut's choice of ring visits only the candidates'
  (:func:`ring_picks_linked`).
- The plane search (:func:`plane_peaks`, :func:`plane_candidate`) is numpy's histogram,
  percentiles and median made exact in integer counts and order statistics (scans.plane_heights
  states the rule; tests/extract/test_scans_reference.py holds the numpy search it replaced).

Every kernel runs without the GIL. The per-point arrays may come from a :class:`PassBuffers`
kept for the next cloud (scans.extract_scans keeps one per thread).
"""

from cython cimport floating
from libc.math cimport atan2, floor, isfinite, rint, sqrt, fabs, INFINITY, M_PI, NAN
from libc.stdint cimport int32_t, int64_t, uint16_t

import numpy as np

cdef extern from "_fastatan.h":
    void sf_atan2f_approx(const float *y, const float *x, float *out, ptrdiff_t n) noexcept nogil

cdef extern from "_select.h":
    double sf_select(double *a, ptrdiff_t n, ptrdiff_t k) noexcept nogil
    double sf_max(const double *a, ptrdiff_t n) noexcept nogil
    void sf_select_ranks(const double *a, ptrdiff_t n, double lo, double hi,
                         const Py_ssize_t *ranks, int nr, double *out, double *tmp) noexcept nogil

cdef extern from "_scanpass.h":
    ctypedef struct sf_rules:
        int n
        double scale, shift, margin, cut2, obst2, room_lo, room_hi, obj_lo, obj_hi
        int window
        double a_lo, a_hi, inc, u_hi
    int32_t sf_ring_max(const char *ring, ptrdiff_t s, ptrdiff_t m) noexcept nogil
    ptrdiff_t sf_keep(const char *base, ptrdiff_t s0, ptrdiff_t s1, ptrdiff_t m, double lo2,
                      double hi2, int64_t *idx, float *x, float *y, float *z,
                      ptrdiff_t *n_inf) noexcept nogil
    void sf_bins(const sf_rules *R, ptrdiff_t k, const float *x, const float *y, const float *a,
                 int32_t *bins) noexcept nogil
    void sf_prep(const sf_rules *R, ptrdiff_t k, const float *x, const float *y, const float *z,
                 const float *a, int32_t *bins, float *r_out,
                 double *t_out, unsigned char *flags_out) noexcept nogil
    void sf_bins_picks(const sf_rules *R, ptrdiff_t k, const int64_t *idx, const float *x,
                       const float *y, const char *ring,
                       ptrdiff_t ring_stride, int32_t *bins, const float *r_in,
                       const double *t_in, unsigned char *flags, int32_t *ring_out,
                       int64_t *slam_i, float *slam_r, int64_t *obst_i, float *obst_r,
                       int64_t *ring_count, double *ring_tsum, int32_t *ring_head,
                       int32_t *ring_next) noexcept nogil

#: rad: a bound on the error of the polynomial arctangent of _fastatan.h (measured 7.4e-7 in
#: float32; tests/test_kernels.py checks it on 10^6 points).
cdef double _ATAN_ERR = 4e-6
ATAN_ERR = _ATAN_ERR


cdef sf_rules _rules(int32_t n, double a_lo=0.0, double a_hi=0.0, double inc=0.0):
    """The bin rule: the full circle of n bins (inc = 0), or the window [a_lo, a_hi] of n bins
    of width inc (pointcloud_to_laserscan's; see _scanpass.h)."""
    cdef sf_rules R
    R.n = n
    R.cut2 = R.obst2 = R.room_lo = R.room_hi = R.obj_lo = R.obj_hi = 0.0  # set by scan_pass
    R.window = inc > 0.0
    R.a_lo, R.a_hi, R.inc = a_lo, a_hi, inc
    if R.window:
        R.scale = 1.0 / inc
        R.shift = -a_lo / inc
        R.u_hi = (a_hi - a_lo) / inc
    else:
        R.scale = n / (2.0 * M_PI)
        R.shift = 0.5 * n + 0.5
        R.u_hi = INFINITY
    R.margin = _ATAN_ERR * R.scale + 1e-9
    return R


def azimuth_bins(const float[::1] x, const float[::1] y, int32_t n):
    """(N,) int32 bins of the azimuths of points (x, y) (metres, float32, finite, not both 0)."""
    cdef Py_ssize_t m = x.shape[0]
    if y.shape[0] != m:
        raise ValueError("x and y differ in length")
    out = np.empty(m, dtype=np.int32)
    scratch = np.empty(m, dtype=np.float32)
    cdef int32_t[::1] o = out
    cdef float[::1] a = scratch
    cdef sf_rules R = _rules(n)
    if m:
        with nogil:
            sf_atan2f_approx(&y[0], &x[0], &a[0], m)
            sf_bins(&R, m, &x[0], &y[0], &a[0], &o[0])
    return out


def fast_atan2(const float[::1] y, const float[::1] x):
    """(N,) float32: the polynomial arctangent the bins use (for the tests of its error)."""
    cdef Py_ssize_t m = x.shape[0]
    out = np.empty(m, dtype=np.float32)
    cdef float[::1] o = out
    if m:
        with nogil:
            sf_atan2f_approx(&y[0], &x[0], &o[0], m)
    return out


cdef class PassBuffers:
    """Arrays for the kernels of one cloud of up to ``capacity`` points, to be used again for
    the next cloud (scans.extract_scans keeps one per thread): scan_pass's per-point outputs are
    views of them, and plane_peaks' and plane_candidate's scratch. A cloud's arrays from them
    are valid until the buffers serve the next one."""

    cdef readonly Py_ssize_t capacity
    cdef object index, bins, rng, tan, rings, flags, kxyz, r_next, i32, f64

    def __init__(self, Py_ssize_t capacity):
        self.capacity = capacity
        self.index = np.empty(capacity, dtype=np.int64)
        self.bins = np.empty(capacity, dtype=np.int32)
        self.rng = np.empty(capacity, dtype=np.float32)
        self.tan = np.empty(capacity, dtype=np.float64)
        self.rings = np.empty(capacity, dtype=np.int32)
        self.flags = np.empty(capacity, dtype=np.uint8)
        self.kxyz = np.empty((4, capacity), dtype=np.float32)
        self.r_next = np.empty(capacity, dtype=np.int32)
        self.i32 = np.empty(capacity, dtype=np.int32)  # plane_peaks' scratch
        self.f64 = np.empty(3 * capacity + 1, dtype=np.float64)  # plane_candidate's


def scan_pass(const float[:, :] xyz, const uint16_t[:] ring, int32_t n, double min_range,
              double cut_max, double obst_max, double room_lo, double room_hi,
              double obj_lo, double obj_hi, double a_lo=0.0, double a_hi=0.0, double inc=0.0,
              PassBuffers buffers=None):
    """One pass over a cloud (module doc): the kept points and the SLAM and obstacle picks.

    xyz: (N, 3) float32 metres (any strides); ring: (N,) uint16 or None. The bins: the full
    circle of n (inc = 0), or the window [a_lo, a_hi] of n bins of width inc (points outside
    it are kept for nothing: their cut_ok is 0). buffers: where the per-point outputs are put
    (:class:`PassBuffers` of at least N points; None: new arrays).
    Returns a dict: ``index`` (K,) int64 input index of each kept point; ``x``, ``y``, ``z``
    (K,) float32 its coordinates (m); ``bin`` (K,) int32;
    ``r`` (K,) float32 m; ``t`` (K,) float64, z / r (the tangent of the elevation); ``ring``
    (K,) int32 (-1 without a ring field); ``cut_ok`` (K,) uint8 1 where r2 <= cut_max^2;
    ``slam`` / ``obst``: ((n,) int64 input index per bin, -1 for none; (n,) float32 range,
    +inf for none); ``ring_count`` / ``ring_tsum``: (R,) per ring value, over the cut_ok
    points (R = 0 without a ring field); ``ring_head`` (R,) int32 / ``ring_next`` (K,) int32
    (0 without a ring field): their lists, ring_head[g] the latest cut_ok point of ring g,
    ring_next[j] the one before point j (-1: none; entries of other points unspecified);
    ``infinite``: points with an infinite coordinate.
    """
    cdef Py_ssize_t i, k = 0, m = xyz.shape[0]
    cdef bint has_ring = ring is not None
    cdef int32_t rmax = -1
    if has_ring and ring.shape[0] != m:
        raise ValueError("ring and xyz differ in length")
    if has_ring and m:
        with nogil:
            rmax = sf_ring_max(<const char *>&ring[0], ring.strides[0], m)
    if buffers is None or buffers.capacity < m:
        buffers = PassBuffers(m)
    index = buffers.index[:m]
    bins = buffers.bins[:m]
    rng = buffers.rng[:m]
    tan = buffers.tan[:m]
    rings = buffers.rings[:m]
    flags = buffers.flags[:m]
    kxyz = buffers.kxyz[:, :m]  # x, y, z of the kept points, their azimuths
    slam_i = np.full(n, -1, dtype=np.int64)
    slam_r = np.full(n, -np.inf, dtype=np.float32)
    obst_i = np.full(n, -1, dtype=np.int64)
    obst_r = np.full(n, np.inf, dtype=np.float32)
    r_cnt = np.zeros(rmax + 1, dtype=np.int64)
    r_sum = np.zeros(rmax + 1, dtype=np.float64)
    r_head = np.full(rmax + 1, -1, dtype=np.int32)
    r_next = buffers.r_next[:m if has_ring else 0]
    if m == 0:
        return _pass_result(index, bins, rng, tan, rings, flags, kxyz, 0, slam_i, slam_r,
                            obst_i, obst_r, r_cnt, r_sum, r_head, r_next)
    cdef int64_t[::1] o_idx = index
    cdef int32_t[::1] o_bin = bins
    cdef float[::1] o_r = rng
    cdef double[::1] o_t = tan
    cdef int32_t[::1] o_ring = rings
    cdef unsigned char[::1] o_fl = flags
    cdef float[:, ::1] o_xyz = buffers.kxyz  # rows of the capacity's length
    cdef int64_t[::1] s_i = slam_i, b_i = obst_i, rc = r_cnt
    cdef float[::1] s_r = slam_r, b_r = obst_r
    cdef double[::1] rs = r_sum
    cdef int64_t *p_rc = NULL
    cdef double *p_rs = NULL
    cdef int32_t *p_rh = NULL
    cdef int32_t *p_rn = NULL
    cdef int32_t[::1] rh = r_head, rn = r_next
    if rmax >= 0:
        p_rc = &rc[0]
        p_rs = &rs[0]
        p_rh = &rh[0]
        p_rn = &rn[0]
    cdef sf_rules R = _rules(n, a_lo, a_hi, inc)
    R.cut2 = cut_max * cut_max
    R.obst2 = obst_max * obst_max
    R.room_lo, R.room_hi, R.obj_lo, R.obj_hi = room_lo, room_hi, obj_lo, obj_hi
    cdef double lo2 = min_range * min_range
    cdef double hi2 = R.cut2 if R.cut2 > R.obst2 else R.obst2
    cdef ptrdiff_t n_inf = 0
    cdef const char *ring_p = <const char *>&ring[0] if has_ring else NULL
    cdef Py_ssize_t ring_stride = ring.strides[0] if has_ring else 0
    with nogil:
        k = sf_keep(<const char *>&xyz[0, 0], xyz.strides[0], xyz.strides[1], m, lo2, hi2,
                    &o_idx[0], &o_xyz[0, 0], &o_xyz[1, 0], &o_xyz[2, 0], &n_inf)
        sf_atan2f_approx(&o_xyz[1, 0], &o_xyz[0, 0], &o_xyz[3, 0], k)
        sf_prep(&R, k, &o_xyz[0, 0], &o_xyz[1, 0], &o_xyz[2, 0], &o_xyz[3, 0], &o_bin[0],
                &o_r[0], &o_t[0], &o_fl[0])
        sf_bins_picks(&R, k, &o_idx[0], &o_xyz[0, 0], &o_xyz[1, 0], ring_p,
                      ring_stride, &o_bin[0], &o_r[0], &o_t[0], &o_fl[0], &o_ring[0], &s_i[0],
                      &s_r[0], &b_i[0], &b_r[0], p_rc, p_rs, p_rh, p_rn)
    res = _pass_result(index, bins, rng, tan, rings, flags, kxyz, k, slam_i, slam_r, obst_i,
                       obst_r, r_cnt, r_sum, r_head, r_next)
    res["infinite"] = n_inf
    return res


cdef dict _pass_result(index, bins, rng, tan, rings, flags, kxyz, Py_ssize_t k, slam_i,
                       slam_r, obst_i, obst_r, r_cnt, r_sum, r_head, r_next):
    slam_r[slam_i < 0] = np.inf
    return {
        "index": index[:k], "bin": bins[:k], "r": rng[:k], "t": tan[:k],
        "x": kxyz[0, :k], "y": kxyz[1, :k], "z": kxyz[2, :k],
        "ring": rings[:k], "cut_ok": flags[:k] & 1,
        "slam": (slam_i, slam_r), "obst": (obst_i, obst_r),
        "ring_count": r_cnt, "ring_tsum": r_sum, "ring_head": r_head,
        "ring_next": r_next[:k] if r_next.shape[0] else r_next, "infinite": 0,
    }


def pick_ring(const int32_t[:] bins, const float[:] r, const int64_t[:] index,
              const int32_t[:] ring, const unsigned char[:] cut_ok, int32_t which, int32_t n):
    """Per bin the nearest kept point of ring ``which`` (among the cut_ok ones): ((n,) int64
    input index, -1 for none; (n,) float32 range, +inf for none)."""
    return _pick(bins, r, index, ring, cut_ok, None, which, 0.0, n)


def pick_band(const int32_t[:] bins, const float[:] r, const int64_t[:] index,
              const double[:] t, const unsigned char[:] cut_ok, double t_max, int32_t n):
    """Per bin the nearest kept point with |t| <= t_max (among the cut_ok ones), as
    :func:`pick_ring`."""
    return _pick(bins, r, index, None, cut_ok, t, 0, t_max, n)


cdef _pick(const int32_t[:] bins, const float[:] r, const int64_t[:] index,
           const int32_t[:] ring, const unsigned char[:] cut_ok, const double[:] t,
           int32_t which, double t_max, int32_t n):
    cdef Py_ssize_t i, m = bins.shape[0]
    pick = np.full(n, -1, dtype=np.int64)
    best = np.full(n, np.inf, dtype=np.float32)
    cdef int64_t[:] p = pick
    cdef float[:] bst = best
    cdef bint by_ring = ring is not None
    cdef int32_t b
    with nogil:
        for i in range(m):
            if not (cut_ok[i] & 1):
                continue
            if by_ring:
                if ring[i] != which:
                    continue
            elif not fabs(t[i]) <= t_max:
                continue
            b = bins[i]
            if r[i] <= bst[b]:
                bst[b] = r[i]
                p[b] = index[i]
    return pick, best


cdef void _order_stats(double *t, Py_ssize_t n, double *out, double *tmp) noexcept nogil:
    """out = the values of ranks (n - 1) // 2 and n // 2 (the median's two middle values),
    round(0.05 (n - 1)) and round(0.95 (n - 1)) (nearest-rank 5th and 95th percentiles) of
    the n >= 1 values t, exactly (sf_select_ranks; tmp: scratch of n)."""
    cdef Py_ssize_t ranks[4]
    cdef Py_ssize_t j
    cdef double lo = t[0], hi = t[0]
    for j in range(1, n):
        lo = t[j] if t[j] < lo else lo
        hi = t[j] if t[j] > hi else hi
    ranks[0] = (n - 1) // 2
    ranks[1] = n // 2
    ranks[2] = <Py_ssize_t>rint(0.05 * (n - 1))  # half to even, as Python's round()
    ranks[3] = <Py_ssize_t>rint(0.95 * (n - 1))
    sf_select_ranks(t, n, lo, hi, ranks, 4, out, tmp)


def ring_picks(const int32_t[::1] bins, const float[::1] r, const int64_t[::1] index,
               const int32_t[::1] ring, const unsigned char[::1] cut_ok, const double[::1] t,
               const int32_t[::1] cands, const int64_t[::1] counts, int32_t n, bint picks):
    """For each candidate ring (``cands``, with ``counts`` >= 1 cut_ok points each), in one
    pass: the order statistics of the tangents of its points (see _order_stats: (C, 4)
    float64 [median's lower, median's upper, 5th percentile, 95th percentile]) and, with
    ``picks``, its cut pick (as :func:`pick_ring`: (C, n) int64 and (C, n) float32; else
    None, None)."""
    cdef Py_ssize_t i, m = bins.shape[0], nc = cands.shape[0], c
    cdef int32_t rmax = -1, b, rg
    for c in range(nc):
        rmax = max(rmax, cands[c])
    slot_np = np.full(rmax + 2, -1, dtype=np.int64)
    cdef int64_t[::1] slot = slot_np
    offs_np = np.zeros(nc + 1, dtype=np.int64)
    cdef int64_t[::1] offs = offs_np
    for c in range(nc):
        slot[cands[c]] = c
        offs[c + 1] = offs[c] + counts[c]
    tans_np = np.empty(offs[nc], dtype=np.float64)
    cdef double[::1] tmp = np.empty(offs[nc] + 1, dtype=np.float64)
    fill_np = offs_np[:nc].copy()
    stats_np = np.full((nc, 4), np.nan, dtype=np.float64)
    picks_np = np.full((nc if picks else 1, n), -1, dtype=np.int64)
    best_np = np.full((nc if picks else 1, n), np.inf, dtype=np.float32)
    cdef double[::1] tans = tans_np
    cdef int64_t[::1] fill = fill_np
    cdef double[:, ::1] stats = stats_np
    cdef int64_t[:, ::1] pk = picks_np
    cdef float[:, ::1] best = best_np
    with nogil:
        for i in range(m):
            rg = ring[i]
            if not (cut_ok[i] & 1) or rg < 0 or rg > rmax:
                continue
            c = slot[rg]
            if c < 0:
                continue
            if fill[c] < offs[c + 1]:
                tans[fill[c]] = t[i]
                fill[c] += 1
            if picks:
                b = bins[i]
                if r[i] <= best[c, b]:
                    best[c, b] = r[i]
                    pk[c, b] = index[i]
        for c in range(nc):
            if fill[c] > offs[c]:
                _order_stats(&tans[offs[c]], fill[c] - offs[c], &stats[c, 0], &tmp[0])
    if not picks:
        return stats_np, None, None
    return stats_np, picks_np, best_np



def ring_picks_linked(const int32_t[::1] head, const int32_t[::1] nxt,
                      const int32_t[::1] bins, const float[::1] r, const int64_t[::1] index,
                      const double[::1] t, const int32_t[::1] cands,
                      const int64_t[::1] counts, int32_t n):
    """:func:`ring_picks` (with picks) from scan_pass's lists of each ring's cut_ok points
    (``ring_head``, ``ring_next``): only the candidates' points are visited, latest first
    (so a strictly nearer point wins: of equal ranges the later point, as in ring_picks)."""
    cdef Py_ssize_t nc = cands.shape[0], c, fill, cap, nh = head.shape[0]
    cdef int32_t j, b
    for c in range(nc):
        if cands[c] < 0 or cands[c] >= nh:
            raise ValueError("a candidate ring without a list")
    offs_np = np.zeros(nc + 1, dtype=np.int64)
    cdef int64_t[::1] offs = offs_np
    for c in range(nc):
        offs[c + 1] = offs[c] + counts[c]
    tans_np = np.empty(offs[nc], dtype=np.float64)
    cdef double[::1] tmp = np.empty(offs[nc] + 1, dtype=np.float64)
    stats_np = np.full((nc, 4), np.nan, dtype=np.float64)
    picks_np = np.full((nc, n), -1, dtype=np.int64)
    best_np = np.full((nc, n), np.inf, dtype=np.float32)
    cdef double[::1] tans = tans_np
    cdef double[:, ::1] stats = stats_np
    cdef int64_t[:, ::1] pk = picks_np
    cdef float[:, ::1] best = best_np
    with nogil:
        for c in range(nc):
            fill = offs[c]
            cap = offs[c + 1]
            j = head[cands[c]]
            while j >= 0:
                if fill < cap:
                    tans[fill] = t[j]
                    fill += 1
                b = bins[j]
                if r[j] < best[c, b]:
                    best[c, b] = r[j]
                    pk[c, b] = index[j]
                j = nxt[j]
            if fill > offs[c]:
                _order_stats(&tans[offs[c]], fill - offs[c], &stats[c, 0], &tmp[0])
    return stats_np, picks_np, best_np


cdef extern from "_planes.h":
    ptrdiff_t sf_zrange_f32(const float *z, ptrdiff_t m, double oz, double top, double *zmin,
                            double *zmax) noexcept nogil
    ptrdiff_t sf_zrange_f64(const double *z, ptrdiff_t m, double oz, double top, double *zmin,
                            double *zmax) noexcept nogil
    void sf_zhist_f32(const float *z, ptrdiff_t m, double oz, double top, double lo,
                      double step, ptrdiff_t pad, int32_t *scratch, int64_t *sub, ptrdiff_t L,
                      int64_t *cnt) noexcept nogil
    void sf_zhist_f64(const double *z, ptrdiff_t m, double oz, double top, double lo,
                      double step, ptrdiff_t pad, int32_t *scratch, int64_t *sub, ptrdiff_t L,
                      int64_t *cnt) noexcept nogil

#: bins of padding on both sides of the height histogram (plane_peaks)
cdef Py_ssize_t _PAD = 16


def plane_peaks(const floating[::1] z, double origin_z, double max_height, double half,
                double min_share, double ratio, double margin, const int64_t[::1] offsets,
                PassBuffers buffers=None):
    """The candidate floor and ceiling heights of the plane rule (scans.plane_heights, whose
    docstring and the PLANE_* constants state it), from the heights ``z`` (m, float32 or
    float64), with integer counts throughout (exact, as the numpy histogram was).

    Only heights within ``max_height`` of ``origin_z`` count (``used`` of them; NaN and +-inf
    never). The histogram has bins of ``half * 2 / 3`` from ``min(z) - 0.5``, 16 empty bins
    padded on both sides; a bin's slab is it and its two neighbours; its near the mean of the
    slabs ``offsets`` bins away on both sides (taken around the ends, as numpy.roll does); a
    bin is a peak when its slab holds ``min_share`` of the heights, ``ratio`` times its near and
    at least its neighbours' slabs; its height is ``min(z) - 0.5 + (i - 16 + 1/2) step``.
    Returns (used, (B,) heights of the peaks below ``origin_z - margin``, ascending, (A,) those
    above ``origin_z + margin``); no peaks with fewer than 200 heights. buffers: the scratch
    (:class:`PassBuffers` of at least N points; None: a new array)."""
    cdef Py_ssize_t m = z.shape[0], i, q, used = 0, nb, L, no = offsets.shape[0]
    cdef double zmin = INFINITY, zmax = -INFINITY, step = half * 2.0 / 3.0, lo, h
    if m:
        with nogil:
            if floating is float:
                used = sf_zrange_f32(&z[0], m, origin_z, max_height, &zmin, &zmax)
            else:
                used = sf_zrange_f64(&z[0], m, origin_z, max_height, &zmin, &zmax)
    if used < 200:
        return used, np.zeros(0), np.zeros(0)
    lo = zmin - 0.5
    nb = <Py_ssize_t>floor((zmax - lo) / step) + 1
    L = nb + 2 * _PAD
    counts_np = np.zeros(L, dtype=np.int64)
    slab_np = np.zeros(L, dtype=np.int64)
    scratch_np = (buffers.i32 if buffers is not None and buffers.capacity >= m
                  else np.empty(m, dtype=np.int32))
    sub_np = np.zeros(4 * L, dtype=np.int64)
    cdef int64_t[::1] sub = sub_np
    below_np = np.empty(L, dtype=np.float64)
    above_np = np.empty(L, dtype=np.float64)
    cdef int64_t[::1] cnt = counts_np, slab = slab_np
    cdef int32_t[::1] scratch = scratch_np
    cdef double[::1] below = below_np, above = above_np
    cdef Py_ssize_t n_below = 0, n_above = 0
    cdef int64_t near
    cdef double share = min_share * <double>used
    with nogil:
        if floating is float:
            sf_zhist_f32(&z[0], m, origin_z, max_height, lo, step, _PAD, &scratch[0], &sub[0],
                         L, &cnt[0])
        else:
            sf_zhist_f64(&z[0], m, origin_z, max_height, lo, step, _PAD, &scratch[0], &sub[0],
                         L, &cnt[0])
        for i in range(1, L - 1):
            slab[i] = cnt[i - 1] + cnt[i] + cnt[i + 1]  # the ends' slabs hold padding: 0
        for i in range(L):
            if not (<double>slab[i] >= share and slab[i] >= slab[(i + L - 1) % L]
                    and slab[i] >= slab[(i + 1) % L]):
                continue
            near = 0
            for q in range(no):
                near += slab[(i + L - offsets[q] % L) % L] + slab[(i + offsets[q]) % L]
            if not <double>slab[i] >= ratio * (<double>near / <double>(2 * no)):
                continue
            h = lo + (<double>(i - _PAD) + 0.5) * step
            if h < origin_z - margin:
                below[n_below] = h
                n_below += 1
            elif h > origin_z + margin:
                above[n_above] = h
                n_above += 1
    return used, below_np[:n_below].copy(), above_np[:n_above].copy()


cdef inline bint _in_height(double v, double origin_z, double max_height) noexcept nogil:
    return fabs(v - origin_z) <= max_height


def plane_members(const floating[::1] z, double centre, double half, double origin_z,
                  double max_height):
    """(M,) int64: the indices of the heights ``z`` (counted as in :func:`plane_peaks`) within
    ``half`` (m) of ``centre``, ascending."""
    cdef Py_ssize_t m = z.shape[0], j, k = 0
    out_np = np.empty(m, dtype=np.int64)
    cdef int64_t[::1] out = out_np
    cdef double v
    with nogil:
        for j in range(m):
            v = z[j]
            if _in_height(v, origin_z, max_height) and fabs(v - centre) <= half:
                out[k] = j
                k += 1
    return out_np[:k]


#: bins of the histogram that bounds a plane's percentiles (plane_candidate)
cdef Py_ssize_t _SPREAD_BINS = 1024


cdef void _rank_bounds(const int64_t *cum, Py_ssize_t nb, Py_ssize_t n, double q, double rmin,
                       double width, double *lo, double *hi) noexcept nogil:
    """Bounds of numpy's linear percentile q (0..1) of n values histogrammed in nb bins of
    ``width`` from rmin (cum: the inclusive cumulative counts): it lies between the values of
    ranks floor((n - 1) q) and the next, here widened to the ranks one below and two above, each
    rank's value within its bin (widened by a hundredth of a bin for rounding)."""
    cdef Py_ssize_t f = <Py_ssize_t>floor((n - 1) * q), a = f - 1, b = f + 2, k = 0
    a = 0 if a < 0 else a
    b = n - 1 if b > n - 1 else b
    while cum[k] <= a:
        k += 1
    lo[0] = rmin + (k - 0.01) * width
    while cum[k] <= b:
        k += 1
    hi[0] = rmin + (k + 1.01) * width


def plane_candidate(const floating[::1] z, const floating[::1] r, bint with_r, double h,
                    double half, double sel_half, double origin_z, double max_height,
                    double q_lo, double q_hi, double rel_slack, PassBuffers buffers=None):
    """One candidate plane at height h (m) of plane_peaks' heights ``z``, in one pass.

    The spread: bounds (d_lo, d_hi) of numpy's ``percentile(r_on, 100 q_hi) - percentile(r_on,
    100 q_lo)`` of the radii ``r`` (with_r) of the heights within ``half`` of h (``n_on`` of
    them), from a histogram of 1024 bins, widened by ``rel_slack`` times the largest radius, plus
    1 nm (r may differ from the radii of the rule by that, and the difference's rounding). The median: numpy.median of the heights within ``sel_half`` of h (as
    float64; NaN for none). Returns (n_on, d_lo, d_hi, n_sel, median). buffers: the scratch
    (:class:`PassBuffers`; None: new arrays), as in plane_peaks."""
    cdef Py_ssize_t m = z.shape[0], j, n_on = 0, n_sel = 0, b, nb = _SPREAD_BINS
    if with_r and r.shape[0] != m:
        raise ValueError("z and r differ in length")
    if buffers is not None and buffers.capacity >= m:
        on_np = buffers.f64[:m if with_r else 0]
        sel_np = buffers.f64[m:2 * m]
        tmp_np = buffers.f64[2 * m:3 * m + 1]
    else:
        on_np = np.empty(m if with_r else 0, dtype=np.float64)
        sel_np = np.empty(m, dtype=np.float64)
        tmp_np = np.empty(m + 1, dtype=np.float64)
    cdef double[::1] tmp = tmp_np
    cdef Py_ssize_t mid[2]
    cdef double mv[2]
    cdef double zlo = INFINITY, zhi = -INFINITY
    cum_np = np.zeros(nb, dtype=np.int64)
    cdef double[::1] on_r = on_np, sel = sel_np
    cdef int64_t[::1] cum = cum_np
    cdef double v, rv, rmin = INFINITY, rmax = -INFINITY, width, scale, lo10, hi10, lo90, hi90
    cdef double d_lo = NAN, d_hi = NAN, med = NAN, slack
    with nogil:
        for j in range(m):
            v = z[j]
            if not (_in_height(v, origin_z, max_height) and fabs(v - h) <= sel_half):
                continue
            sel[n_sel] = v
            n_sel += 1
            zlo = v if v < zlo else zlo
            zhi = v if v > zhi else zhi
            if with_r and fabs(v - h) <= half:
                rv = r[j]
                on_r[n_on] = rv
                n_on += 1
                rmin = rv if rv < rmin else rmin
                rmax = rv if rv > rmax else rmax
        if n_on:
            slack = rel_slack * max(fabs(rmin), fabs(rmax)) + 1e-9
            width = (rmax - rmin) / nb
            if width > 0.0:
                scale = 1.0 / width
                for j in range(n_on):
                    b = <Py_ssize_t>((on_r[j] - rmin) * scale)
                    cum[b if b < nb else nb - 1] += 1
                for b in range(1, nb):
                    cum[b] += cum[b - 1]
                _rank_bounds(&cum[0], nb, n_on, q_lo, rmin, width, &lo10, &hi10)
                _rank_bounds(&cum[0], nb, n_on, q_hi, rmin, width, &lo90, &hi90)
                d_lo = lo90 - hi10 - slack
                d_hi = hi90 - lo10 + slack
            else:  # one radius
                d_lo = -slack
                d_hi = slack
        if n_sel:
            # numpy's median: the mean of the middle value or the two middle ones, a sum
            # from +0.0 (a middle -0.0 gives +0.0)
            mid[0] = (n_sel - 1) // 2
            mid[1] = n_sel // 2
            sf_select_ranks(&sel[0], n_sel, zlo, zhi, mid, 2, mv, &tmp[0])
            med = (0.0 + mv[0] + mv[1]) / 2.0 if n_sel % 2 == 0 else 0.0 + mv[1]
    return n_on, d_lo, d_hi, n_sel, med


def beam_points(const int64_t[::1] pick, const float[:, :] xyz, double angle_min, double inc):
    """A scan's points from its pick ((n,) input index per beam, -1 for none) of the cloud
    ``xyz`` (N, 3) float32 (any strides): (beams (m,) int64, the beams with a point, ascending;
    xy (m, 2) float64 their points' x, y (m); open (n - m,) float64 the bearings
    ``angle_min + inc * i`` (rad) of the beams without one)."""
    cdef Py_ssize_t n = pick.shape[0], i, m = 0, e = 0
    cdef int64_t p
    for i in range(n):
        m += pick[i] >= 0
    beams_np = np.empty(m, dtype=np.int64)
    xy_np = np.empty((m, 2), dtype=np.float64)
    open_np = np.empty(n - m, dtype=np.float64)
    cdef int64_t[::1] beams = beams_np
    cdef double[:, ::1] xy = xy_np
    cdef double[::1] op = open_np
    m = 0
    with nogil:
        for i in range(n):
            p = pick[i]
            if p >= 0:
                beams[m] = i
                xy[m, 0] = xyz[p, 0]
                xy[m, 1] = xyz[p, 1]
                m += 1
            else:
                op[e] = angle_min + inc * <double>i
                e += 1
    return beams_np, xy_np, open_np
