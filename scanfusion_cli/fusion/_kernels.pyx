# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=True
"""Compiled per-beam and per-cell loops of the three fusion strategies.

The rules are stated in the strategies' modules (heuristic.py, model.py, gridbased.py); this
module computes them, one loop over the beams (or the cells) each, in float64, without the GIL.
A LiDAR beam's range R_L is its float32 range, NaN read as +inf (no return); it lies on a line
when its intensity exceeds 0.5 and it has a return. Outputs are float32 ranges (+inf: no return)
and float32 source codes (0 none, 1 LiDAR, 2 radar, 3 fused), a LaserScan's arrays.
"""

from libc.math cimport exp, fabs, isfinite, INFINITY
from libc.stdint cimport int8_t, int64_t

import numpy as np

# Source codes (types.Source) and heuristic rules (heuristic.Rule)
cdef int8_t NONE = 0, LIDAR = 1, RADAR = 2, FUSED = 3
cdef int8_t R_NONE = 0, R_LINE = 1, R_BEYOND_RF = 2, R_LIDAR_LONGER = 3, R_TYPE_I = 4
cdef int8_t R_TYPE_II = 5, R_BAND = 6, R_NO_RADAR = 7
cdef int8_t[8] RULE_SOURCE = [0, 1, 1, 1, 2, 2, 3, 0]


cdef inline double _clean(double r) noexcept nogil:
    return r if r == r else INFINITY


cdef inline bint _line(const float[::1] inten, bint has_int, Py_ssize_t i, double r
                       ) noexcept nogil:
    return has_int and inten[i] > 0.5 and isfinite(r)


def heuristic(const double[::1] lidar, const float[::1] inten, const double[::1] radar,
              double r_f, double d_f, double w):
    """The heuristic's rule, range and source code of every beam (heuristic.py's table, rules
    checked in its order). lidar: (n,) the LiDAR scan's ranges (m; NaN or inf: none); inten:
    (n,) float32 its intensities
    (``inten`` of another length: no line evidence); radar: (n,) S*_Radar (m, +inf none);
    r_f: the fusion range (m); d_f: the band (m); w: the fused range's weight of the LiDAR.
    Returns (rules (n,) int8, ranges (n,) float32, codes (n,) float32)."""
    cdef Py_ssize_t n = lidar.shape[0], i
    if radar.shape[0] != n:
        raise ValueError("the LiDAR and radar ranges differ in length")
    cdef bint has_int = inten.shape[0] == n
    rules_np = np.empty(n, dtype=np.int8)
    ranges_np = np.empty(n, dtype=np.float32)
    codes_np = np.empty(n, dtype=np.float32)
    cdef int8_t[::1] rules = rules_np
    cdef float[::1] ranges = ranges_np, codes = codes_np
    cdef double rl, rr, diff, out
    cdef bint fl, fr, both, far, inside, line
    cdef int8_t rule, src
    with nogil:
        for i in range(n):
            rl = _clean(lidar[i])
            rr = radar[i]
            if rr != rr:
                rr = INFINITY
            fl = isfinite(rl)
            fr = isfinite(rr)
            both = fl and fr
            diff = rl - rr if both else 0.0
            far = both and fabs(diff) > d_f
            inside = fl and rl < r_f
            line = _line(inten, has_int, i, rl)
            if fl and line and (far or not fr):
                rule = R_LINE
            elif fl and rl > r_f:
                rule = R_BEYOND_RF
            elif fl and not fr and rl < r_f:
                rule = R_NO_RADAR
            elif both and diff > d_f and inside:
                rule = R_LIDAR_LONGER
            elif both and diff < -d_f and inside:
                rule = R_TYPE_I
            elif not fl and fr:
                rule = R_TYPE_II
            elif both and not far:
                rule = R_BAND
            elif fl:
                rule = R_BEYOND_RF  # R_L == R_F exactly, off the band: the boundary of rule 2
            else:
                rule = R_NONE
            src = RULE_SOURCE[rule]
            if src == LIDAR:
                out = rl
            elif src == RADAR:
                out = rr
            elif src == FUSED:
                out = rr + w * (rl - rr)
            else:
                out = INFINITY
            rules[i] = rule
            ranges[i] = <float>out
            codes[i] = src
    return rules_np, ranges_np, codes_np


cdef inline double _sigmoid(double x) noexcept nogil:
    """1 / (1 + exp(-x)) with the argument clipped to +-500 (exp(500) is finite)."""
    if x > 500.0:
        x = 500.0
    elif x < -500.0:
        x = -500.0
    return 1.0 / (1.0 + exp(-x))


