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
    X(m, REAL, PARAMETER, FIXED, "kg", 0.49, 1e-3, 100.0, "Moving mass")                          \
    X(g, REAL, PARAMETER, FIXED, "m/s2", 9.81, -100.0, 100.0,                                      \
      "Gravity acceleration along the axis (pulls towards negative x)")                        \
    X(R, REAL, PARAMETER, FIXED, "Ohm", 6.5, 1e-3, 1e3, "Coil resistance")                    \
    X(L, REAL, PARAMETER, FIXED, "H", 1.5e-3, 0.0, 1.0, "Coil inductance")                    \
    X(k_m, REAL, PARAMETER, FIXED, "N/A", 15.2, 1e-6, 1e3,                                    \
      "Motor constant at the lower stroke end (equals the back-EMF constant in V.s/m)")                 \
    X(gain_end, REAL, PARAMETER, FIXED, "1", 0.8, 0.0, 1.0,                                   \
      "Motor constant at the upper stroke end relative to the lower end")                             \
    X(ripple, REAL, PARAMETER, FIXED, "1", 0.03, 0.0, 0.9,                                    \
      "Relative amplitude of the coil force ripple")                                           \
    X(ripple_pitch, REAL, PARAMETER, FIXED, "m", 0.005, 1e-6, 1.0,                            \
      "Spatial period of the coil force ripple")                                               \
    X(b, REAL, PARAMETER, FIXED, "N.s/m", 0.5, 0.0, 1e4, "Viscous friction coefficient")     \
    X(F_c, REAL, PARAMETER, FIXED, "N", 0.05, 0.0, 1e3, "Coulomb friction force")            \
    X(F_s, REAL, PARAMETER, FIXED, "N", 0.08, 0.0, 1e3,                                       \
      "Static (breakaway) friction force, at least F_c")                                      \
    X(v_s, REAL, PARAMETER, FIXED, "m/s", 1e-3, 1e-9, 10.0, "Stribeck velocity")              \
    X(stroke_min, REAL, PARAMETER, FIXED, "m", 0.0, -1.0, 1.0, "Lower end of the working stroke") \
    X(stroke_max, REAL, PARAMETER, FIXED, "m", 0.02, -1.0, 1.0,                                \
      "Upper end of the working stroke")                                                       \
    X(stop_min, REAL, PARAMETER, FIXED, "m", -0.0015, -1.0, 1.0, "Lower hard end stop")        \
    X(stop_max, REAL, PARAMETER, FIXED, "m", 0.0215, -1.0, 1.0, "Upper hard end stop")         \
    X(u_min, REAL, PARAMETER, FIXED, "V", 0.0, -1e3, 1e3, "Lowest voltage the amplifier gives") \
    X(u_max, REAL, PARAMETER, FIXED, "V", 10.0, -1e3, 1e3,                                     \
      "Highest voltage the amplifier gives")                                                   \
    X(x0, REAL, PARAMETER, FIXED, "m", 0.0, -1.0, 1.0, "Rest position at the start")          \
    X(noise, REAL, PARAMETER, FIXED, "m", 1e-5, 0.0, 1.0,                                     \
      "Amplitude of the uniform, zero-mean sensor noise")                                     \
    X(noise_seed, REAL, PARAMETER, FIXED, "1", 1.0, 0.0, 9007199254740992.0,                                 \
      "Seed of the sensor noise (an integer value)")                                          \
    X(quantum, REAL, PARAMETER, FIXED, "m", 1e-6, 0.0, 1.0, "Sensor resolution (0: none)")   \
    X(delay, REAL, PARAMETER, FIXED, "s", 0.0125, 0.0, 1.0,                                    \
      "Sensor filtering plus transport delay, lumped as dead time")                           \
    X(sample_period, REAL, PARAMETER, FIXED, "s", 1e-4, 1e-6, 1.0, "Sensor sample period")   \
    X(substep, REAL, PARAMETER, FIXED, "s", 1e-5, 1e-7, 1e-3,                                  \
      "Largest internal integration step")                                                     \
    X(der_x, REAL, LOCAL, CONTINUOUS, "m/s", 0.0, NAN, NAN, "Derivative of x (Model Exchange)") \
    X(der_v, REAL, LOCAL, CONTINUOUS, "m/s2", 0.0, NAN, NAN, "Derivative of v (Model Exchange)") \
    X(der_i, REAL, LOCAL, CONTINUOUS, "A/s", 0.0, NAN, NAN, "Derivative of i (Model Exchange)") \
    X(z_stick, REAL, LOCAL, CONTINUOUS, "m/s", 1.0, NAN, NAN,                                  \
      "Event indicator: while sliding, the velocity along the direction of motion")            \
    X(z_breakaway, REAL, LOCAL, CONTINUOUS, "N", 1.0, NAN, NAN,                               \
      "Event indicator: while held, the force static friction (or a stop) still holds")       \
    X(z_stop, REAL, LOCAL, CONTINUOUS, "m", 1.0, NAN, NAN,                                     \
      "Event indicator: while sliding, the distance to the end stop ahead")

