/* The pass over a cloud's points of _binning.scan_pass, as plain C loops (see _binning.pyx
 * for the contract). Three loops: keep (branch-free compaction of the valid points), the
 * vectorised arctangent of _fastatan.h, then bins and picks per kept point.
 */
#ifndef SCANFUSION_SCANPASS_H
#define SCANFUSION_SCANPASS_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "_fastatan.h"  /* and SF_CLONES */

/* Keep the points whose float64 r2 = x^2 + y^2 satisfies r2 > 0, r2 >= lo2 and r2 <= hi2 and
 * whose z is finite (NaN fails every test). xyz rows are s0 bytes apart, coordinates s1 bytes
 * apart (any alignment). Writes the kept points' input index and x, y, z; returns their count;
 * n_inf: the points with an infinite coordinate (NaN is a cloud's no-return, not counted).
 */
static ptrdiff_t sf_keep(const char *base, ptrdiff_t s0, ptrdiff_t s1, ptrdiff_t m,
                         double lo2, double hi2, int64_t *restrict idx, float *restrict x,
                         float *restrict y, float *restrict z, ptrdiff_t *restrict n_inf)
{
    ptrdiff_t k = 0, inf = 0;
    for (ptrdiff_t i = 0; i < m; i++) {
        const char *row = base + i * s0;
        float fx, fy, fz;
        __builtin_memcpy(&fx, row, sizeof fx);
        __builtin_memcpy(&fy, row + s1, sizeof fy);
        __builtin_memcpy(&fz, row + 2 * s1, sizeof fz);
        double r2 = (double)fx * fx + (double)fy * fy;
        int ok = (r2 > 0.0) & (r2 >= lo2) & (r2 <= hi2) & (fabsf(fz) <= 3.4028235e38f);
        /* an infinite coordinate (beyond float32 in the message): invalid, counted */
        inf += (fabsf(fx) > 3.4028235e38f) | (fabsf(fy) > 3.4028235e38f)
               | (fabsf(fz) > 3.4028235e38f);
        idx[k] = i;  /* written always, kept only when ok (branch-free compaction) */
        x[k] = fx;
        y[k] = fy;
        z[k] = fz;
        k += ok;
    }
    *n_inf = inf;
    return k;
}

/* The largest of m ring values (uint16 at byte stride s), -1 for none */
SF_CLONES static int32_t sf_ring_max(const char *ring, ptrdiff_t s, ptrdiff_t m)
{
    int32_t mx = -1;
    if (s == (ptrdiff_t)sizeof(uint16_t)) {  /* contiguous: vectorised */
        const uint16_t *r = (const uint16_t *)(const void *)ring;
        uint16_t v = 0;
        for (ptrdiff_t i = 0; i < m; i++)
            v = r[i] > v ? r[i] : v;
        return m ? (int32_t)v : -1;
    }
    for (ptrdiff_t i = 0; i < m; i++) {
        uint16_t v;
        __builtin_memcpy(&v, ring + i * s, sizeof v);
        mx = v > mx ? v : mx;
    }
    return mx;
}

typedef struct {
    int n;            /* bins */
    double scale, shift, margin;  /* fast bin rule: u = atan2 * scale + shift; margin: the bound */
    double cut2, obst2;           /* squared ranges of the cut and SLAM, of the obstacles */
    double room_lo, room_hi, obj_lo, obj_hi;
    int window;       /* 0: the full circle, bins centred on -pi + i 2pi/n, wrapping at +-pi;
                         1: pointcloud_to_laserscan's window [a_lo, a_hi], bin i holding
                         [a_lo + i inc, a_lo + (i + 1) inc) */
    double a_lo, a_hi, inc, u_hi; /* the window (rad), its increment, (a_hi - a_lo) * scale */
} sf_rules;

