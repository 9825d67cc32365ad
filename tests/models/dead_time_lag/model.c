/*
 * Dead time over lag (tests only): G(s) = K exp(-s tau) / (s (T s + 1)) with the dead time
 * several times the lag, on an axis that measures in millimetres (its units are declared,
 * so every message must speak mm) with a drive declared +-10 V. The lag is integrated
 * exactly for piecewise-constant input, as models/linear_servo does: the samples are those
 * of the zero-order-hold discretisation of G(s).
 */
#define MODEL_NAME "dead_time_lag"
#define MODEL_DESCRIPTION "Integrator, first-order lag and a long dead time, in mm (tests)"
#define MODEL_STOP_TIME 2.0

#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(u, REAL, INPUT, CONTINUOUS, "V", 0.0, -10.0, 10.0, "Drive command")                      \
    X(y, REAL, OUTPUT, CONTINUOUS, "mm", 0.0, NAN, NAN, "Measured position")                   \
    X(y_true, REAL, OUTPUT, CONTINUOUS, "mm", 0.0, NAN, NAN, "Position without the sensor")    \
    X(gain, REAL, PARAMETER, FIXED, "mm/(V.s)", 70.0, -1e6, 1e6, "Velocity gain K")            \
    X(lag, REAL, PARAMETER, FIXED, "s", 0.005, 1e-6, 1e3, "Time constant T")                  \
    X(dead_time, REAL, PARAMETER, FIXED, "s", 0.015, 0.0, 1.0,                                \
      "Dead time tau, rounded to whole sample periods")                                       \
    SENSOR_NOISE_PARAMETERS(X, "mm", 1e3)

#include <math.h>

#include "sensor_model.h"
#include "servo_lag.h"

PILEAD_DEFINE_MODEL

typedef struct {
    Sensor sensor;
    double rate;
} State;

Status model_initialize(Instance *inst) {
    V(y_true) = 0.0;
    return sensor_model_new(inst, sizeof(State), 0.0, VR_y) ? ST_OK : ST_FATAL;
}

/* Exact solution of T w' = K u - w, p' = w over h at constant u. */
static double advance(Instance *inst, double u, double h) {
    State *s = inst->model;
    return servo_lag_advance(&V(y_true), &s->rate, V(gain), V(lag), u, h);
}

Status model_do_step(Instance *inst, double t, double h) {
    return sensor_model_step(inst, t, h, V(u), advance, VR_y);
}

void model_free(Instance *inst) { sensor_model_free(inst); }
