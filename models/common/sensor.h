/*
 * A sampled position sensor shared by the models: sample-and-hold at a fixed
 * period, a dead time of whole sample periods, bounded uniform zero-mean noise from
 * a seeded generator (same seed, same noise), and quantisation.
 *
 * The sample instants are k * period, independent of the integration sub-step, so a
 * finer sub-step changes neither the noise sequence nor the sampling.
 */
#ifndef PILEAD_SENSOR_H
#define PILEAD_SENSOR_H

#include <math.h>
#include <stdint.h>
#include <stdlib.h>

typedef struct {
    double *line; /* the last `len` samples of the true position, a ring */
    long len;     /* dead time in samples, plus one */
    long k;       /* index of the next sample */
    double period, noise, quantum, output;
    uint64_t rng;
} Sensor;

static inline uint64_t sensor_next(Sensor *s) { /* splitmix64 */
    uint64_t z = (s->rng += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static inline double sensor_measure(Sensor *s, double x) {
    double unit = (double)(sensor_next(s) >> 11) * 0x1.0p-53; /* in [0, 1) */
    double y = x + s->noise * (2.0 * unit - 1.0);
    return s->quantum > 0.0 ? s->quantum * nearbyint(y / s->quantum) : y;
}

/* The dead time is rounded to whole sample periods. */
static inline int sensor_init(Sensor *s, double delay, double period, double noise, double quantum,
                       double seed, double x0) {
    long d = lround(delay / period);
    s->len = d + 1;
    s->line = malloc((size_t)s->len * sizeof(double));
    if (!s->line) return -1;
    for (long j = 0; j < s->len; j++) s->line[j] = x0;
    s->period = period;
    s->noise = noise;
    s->quantum = quantum;
    s->rng = (uint64_t)llround(seed);
    s->output = sensor_measure(s, x0);
    s->k = 1;
    return 0;
}

/* Called after every integration sub-step that ends at time t with true position x. */
static inline void sensor_update(Sensor *s, double t, double x) {
    while (t + 1e-9 * s->period >= (double)s->k * s->period) {
        s->line[s->k % s->len] = x;
        s->output = sensor_measure(s, s->line[(s->k + 1) % s->len]);
        s->k++;
    }
}

static inline void sensor_free(Sensor *s) {
    free(s->line);
    s->line = NULL;
}

#endif
