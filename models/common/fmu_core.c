/*
 * The FMI-version-independent half of the glue: instance life cycle, value
 * access by value reference with the checks FMI asks for, and logging.
 * fmi2_glue.c and fmi3_glue.c translate their API onto these functions.
 */
#include "fmu_core.h"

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

Instance *core_instantiate(const char *name, const char *token, InstanceLogger log, void *env,
                           void *callback, int logging_on) {
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst) return NULL;
    inst->log = log;
    inst->env = env;
    inst->callback = callback;
    inst->logging_on = logging_on;
    inst->name = strdup(name ? name : model_name);
    inst->v = calloc(model_n_variables, sizeof(double));
    if (!inst->name || !inst->v) {
        core_free(inst);
        return NULL;
    }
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

Status core_exit_initialization(Instance *inst) {
    if (inst->mode != MODE_INITIALIZATION)
        return fail(inst, "%s: exit initialization mode without entering it", inst->name);
    Status status = model_initialize(inst);
    inst->mode = status <= ST_WARNING ? MODE_STEP : MODE_ERROR;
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
    return ST_OK;
}

Status core_get(Instance *inst, const unsigned *vr, size_t n, double *values, VarType type) {
    for (size_t k = 0; k < n; k++) {
        Status status = check_access(inst, vr[k], type, 0);
        if (status != ST_OK) return status;
        values[k] = inst->v[vr[k]];
    }
    return ST_OK;
}

Status core_do_step(Instance *inst, double t, double h) {
    if (inst->mode != MODE_STEP)
        return fail(inst, "%s: doStep is only allowed after initialization", inst->name);
    if (!(h > 0.0)) return fail(inst, "%s: the communication step size must be positive", inst->name);
    Status status = model_do_step(inst, t, h);
    if (status >= ST_ERROR) {
        inst->mode = MODE_ERROR;
        return status;
    }
    inst->time = t + h;
    inst->v[0] = inst->time;
    return status;
}

Status core_unsupported(Instance *inst, const char *function) {
    return fail(inst, "%s is not supported by this FMU", function);
}
