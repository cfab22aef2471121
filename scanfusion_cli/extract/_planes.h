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

#define SF_PLANE_LOOPS(T, S)                                                                  \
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
}                                                                                             \
                                                                                              \
/* cnt[pad + floor((z - lo) / step)] += 1 for the heights that count */                      \
SF_CLONES static void sf_zhist_##S(const T *restrict z, ptrdiff_t m, double oz, double top,  \
                                   double lo, double step, ptrdiff_t pad,                     \
                                   int32_t *restrict scratch, int64_t *restrict cnt)          \
{                                                                                             \
    for (ptrdiff_t j = 0; j < m; j++) {                                                       \
        double v = (double)z[j];                                                              \
        int ok = fabs(v - oz) <= top;                                                         \
        double u = floor(((ok ? v : lo) - lo) / step);                                        \
        scratch[j] = ok ? (int32_t)u : -1;                                                    \
    }                                                                                         \
    for (ptrdiff_t j = 0; j < m; j++)                                                         \
        if (scratch[j] >= 0)                                                                  \
            cnt[pad + scratch[j]] += 1;                                                       \
}

SF_PLANE_LOOPS(float, f32)
SF_PLANE_LOOPS(double, f64)

#endif
