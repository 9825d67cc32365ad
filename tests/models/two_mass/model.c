/*
 * A stiff servo seen from the motor side of a two-mass drive (tests only):
 *
 *   G(s) = K N(s) / (s (T s + 1) D(s)) exp(-s tau),
 *   N(s) = s^2 / w_anti^2 + 2 zeta_anti s / w_anti + 1   (the antiresonance),
 *   D(s) = s^2 / w_res^2 + 2 zeta_res s / w_res + 1      (the resonance),
 *
 * with w_anti < w_res, as a motor encoder sees a load on a shaft. The drive is declared
 * +-10 V. Integrated by RK4 on sub-steps of at most a fiftieth of the resonance's period
 * and of the sensor period, so that its samples are those of the zero-order-hold
 * discretisation of G(s) to well under a millionth (tests/groundtruth.py computes the
 * exact sampled loop from the same parameters).
 */
#define MODEL_NAME "two_mass"
#define MODEL_DESCRIPTION "Motor-side two-mass servo with an antiresonance/resonance pair (tests)"
#define MODEL_STOP_TIME 2.0

#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(u, REAL, INPUT, CONTINUOUS, "V", 0.0, -10.0, 10.0, "Drive command")                      \
    X(y, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Measured motor-side position")         \
    X(y_true, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Position without the sensor")     \
    X(gain, REAL, PARAMETER, FIXED, "m/(V.s)", 0.15, -1e3, 1e3, "Velocity gain K")             \
    X(lag, REAL, PARAMETER, FIXED, "s", 0.01, 1e-6, 1e3, "Time constant T")                   \
    X(dead_time, REAL, PARAMETER, FIXED, "s", 0.0005, 0.0, 1.0,                               \
      "Dead time tau, rounded to whole sample periods")                                       \
    X(w_anti, REAL, PARAMETER, FIXED, "rad/s", 300.0, 1e-3, 1e6, "Antiresonance frequency")   \
    X(zeta_anti, REAL, PARAMETER, FIXED, "1", 0.03, 0.0, 10.0, "Antiresonance damping")       \
    X(w_res, REAL, PARAMETER, FIXED, "rad/s", 450.0, 1e-3, 1e6, "Resonance frequency")        \
    X(zeta_res, REAL, PARAMETER, FIXED, "1", 0.03, 1e-4, 10.0, "Resonance damping")          \
    SENSOR_NOISE_PARAMETERS(X, "m", 1.0)

#include <math.h>

#include "sensor_model.h"

PILEAD_DEFINE_MODEL

/* The state: q and q' of the resonance filter D(s) q = u, velocity w and position p. */
typedef struct {
    Sensor sensor;
    double x[4];
} State;

static void derivatives(const Instance *inst, const double *x, double u, double *dx) {
    double wz = V(w_anti), wp = V(w_res);
    double qdd = wp * wp * (u - x[0] - 2.0 * V(zeta_res) * x[1] / wp);
    double u2 = qdd / (wz * wz) + 2.0 * V(zeta_anti) * x[1] / wz + x[0]; /* N(s) q */
    dx[0] = x[1];
    dx[1] = qdd;
    dx[2] = (V(gain) * u2 - x[2]) / V(lag);
    dx[3] = x[2];
}

static double advance(Instance *inst, double u, double h) {
    State *s = inst->model;
    double limit = fmin(s->sensor.period, 2.0 * M_PI / V(w_res)) / 50.0;
    int n = (int)ceil(h / limit - 1e-9);
    if (n < 1) n = 1;
    double dt = h / n, k1[4], k2[4], k3[4], k4[4], t[4];
    for (int i = 0; i < n; i++) {
        double *x = s->x;
        derivatives(inst, x, u, k1);
        for (int j = 0; j < 4; j++) t[j] = x[j] + 0.5 * dt * k1[j];
        derivatives(inst, t, u, k2);
        for (int j = 0; j < 4; j++) t[j] = x[j] + 0.5 * dt * k2[j];
        derivatives(inst, t, u, k3);
        for (int j = 0; j < 4; j++) t[j] = x[j] + dt * k3[j];
        derivatives(inst, t, u, k4);
        for (int j = 0; j < 4; j++) x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    V(y_true) = s->x[3];
    return V(y_true);
}

Status model_initialize(Instance *inst) {
    V(y_true) = 0.0;
    return sensor_model_new(inst, sizeof(State), 0.0, VR_y) ? ST_OK : ST_FATAL;
}

Status model_do_step(Instance *inst, double t, double h) {
    return sensor_model_step(inst, t, h, V(u), advance, VR_y);
}

void model_free(Instance *inst) { sensor_model_free(inst); }
