/*
 * Linear type-one servo G(s) = K exp(-s tau) / (s (T s + 1)), the ground truth for
 * the tuner's tests: its loop margins can be computed exactly. In co-simulation the lag is
 * integrated exactly for piecewise-constant input, so the FMU's samples are those of the
 * zero-order-hold discretisation of G(s); in Model Exchange the importer integrates
 * p' = w, T w' = K u - w, and each sensor sample is a time event. See README.md beside
 * this file.
 */
#define MODEL_NAME "linear_servo"
#define MODEL_DESCRIPTION "Linear type-one servo K exp(-s tau) / (s (T s + 1)) with sensor noise"
#define MODEL_STOP_TIME 2.0

/* X(name, type, causality, variability, unit, start, min, max, description) */
#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(command, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Input")                           \
    X(load, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN,                                      \
      "Input-referred disturbance, added to the command")                                     \
    X(position, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Measured output")             \
    X(position_true, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Output without the sensor") \
    X(rate, REAL, OUTPUT, CONTINUOUS, "m/s", 0.0, NAN, NAN, "Velocity")                       \
    X(gain, REAL, PARAMETER, FIXED, "m/(V.s)", 0.07, -1e3, 1e3, "Velocity gain K")             \
    X(lag, REAL, PARAMETER, FIXED, "s", 0.016, 1e-6, 1e3, "Time constant T")                  \
    X(dead_time, REAL, PARAMETER, FIXED, "s", 0.012, 0.0, 1.0,                                \
      "Dead time tau, rounded to whole sample periods")                                       \
    SENSOR_NOISE_PARAMETERS(X, "m", 1.0)                                                    \
    X(p0, REAL, PARAMETER, FIXED, "m", 0.0, -1e3, 1e3, "Initial position")                    \
    X(der_position_true, REAL, LOCAL, CONTINUOUS, "m/s", 0.0, NAN, NAN,                       \
      "Derivative of position_true (Model Exchange)")                                         \
    X(der_rate, REAL, LOCAL, CONTINUOUS, "m/s2", 0.0, NAN, NAN,                               \
      "Derivative of rate (Model Exchange)")

/* Model Exchange: the continuous states and their derivatives; no event indicators, the
 * sensor's sampling is a time event. */
#define MODEL_STATES(S) S(position_true, der_position_true) S(rate, der_rate)
#define MODEL_EVENT_INDICATORS(E)


#include "sensor_model.h"
#include "servo_lag.h"

PILEAD_DEFINE_MODEL

/* The continuous state, position p and velocity w, is V(position_true) and V(rate). */
typedef struct {
    Sensor sensor;
} State;

Status model_initialize(Instance *inst) {
    V(position_true) = V(p0);
    V(rate) = 0.0;
    return sensor_model_new(inst, sizeof(State), V(position_true), VR_position) ? ST_OK : ST_FATAL;
}

/* Exact solution of T w' = K u - w, p' = w over h at constant u. */
static double advance(Instance *inst, double u, double h) {
    return servo_lag_advance(&V(position_true), &V(rate), V(gain), V(lag), u, h);
}

Status model_do_step(Instance *inst, double t, double h) {
    return sensor_model_step(inst, t, h, V(command) + V(load), advance, VR_position);
}

Status model_evaluate(Instance *inst) {
    double u = V(command) + V(load);
    V(der_position_true) = V(rate);
    V(der_rate) = (V(gain) * u - V(rate)) / V(lag);
    return ST_OK;
}

/* The only events are the sensor's samples, at k * sample_period. */
Status model_event(Instance *inst, Event *event) {
    State *s = inst->model;
    sensor_update(&s->sensor, inst->time, V(position_true));
    V(position) = s->sensor.output;
    event->next_time = (double)s->sensor.k * s->sensor.period;
    return ST_OK;
}

void model_free(Instance *inst) { sensor_model_free(inst); }
