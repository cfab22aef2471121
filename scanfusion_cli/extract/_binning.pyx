# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=True
"""Compiled kernels of the virtual scans: one pass over a cloud's points, and the cut's picks.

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
  the kept points with ``r2 <= cut_max^2`` of one ring, or with ``|z / r| <= t_max``.

Every kernel runs without the GIL.
"""

from libc.math cimport atan2, isfinite, sqrt, fabs, M_PI
from libc.stdint cimport int32_t, int64_t, uint16_t

import numpy as np

cdef extern from "_fastatan.h":
    void sf_atan2f_approx(const float *y, const float *x, float *out, ptrdiff_t n) noexcept nogil

#: rad: a bound on the error of the polynomial arctangent of _fastatan.h (measured 7.4e-7 in
#: float32; tests/test_kernels.py checks it on 10^6 points).
cdef double _ATAN_ERR = 4e-6
ATAN_ERR = _ATAN_ERR


cdef void _bins(const float *x, const float *y, float *a, int32_t *out, Py_ssize_t m,
                int32_t n) noexcept nogil:
    """out[i] = the azimuth bin of (x[i], y[i]) by the double-precision rule (module doc);
    a: scratch of m floats."""
    cdef double scale = n / (2.0 * M_PI), shift = 0.5 * n + 0.5
    cdef double margin = _ATAN_ERR * scale + 1e-9
    cdef double u, f
    cdef int32_t b
    cdef Py_ssize_t i
    sf_atan2f_approx(y, x, a, m)
    for i in range(m):
        u = a[i] * scale + shift  # in [0.5 - 1e-3, n + 0.5 + 1e-3]
        b = <int32_t>u  # u > 0: truncation is floor (no libm call)
        f = u - <double>b
        if not (f >= margin and f <= 1.0 - margin):  # near an edge, or NaN (x = y = 0)
            u = atan2(<double>y[i], <double>x[i]) * scale + shift  # >= 0.5
            if not (u > 0.0 and u < n + 1.0):  # NaN or infinite coordinates: any bin
                u = 0.0
            b = <int32_t>u
        if b >= n:
            b -= n
        out[i] = b


def azimuth_bins(const float[::1] x, const float[::1] y, int32_t n):
    """(N,) int32 bins of the azimuths of points (x, y) (metres, float32, finite, not both 0)."""
    cdef Py_ssize_t m = x.shape[0]
    if y.shape[0] != m:
        raise ValueError("x and y differ in length")
    out = np.empty(m, dtype=np.int32)
    scratch = np.empty(m, dtype=np.float32)
    cdef int32_t[::1] o = out
    cdef float[::1] a = scratch
    if m:
        with nogil:
            _bins(&x[0], &y[0], &a[0], &o[0], m, n)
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


