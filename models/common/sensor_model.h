/*
 * The skeleton of a model whose output is a sampled sensor (sensor.h) on a true position:
 * its state allocated with the sensor, the co-simulation step that advances the dynamics to
 * each sample instant inside the step and then to its end, and the state freed. A model
 * keeps only its own dynamics: a function that advances them by h at a constant input and
 * gives the true position.
 *
 * Include in place of pilead_model.h (it includes that and sensor.h), with MODEL_VARIABLES
 * declaring the parameter dead_time and SENSOR_NOISE_PARAMETERS. The model's State struct
 * must begin with its Sensor.
 */
#ifndef PILEAD_SENSOR_MODEL_H
#define PILEAD_SENSOR_MODEL_H

/* The sensor's noise and sampling, rows of MODEL_VARIABLES: the noise in the position's
 * unit, at most noise_max. */
#define SENSOR_NOISE_PARAMETERS(X, unit, noise_max)                                          \
    X(noise_amplitude, REAL, PARAMETER, FIXED, unit, 0.0, 0.0, noise_max,                    \
      "Amplitude of the uniform, zero-mean sensor noise")                                   \
    X(seed, REAL, PARAMETER, FIXED, "1", 1.0, 0.0, 9007199254740992.0, "Seed of the sensor noise") \
    X(sample_period, REAL, PARAMETER, FIXED, "s", 1e-4, 1e-6, 1.0, "Sensor sample period")

#include <stdlib.h>

#include "pilead_model.h"
#include "sensor.h"

/* Advance the model's dynamics by h at constant input u; the true position after it. */
typedef double (*SensorAdvance)(Instance *inst, double u, double h);

/* The model's state of `size` bytes, zeroed, as inst->model, its Sensor (the first member)
 * started at x0 from the parameters and its first sample written to the variable `output`;
 * NULL where memory ran out (model_free frees what was allocated). */
static inline void *sensor_model_new(Instance *inst, size_t size, double x0, unsigned output) {
    Sensor *s = calloc(1, size);
    if (!s) return NULL;
    inst->model = s;
    if (sensor_init(s, V(dead_time), V(sample_period), V(noise_amplitude), 0.0, V(seed), x0) != 0)
        return NULL;
    inst->v[output] = s->output;
    return s;
}

/* From t to t + h at input u: the dynamics advanced to each sensor sample inside the step,
 * then to its end; the measured output written to the variable `output`. */
static inline Status sensor_model_step(Instance *inst, double t, double h, double u,
                                       SensorAdvance advance, unsigned output) {
    Sensor *s = inst->model;
    double t_end = t + h;
    if (h / s->period > PILEAD_MAX_WORK) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "a step of %g s takes %.3g sensor samples, more than %g: take shorter steps",
                    h, h / s->period, PILEAD_MAX_WORK);
        return ST_ERROR;
    }
    while (t < t_end) {
        double next = (double)s->k * s->period;
        double t_to = next > t && next < t_end - 1e-9 * s->period ? next : t_end;
        double x = advance(inst, u, t_to - t);
        t = t_to;
        sensor_update(s, t, x);
    }
    inst->v[output] = s->output;
    return ST_OK;
}

/* The state of sensor_model_new, freed. */
static inline void sensor_model_free(Instance *inst) {
    Sensor *s = inst->model;
    if (!s) return;
    sensor_free(s);
    free(s);
    inst->model = NULL;
}

#endif
