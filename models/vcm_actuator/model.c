/*
 * Voice-coil actuator on a vertical axis (Ruderman 2026, Section 4): voltage u in,
 * remotely measured relative displacement x_meas out. Equations and the origin of
 * every default are in README.md beside this file.
 */
#define MODEL_NAME "vcm_actuator"
#define MODEL_DESCRIPTION                                                                    \
    "Voice-coil actuator, vertical axis: coil R-L with back-EMF, position-dependent motor "  \
    "constant with force ripple, Stribeck friction with stick-slip, gravity, end stops, "    \
    "amplifier saturation, delayed, noisy, quantised position sensor"
#define MODEL_STOP_TIME 2.0

/* X(name, type, causality, variability, unit, start, min, max, description) */
#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(u, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Commanded coil voltage")                \
    X(F_d, REAL, INPUT, CONTINUOUS, "N", 0.0, NAN, NAN,                                       \
      "External disturbance force on the moving part, positive upwards")                       \
    X(x_meas, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN,                                   \
      "Measured position: delayed, noisy, quantised")                                          \
    X(x, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "True position")                       \
    X(v, REAL, OUTPUT, CONTINUOUS, "m/s", 0.0, NAN, NAN, "True velocity")                     \
    X(i, REAL, OUTPUT, CONTINUOUS, "A", 0.0, NAN, NAN, "Coil current")                        \
    X(u_applied, REAL, OUTPUT, CONTINUOUS, "V", 0.0, NAN, NAN,                                \
      "Voltage the amplifier applies, after saturation")                                       \
    X(contact, BOOLEAN, OUTPUT, DISCRETE, "", 0.0, NAN, NAN, "Touching an end stop")          \
    X(u_ff, REAL, CALCULATED, FIXED, "V", 0.0, NAN, NAN,                                      \
      "Gravity feed-forward voltage, R m g / k(x0)")                                          \
    X(m, REAL, PARAMETER, FIXED, "kg", 0.49, 1e-6, NAN, "Moving mass")                          \
    X(g, REAL, PARAMETER, FIXED, "m/s2", 9.81, NAN, NAN,                                      \
      "Gravity acceleration along the axis (pulls towards negative x)")                        \
    X(R, REAL, PARAMETER, FIXED, "Ohm", 6.5, 1e-6, NAN, "Coil resistance")                    \
    X(L, REAL, PARAMETER, FIXED, "H", 1.5e-3, 0.0, NAN, "Coil inductance")                    \
    X(k_m, REAL, PARAMETER, FIXED, "N/A", 15.2, 1e-6, NAN,                                    \
      "Motor constant at the lower stroke end (equals the back-EMF constant in V.s/m)")                 \
    X(gain_end, REAL, PARAMETER, FIXED, "1", 0.8, 0.0, 1.0,                                   \
      "Motor constant at the upper stroke end relative to the lower end")                             \
    X(ripple, REAL, PARAMETER, FIXED, "1", 0.03, 0.0, 1.0,                                    \
      "Relative amplitude of the coil force ripple")                                           \
    X(ripple_pitch, REAL, PARAMETER, FIXED, "m", 0.005, 1e-9, NAN,                            \
      "Spatial period of the coil force ripple")                                               \
    X(b, REAL, PARAMETER, FIXED, "N.s/m", 0.5, 0.0, NAN, "Viscous friction coefficient")     \
    X(F_c, REAL, PARAMETER, FIXED, "N", 0.05, 0.0, NAN, "Coulomb friction force")            \
    X(F_s, REAL, PARAMETER, FIXED, "N", 0.08, 0.0, NAN,                                       \
      "Static (breakaway) friction force, at least F_c")                                      \
    X(v_s, REAL, PARAMETER, FIXED, "m/s", 1e-3, 1e-12, NAN, "Stribeck velocity")              \
    X(stroke_min, REAL, PARAMETER, FIXED, "m", 0.0, NAN, NAN, "Lower end of the working stroke") \
    X(stroke_max, REAL, PARAMETER, FIXED, "m", 0.02, NAN, NAN,                                \
      "Upper end of the working stroke")                                                       \
    X(stop_min, REAL, PARAMETER, FIXED, "m", -0.0015, NAN, NAN, "Lower hard end stop")        \
    X(stop_max, REAL, PARAMETER, FIXED, "m", 0.0215, NAN, NAN, "Upper hard end stop")         \
    X(u_min, REAL, PARAMETER, FIXED, "V", 0.0, NAN, NAN, "Lowest voltage the amplifier gives") \
    X(u_max, REAL, PARAMETER, FIXED, "V", 10.0, NAN, NAN,                                     \
      "Highest voltage the amplifier gives")                                                   \
    X(x0, REAL, PARAMETER, FIXED, "m", 0.0, NAN, NAN, "Rest position at the start")          \
    X(noise, REAL, PARAMETER, FIXED, "m", 1e-5, 0.0, NAN,                                     \
      "Amplitude of the uniform, zero-mean sensor noise")                                     \
    X(noise_seed, REAL, PARAMETER, FIXED, "1", 1.0, 0.0, NAN,                                 \
      "Seed of the sensor noise (an integer value)")                                          \
    X(quantum, REAL, PARAMETER, FIXED, "m", 1e-6, 0.0, NAN, "Sensor resolution (0: none)")   \
    X(delay, REAL, PARAMETER, FIXED, "s", 0.0125, 0.0, NAN,                                    \
      "Sensor filtering plus transport delay, lumped as dead time")                           \
    X(sample_period, REAL, PARAMETER, FIXED, "s", 1e-4, 1e-9, NAN, "Sensor sample period")   \
    X(substep, REAL, PARAMETER, FIXED, "s", 1e-5, 1e-9, NAN,                                  \
      "Largest internal integration step")

