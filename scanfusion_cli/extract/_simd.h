/* Vectorisable float32 loops of the RANSAC kernel (see _ransac.pyx).
 *
 * They give a *bound*: a point counts when |nx x + ny y + e| <= thr in float32, with thr
 * already widened by the kernel for float32's rounding, so every point within the true
 * threshold (in float64) is counted, and the kernel decides in float64 which are inliers.
 * On x86-64 Linux each loop is compiled twice, for AVX2 and for the baseline, and the CPU's
 * is chosen when the module loads (gcc's target_clones); elsewhere once.
 */
#ifndef SCANFUSION_SIMD_H
#define SCANFUSION_SIMD_H

#include <math.h>
#include <stddef.h>

#ifndef SF_CLONES
#if defined(__x86_64__) && defined(__linux__) && defined(__GNUC__) && !defined(__clang__)
#define SF_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SF_CLONES
#endif
#endif

/* the points within thr of the line */
SF_CLONES static int sf_count(const float *restrict x, const float *restrict y, int m,
                              float nx, float ny, float e, float thr)
{
    int c = 0;
    for (int j = 0; j < m; j++)
        c += fabsf(nx * x[j] + ny * y[j] + e) <= thr;
    return c;
}

/* out[j] = 1 for the points within thr of the line, else 0 */
SF_CLONES static void sf_mask(const float *restrict x, const float *restrict y, int m,
                              float nx, float ny, float e, float thr,
                              unsigned char *restrict out)
{
    for (int j = 0; j < m; j++)
        out[j] = fabsf(nx * x[j] + ny * y[j] + e) <= thr;
}

#endif
