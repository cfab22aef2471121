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

/* sf_count of four lines at once (one pass over the points for four hypotheses): the same
 * float32 operations per line, so the same counts */
SF_CLONES static void sf_count4(const float *restrict x, const float *restrict y, int m,
                                const float *restrict nx, const float *restrict ny,
                                const float *restrict e, float thr, int *restrict out)
{
    int c0 = 0, c1 = 0, c2 = 0, c3 = 0;
    const float a0 = nx[0], a1 = nx[1], a2 = nx[2], a3 = nx[3];
    const float b0 = ny[0], b1 = ny[1], b2 = ny[2], b3 = ny[3];
    const float e0 = e[0], e1 = e[1], e2 = e[2], e3 = e[3];
    for (int j = 0; j < m; j++) {
        float xj = x[j], yj = y[j];
        c0 += fabsf(a0 * xj + b0 * yj + e0) <= thr;
        c1 += fabsf(a1 * xj + b1 * yj + e1) <= thr;
        c2 += fabsf(a2 * xj + b2 * yj + e2) <= thr;
        c3 += fabsf(a3 * xj + b3 * yj + e3) <= thr;
    }
    out[0] = c0;
    out[1] = c1;
    out[2] = c2;
    out[3] = c3;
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
