/*
 * The FMI-version-independent half of the glue: instance life cycle, value
 * access by value reference with the checks FMI asks for, logging, and Model
 * Exchange's event and continuous-time modes over the model's model_evaluate()
 * and model_event(). fmi2_glue.c and fmi3_glue.c translate their API onto these
 * functions.
 */
#include "fmu_core.h"

#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void log_message(Instance *inst, Status status, const char *category, const char *fmt, ...) {
    if (!inst || !inst->log) return;
    if (status == ST_OK && !inst->logging_on) return;
    char buf[512];
    va_list args;
    va_start(args, fmt);
    vsnprintf(buf, sizeof buf, fmt, args);
    va_end(args);
    /* Importers may pass the message on as a printf format. */
    for (char *p = buf; *p; p++)
        if (*p == '%') *p = '#';
    inst->log(inst, status, category, buf);
}

static void apply_start_values(Instance *inst) {
    for (unsigned vr = 0; vr < model_n_variables; vr++) inst->v[vr] = model_variables[vr].start;
    inst->time = 0.0;
}

Instance *core_instantiate(const char *name, const char *token, Interface interface,
                           InstanceLogger log, void *env, void *callback, int logging_on) {
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst) return NULL;
    inst->log = log;
    inst->env = env;
    inst->callback = callback;
    inst->logging_on = logging_on;
    inst->interface = interface;
    inst->name = strdup(name ? name : model_name);
    inst->v = calloc(model_n_variables, sizeof(double));
    inst->derived = calloc(model_n_variables, 1);
    if (!inst->name || !inst->v || !inst->derived) {
        core_free(inst);
        return NULL;
    }
    if (interface == MODEL_EXCHANGE && !model_exchange) {
        log_message(inst, ST_ERROR, "logStatusError", "%s supports Co-Simulation only", model_name);
        core_free(inst);
        return NULL;
    }
    for (unsigned j = 0; j < model_n_states; j++) inst->derived[model_derivative_vr[j]] = 1;
    for (unsigned j = 0; j < model_n_event_indicators; j++)
        inst->derived[model_indicator_vr[j]] = 1;
    inst->first_derived = UINT_MAX;
    for (unsigned vr = model_n_variables; vr-- > 0;)
        if (inst->derived[vr]) inst->first_derived = vr;
    if (token && strcmp(token, MODEL_TOKEN) != 0) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "instantiation token %s does not match this binary's %s", token, MODEL_TOKEN);
        core_free(inst);
        return NULL;
    }
    apply_start_values(inst);
    inst->mode = MODE_INSTANTIATED;
    return inst;
}

void core_free(Instance *inst) {
    if (!inst) return;
    model_free(inst);
    free(inst->derived);
    free(inst->v);
    free(inst->name);
    free(inst);
}

static Status fail(Instance *inst, const char *fmt, const char *what) {
    log_message(inst, ST_ERROR, "logStatusError", fmt, what);
    return ST_ERROR;
}

Status core_enter_initialization(Instance *inst, double start_time) {
    if (inst->mode != MODE_INSTANTIATED)
        return fail(inst, "%s: enter initialization mode only once, after instantiate or reset",
                    inst->name);
    inst->time = start_time;
    inst->v[0] = start_time;
    inst->mode = MODE_INITIALIZATION;
    return ST_OK;
}

/* Every parameter within its declared range (and not NaN): the model may rely on it. */
static Status check_parameters(Instance *inst) {
    for (unsigned vr = 0; vr < model_n_variables; vr++) {
        const ModelVariable *mv = &model_variables[vr];
        if (mv->causality != PARAMETER || mv->type != REAL) continue;
        double x = inst->v[vr];
        if (x == x && !(x < mv->min) && !(x > mv->max)) continue; /* NaN bounds compare false */
        log_message(inst, ST_ERROR, "logStatusError",
                    "parameter %s = %g is outside its range [%g, %g]: the model cannot run with it",
                    mv->name, x, isnan(mv->min) ? -INFINITY : mv->min,
                    isnan(mv->max) ? INFINITY : mv->max);
        return ST_ERROR;
    }
    return ST_OK;
}

Status core_exit_initialization(Instance *inst) {
    if (inst->mode != MODE_INITIALIZATION)
        return fail(inst, "%s: exit initialization mode without entering it", inst->name);
    if (check_parameters(inst) != ST_OK) {
        inst->mode = MODE_ERROR;
        return ST_ERROR;
    }
    Status status = model_initialize(inst);
    /* Model Exchange leaves initialisation in event mode: the importer runs the first event
     * iteration before it integrates. */
    if (status > ST_WARNING)
        inst->mode = MODE_ERROR;
    else
        inst->mode = inst->interface == MODEL_EXCHANGE ? MODE_EVENT : MODE_STEP;
    inst->dirty = 1;
    return status;
}

