# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, infer_types=True
"""Compiled per-beam and per-cell loops of the three fusion strategies.

The rules are stated in the strategies' modules (heuristic.py, model.py, gridbased.py); this
module computes them, one loop over the beams (or the cells) each, in float64, without the GIL.
A LiDAR beam's range R_L is its float32 range, NaN read as +inf (no return); it lies on a line
when its intensity exceeds 0.5 and it has a return. Outputs are float32 ranges (+inf: no return)
and float32 source codes (0 none, 1 LiDAR, 2 radar, 3 fused), a LaserScan's arrays.
"""

from libc.math cimport atan2, ceil, exp, fabs, floor, fmod, isfinite, sqrt, INFINITY, M_PI, NAN
from libc.stdint cimport int8_t, int64_t
from libc.stdlib cimport free, malloc, realloc
from libc.string cimport memset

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
    """1 / (1 + exp(-x)) with the argument clipped to +-500 (exp(500) is finite). Above 40 the
    value is 1.0 exactly without the exp: exp(-40) = 4.2e-18 is below half an ulp of 1
    (2^-53 = 1.1e-16), so 1 + exp(-x) rounds to 1."""
    if x > 40.0:
        return 1.0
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


cdef void _cast(Py_ssize_t k, const int64_t *lo, const int64_t *count, const double *dist,
                unsigned char *bits, const double *r_free, const double *value,
                const int8_t *code, Py_ssize_t n, unsigned char lidar_bit,
                unsigned char radar_bit, unsigned char free_bit, double *best_v,
                double *best_d, int8_t *best_c, int64_t *best_j) noexcept nogil:
    """The grid-based cast (see :func:`cast`); best_v, best_d, best_c: (n,) scratch, initially
    0, +inf and 0; best_j (n,), when not NULL, gets the winning cell's index j (initially
    -1)."""
    cdef Py_ssize_t j, t, beam, start
    cdef double v, dj
    for j in range(k):
        if (bits[j] & (lidar_bit | radar_bit)) != radar_bit:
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
                if best_j != NULL:
                    best_j[beam] = j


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
    cdef Py_ssize_t k = lo.shape[0]
    best_v_np = np.zeros(n, dtype=np.float64)
    best_d_np = np.full(n, INFINITY, dtype=np.float64)
    best_c_np = np.zeros(n, dtype=np.int8)
    cdef double[::1] best_v = best_v_np, best_d = best_d_np
    cdef int8_t[::1] best_c = best_c_np
    if k and n:
        with nogil:
            _cast(k, &lo[0], &count[0], &dist[0], &bits[0], &r_free[0], &value[0], &code[0],
                  n, lidar_bit, radar_bit, free_bit, &best_v[0], &best_d[0], &best_c[0], NULL)
    return best_d_np.astype(np.float32), best_c_np.astype(np.float32)


cdef inline double _pseudo(double dot, double cross) noexcept nogil:
    """A monotonic stand-in for atan2(cross, dot) on (-pi, pi] (the diamond angle, in (-2, 2])."""
    cdef double s = fabs(dot) + fabs(cross)
    if s == 0.0:
        return 0.0
    if dot >= 0.0:
        return cross / s
    return (2.0 if cross >= 0.0 else -2.0) - cross / s


