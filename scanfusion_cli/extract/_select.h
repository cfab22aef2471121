/* Order statistics without sorting: sf_select(a, n, k) moves the k-th smallest of the n
 * doubles a (no NaN) to a[k], the smaller ones before it and the larger after it (Hoare's
 * selection, median-of-three pivots; O(n) on average); sf_max the largest. */
#ifndef SCANFUSION_SELECT_H
#define SCANFUSION_SELECT_H

#include <stddef.h>

static inline void sf_swap(double *a, ptrdiff_t i, ptrdiff_t j)
{
    double t = a[i];
    a[i] = a[j];
    a[j] = t;
}

static double sf_select(double *a, ptrdiff_t n, ptrdiff_t k)
{
    ptrdiff_t lo = 0, hi = n - 1;
    while (hi > lo) {
        ptrdiff_t mid = lo + (hi - lo) / 2;
        /* median of three to a[mid], a[lo] <= a[mid] <= a[hi] */
        if (a[mid] < a[lo]) sf_swap(a, mid, lo);
        if (a[hi] < a[lo]) sf_swap(a, hi, lo);
        if (a[hi] < a[mid]) sf_swap(a, hi, mid);
        double pivot = a[mid];
        ptrdiff_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) i++;
            while (a[j] > pivot) j--;
            if (i <= j) {
                sf_swap(a, i, j);
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            break;  /* j < k < i: a[k] equals the pivot */
    }
    return a[k];
}

/* The largest of the n >= 1 doubles a (no NaN): after sf_select(a, n, k), sf_max(a, k) is the
 * (k-1)-th smallest (the elements before a[k] are the k smallest), in one pass. */
static inline double sf_max(const double *a, ptrdiff_t n)
{
    double m = a[0];
    for (ptrdiff_t i = 1; i < n; i++)
        m = a[i] > m ? a[i] : m;
    return m;
}

/* The values of the nr ranks (each in [0, n)) of the n doubles a, all within [lo, hi] (no
 * NaN), into out, exactly, without selection's unpredictable branches over all of them: a
 * histogram of SF_RANK_BINS equal bins over [lo, hi] (the bin of a value never decreases with
 * it, so a rank's value lies in the bin where the cumulative count passes the rank), then per
 * rank the values of its bin gathered into tmp (capacity n) and selected among. */
#define SF_RANK_BINS 256
static inline void sf_select_ranks(const double *a, ptrdiff_t n, double lo, double hi,
                            const ptrdiff_t *ranks, int nr, double *out, double *tmp)
{
    ptrdiff_t cnt[SF_RANK_BINS], before[SF_RANK_BINS];
    double scale = hi > lo ? SF_RANK_BINS / (hi - lo) : 0.0;
    for (int b = 0; b < SF_RANK_BINS; b++)
        cnt[b] = 0;
    for (ptrdiff_t j = 0; j < n; j++) {
        ptrdiff_t b = (ptrdiff_t)((a[j] - lo) * scale);
        b = b < 0 ? 0 : b;
        cnt[b < SF_RANK_BINS - 1 ? b : SF_RANK_BINS - 1] += 1;
    }
    ptrdiff_t c = 0;
    for (int b = 0; b < SF_RANK_BINS; b++) {
        before[b] = c;
        c += cnt[b];
    }
    int have = -1;  /* the bin gathered in tmp */
    ptrdiff_t t = 0;
    for (int q = 0; q < nr; q++) {
        int b = 0;
        while (b < SF_RANK_BINS - 1 && before[b + 1] <= ranks[q])
            b++;
        if (b != have) {
            t = 0;
            for (ptrdiff_t j = 0; j < n; j++) {  /* branch-free: written always, kept if in b */
                ptrdiff_t bj = (ptrdiff_t)((a[j] - lo) * scale);
                bj = bj < 0 ? 0 : (bj < SF_RANK_BINS - 1 ? bj : SF_RANK_BINS - 1);
                tmp[t] = a[j];
                t += bj == b;
            }
            have = b;
        }
        out[q] = sf_select(tmp, t, ranks[q] - before[b]);
    }
}

#endif