def scan_pass(const float[:, :] xyz, const uint16_t[:] ring, int32_t n, double min_range,
              double cut_max, double obst_max, double room_lo, double room_hi,
              double obj_lo, double obj_hi):
    """One pass over a cloud (module doc): the kept points and the SLAM and obstacle picks.

    xyz: (N, 3) float32 metres (any strides); ring: (N,) uint16 or None.
    Returns a dict: ``index`` (K,) int64 input index of each kept point; ``bin`` (K,) int32;
    ``r`` (K,) float32 m; ``t`` (K,) float64, z / r (the tangent of the elevation); ``ring``
    (K,) int32 (-1 without a ring field); ``cut_ok`` (K,) bool, r2 <= cut_max^2;
    ``slam`` / ``obst``: ((n,) int64 input index per bin, -1 for none; (n,) float32 range,
    +inf for none); ``ring_count`` / ``ring_tsum``: (R,) per ring value, over the cut_ok
    points (R = 0 without a ring field).
    """
    cdef Py_ssize_t i, j, k = 0, m = xyz.shape[0]
    cdef bint has_ring = ring is not None
    cdef int32_t rmax = -1
    if has_ring and ring.shape[0] != m:
        raise ValueError("ring and xyz differ in length")
    if has_ring:
        with nogil:
            for i in range(m):
                if ring[i] > rmax:
                    rmax = ring[i]
    index = np.empty(m, dtype=np.int64)
    bins = np.empty(m, dtype=np.int32)
    rng = np.empty(m, dtype=np.float32)
    tan = np.empty(m, dtype=np.float64)
    rings = np.empty(m, dtype=np.int32)
    cut_ok = np.empty(m, dtype=np.uint8)
    kxy = np.empty((3, m), dtype=np.float32)  # x, y of the kept points; scratch
    slam_i = np.full(n, -1, dtype=np.int64)
    slam_r = np.full(n, -np.inf, dtype=np.float32)
    obst_i = np.full(n, -1, dtype=np.int64)
    obst_r = np.full(n, np.inf, dtype=np.float32)
    r_cnt = np.zeros(rmax + 1, dtype=np.int64)
    r_sum = np.zeros(rmax + 1, dtype=np.float64)
    cdef int64_t[::1] o_idx = index
    cdef int32_t[::1] o_bin = bins
    cdef float[::1] o_r = rng
    cdef double[::1] o_t = tan
    cdef int32_t[::1] o_ring = rings
    cdef unsigned char[::1] o_cut = cut_ok
    cdef float[:, ::1] o_xy = kxy
    cdef int64_t[::1] s_i = slam_i
    cdef float[::1] s_r = slam_r
    cdef int64_t[::1] b_i = obst_i
    cdef float[::1] b_r = obst_r
    cdef int64_t[::1] rc = r_cnt
    cdef double[::1] rs = r_sum
    cdef double lo2 = min_range * min_range
    cdef double cut2 = cut_max * cut_max, obst2 = obst_max * obst_max
    cdef double hi2 = cut2 if cut2 > obst2 else obst2
    cdef double x, y, z, r2, rd, t
    cdef float r
    cdef int32_t b, rg
    cdef bint in_cut, c
    with nogil:
        # 1. the kept points (written so that NaN fails every test)
        for i in range(m):
            x = xyz[i, 0]
            y = xyz[i, 1]
            z = xyz[i, 2]
            r2 = x * x + y * y
            if not (r2 > 0.0 and r2 >= lo2 and r2 <= hi2 and isfinite(z)):
                continue
            rd = sqrt(r2)
            o_idx[k] = i
            o_r[k] = <float>rd
            o_t[k] = z / rd
            o_cut[k] = (r2 <= cut2) | ((r2 <= obst2) << 1)  # bit 0: cut and SLAM, 1: obstacles
            o_ring[k] = ring[i] if has_ring else -1
            o_xy[0, k] = <float>x
            o_xy[1, k] = <float>y
            k += 1
        # 2. their bins
        if k:
            _bins(&o_xy[0, 0], &o_xy[1, 0], &o_xy[2, 0], &o_bin[0], k, n)
        # 3. the SLAM and obstacle picks, the rings' elevations
        for j in range(k):
            i = o_idx[j]
            z = xyz[i, 2]
            r = o_r[j]
            b = o_bin[j]
            in_cut = o_cut[j] & 1
            if has_ring and in_cut:
                rg = o_ring[j]
                rc[rg] += 1
                rs[rg] += o_t[j]
            # selects, not jumps: which point wins a bin is unpredictable
            c = in_cut and z >= room_lo and z <= room_hi and r >= s_r[b]
            s_r[b] = r if c else s_r[b]
            s_i[b] = i if c else s_i[b]
            c = (o_cut[j] & 2) and z >= obj_lo and z <= obj_hi and r <= b_r[b]
            b_r[b] = r if c else b_r[b]
            b_i[b] = i if c else b_i[b]
    slam_r[slam_i < 0] = np.inf
    return {
        "index": index[:k], "bin": bins[:k], "r": rng[:k], "t": tan[:k],
        "ring": rings[:k], "cut_ok": cut_ok[:k] & 1,
        "slam": (slam_i, slam_r), "obst": (obst_i, obst_r),
        "ring_count": r_cnt, "ring_tsum": r_sum,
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


def ring_tangents(const int32_t[:] ring, const double[:] t, const unsigned char[:] cut_ok,
                  int32_t which, Py_ssize_t count):
    """(count,) float64: the t of the cut_ok kept points of ring ``which`` (count of them)."""
    out = np.empty(count, dtype=np.float64)
    cdef double[:] o = out
    cdef Py_ssize_t i, k = 0, m = ring.shape[0]
    with nogil:
        for i in range(m):
            if (cut_ok[i] & 1) and ring[i] == which and k < count:
                o[k] = t[i]
                k += 1
    return out[:k]