Status core_terminate(Instance *inst) {
    inst->mode = MODE_TERMINATED;
    return ST_OK;
}

Status core_reset(Instance *inst) {
    model_free(inst);
    inst->model = NULL;
    apply_start_values(inst);
    inst->mode = MODE_INSTANTIATED;
    inst->dirty = 0;
    return ST_OK;
}

static Status check_access(Instance *inst, unsigned vr, VarType type, int setting) {
    if (vr >= model_n_variables) {
        log_message(inst, ST_ERROR, "logStatusError", "unknown value reference %u", vr);
        return ST_ERROR;
    }
    const ModelVariable *mv = &model_variables[vr];
    if (mv->type != type)
        return fail(inst, "variable %s accessed with the wrong type", mv->name);
    if (!setting) return ST_OK;
    if (mv->causality == INPUT) return ST_OK;
    if (mv->causality != PARAMETER || mv->variability == CONSTANT)
        return fail(inst, "variable %s cannot be set", mv->name);
    if (mv->variability == FIXED && inst->mode != MODE_INSTANTIATED &&
        inst->mode != MODE_INITIALIZATION)
        return fail(inst, "fixed parameter %s can only be set before initialization", mv->name);
    return ST_OK;
}

Status core_set(Instance *inst, const unsigned *vr, size_t n, const double *values, VarType type) {
    for (size_t k = 0; k < n; k++) {
        Status status = check_access(inst, vr[k], type, 1);
        if (status != ST_OK) return status;
        inst->v[vr[k]] = values[k];
    }
    inst->dirty = 1;
    return ST_OK;
}

static Status evaluate(Instance *inst) {
    Status status = model_evaluate(inst);
    if (status > ST_WARNING) {
        inst->mode = MODE_ERROR;
        return status;
    }
    inst->dirty = 0;
    return status;
}

/* Compute what model_evaluate() computes, then read. Out of line (tail calls from
 * core_get()), so that the loop's every-tick reads stay a plain copy: inlined, it makes every
 * read save and restore registers, 10 % of the glue's cost. */
__attribute__((noinline)) static Status get_evaluated(Instance *inst, const unsigned *vr,
                                                      size_t n, double *values, VarType type) {
    Status status = evaluate(inst);
    return status > ST_WARNING ? status : core_get(inst, vr, n, values, type);
}

/* What model_evaluate() computes is brought up to date before it is read: in Model Exchange
 * every value may depend on the states and time the importer set; in co-simulation only the
 * derivatives and event indicators are derived (model_do_step() publishes the rest), which
 * the table lists after the others. */
Status core_get(Instance *inst, const unsigned *vr, size_t n, double *values, VarType type) {
    unsigned first = UINT_MAX; /* from this value reference on, a read needs evaluate() */
    if (inst->dirty) {
        if (inst->mode == MODE_EVENT || inst->mode == MODE_CONTINUOUS)
            return get_evaluated(inst, vr, n, values, type);
        if (inst->mode == MODE_STEP) first = inst->first_derived;
    }
    for (size_t k = 0; k < n; k++) {
        Status status = check_access(inst, vr[k], type, 0);
        if (status != ST_OK) return status;
        if (vr[k] >= first) return get_evaluated(inst, vr, n, values, type);
        values[k] = inst->v[vr[k]];
    }
    return ST_OK;
}

Status core_do_step(Instance *inst, double t, double h) {
    if (inst->interface != CO_SIMULATION)
        return fail(inst, "%s: doStep needs an instance for Co-Simulation", inst->name);
    if (inst->mode != MODE_STEP)
        return fail(inst, "%s: doStep is only allowed after initialization", inst->name);
    if (!(h > 0.0) || !isfinite(h) || !isfinite(t))
        return fail(inst, "%s: the communication point and step must be finite, the step positive",
                    inst->name);
    Status status = model_do_step(inst, t, h);
    if (status >= ST_ERROR) {
        inst->mode = MODE_ERROR;
        return status;
    }
    inst->time = t + h;
    inst->v[0] = inst->time;
    inst->dirty = 1;
    return status;
}

Status core_unsupported(Instance *inst, const char *function) {
    return fail(inst, "%s is not supported by this FMU", function);
}

/* -- Model Exchange ------------------------------------------------------------------- */

static Status in_mode(Instance *inst, const char *function, int mode_a, int mode_b) {
    if (inst->interface != MODEL_EXCHANGE)
        return fail(inst, "%s needs an instance for Model Exchange", function);
    if (inst->mode != mode_a && inst->mode != mode_b)
        return fail(inst, "%s is not allowed in this mode (see the FMI state machine)", function);
    return ST_OK;
}

static Status check_size(Instance *inst, size_t n, unsigned expected, const char *what) {
    if (n == expected) return ST_OK;
    log_message(inst, ST_ERROR, "logStatusError", "%s: %zu %s given, this model has %u", inst->name,
                n, what, expected);
    return ST_ERROR;
}

