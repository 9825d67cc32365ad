/*
 * The type-one core K / (s (T s + 1)) of the linear models: position p and velocity w with
 * T w' = K u - w, p' = w, advanced over h at a held input u by the exact solution, so that
 * the samples are those of the zero-order-hold discretisation.
 */
#ifndef PILEAD_SERVO_LAG_H
#define PILEAD_SERVO_LAG_H

#include <math.h>

/* p and w after h at constant u; the new p. */
static inline double servo_lag_advance(double *p, double *w, double K, double T, double u,
                                       double h) {
    double w_inf = K * u;
    double e = exp(-h / T);
    *p += w_inf * h + (*w - w_inf) * T * (1.0 - e);
    *w = w_inf + (*w - w_inf) * e;
    return *p;
}

#endif
