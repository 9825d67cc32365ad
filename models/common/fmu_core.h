/* The shared instance logic behind both FMI versions' glue (see fmu_core.c). */
#ifndef PILEAD_FMU_CORE_H
#define PILEAD_FMU_CORE_H

#include "pilead_model.h"

#ifndef MODEL_TOKEN
#define MODEL_TOKEN "{00000000-0000-0000-0000-000000000000}"
#endif

enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEP, MODE_TERMINATED, MODE_ERROR };

Instance *core_instantiate(const char *name, const char *token, InstanceLogger log, void *env,
                           void *callback, int logging_on);
void core_free(Instance *inst);
Status core_enter_initialization(Instance *inst, double start_time);
Status core_exit_initialization(Instance *inst);
Status core_terminate(Instance *inst);
Status core_reset(Instance *inst);
Status core_set(Instance *inst, const unsigned *vr, size_t n, const double *values, VarType type);
Status core_get(Instance *inst, const unsigned *vr, size_t n, double *values, VarType type);
Status core_do_step(Instance *inst, double t, double h);
Status core_unsupported(Instance *inst, const char *function);

#endif