/* The azimuth bin of (x, y) by the double-precision rule with the library's atan2. Full circle:
 * floor(atan2(y, x) * n / 2pi + n / 2 + 1/2), n taken back to 0; NaN coordinates and (0, 0)
 * give a bin in [0, n) (any). Window: -1 outside [a_lo, a_hi] (and for NaN), else
 * floor((atan2(y, x) - a_lo) / inc), a_hi itself in the last bin (as pointcloud_to_laserscan
 * computes it, without its index past the end, its issue #14). */
static inline int sf_bin_exact(const sf_rules *R, float x, float y)
{
    if (R->window) {
        double a = atan2((double)y, (double)x);
        if (!(a >= R->a_lo && a <= R->a_hi))
            return -1;
        int b = (int)((a - R->a_lo) / R->inc);
        return b >= R->n ? R->n - 1 : b;
    }
    double u = atan2((double)y, (double)x) * R->scale + R->shift;  /* >= 0.5 */
    if (!(u > 0.0 && u < R->n + 1.0))
        u = 0.0;  /* NaN or infinite coordinates: any bin */
    int b = (int)u;
    return b - ((b >= R->n) ? R->n : 0);
}

/* The bin by a, the polynomial arctangent of (x, y), where a lies farther than the bound
 * (margin, in bins) from a bin edge and from the window's ends; else by sf_bin_exact. */
static inline int sf_bin(const sf_rules *R, float a, float x, float y)
{
    double u = a * R->scale + R->shift;  /* full circle: in [0.5 - 1e-3, n + 0.5 + 1e-3] */
    int b = (int)u;  /* u > 0 where it is used: truncation is floor */
    double f = u - (double)b;
    if (!(f >= R->margin && f <= 1.0 - R->margin && u >= R->margin
          && u <= R->u_hi - R->margin))  /* near an edge or an end, or NaN */
        return sf_bin_exact(R, x, y);
    return b - ((b >= R->n) ? R->n : 0);
}

/* bins[j] = sf_bin of the k points (x, y) with polynomial arctangents a */
static void sf_bins(const sf_rules *R, ptrdiff_t k, const float *restrict x,
                    const float *restrict y, const float *restrict a, int32_t *restrict bins)
{
    for (ptrdiff_t j = 0; j < k; j++)
        bins[j] = sf_bin(R, a[j], x[j], y[j]);
}

/* Per kept point j (k of them: x, y, z and their polynomial azimuths a), without jumps so that
 * gcc vectorises it: the bin by the fast azimuth, the range r (float32 of the float64 sqrt),
 * t = z / r, and flags: bit 0 r2 <= cut2, bit 1 r2 <= obst2, bit 2 z within the room heights,
 * bit 3 within the object heights, bit 4 (near) the fast azimuth lies within the bound of a
 * bin edge (or is NaN: sf_bins_picks decides those with the library's atan2). */
SF_CLONES static void sf_prep(const sf_rules *R, ptrdiff_t k, const float *restrict x,
                              const float *restrict y, const float *restrict z,
                              const float *restrict a, int32_t *restrict bins,
                              float *restrict r_out,
                              double *restrict t_out, unsigned char *restrict flags_out)
{
    const int n = R->n;
    const double scale = R->scale, shift = R->shift, lo = R->margin, hi = 1.0 - R->margin;
    const double u_top = R->u_hi - R->margin;
    for (ptrdiff_t j = 0; j < k; j++) {
        double u = a[j] * scale + shift;
        int b = (int)u;
        double f = u - (double)b;
        int near = !((f >= lo) & (f <= hi) & (u >= lo) & (u <= u_top));
        bins[j] = b - ((b >= n) ? n : 0);
        double r2 = (double)x[j] * x[j] + (double)y[j] * y[j];
        double rd = sqrt(r2);
        r_out[j] = (float)rd;
        t_out[j] = z[j] / rd;
        float zf = z[j];
        flags_out[j] = (unsigned char)((r2 <= R->cut2) | ((r2 <= R->obst2) << 1)
                                       | (((zf >= R->room_lo) & (zf <= R->room_hi)) << 2)
                                       | (((zf >= R->obj_lo) & (zf <= R->obj_hi)) << 3)
                                       | (near << 4));
    }
}