def model(const double[::1] lidar, const float[::1] inten, const double[::1] radar,
          double r_f, double p, double b, double c, double d, double a, double band,
          double lidar_min_f, double radar_max_f):
    """The model's weight f, range and source code of every beam (model.py). Arguments as
    :func:`heuristic`, with the gains p, b, c, d, a and the line band (m). Returns
    (f (n,) float64, ranges (n,) float32, codes (n,) float32)."""
    cdef Py_ssize_t n = lidar.shape[0], i
    if radar.shape[0] != n:
        raise ValueError("the LiDAR and radar ranges differ in length")
    cdef bint has_int = inten.shape[0] == n
    f_np = np.empty(n, dtype=np.float64)
    ranges_np = np.empty(n, dtype=np.float32)
    codes_np = np.empty(n, dtype=np.float32)
    cdef double[::1] fo = f_np
    cdef float[::1] ranges = ranges_np, codes = codes_np
    cdef double sl, sr, ds, f, sig_i, sig_ii, sig_rf, sig_fs, blend, lo, hi, out
    cdef bint fl, fr, line
    cdef int8_t src
    with nogil:
        for i in range(n):
            sl = _clean(lidar[i])
            sr = radar[i]
            if sr != sr:
                sr = INFINITY
            fl = isfinite(sl)
            fr = isfinite(sr)
            line = _line(inten, has_int, i, sl)
            if not fl:
                f = 0.0  # LiDAR without a return: radar (or nothing)
            elif not fr:  # dS = -inf: sig_I = 0, sig_II = 1, |dS| outside the band
                sig_rf = _sigmoid(d * (sl - r_f))
                f = 1.0 if line else sig_rf
            else:
                ds = sl - sr
                sig_i = _sigmoid(p * ds)
                sig_ii = _sigmoid(-b * (ds - c))
                sig_rf = _sigmoid(d * (sl - r_f))
                sig_fs = _sigmoid(a * (fabs(ds) - band)) if line else 0.0
                f = (sig_i * sig_ii * (1.0 - sig_rf) + sig_rf) * (1.0 - sig_fs) + sig_fs
                f = 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
            if fl and fr:
                src = LIDAR if f >= lidar_min_f else (RADAR if f <= radar_max_f else FUSED)
                lo = sl if sl < sr else sr
                hi = sr if sl < sr else sl
                blend = sr + f * (sl - sr)
                out = lo if blend < lo else (hi if blend > hi else blend)
            elif fl:  # the radar saw nothing: the LiDAR's range, or free space
                src = LIDAR if f >= 0.5 else NONE
                out = sl if src == LIDAR else INFINITY
            elif fr:
                src = RADAR
                out = sr
            else:
                src = NONE
                out = INFINITY
            fo[i] = f
            ranges[i] = <float>out
            codes[i] = src
    return f_np, ranges_np, codes_np


def cast(const int64_t[::1] lo, const int64_t[::1] count, const double[::1] dist,
         unsigned char[::1] bits, const double[::1] r_free, const double[::1] value,
         const int8_t[::1] code, Py_ssize_t n, unsigned char lidar_bit, unsigned char radar_bit,
         unsigned char free_bit):
    """The grid-based cast (gridbased.py, steps 2-4) over k cells that each meet the beams
    ``lo[j] .. lo[j] + count[j] - 1`` (mod n) at distance ``dist[j]`` (m) of their centre.

    First the LiDAR's free space: a cell of the radar alone that some beam meets at most
    ``r_free[beam]`` (the beam's return less the band; -inf without a return) gets
    ``free_bit`` (``bits`` is updated in place). Then every beam takes, of the cells it meets
    whose value (``value[bits]``) is positive, the one of the greatest value, the nearest of
    those, the first of equally near ones. Returns (ranges (n,) float32, the winner's distance,
    +inf where none; codes (n,) float32, ``code[bits]`` of the winner, 0 where none)."""
    cdef Py_ssize_t k = lo.shape[0], j, t, beam, start
    best_v_np = np.zeros(n, dtype=np.float64)
    best_d_np = np.full(n, INFINITY, dtype=np.float64)
    best_c_np = np.zeros(n, dtype=np.int8)
    cdef double[::1] best_v = best_v_np, best_d = best_d_np
    cdef int8_t[::1] best_c = best_c_np
    cdef double v, dj
    cdef unsigned char only = radar_bit
    with nogil:
        for j in range(k):
            if (bits[j] & (lidar_bit | radar_bit)) != only:
                continue
            start = lo[j] % n
            if start < 0:
                start += n
            for t in range(count[j]):
                beam = start + t
                if beam >= n:
                    beam -= n
                if r_free[beam] >= dist[j]:
                    bits[j] |= free_bit
                    break
        for j in range(k):
            v = value[bits[j]]
            if not v > 0.0:
                continue
            dj = dist[j]
            start = lo[j] % n
            if start < 0:
                start += n
            for t in range(count[j]):
                beam = start + t
                if beam >= n:
                    beam -= n
                if v > best_v[beam] or (v == best_v[beam] and dj < best_d[beam]):
                    best_v[beam] = v
                    best_d[beam] = dj
                    best_c[beam] = code[bits[j]]
    return best_d_np.astype(np.float32), best_c_np.astype(np.float32)
