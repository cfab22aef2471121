/* A vectorisable polynomial arctangent for the azimuth bins (see _binning.pyx).
 *
 * atan2(y, x) in float32 for n points (x, y not both 0), with an error below 1e-6 rad
 * (measured 7.4e-7; _binning.ATAN_ERR is the bound the bins rely on). The selects have
 * no side effects, so that gcc vectorises the loop when
 * built with -fno-trapping-math.
 */
#ifndef SCANFUSION_FASTATAN_H
#define SCANFUSION_FASTATAN_H

#include <math.h>
#include <stddef.h>

/* atan(z) ~ z * P(z^2) on [0, 1]: least squares on Chebyshev nodes, max error 4.95e-7 */
#define SF_A0 0.9999993278352407f
#define SF_A1 -0.33326374521881685f
#define SF_A2 0.1987987215570932f
#define SF_A3 -0.13480405607542784f
#define SF_A4 0.0837415565450569f
#define SF_A5 -0.03689862924625609f
#define SF_A6 0.007825482945512283f

#ifndef SF_CLONES
#if defined(__x86_64__) && defined(__linux__) && defined(__GNUC__) && !defined(__clang__)
#define SF_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SF_CLONES
#endif
#endif

SF_CLONES static void sf_atan2f_approx(const float *restrict y, const float *restrict x,
                             float *restrict out, ptrdiff_t n)
{
    for (ptrdiff_t i = 0; i < n; i++) {
        float ax = fabsf(x[i]), ay = fabsf(y[i]);
        float hi = ay > ax ? ay : ax;
        float lo = ay > ax ? ax : ay;
        float z = lo / hi;
        float w = z * z;
        float a = z * (SF_A0 + w * (SF_A1 + w * (SF_A2 + w * (SF_A3 + w * (SF_A4
                  + w * (SF_A5 + w * SF_A6))))));
        a = ay > ax ? (float)M_PI_2 - a : a;
        a = x[i] < 0.0f ? (float)M_PI - a : a;
        out[i] = copysignf(a, y[i]);
    }
}

#endif