cdef void _cone(int64_t key, double res, double half, int64_t padded, double amin, double inc,
                Py_ssize_t n, int64_t *lo, int64_t *cnt, double *dist) noexcept nogil:
    """The beams one cell meets (see :func:`cones`)."""
    cdef double px_ = <double>(key // padded), py_ = <double>(key % padded)
    cdef double x0 = (px_ - 1.0) * res - half, y0 = (py_ - 1.0) * res - half
    cdef double cx = x0 + 0.5 * res, cy = y0 + 0.5 * res
    cdef double dmin = INFINITY, dmax = -INFINITY, d, a_lo, a_hi, span
    cdef double[4] xs
    cdef double[4] ys
    cdef int q, qmin = 0, qmax = 0
    cdef int64_t i_lo, i_hi, c
    dist[0] = sqrt(cx * cx + cy * cy)
    if x0 < 0.0 and x0 + res > 0.0 and y0 < 0.0 and y0 + res > 0.0:  # the sensor
        lo[0] = 0
        cnt[0] = n
        return
    xs[0] = x0
    xs[1] = x0
    xs[2] = x0 + res
    xs[3] = x0 + res
    ys[0] = y0
    ys[1] = y0 + res
    ys[2] = y0
    ys[3] = y0 + res
    for q in range(4):
        if xs[q] == 0.0 and ys[q] == 0.0:
            continue  # a corner at the sensor spans nothing beyond the others
        d = _pseudo(cx * xs[q] + cy * ys[q], cx * ys[q] - cy * xs[q])
        if d < dmin:
            dmin = d
            qmin = q
        if d > dmax:
            dmax = d
            qmax = q
    a_lo = atan2(ys[qmin], xs[qmin])
    a_hi = atan2(ys[qmax], xs[qmax])
    span = a_hi - a_lo
    if span < 0.0:
        span += 2.0 * M_PI
    i_lo = <int64_t>ceil((a_lo - amin) / inc - 1e-9)
    i_hi = <int64_t>floor((a_lo + span - amin) / inc + 1e-9)
    c = i_hi - i_lo + 1
    lo[0] = i_lo
    cnt[0] = 0 if c < 0 else (n if c > n else c)


def cones(const int64_t[::1] cells, double res, double half, int64_t padded, double amin,
          double inc, Py_ssize_t n):
    """The beams each cell (a grid key: padded index (ix + 1) * padded + (iy + 1) of the cell
    [ix res - half, (ix + 1) res - half) x [iy res - half, ...)) meets, of the n beams at
    bearings amin + i inc: a ray from the sensor meets a square cell not containing the sensor
    exactly when its bearing lies in the cone of the cell's corners (a corner at the sensor
    spans nothing beyond the others); the cell strictly containing the sensor meets every
    beam. Returns (first beam (k,) int64, possibly < 0 or >= n: taken modulo n; the number of
    beams (k,) int64 in 0..n; the distance of the cell's centre (k,) float64 m). The extreme
    corners are chosen by a monotonic pseudo-angle relative to the centre's direction, and
    their bearings are the library's atan2."""
    cdef Py_ssize_t k = cells.shape[0], j
    lo_np = np.empty(k, dtype=np.int64)
    cnt_np = np.empty(k, dtype=np.int64)
    dist_np = np.empty(k, dtype=np.float64)
    cdef int64_t[::1] lo = lo_np, cnt = cnt_np
    cdef double[::1] dist = dist_np
    with nogil:
        for j in range(k):
            _cone(cells[j], res, half, padded, amin, inc, n, &lo[j], &cnt[j], &dist[j])
    return lo_np, cnt_np, dist_np


cdef inline bint _member(const int64_t *keys, Py_ssize_t m, int64_t key) noexcept nogil:
    """key is in the sorted array keys (m)."""
    cdef Py_ssize_t lo = 0, hi = m, mid
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo < m and keys[lo] == key




cdef double _pairwise(const double *a, Py_ssize_t n) noexcept nogil:
    """numpy's pairwise summation of a[0 .. n) (its umath pairwise_sum: the same additions in
    the same order), the sum ``np.add.reduce`` and ``np.add.reduceat`` add to their start."""
    cdef Py_ssize_t i, n2
    cdef double res, r0, r1, r2, r3, r4, r5, r6, r7
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    if n <= 128:
        r0 = a[0]
        r1 = a[1]
        r2 = a[2]
        r3 = a[3]
        r4 = a[4]
        r5 = a[5]
        r6 = a[6]
        r7 = a[7]
        i = 8
        while i < n - (n % 8):
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise(a, n2) + _pairwise(a + n2, n - n2)


cdef inline double _segment_mean(const double *v, Py_ssize_t count) noexcept nogil:
    """The mean of v[0 .. count) as ``np.add.reduceat`` sums a segment (its first value plus
    the pairwise sum of the others) divided by the count."""
    return (v[0] + _pairwise(v + 1, count - 1)) / <double>count


def fusion_range(const double[::1] ranges, double alpha):
    """R_F = mean + alpha (max - mean) of the finite ``ranges`` (m), 0 without any (see
    common.fusion_range): the mean is numpy's (``np.mean``: the pairwise sum over the count)."""
    cdef Py_ssize_t n = ranges.shape[0], i, m = 0
    cdef double mx = -INFINITY, mean
    buf_np = np.empty(max(n, 1), dtype=np.float64)
    cdef double[::1] buf = buf_np
    with nogil:
        for i in range(n):
            if isfinite(ranges[i]):
                buf[m] = ranges[i]
                if ranges[i] > mx:
                    mx = ranges[i]
                m += 1
        if m:
            mean = (0.0 + _pairwise(&buf[0], m)) / <double>m
    if m == 0:
        return 0.0
    return mean + alpha * (mx - mean)


cdef void _argsort(const int64_t *keys, Py_ssize_t m, int64_t *order, int64_t *scratch
                   ) noexcept nogil:
    """order[0 .. m): a stable argsort of the non-negative keys (an insertion sort for a few,
    else an LSD radix sort of 11-bit digits, as many passes as the largest key needs);
    scratch: m int64."""
    cdef Py_ssize_t i, j, d
    cdef int64_t mx = 0, t, cnt[2048], acc, c
    cdef int64_t *src = order
    cdef int64_t *dst = scratch
    cdef int64_t *tmp
    cdef int shift = 0
    for i in range(m):
        order[i] = i
        if keys[i] > mx:
            mx = keys[i]
    if m <= 32:
        for i in range(1, m):
            t = order[i]
            j = i
            while j > 0 and keys[order[j - 1]] > keys[t]:
                order[j] = order[j - 1]
                j -= 1
            order[j] = t
        return
    while shift < 63 and (mx >> shift) > 0:
        memset(cnt, 0, sizeof(cnt))
        for i in range(m):
            cnt[(keys[src[i]] >> shift) & 2047] += 1
        acc = 0
        for d in range(2048):
            c = cnt[d]
            cnt[d] = acc
            acc += c
        for i in range(m):
            d = (keys[src[i]] >> shift) & 2047
            dst[cnt[d]] = src[i]
            cnt[d] += 1
        tmp = src
        src = dst
        dst = tmp
        shift += 11
    if src != order:
        for i in range(m):
            order[i] = src[i]


cdef inline int64_t _key(float r32, float c32, float s32, float inv, float off, float hi,
                         int64_t padded) noexcept nogil:
    """The grid key of the point at range r32 along a bearing of cos/sin c32/s32, computed in
    float32 as gridbased._Grid does (u = r (c / res) + half / res + 1, likewise v); -1 outside
    the grid (1 <= u, v < side + 1) or for a range that is not finite."""
    cdef float u = r32 * (c32 * inv)
    cdef float v = r32 * (s32 * inv)
    u = u + off
    v = v + off
    if u >= 1.0 and u < hi and v >= 1.0 and v < hi:
        return (<int64_t>u) * padded + <int64_t>v
    return -1


cdef Py_ssize_t _unique_sorted(const int64_t *keys, Py_ssize_t m, int64_t *order,
                               int64_t *scratch, int64_t *out) noexcept nogil:
    """The sorted unique values of keys[0 .. m) (all >= 0) into out; returns their number."""
    cdef Py_ssize_t i, u = 0
    _argsort(keys, m, order, scratch)
    for i in range(m):
        if u == 0 or keys[order[i]] != out[u - 1]:
            out[u] = keys[order[i]]
            u += 1
    return u



cdef int64_t *_band_keys(Py_ssize_t m, const double *rad_r, const double *rad_c,
                         const double *rad_s, Py_ssize_t no, const double *offsets, float inv,
                         float off, float hi, int64_t padded, Py_ssize_t *nb) noexcept nogil:
    """The sorted keys (``*nb`` of them) of the band's cells: every point (range rad_r along
    cos/sin rad_c/rad_s) moved by each offset, where that range is > 0, keyed as
    :func:`_key` does. A malloc'd buffer the caller frees; NULL without memory. A key equal to
    one already kept adds nothing to the set: it is skipped when it is the previous point's at
    the same offset (the arcs' points lie res/2 apart) or one of this point's last two."""
    cdef Py_ssize_t i, o, q = 0, cap = 4096
    cdef int64_t key
    cdef double rb
    cdef float cu, sv, r32, u, v
    cdef int64_t *bk = <int64_t *>malloc(cap * sizeof(int64_t))
    cdef int64_t *last = <int64_t *>malloc((no + 1) * sizeof(int64_t))
    cdef int64_t *grown
    cdef int64_t *out = NULL
    nb[0] = 0
    if bk == NULL or last == NULL:
        free(bk)
        free(last)
        return NULL
    for o in range(no):
        last[o] = -1
    for i in range(m):
        cu = <float>rad_c[i] * inv
        sv = <float>rad_s[i] * inv
        for o in range(no):
            rb = rad_r[i] + offsets[o]
            if not rb > 0:
                continue
            r32 = <float>rb
            u = r32 * cu
            v = r32 * sv
            u = u + off
            v = v + off
            if not (u >= 1.0 and u < hi and v >= 1.0 and v < hi):
                continue
            key = (<int64_t>u) * padded + <int64_t>v
            if key == last[o] or (q > 0 and bk[q - 1] == key) or (q > 1 and bk[q - 2] == key):
                continue
            last[o] = key
            if q == cap:
                cap *= 2
                grown = <int64_t *>realloc(bk, cap * sizeof(int64_t))
                if grown == NULL:
                    free(bk)
                    free(last)
                    return NULL
                bk = grown
            bk[q] = key
            q += 1
    free(last)
    out = <int64_t *>malloc((3 * q + 1) * sizeof(int64_t))
    if out != NULL:
        nb[0] = _unique_sorted(bk, q, out + q, out + 2 * q, out)
    free(bk)
    return out

def grid_layer(const double[::1] rad_r, const double[::1] rad_c, const double[::1] rad_s,
               const double[::1] offsets, double res, double half, int64_t padded,
               int64_t side, double amin, double inc, const double[::1] rr,
               const float[::1] cos_t, const float[::1] sin_t, unsigned char radar_bit,
               unsigned char band_bit):
    """The radar's layer of the grid-based fusion (gridbased.py): its m points (range rad_r
    m along cos/sin rad_c/rad_s, the arcs and the returns at the LiDAR's bearings), the band
    offsets (m) and the n LiDAR bearings' S*_Radar ``rr`` (m) with their float32 cos/sin.

    Returns (k_radar (c,) the sorted keys of the radar's cells; bits (c,) uint8, radar_bit,
    with band_bit for those in the band; their :func:`cones` (first beam, count, distance);
    the mean range (m) of the points of each cell, in the order a stable sort by key gives
    them, as ``np.add.reduceat`` sums; k_band (b,) the sorted keys of the band's cells: every
    point moved by each offset, where that range is > 0; kr (n,) the key of the cell of each
    LiDAR bearing's S*_Radar, -1 where none)."""
    cdef Py_ssize_t m = rad_r.shape[0], no = offsets.shape[0], n = rr.shape[0]
    cdef Py_ssize_t i, j, q = 0, c = 0, nb = 0, start
    cdef float off = <float>(half / res + 1.0), inv = <float>(1.0 / res), hi = <float>(side + 1)
    cdef int64_t key
    cdef int64_t *sort_buf = NULL
    nm = max(m, 1)
    pk_np = np.empty(nm, dtype=np.int64)
    val_np = np.empty(nm, dtype=np.float64)
    order_np = np.empty(nm, dtype=np.int64)
    scratch_np = np.empty(nm, dtype=np.int64)
    sval_np = np.empty(nm, dtype=np.float64)
    k_radar_np = np.empty(nm, dtype=np.int64)
    mean_np = np.empty(nm, dtype=np.float64)
    kr_np = np.empty(n, dtype=np.int64)
    cdef int64_t[::1] pk = pk_np, order = order_np, scratch = scratch_np
    cdef int64_t[::1] k_radar = k_radar_np, kr = kr_np
    cdef double[::1] val = val_np, sval = sval_np, mean = mean_np
    with nogil:
        # the radar's points inside the grid, sorted (stable) by their cell
        for i in range(m):
            key = _key(<float>rad_r[i], <float>rad_c[i], <float>rad_s[i], inv, off, hi, padded)
            if key >= 0:
                pk[q] = key
                val[q] = rad_r[i]
                q += 1
        _argsort(&pk[0], q, &order[0], &scratch[0])
        for i in range(q):
            sval[i] = val[order[i]]
        start = 0
        for i in range(q + 1):
            if i == q or (i > start and pk[order[i]] != pk[order[start]]):
                if i > start:
                    k_radar[c] = pk[order[start]]
                    mean[c] = _segment_mean(&sval[start], i - start)
                    c += 1
                start = i
        for i in range(n):
            kr[i] = _key(<float>rr[i], cos_t[i], sin_t[i], inv, off, hi, padded)
        # the band's cells
        sort_buf = _band_keys(m, &rad_r[0] if m else NULL, &rad_c[0] if m else NULL,
                              &rad_s[0] if m else NULL, no, &offsets[0] if no else NULL, inv,
                              off, hi, padded, &nb)
    if sort_buf == NULL:
        raise MemoryError("grid_layer: no memory for the band's cells")
    k_band_np = np.empty(nb, dtype=np.int64)
    cdef int64_t[::1] k_band = k_band_np
    for j in range(nb):
        k_band[j] = sort_buf[j]
    free(sort_buf)
    k_radar_np = k_radar_np[:c].copy()
    bits_np = np.empty(c, dtype=np.uint8)
    cdef unsigned char[::1] bits = bits_np
    cdef const int64_t *kb = &k_band[0] if nb else NULL
    with nogil:
        for j in range(c):
            bits[j] = radar_bit | (band_bit if _member(kb, nb, k_radar[j]) else 0)
    lo_np, cnt_np, dist_np = cones(k_radar_np, res, half, padded, amin, inc, n)
    return (k_radar_np, bits_np, lo_np, cnt_np, dist_np, mean_np[:c].copy(), k_band_np, kr_np)


def grid_fuse(const double[::1] rl, const float[::1] cos_t, const float[::1] sin_t,
              double res, double half, int64_t padded, int64_t side, double amin, double inc,
              const int64_t[::1] k_radar, const unsigned char[::1] r_bits,
              const int64_t[::1] r_lo, const int64_t[::1] r_cnt, const double[::1] r_dist,
              const double[::1] r_mean, const int64_t[::1] k_band, const double[::1] rr,
              const int64_t[::1] kr, double band, const double[::1] value,
              const int8_t[::1] code, unsigned char lidar_bit, unsigned char radar_bit,
              unsigned char band_bit, unsigned char free_bit, bint measured):
    """Grid-based fusion of one LiDAR scan (gridbased.py, steps 1-4) against a radar layer
    (:func:`grid_layer`'s k_radar, r_bits, cones, r_mean, k_band, kr).

    rl: (n,) the LiDAR's ranges (m, +inf none) at bearings amin + i inc with cos/sin (float32,
    as the grid's coordinates are); the grid: cell size res, half-side half (m), keys as in
    :func:`cones` (padded = side + 2); rr: (n,) S*_Radar (m); band (m): the radar's range
    uncertainty. The cells are the radar's (in key order; LIDAR_BIT where an endpoint falls)
    and then the LiDAR's others (key order; band_bit in the band); the cast is :func:`cast`'s.
    With ``measured`` a beam's range is that of the measurement that made its winning cell
    occupied (gridbased.measured_ranges): its own LiDAR return in the cell when the LiDAR
    contributes, else S*_Radar in the cell when the radar does, else the mean range of the
    cell's points of the contributing sensor (LiDAR first), else the cell's distance.
    Returns (ranges (n,) float32 m, +inf where none; codes (n,) float32)."""
    cdef Py_ssize_t n = rl.shape[0], nr = k_radar.shape[0], nb = k_band.shape[0]
    cdef Py_ssize_t i, j, m = 0, k_new
    cdef float off = <float>(half / res + 1.0), inv = <float>(1.0 / res), hi = <float>(side + 1)
    cdef double r
    cdef int64_t key
    nn = max(n, 1)
    kl_np = np.empty(nn, dtype=np.int64)
    pk_np = np.empty(nn, dtype=np.int64)
    order_np = np.empty(nn, dtype=np.int64)
    scratch_np = np.empty(nn, dtype=np.int64)
    sval_np = np.empty(nn, dtype=np.float64)
    k = nr + n
    bits_np = np.empty(max(k, 1), dtype=np.uint8)
    lo_np = np.empty(max(k, 1), dtype=np.int64)
    cnt_np = np.empty(max(k, 1), dtype=np.int64)
    dist_np = np.empty(max(k, 1), dtype=np.float64)
    key_np = np.empty(max(k, 1), dtype=np.int64)
    lmean_np = np.empty(max(k, 1), dtype=np.float64)
    rmean_np = np.empty(max(k, 1), dtype=np.float64)
    free_np = np.empty(nn, dtype=np.float64)
    best_v_np = np.zeros(nn, dtype=np.float64)
    best_d_np = np.full(nn, INFINITY, dtype=np.float64)
    best_c_np = np.zeros(nn, dtype=np.int8)
    best_j_np = np.full(nn, -1, dtype=np.int64)
    ranges_np = np.empty(n, dtype=np.float32)
    codes_np = np.empty(n, dtype=np.float32)
    cdef int64_t[::1] kl = kl_np, pk = pk_np, order = order_np, scratch = scratch_np
    cdef int64_t[::1] lo = lo_np, cnt = cnt_np, cell_key = key_np, best_j = best_j_np
    cdef double[::1] sval = sval_np, dist = dist_np, lmean = lmean_np, rmean = rmean_np
    cdef double[::1] r_free = free_np, best_v = best_v_np, best_d = best_d_np
    cdef unsigned char[::1] bits = bits_np
    cdef int8_t[::1] best_c = best_c_np
    cdef float[::1] ranges = ranges_np, codes = codes_np
    cdef const int64_t *kr_ = &k_radar[0] if nr else NULL
    cdef const int64_t *kb = &k_band[0] if nb else NULL
    with nogil:
        # 1. the LiDAR's endpoints' cells (and the beams', sorted stable by cell)
        for i in range(n):
            r = rl[i]
            key = -1
            if r == r and fabs(r) != INFINITY:
                key = _key(<float>r, cos_t[i], sin_t[i], inv, off, hi, padded)
            kl[i] = key
            if key >= 0:
                pk[m] = key
                sval[m] = r
                m += 1
        _argsort(&pk[0], m, &order[0], &scratch[0])
        for j in range(nr):
            bits[j] = r_bits[j]
            lo[j] = r_lo[j]
            cnt[j] = r_cnt[j]
            dist[j] = r_dist[j]
            cell_key[j] = kr_[j]
            lmean[j] = NAN
            rmean[j] = r_mean[j]
        # 2. each LiDAR cell (in key order): the radar's of that key (LIDAR_BIT), or a new one
        k_new = _join_lidar_cells(m, &pk[0], &order[0], &sval[0], nr, kr_, nb, kb, res, half,
                                  padded, amin, inc, n, lidar_bit, band_bit, &bits[0], &lo[0],
                                  &cnt[0], &dist[0], &cell_key[0], &lmean[0], &rmean[0])
        # 3. the LiDAR's free space and the cast
        for i in range(n):
            r = rl[i]
            r_free[i] = r - band if (r == r and fabs(r) != INFINITY) else -INFINITY
        if k_new and n:
            _cast(k_new, &lo[0], &cnt[0], &dist[0], &bits[0], &r_free[0], &value[0],
                  &code[0], n, lidar_bit, radar_bit, free_bit, &best_v[0], &best_d[0],
                  &best_c[0], &best_j[0])
        # 4. the ranges: the winning cell's distance, or the measurement that made it occupied
        if n:
            _final_ranges(n, &best_d[0], &best_c[0], &best_j[0], measured, &kl[0], &kr[0],
                          &cell_key[0], &lmean[0], &rmean[0], &rl[0], &rr[0], &ranges[0],
                          &codes[0])
    return ranges_np, codes_np



cdef Py_ssize_t _join_lidar_cells(
        Py_ssize_t m, const int64_t *pk, const int64_t *order, const double *sval,
        Py_ssize_t nr, const int64_t *kr_, Py_ssize_t nb, const int64_t *kb, double res,
        double half, int64_t padded, double amin, double inc, Py_ssize_t n,
        unsigned char lidar_bit, unsigned char band_bit, unsigned char *bits, int64_t *lo,
        int64_t *cnt, double *dist, int64_t *cell_key, double *lmean, double *rmean
        ) noexcept nogil:
    """grid_fuse's step 2: the m LiDAR endpoints' keys pk (sorted stable by ``order``, ranges
    sval) joined to the nr radar cells (sorted keys kr_, entries 0 .. nr of the cell arrays):
    a key of the radar's gets lidar_bit and the mean of its endpoints' ranges, any other a new
    cell (lidar_bit, band_bit when in the sorted band keys kb, its cone). The radar's and the
    band's keys are walked alongside the LiDAR's. Returns the number of cells."""
    cdef Py_ssize_t i, start = 0, pr = 0, pb = 0, k_new = nr
    cdef int64_t key
    cdef double lm
    for i in range(1, m + 1):
        if i < m and pk[order[i]] == pk[order[start]]:
            continue
        key = pk[order[start]]
        lm = _group_mean(sval, &order[start], i - start)
        while pr < nr and kr_[pr] < key:
            pr += 1
        if pr < nr and kr_[pr] == key:
            bits[pr] |= lidar_bit
            lmean[pr] = lm
        else:
            while pb < nb and kb[pb] < key:
                pb += 1
            bits[k_new] = lidar_bit | (band_bit if pb < nb and kb[pb] == key else 0)
            cell_key[k_new] = key
            lmean[k_new] = lm
            rmean[k_new] = NAN
            _cone(key, res, half, padded, amin, inc, n, &lo[k_new], &cnt[k_new],
                  &dist[k_new])
            k_new += 1
        start = i
    return k_new


cdef void _final_ranges(Py_ssize_t n, const double *best_d, const int8_t *best_c,
                        const int64_t *best_j, bint measured, const int64_t *kl,
                        const int64_t *kr, const int64_t *cell_key, const double *lmean,
                        const double *rmean, const double *rl, const double *rr,
                        float *ranges, float *codes) noexcept nogil:
    """grid_fuse's step 4: each beam's range, the winning cell's distance or (``measured``)
    the measurement that made the cell occupied (see :func:`grid_fuse`), and its code."""
    cdef Py_ssize_t i, j
    cdef int8_t c
    cdef bint lid, rad
    for i in range(n):
        ranges[i] = <float>best_d[i]
        c = best_c[i]
        codes[i] = c
        j = best_j[i]
        if not measured or j < 0:
            continue
        lid = c == LIDAR or c == FUSED
        rad = c == RADAR or c == FUSED
        if lid and kl[i] == cell_key[j]:
            ranges[i] = <float>_clean(rl[i])
        elif rad and kr[i] == cell_key[j]:
            ranges[i] = <float>rr[i]
        elif lid and lmean[j] == lmean[j]:
            ranges[i] = <float>lmean[j]
        elif rad and rmean[j] == rmean[j]:
            ranges[i] = <float>rmean[j]

cdef double _group_mean(const double *v, const int64_t *idx, Py_ssize_t count) noexcept nogil:
    """The mean of v[idx[0]], ..., v[idx[count - 1]] as ``np.add.reduceat`` sums it."""
    cdef double[128] small
    cdef double *buf = small
    cdef double out
    cdef Py_ssize_t t
    if count > 128:
        buf = <double *>malloc(count * sizeof(double))
    for t in range(count):
        buf[t] = v[idx[t]]
    out = _segment_mean(buf, count)
    if buf != small:
        free(buf)
    return out


cdef inline double _wrap(double a, double two_pi) noexcept nogil:
    """common.wrap_angle of one angle: numpy's ``np.mod(a + pi, 2 pi) - pi`` (its remainder:
    fmod, moved into [0, 2 pi) as Python's %, +0 for an exact multiple), 2 pi folded to -pi."""
    cdef double x = a + M_PI, mod, w
    if -two_pi < x < two_pi:
        mod = x  # fmod's value: |x| < 2 pi
    elif two_pi <= x <= 2.0 * two_pi:
        mod = x - two_pi  # fmod's value: exact (Sterbenz)
    else:
        mod = fmod(x, two_pi)
    if mod != 0.0:
        if mod < 0.0:
            mod += two_pi
    else:
        mod = 0.0
    w = mod - M_PI
    return w - two_pi if w >= M_PI else w


cdef void _merge_argsort(const double *keys, Py_ssize_t m, int64_t *order, int64_t *tmp
                         ) noexcept nogil:
    """order[0 .. m): a stable argsort of keys (no NaN), a bottom-up merge sort."""
    cdef Py_ssize_t i, width = 1, lo, mid, hi, a, b, k
    cdef int64_t *src = order
    cdef int64_t *dst = tmp
    cdef int64_t *t
    for i in range(m):
        order[i] = i
    while width < m:
        lo = 0
        while lo < m:
            mid = lo + width if lo + width < m else m
            hi = lo + 2 * width if lo + 2 * width < m else m
            a = lo
            b = mid
            k = lo
            while a < mid and b < hi:
                if keys[src[b]] < keys[src[a]]:
                    dst[k] = src[b]
                    b += 1
                else:
                    dst[k] = src[a]
                    a += 1
                k += 1
            while a < mid:
                dst[k] = src[a]
                a += 1
                k += 1
            while b < hi:
                dst[k] = src[b]
                b += 1
                k += 1
            lo = hi
        t = src
        src = dst
        dst = t
        width *= 2
    if src != order:
        for i in range(m):
            order[i] = src[i]


def nearest_bearing(const double[::1] src, const double[::1] dst, double two_pi):
    """common.nearest_bearing (m >= 1 source bearings, n targets, radians; two_pi: 2 pi as
    common.py computes it): for every target the index of the nearest source bearing on the
    circle and the distance to it, the same operations as its numpy statement (wrap, a stable
    sort, a left binary search, ties to the smaller wrapped bearing). Returns (idx (n,) int64,
    dist (n,) float64 rad)."""
    cdef Py_ssize_t m = src.shape[0], n = dst.shape[0], i, lo_, hi_, mid, lo, hi
    cdef double d, dlo, dhi
    if m == 0:
        raise ValueError("no source bearings")
    s_np = np.empty(m, dtype=np.float64)
    ss_np = np.empty(m, dtype=np.float64)
    order_np = np.empty(m, dtype=np.int64)
    tmp_np = np.empty(m, dtype=np.int64)
    idx_np = np.empty(n, dtype=np.int64)
    dist_np = np.empty(n, dtype=np.float64)
    cdef double[::1] s = s_np, ss = ss_np, dist = dist_np
    cdef int64_t[::1] order = order_np, tmp = tmp_np, idx = idx_np
    with nogil:
        for i in range(m):
            s[i] = _wrap(src[i], two_pi)
        _merge_argsort(&s[0], m, &order[0], &tmp[0])
        for i in range(m):
            ss[i] = s[order[i]]
        for i in range(n):
            d = _wrap(dst[i], two_pi)
            lo_ = 0
            hi_ = m
            while lo_ < hi_:
                mid = (lo_ + hi_) >> 1
                if ss[mid] < d:
                    lo_ = mid + 1
                else:
                    hi_ = mid
            lo = lo_ - 1 if lo_ > 0 else m - 1
            hi = lo_ if lo_ < m else 0
            dlo = fabs(_wrap(d - ss[lo], two_pi))
            dhi = fabs(_wrap(d - ss[hi], two_pi))
            if dhi < dlo:
                idx[i] = order[hi]
                dist[i] = dhi
            else:
                idx[i] = order[lo]
                dist[i] = dlo
    return idx_np, dist_np
