/*
 * The contract between a model and the shared FMI glue.
 *
 * A model is one C file that
 *   1. defines MODEL_NAME, MODEL_DESCRIPTION, MODEL_STOP_TIME and the X-macro
 *      MODEL_VARIABLES(X) listing its variables, then includes this header;
 *   2. implements model_initialize(), model_do_step() and model_free().
 *
 * Every variable is stored as a double in Instance.v[], indexed by its value
 * reference (its position in MODEL_VARIABLES); Booleans are stored as 0.0/1.0.
 * Value reference 0 must be the independent variable `time`.
 *
 * X(name, type, causality, variability, unit, start, min, max, description)
 *   type:        REAL | BOOLEAN
 *   causality:   INDEPENDENT | PARAMETER | CALCULATED | INPUT | OUTPUT | LOCAL
 *   variability: CONSTANT | FIXED | TUNABLE | DISCRETE | CONTINUOUS
 *   min, max:    NAN where the variable has no bound
 */
#ifndef PILEAD_MODEL_H
#define PILEAD_MODEL_H

#include <math.h>
#include <stddef.h>

typedef enum { REAL, BOOLEAN } VarType;
typedef enum { INDEPENDENT, PARAMETER, CALCULATED, INPUT, OUTPUT, LOCAL } Causality;
typedef enum { CONSTANT, FIXED, TUNABLE, DISCRETE, CONTINUOUS } Variability;

typedef struct {
    const char *name;
    VarType type;
    Causality causality;
    Variability variability;
    const char *unit;
    double start;
    double min;
    double max;
    const char *description;
} ModelVariable;

typedef enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 } Status;

typedef struct Instance Instance;
typedef void (*InstanceLogger)(Instance *inst, Status status, const char *category,
                               const char *message);

struct Instance {
    char *name;
    double *v;            /* values by value reference */
    double time;
    int mode;             /* see fmu_core.c */
    int logging_on;
    void *model;          /* the model's private state, owned by the model */
    InstanceLogger log;   /* set by the FMI glue */
    void *env;            /* the importer's environment pointer */
    void *callback;       /* the importer's logger function */
};

/* Implemented by the model. */
Status model_initialize(Instance *inst);                    /* leaving initialization mode */
Status model_do_step(Instance *inst, double t, double h);   /* advance from t to t + h */
void model_free(Instance *inst);                            /* release model->state */

/* Provided by fmu_core.c. */
void log_message(Instance *inst, Status status, const char *category, const char *fmt, ...);
extern const ModelVariable model_variables[];
extern const unsigned model_n_variables;
extern const char *const model_name;
extern const char *const model_description;
extern const double model_stop_time;

/* Value references as enum constants: VR_<name>. */
#ifdef MODEL_VARIABLES
#define PILEAD_VR(name, ...) VR_##name,
enum { MODEL_VARIABLES(PILEAD_VR) N_VARIABLES };
#undef PILEAD_VR
#define V(name) (inst->v[VR_##name])

#define PILEAD_VAR_INFO(name, type, causality, variability, unit, start, min, max, description) \
    {#name, type, causality, variability, unit, start, min, max, description},
/* Expands, once in the model file, into the tables that the glue and the builder read. */
#define PILEAD_DEFINE_MODEL                                                         \
    const ModelVariable model_variables[] = {MODEL_VARIABLES(PILEAD_VAR_INFO)};     \
    const unsigned model_n_variables = N_VARIABLES;                                 \
    const char *const model_name = MODEL_NAME;                                      \
    const char *const model_description = MODEL_DESCRIPTION;                        \
    const double model_stop_time = MODEL_STOP_TIME;
#endif

#endif
