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
static double sf_max(const double *a, ptrdiff_t n)
{
    double m = a[0];
    for (ptrdiff_t i = 1; i < n; i++)
        m = a[i] > m ? a[i] : m;
    return m;
}

#endif
