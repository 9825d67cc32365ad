/*
 * A linear two-mass servo with a lightly damped resonance (tests only):
 *   G(s) = K exp(-s tau) / (s (T s + 1)) H(s),
 *   H(s) = (s^2 / wz^2 + 2 zz s / wz + 1) / (s^2 / wp^2 + 2 zp s / wp + 1),
 * a motor-side antiresonance wz below the resonance wp (wz = 0: a load-side resonance,
 * H = 1 / (s^2 / wp^2 + 2 zp s / wp + 1)). Four states (the resonance's two in
 * controllable canonical form, the lag's velocity, the position), integrated exactly for
 * the input held over each step: the zero-order-hold samples of G, which python-control's
 * c2d(..., "zoh") reproduces (tests/groundtruth.py). Co-simulation only.
 */
#define MODEL_NAME "resonant_servo"
#define MODEL_DESCRIPTION "Linear two-mass servo with a lightly damped resonance"
#define MODEL_STOP_TIME 2.0

#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(command, REAL, INPUT, CONTINUOUS, "V", 0.0, -10.0, 10.0, "Drive command")               \
    X(load, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Input-referred disturbance")        \
    X(position, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Measured output")             \
    X(position_true, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Output without the sensor") \
    X(gain, REAL, PARAMETER, FIXED, "m/(V.s)", 0.07, -1e3, 1e3, "Velocity gain K")             \
    X(lag, REAL, PARAMETER, FIXED, "s", 0.016, 1e-6, 1e3, "Time constant T")                  \
    X(dead_time, REAL, PARAMETER, FIXED, "s", 0.012, 0.0, 1.0, "Dead time tau")               \
    X(wp, REAL, PARAMETER, FIXED, "rad/s", 450.0, 1.0, 1e5, "Resonance")                      \
    X(zp, REAL, PARAMETER, FIXED, "1", 0.03, 1e-4, 2.0, "Damping of the resonance")           \
    X(wz, REAL, PARAMETER, FIXED, "rad/s", 300.0, 0.0, 1e5, "Antiresonance (0: none)")       \
    X(zz, REAL, PARAMETER, FIXED, "1", 0.03, 0.0, 2.0, "Damping of the antiresonance")        \
    SENSOR_NOISE_PARAMETERS(X, "m", 1.0)                                                    \
    X(p0, REAL, PARAMETER, FIXED, "m", 0.0, -1e3, 1e3, "Initial position")

#include <string.h>

#include "sensor_model.h"

PILEAD_DEFINE_MODEL

#define N 4
#define M (N + 1)

typedef struct {
    Sensor sensor;
    double x[N];           /* z1, z2, velocity, position */
    double a[M][M];        /* [[A, B], [0, 0]] */
    double h;              /* the step the transition below is for */
    double e[M][M];        /* exp(a h) */
} State;

static void matmul(double r[M][M], double p[M][M], double q[M][M]) {
    double t[M][M];
    for (int i = 0; i < M; i++)
        for (int j = 0; j < M; j++) {
            double s = 0.0;
            for (int k = 0; k < M; k++) s += p[i][k] * q[k][j];
            t[i][j] = s;
        }
    memcpy(r, t, sizeof t);
}

/* exp(a h): Taylor series after scaling, then squaring. */
static void transition(State *s, double h) {
    double norm = 0.0;
    for (int i = 0; i < M; i++) {
        double row = 0.0;
        for (int j = 0; j < M; j++) row += fabs(s->a[i][j]) * h;
        if (row > norm) norm = row;
    }
    int sq = norm > 0.5 ? (int)ceil(log2(norm)) + 1 : 0;
    double scale = h / ldexp(1.0, sq);
    double term[M][M], x[M][M];
    for (int i = 0; i < M; i++)
        for (int j = 0; j < M; j++) {
            x[i][j] = s->a[i][j] * scale;
            term[i][j] = s->e[i][j] = (double)(i == j);
        }
    for (int k = 1; k < 24; k++) {
        matmul(term, term, x);
        for (int i = 0; i < M; i++)
            for (int j = 0; j < M; j++) {
                term[i][j] /= k;
                s->e[i][j] += term[i][j];
            }
    }
    for (int k = 0; k < sq; k++) matmul(s->e, s->e, s->e);
    s->h = h;
}

Status model_initialize(Instance *inst) {
    State *s = sensor_model_new(inst, sizeof(State), V(p0), VR_position);
    if (!s) return ST_FATAL;
    double wp = V(wp), zp = V(zp), wz = V(wz), zz = V(zz), K = V(gain), T = V(lag);
    double a0 = wp * wp, a1 = 2.0 * zp * wp, b0, b1, d;
    if (wz > 0.0) {
        double g = wp * wp / (wz * wz);
        d = g;
        b1 = g * (2.0 * zz * wz - a1);
        b0 = a0 * (1.0 - g);
    } else {
        d = 0.0, b1 = 0.0, b0 = a0;
    }
    /* z1' = z2, z2' = -a0 z1 - a1 z2 + u, v = b0 z1 + b1 z2 + d u,
     * w' = (K v - w) / T, p' = w */
    s->a[0][1] = 1.0;
    s->a[1][0] = -a0, s->a[1][1] = -a1, s->a[1][4] = 1.0;
    s->a[2][0] = K * b0 / T, s->a[2][1] = K * b1 / T, s->a[2][2] = -1.0 / T,
    s->a[2][4] = K * d / T;
    s->a[3][2] = 1.0;
    s->x[3] = V(p0);
    V(position_true) = V(p0);
    return ST_OK;
}

static double advance(Instance *inst, double u, double h) {
    State *s = inst->model;
    if (h != s->h) transition(s, h);
    double y[N];
    for (int i = 0; i < N; i++) {
        double v = s->e[i][N] * u;
        for (int j = 0; j < N; j++) v += s->e[i][j] * s->x[j];
        y[i] = v;
    }
    memcpy(s->x, y, sizeof y);
    V(position_true) = s->x[3];
    return s->x[3];
}

Status model_do_step(Instance *inst, double t, double h) {
    return sensor_model_step(inst, t, h, V(command) + V(load), advance, VR_position);
}

void model_free(Instance *inst) { sensor_model_free(inst); }