/* Model Exchange: the states x, v, i; the friction switches and the end stops are state
 * events, the sensor's samples time events. */
#define MODEL_STATES(S) S(x, der_x) S(v, der_v) S(i, der_i)
#define MODEL_EVENT_INDICATORS(E) E(z_stick) E(z_breakaway) E(z_stop)

#include <float.h>
#include <stdint.h>
#include <stdlib.h>

#include "pilead_model.h"
#include "sensor.h"

PILEAD_DEFINE_MODEL

/* The continuous state, position, velocity and coil current, is V(x), V(v) and V(i). */
typedef struct {
    int stuck;   /* friction (or a stop) holds the part: v == 0 exactly and x does not change */
    int dir;     /* while sliding, the direction of motion, +1 or -1 */
    int contact; /* touching an end stop */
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

/* Sliding friction in the direction of motion dir: Coulomb with the Stribeck rise towards
 * breakaway at low speed, plus viscous (README.md, equation 5). */
static double friction(const Instance *inst, double v, double dir) {
    double r = v / V(v_s);
    return dir * (V(F_c) + (V(F_s) - V(F_c)) * exp(-r * r)) + V(b) * v;
}

/* How far the force is from breaking the held part free (<= 0: it breaks free). At an end
 * stop only a force away from the stop can. */
static double breakaway_margin(const Instance *inst, double force) {
    if (V(x) >= V(stop_max)) return V(F_s) + force;
    if (V(x) <= V(stop_min)) return V(F_s) - force;
    return V(F_s) - fabs(force);
}

static double applied_voltage(const Instance *inst) {
    double u = V(u);
    if (u < V(u_min)) u = V(u_min);
    if (u > V(u_max)) u = V(u_max);
    return u;
}

static void publish(Instance *inst, const State *s) {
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
    if (V(x0) < V(stop_min) || V(x0) > V(stop_max)) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "x0 = %g m must lie between the stops [%g, %g] m", V(x0), V(stop_min),
                    V(stop_max));
        return ST_ERROR;
    }
    if (V(u_min) > V(u_max)) {
        log_message(inst, ST_ERROR, "logStatusError", "u_min (%g V) must not exceed u_max (%g V)",
                    V(u_min), V(u_max));
        return ST_ERROR;
    }
    if (inst->interface == MODEL_EXCHANGE && !(V(L) > 0.0)) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "L = %g H: in Model Exchange the coil current is a state and needs L > 0; "
                    "use Co-Simulation for L = 0",
                    V(L));
        return ST_ERROR;
    }
    State *s = calloc(1, sizeof *s);
    if (!s) return ST_FATAL;
    inst->model = s;
    /* Rest state: at x0, held, with the feed-forward current flowing. */
    double k0 = motor_constant(inst, V(x0));
    V(u_ff) = V(R) * V(m) * V(g) / k0;
    V(x) = V(x0);
    V(v) = 0.0;
    V(i) = V(u_ff) / V(R);
    s->stuck = 1;
    s->contact = V(x) <= V(stop_min) || V(x) >= V(stop_max);
    if (sensor_init(&s->sensor, V(delay), V(sample_period), V(noise), V(quantum), V(noise_seed),
                    V(x)) != 0) {
        log_message(inst, ST_ERROR, "logStatusError", "cannot allocate the sensor delay line");
        return ST_FATAL;
    }
    V(u_applied) = V(u_ff);
    publish(inst, s);
    return ST_OK;
}

/* -- Co-Simulation: the model's own fixed-step integration ------------------------------ */

typedef struct {
    double x, v, i;
} Motion; /* the state during a step, kept out of V() so that it can live in registers */

