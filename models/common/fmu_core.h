/* The shared instance logic behind both FMI versions' glue (see fmu_core.c). */
#ifndef PILEAD_FMU_CORE_H
#define PILEAD_FMU_CORE_H

#include "pilead_model.h"

#ifndef MODEL_TOKEN
#define MODEL_TOKEN "{00000000-0000-0000-0000-000000000000}"
#endif

/* The FMI states an instance goes through: MODE_STEP is co-simulation's step mode,
 * MODE_EVENT and MODE_CONTINUOUS Model Exchange's event and continuous-time modes. */
enum {
    MODE_INSTANTIATED,
    MODE_INITIALIZATION,
    MODE_STEP,
    MODE_EVENT,
    MODE_CONTINUOUS,
    MODE_TERMINATED,
    MODE_ERROR
};

Instance *core_instantiate(const char *name, const char *token, Interface interface,
                           InstanceLogger log, void *env, void *callback, int logging_on);
void core_free(Instance *inst);
Status core_enter_initialization(Instance *inst, double start_time);
Status core_exit_initialization(Instance *inst);
Status core_terminate(Instance *inst);
Status core_reset(Instance *inst);
Status core_set(Instance *inst, const unsigned *vr, size_t n, const double *values, VarType type);
Status core_get(Instance *inst, const unsigned *vr, size_t n, double *values, VarType type);
Status core_do_step(Instance *inst, double t, double h);
Status core_unsupported(Instance *inst, const char *function);

/* Model Exchange. */
Status core_enter_event_mode(Instance *inst);
Status core_update_discrete_states(Instance *inst, Event *event);
Status core_enter_continuous_time_mode(Instance *inst);
Status core_completed_integrator_step(Instance *inst, int *enter_event_mode, int *terminate);
Status core_set_time(Instance *inst, double time);
Status core_set_states(Instance *inst, const double x[], size_t n);
Status core_get_states(Instance *inst, double x[], size_t n);
Status core_get_derivatives(Instance *inst, double dx[], size_t n);
Status core_get_event_indicators(Instance *inst, double z[], size_t n);
Status core_get_nominals(Instance *inst, double nominals[], size_t n);

#endif