/* A bin's SLAM and obstacle picks so far merged with those of a run of later points (acc):
 * the run's pick wins ties (it is later). A run without a pick (-inf / +inf, -1) changes
 * nothing: a bin's own range is -inf / +inf only while it has no pick. */
static inline void sf_flush(int b, float sr, int64_t si, float or_, int64_t oi,
                            int64_t *restrict slam_i, float *restrict slam_r,
                            int64_t *restrict obst_i, float *restrict obst_r)
{
    if (sr >= slam_r[b]) {
        slam_r[b] = sr;
        slam_i[b] = si;
    }
    if (or_ <= obst_r[b]) {
        obst_r[b] = or_;
        obst_i[b] = oi;
    }
}

/* After sf_prep, per kept point j: the bin of the points near an edge by the library's atan2,
 * the ring (from the input, -1 without), then the SLAM scan's furthest and the obstacle scan's
 * nearest point per bin (the later point on equal ranges); per ring value the cut_ok points,
 * their sum of t and their list (ring_head: the latest, ring_next[j]: the one before j, -1 at
 * the end). Flags: 0 for the points outside the window (in no scan), else as sf_prep's.
 * The picks are kept in registers over a run of consecutive points in one bin (an organised
 * cloud has a column of points per azimuth) and merged into the bin's when the bin changes
 * (sf_flush): the same picks as point by point, without a chain of stores and loads of one
 * bin's entry from point to point. */
static void sf_bins_picks(const sf_rules *R, ptrdiff_t k, const int64_t *restrict idx,
                          const float *restrict x, const float *restrict y,
                          const char *ring, ptrdiff_t ring_stride,
                          int32_t *restrict bins, const float *restrict r_in,
                          const double *restrict t_in, unsigned char *restrict flags,
                          int32_t *restrict ring_out,
                          int64_t *restrict slam_i, float *restrict slam_r,
                          int64_t *restrict obst_i, float *restrict obst_r,
                          int64_t *restrict ring_count, double *restrict ring_tsum,
                          int32_t *restrict ring_head, int32_t *restrict ring_next)
{
    int cb = -1;  /* the run's bin */
    float sr = -INFINITY, or_ = INFINITY;
    int64_t si = -1, oi = -1;
    for (ptrdiff_t j = 0; j < k; j++) {
        int b = bins[j];
        unsigned char fl = flags[j];
        if (fl & 16) {  /* near an edge */
            b = sf_bin_exact(R, x[j], y[j]);
            bins[j] = b;
            if (b < 0) {  /* outside the window: in no scan */
                flags[j] = 0;
                ring_out[j] = -1;
                bins[j] = 0;
                continue;
            }
        }
        if (b != cb) {
            if (cb >= 0)
                sf_flush(cb, sr, si, or_, oi, slam_i, slam_r, obst_i, obst_r);
            cb = b;
            sr = -INFINITY;
            or_ = INFINITY;
            si = oi = -1;
        }
        float r = r_in[j];
        int64_t i = idx[j];
        int rg = -1;
        if (ring) {
            uint16_t v;
            __builtin_memcpy(&v, ring + i * ring_stride, sizeof v);
            rg = v;
        }
        ring_out[j] = rg;
        int c = ((fl & 5) == 5) & (r >= sr);
        sr = c ? r : sr;
        si = c ? i : si;
        c = ((fl & 10) == 10) & (r <= or_);
        or_ = c ? r : or_;
        oi = c ? i : oi;
        if (ring && (fl & 1)) {
            ring_count[rg] += 1;
            ring_tsum[rg] += t_in[j];
            ring_next[j] = ring_head[rg];  /* a list per ring, latest point first */
            ring_head[rg] = (int32_t)j;
        }
    }
    if (cb >= 0)
        sf_flush(cb, sr, si, or_, oi, slam_i, slam_r, obst_i, obst_r);
}

#endif