Status core_enter_event_mode(Instance *inst) {
    Status status = in_mode(inst, "enterEventMode", MODE_CONTINUOUS, MODE_EVENT);
    if (status != ST_OK) return status;
    inst->mode = MODE_EVENT;
    return ST_OK;
}

Status core_update_discrete_states(Instance *inst, Event *event) {
    Status status = in_mode(inst, "the discrete state update", MODE_EVENT, MODE_EVENT);
    if (status != ST_OK) return status;
    event->values_changed = 0;
    event->need_update = 0;
    event->terminate = 0;
    event->next_time = INFINITY;
    status = model_event(inst, event);
    inst->dirty = 1;
    if (status > ST_WARNING) inst->mode = MODE_ERROR;
    return status;
}

Status core_enter_continuous_time_mode(Instance *inst) {
    Status status = in_mode(inst, "enterContinuousTimeMode", MODE_EVENT, MODE_EVENT);
    if (status != ST_OK) return status;
    inst->mode = MODE_CONTINUOUS;
    return ST_OK;
}

/* The importer tells the FMU after every integrator step: the place to see that the step
 * left the states finite, which an explicit integrator with too long a step does not. */
Status core_completed_integrator_step(Instance *inst, int *enter_event_mode, int *terminate) {
    Status status = in_mode(inst, "completedIntegratorStep", MODE_CONTINUOUS, MODE_CONTINUOUS);
    if (status != ST_OK) return status;
    *enter_event_mode = 0;
    *terminate = 0;
    for (unsigned j = 0; j < model_n_states; j++) {
        double x = inst->v[model_state_vr[j]];
        if (!isfinite(x)) {
            log_message(inst, ST_ERROR, "logStatusError",
                        "state %s is %g at t = %g s after an integrator step: the step is too "
                        "long for this model (take more sub-steps)",
                        model_variables[model_state_vr[j]].name, x, inst->time);
            inst->mode = MODE_ERROR;
            return ST_ERROR;
        }
    }
    return ST_OK;
}

Status core_set_time(Instance *inst, double time) {
    Status status = in_mode(inst, "setTime", MODE_CONTINUOUS, MODE_EVENT);
    if (status != ST_OK) return status;
    inst->time = time;
    inst->v[0] = time;
    inst->dirty = 1;
    return ST_OK;
}

Status core_set_states(Instance *inst, const double x[], size_t n) {
    Status status = in_mode(inst, "setContinuousStates", MODE_CONTINUOUS, MODE_EVENT);
    if (status == ST_OK) status = check_size(inst, n, model_n_states, "states");
    if (status != ST_OK) return status;
    for (unsigned j = 0; j < model_n_states; j++) inst->v[model_state_vr[j]] = x[j];
    inst->dirty = 1;
    return ST_OK;
}

Status core_get_states(Instance *inst, double x[], size_t n) {
    Status status = in_mode(inst, "getContinuousStates", MODE_CONTINUOUS, MODE_EVENT);
    if (status == ST_OK) status = check_size(inst, n, model_n_states, "states");
    if (status != ST_OK) return status;
    for (unsigned j = 0; j < model_n_states; j++) x[j] = inst->v[model_state_vr[j]];
    return ST_OK;
}

Status core_get_derivatives(Instance *inst, double dx[], size_t n) {
    Status status = in_mode(inst, "getDerivatives", MODE_CONTINUOUS, MODE_EVENT);
    if (status == ST_OK) status = check_size(inst, n, model_n_states, "derivatives");
    if (status == ST_OK && inst->dirty) status = evaluate(inst);
    if (status > ST_WARNING) return status;
    for (unsigned j = 0; j < model_n_states; j++) dx[j] = inst->v[model_derivative_vr[j]];
    return status;
}

Status core_get_event_indicators(Instance *inst, double z[], size_t n) {
    Status status = in_mode(inst, "getEventIndicators", MODE_CONTINUOUS, MODE_EVENT);
    if (status == ST_OK)
        status = check_size(inst, n, model_n_event_indicators, "event indicators");
    if (status == ST_OK && inst->dirty) status = evaluate(inst);
    if (status > ST_WARNING) return status;
    for (unsigned j = 0; j < model_n_event_indicators; j++) z[j] = inst->v[model_indicator_vr[j]];
    return status;
}

Status core_get_nominals(Instance *inst, double nominals[], size_t n) {
    Status status = in_mode(inst, "getNominalsOfContinuousStates", MODE_CONTINUOUS, MODE_EVENT);
    if (status == ST_OK) status = check_size(inst, n, model_n_states, "states");
    if (status != ST_OK) return status;
    for (unsigned j = 0; j < model_n_states; j++) nominals[j] = 1.0;
    return ST_OK;
}
