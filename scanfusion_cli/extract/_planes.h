/* The loops of the floor/ceiling plane search (_binning.plane_peaks, plane_candidate; the rule
 * is scans.plane_heights'), for float32 and float64 heights. A height counts when
 * |z - oz| <= top (which leaves out NaN and +-inf: top is finite).
 */
#ifndef SCANFUSION_PLANES_H
#define SCANFUSION_PLANES_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "_fastatan.h"  /* SF_CLONES */

#define SF_ZRANGE(T, S)                                                                       \
/* the heights that count, their least and greatest (as double) */                           \
SF_CLONES static ptrdiff_t sf_zrange_##S(const T *restrict z, ptrdiff_t m, double oz,        \
                                         double top, double *zmin, double *zmax)             \
{                                                                                             \
    ptrdiff_t used = 0;                                                                       \
    double lo = INFINITY, hi = -INFINITY;                                                     \
    for (ptrdiff_t j = 0; j < m; j++) {                                                       \
        double v = (double)z[j];                                                              \
        int ok = fabs(v - oz) <= top;                                                         \
        used += ok;                                                                           \
        double a = ok ? v : INFINITY, b = ok ? v : -INFINITY;                                 \
        lo = a < lo ? a : lo;                                                                 \
        hi = b > hi ? b : hi;                                                                 \
    }                                                                                         \
    *zmin = lo;                                                                               \
    *zmax = hi;                                                                               \
    return used;                                                                              \
}

#define SF_ZHIST(T, S)                                                                        \
/* cnt[pad + floor((z - lo) / step)] += 1 for the heights that count; sub (4 L zeroed int64,  \
 * L = the bins of cnt): four histograms, point j into the (j % 4)-th, summed at the end (a  \
 * floor's points come one after another into one bin: no chain of increments of one entry) */ \
SF_CLONES static void sf_zhist_##S(const T *restrict z, ptrdiff_t m, double oz, double top,  \
                                   double lo, double step, ptrdiff_t pad,                     \
                                   int32_t *restrict scratch, int64_t *restrict sub,          \
                                   ptrdiff_t L, int64_t *restrict cnt)                        \
{                                                                                             \
    for (ptrdiff_t j = 0; j < m; j++) {                                                       \
        double v = (double)z[j];                                                              \
        int ok = fabs(v - oz) <= top;                                                         \
        double u = floor(((ok ? v : lo) - lo) / step);                                        \
        scratch[j] = ok ? (int32_t)u + (int32_t)pad : -1;                                     \
    }                                                                                         \
    ptrdiff_t j = 0;                                                                          \
    for (; j + 4 <= m; j += 4)                                                                \
        for (int q = 0; q < 4; q++)                                                           \
            if (scratch[j + q] >= 0)                                                          \
                sub[q * L + scratch[j + q]] += 1;                                             \
    for (; j < m; j++)                                                                        \
        if (scratch[j] >= 0)                                                                  \
            sub[scratch[j]] += 1;                                                             \
    for (ptrdiff_t i = 0; i < L; i++)                                                         \
        cnt[i] += sub[i] + sub[L + i] + sub[2 * L + i] + sub[3 * L + i];                      \
}

SF_ZRANGE(double, f64)
SF_ZHIST(double, f64)
SF_ZHIST(float, f32)

/* sf_zrange_f64's float32 twin, vectorised: the least and greatest as integer keys that order
 * as the floats do (a floating-point min/max reduction is not vectorised without -ffast-math);
 * -0.0 and +0.0 may come out either way round, which no caller distinguishes */
typedef int32_t sf_alias_i32 __attribute__((may_alias));

SF_CLONES static ptrdiff_t sf_zrange_f32(const float *restrict z, ptrdiff_t m, double oz,
                                         double top, double *zmin, double *zmax)
{
    ptrdiff_t used = 0;
    int32_t lo = INT32_MAX, hi = INT32_MIN;
    const sf_alias_i32 *zb = (const sf_alias_i32 *)(const void *)z;  /* the floats' bits */
    for (ptrdiff_t j0 = 0; j0 < m; j0 += (ptrdiff_t)1 << 30) {  /* an int32 count per block */
        ptrdiff_t j1 = m - j0 < ((ptrdiff_t)1 << 30) ? m : j0 + ((ptrdiff_t)1 << 30);
        int32_t n = 0;
        for (ptrdiff_t j = j0; j < j1; j++) {
            int32_t ok = -(int32_t)(fabs((double)z[j] - oz) <= top);
            int32_t key = zb[j] ^ ((zb[j] >> 31) & 0x7fffffff);
            n -= ok;
            int32_t a = (key & ok) | (INT32_MAX & ~ok), b = (key & ok) | (INT32_MIN & ~ok);
            lo = a < lo ? a : lo;
            hi = b > hi ? b : hi;
        }
        used += n;
    }
    if (used) {
        int32_t k[2] = {lo ^ ((lo >> 31) & 0x7fffffff), hi ^ ((hi >> 31) & 0x7fffffff)};
        float f[2];
        __builtin_memcpy(f, k, sizeof f);
        *zmin = f[0];
        *zmax = f[1];
    } else {
        *zmin = INFINITY;
        *zmax = -INFINITY;
    }
    return used;
}

#endif