#include <stdint.h>
#include <stdlib.h>

#include "pilead_model.h"
#include "sensor.h"

PILEAD_DEFINE_MODEL

typedef struct {
    double x, v, i; /* position, velocity, coil current */
    int stuck;      /* friction holds the part: v == 0 exactly and x does not change */
    int contact;
    Sensor sensor;
} State;

/* Motor constant over position: largest at the lower end of the stroke, where the coil
 * sits fully in the magnet gap, falling as a parabola to gain_end at the upper end as the
 * coil leaves the gap, with a periodic ripple. It sets both the force k(x) i and the
 * back-EMF k(x) v. */
static double motor_constant(const Instance *inst, double x) {
    double s = (x - V(stroke_min)) / (V(stroke_max) - V(stroke_min));
    if (s < 0.0) s = 0.0;
    double shape = 1.0 - (1.0 - V(gain_end)) * s * s;
    if (shape < 0.1) shape = 0.1; /* beyond the stroke the coil is mostly out of the gap */
    double ripple = 1.0 + V(ripple) * sin(2.0 * M_PI * (x - V(stroke_min)) / V(ripple_pitch));
    return V(k_m) * shape * ripple;
}

static void publish(Instance *inst, const State *s) {
    V(x) = s->x;
    V(v) = s->v;
    V(i) = s->i;
    V(contact) = s->contact;
    V(x_meas) = s->sensor.output;
}

Status model_initialize(Instance *inst) {
    if (V(F_s) < V(F_c)) {
        log_message(inst, ST_ERROR, "logStatusError", "F_s (%g N) must be at least F_c (%g N)",
                    V(F_s), V(F_c));
        return ST_ERROR;
    }
    if (V(stop_min) >= V(stop_max) || V(stroke_min) >= V(stroke_max)) {
        log_message(inst, ST_ERROR, "logStatusError", "stroke and stops need min < max");
        return ST_ERROR;
    }
    State *s = calloc(1, sizeof *s);
    if (!s) return ST_FATAL;
    inst->model = s;
    /* Rest state: at x0, held, with the feed-forward current flowing. */
    double k0 = motor_constant(inst, V(x0));
    V(u_ff) = V(R) * V(m) * V(g) / k0;
    s->x = V(x0);
    s->v = 0.0;
    s->i = V(u_ff) / V(R);
    s->stuck = 1;
    s->contact = s->x <= V(stop_min) || s->x >= V(stop_max);
    if (sensor_init(&s->sensor, V(delay), V(sample_period), V(noise), V(quantum), V(noise_seed),
                    s->x) != 0) {
        log_message(inst, ST_ERROR, "logStatusError", "cannot allocate the sensor delay line");
        return ST_FATAL;
    }
    V(u_applied) = V(u_ff);
    publish(inst, s);
    return ST_OK;
}

/* One integration sub-step of length h at constant inputs (README.md, equations 1-5). */
static void substep(const Instance *inst, State *s, double u, double h) {
    double k = motor_constant(inst, s->x);
    /* Coil: L di/dt = u - R i - k v, exact for the sub-step at constant v. */
    double i_inf = (u - k * s->v) / V(R);
    s->i = V(L) > 0.0 ? i_inf + (s->i - i_inf) * exp(-h * V(R) / V(L)) : i_inf;
    double force = k * s->i - V(m) * V(g) + V(F_d); /* all but friction */
    if (s->stuck) {
        if (fabs(force) <= V(F_s)) return; /* static friction balances: nothing moves */
        s->stuck = 0;
    }
    double dir = s->v != 0.0 ? (s->v > 0.0 ? 1.0 : -1.0) : (force > 0.0 ? 1.0 : -1.0);
    double r = s->v / V(v_s);
    double friction = dir * (V(F_c) + (V(F_s) - V(F_c)) * exp(-r * r)) + V(b) * s->v;
    double v_new = s->v + h * (force - friction) / V(m);
    if (v_new * dir <= 0.0 && fabs(force) <= V(F_s)) {
        v_new = 0.0; /* the velocity passes zero where static friction can hold: stick */
        s->stuck = 1;
    }
    s->x += 0.5 * h * (s->v + v_new); /* trapezoidal: second order while sliding */
    s->v = v_new;
    s->contact = 0;
    if (s->x <= V(stop_min)) {
        s->x = V(stop_min);
        if (s->v < 0.0) s->v = 0.0;
        s->contact = 1;
    } else if (s->x >= V(stop_max)) {
        s->x = V(stop_max);
        if (s->v > 0.0) s->v = 0.0;
        s->contact = 1;
    }
}

Status model_do_step(Instance *inst, double t, double h) {
    State *s = inst->model;
    double u = V(u);
    if (u != u) {
        log_message(inst, ST_ERROR, "logStatusError", "input u is NaN at t = %g s", t);
        return ST_ERROR;
    }
    if (u < V(u_min)) u = V(u_min);
    if (u > V(u_max)) u = V(u_max);
    long n = (long)ceil(h / V(substep) - 1e-9);
    double hs = h / (double)n;
    for (long j = 1; j <= n; j++) {
        substep(inst, s, u, hs);
        sensor_update(&s->sensor, t + (double)j * hs, s->x);
    }
    V(u_applied) = u;
    publish(inst, s);
    return ST_OK;
}

void model_free(Instance *inst) {
    State *s = inst->model;
    if (!s) return;
    sensor_free(&s->sensor);
    free(s);
    inst->model = NULL;
}