/* One integration sub-step of length h at constant inputs (README.md, equations 1-5). */
static void substep(const Instance *inst, State *s, Motion *q, double u, double h) {
    double k = motor_constant(inst, q->x);
    /* Coil: L di/dt = u - R i - k v, exact for the sub-step at constant v. */
    double i_inf = (u - k * q->v) / V(R);
    q->i = V(L) > 0.0 ? i_inf + (q->i - i_inf) * exp(-h * V(R) / V(L)) : i_inf;
    double force = k * q->i - V(m) * V(g) + V(F_d); /* all but friction */
    if (s->stuck) {
        if (fabs(force) <= V(F_s)) return; /* static friction balances: nothing moves */
        s->stuck = 0;
    }
    double dir = q->v != 0.0 ? (q->v > 0.0 ? 1.0 : -1.0) : (force > 0.0 ? 1.0 : -1.0);
    s->dir = (int)dir;
    double v_new = q->v + h * (force - friction(inst, q->v, dir)) / V(m);
    if (v_new * dir <= 0.0 && fabs(force) <= V(F_s)) {
        v_new = 0.0; /* the velocity passes zero where static friction can hold: stick */
        s->stuck = 1;
    }
    q->x += 0.5 * h * (q->v + v_new); /* trapezoidal: second order while sliding */
    q->v = v_new;
    s->contact = 0;
    if (q->x <= V(stop_min)) {
        q->x = V(stop_min);
        if (q->v < 0.0) q->v = 0.0;
        s->contact = 1;
    } else if (q->x >= V(stop_max)) {
        q->x = V(stop_max);
        if (q->v > 0.0) q->v = 0.0;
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
    u = applied_voltage(inst);
    if (h / V(substep) > PILEAD_MAX_WORK) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "a step of %g s takes %.3g sub-steps of %g s, more than %g: take shorter "
                    "steps",
                    h, h / V(substep), V(substep), PILEAD_MAX_WORK);
        return ST_ERROR;
    }
    long n = (long)ceil(h / V(substep) - 1e-9);
    double hs = h / (double)n;
    Motion q = {V(x), V(v), V(i)};
    for (long j = 1; j <= n; j++) {
        substep(inst, s, &q, u, hs);
        sensor_update(&s->sensor, t + (double)j * hs, q.x);
    }
    V(x) = q.x;
    V(v) = q.v;
    V(i) = q.i;
    V(u_applied) = u;
    publish(inst, s);
    return ST_OK;
}

/* -- Model Exchange: the same equations, integrated by the importer ---------------------
 *
 * While held (stuck, also at a stop), x and v do not change; z_breakaway falls to zero where
 * the force breaks the part free. While sliding in direction dir, z_stick (dir v) falls to
 * zero where the velocity does and z_stop where the stop ahead is reached. A new sliding
 * phase starts at v = dir * DBL_MIN rather than 0, so that z_stick starts on its positive
 * side and the start is not itself a crossing. */

Status model_evaluate(Instance *inst) {
    State *s = inst->model;
    if (V(u) != V(u)) {
        log_message(inst, ST_ERROR, "logStatusError", "input u is NaN at t = %g s", inst->time);
        return ST_ERROR;
    }
    double u = applied_voltage(inst);
    double k = motor_constant(inst, V(x));
    double force = k * V(i) - V(m) * V(g) + V(F_d);
    V(der_i) = V(L) > 0.0 ? (u - V(R) * V(i) - k * V(v)) / V(L) : 0.0;
    if (s->stuck) {
        V(der_x) = 0.0;
        V(der_v) = 0.0;
        V(z_stick) = 1.0;
        V(z_breakaway) = breakaway_margin(inst, force);
        V(z_stop) = 1.0;
    } else {
        double dir = (double)s->dir;
        V(der_x) = V(v);
        V(der_v) = (force - friction(inst, V(v), dir)) / V(m);
        V(z_stick) = dir * V(v);
        V(z_breakaway) = 1.0;
        V(z_stop) = dir > 0.0 ? V(stop_max) - V(x) : V(x) - V(stop_min);
    }
    V(u_applied) = u;
    return ST_OK;
}

Status model_event(Instance *inst, Event *event) {
    State *s = inst->model;
    double force = motor_constant(inst, V(x)) * V(i) - V(m) * V(g) + V(F_d);
    if (s->stuck) {
        if (breakaway_margin(inst, force) <= 0.0) {
            s->stuck = 0;
            s->dir = force > 0.0 ? 1 : -1; /* at a stop, away from it: the margin says so */
            V(v) = s->dir * DBL_MIN;
            s->contact = 0;
            event->values_changed = 1;
        }
    } else {
        if (s->dir * V(v) <= 0.0) { /* the velocity reached zero */
            if (fabs(force) < V(F_s)) { /* static friction holds it: stick */
                s->stuck = 1;
                V(v) = 0.0;
            } else { /* the force carries it on: it turns round */
                s->dir = -s->dir;
                V(v) = s->dir * DBL_MIN;
            }
            event->values_changed = 1;
        }
        if (!s->stuck && (s->dir > 0 ? V(x) >= V(stop_max) : V(x) <= V(stop_min))) {
            V(x) = s->dir > 0 ? V(stop_max) : V(stop_min); /* inelastic: it stays there */
            V(v) = 0.0;
            s->stuck = 1;
            s->contact = 1;
            event->values_changed = 1;
        }
        /* A force beyond breakaway at the stop or at the stick lets go at once. */
        event->need_update = s->stuck && breakaway_margin(inst, force) <= 0.0;
    }
    sensor_update(&s->sensor, inst->time, V(x));
    publish(inst, s);
    event->next_time = (double)s->sensor.k * s->sensor.period;
    return ST_OK;
}

void model_free(Instance *inst) {
    State *s = inst->model;
    if (!s) return;
    sensor_free(&s->sensor);
    free(s);
    inst->model = NULL;
}
