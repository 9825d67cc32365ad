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
 *   min, max:    NAN where the variable has no bound; every parameter should have both:
 *                the glue refuses to initialise outside them (and with NaN), so that the
 *                model's code never sees a value it cannot run (a zero period, a sub-step
 *                that takes a million iterations a tick)
 *
 * Model Exchange, optional: a model that is also exported for Model Exchange
 *   3. defines MODEL_STATES(S), one S(state, derivative) per continuous state, both REAL
 *      variables of the table (the derivative is written der_<state>: the FMU calls it
 *      der(<state>), as Modelica does), and MODEL_EVENT_INDICATORS(E), one E(indicator) per
 *      event indicator, a REAL LOCAL of the table (the list may be empty);
 *   4. keeps its continuous states in V(), in both interfaces, and implements
 *      model_evaluate() and model_event().
 * The importer integrates the states between events; the model says where it must switch
 * (an event indicator changes sign there, or the next time event is due) and switches in
 * model_event(). In co-simulation model_do_step() integrates on its own, and the glue calls
 * model_evaluate() only when a derivative or an event indicator is read. The glue expects
 * those after the other variables in the table (it checks from the first of them on).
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

/* The most sub-steps (or sensor samples) one communication step may take: about a second of
 * work. A step that asks for more is refused with an error rather than run for hours. */
#define PILEAD_MAX_WORK 1e7

typedef struct Instance Instance;
typedef void (*InstanceLogger)(Instance *inst, Status status, const char *category,
                               const char *message);

struct Instance {
    char *name;
    double *v;            /* values by value reference */
    double time;
    int mode;             /* see fmu_core.h */
    int interface;        /* CO_SIMULATION or MODEL_EXCHANGE */
    int dirty;            /* model_evaluate() is due before derived values are read */
    unsigned char *derived; /* by value reference: set by model_evaluate() */
    unsigned first_derived; /* the lowest such value reference (UINT_MAX: none) */
    int logging_on;
    void *model;          /* the model's private state, owned by the model */
    InstanceLogger log;   /* set by the FMI glue */
    void *env;            /* the importer's environment pointer */
    void *callback;       /* the importer's logger function */
};

typedef enum { CO_SIMULATION, MODEL_EXCHANGE } Interface;

/* What model_event() reports, as FMI's event info. */
typedef struct {
    int values_changed; /* the continuous states were re-initialised */
    int need_update;    /* another switch is due at this instant: call model_event() again */
    int terminate;      /* the simulation must stop */
    double next_time;   /* the next time event; INFINITY if there is none */
} Event;

/* Implemented by the model. */
Status model_initialize(Instance *inst);                    /* leaving initialization mode */
Status model_do_step(Instance *inst, double t, double h);   /* advance from t to t + h */
void model_free(Instance *inst);                            /* release model->state */
/* Model Exchange: derivatives, event indicators and continuous outputs from time, inputs,
 * parameters and the states in V(); and the discrete update at an event at inst->time. */
Status model_evaluate(Instance *inst);
Status model_event(Instance *inst, Event *event);

/* Provided by fmu_core.c. */
void log_message(Instance *inst, Status status, const char *category, const char *fmt, ...);
extern const ModelVariable model_variables[];
extern const unsigned model_n_variables;
extern const char *const model_name;
extern const char *const model_description;
extern const double model_stop_time;
extern const double model_step_size; /* the DefaultExperiment's step (MODEL_STEP_SIZE) */
extern const int model_fixed_step;   /* 1: the model steps by model_step_size only */
extern const int model_exchange; /* 1 if the model implements the Model Exchange part */
extern const unsigned model_n_states, model_n_event_indicators;
extern const unsigned model_state_vr[], model_derivative_vr[], model_indicator_vr[];

/* Value references as enum constants: VR_<name>. */
#ifdef MODEL_VARIABLES
#define PILEAD_VR(name, ...) VR_##name,
enum { MODEL_VARIABLES(PILEAD_VR) N_VARIABLES };
#undef PILEAD_VR
#define V(name) (inst->v[VR_##name])

#define PILEAD_VAR_INFO(name, type, causality, variability, unit, start, min, max, description) \
    {#name, type, causality, variability, unit, start, min, max, description},
/* The Model Exchange tables (index N_STATES and N_EVENT_INDICATORS hold a trailing 0, so
 * that no array is empty). */
#ifdef MODEL_STATES
#define PILEAD_STATE_INDEX(state, derivative) STATE_##state,
#define PILEAD_INDICATOR_INDEX(indicator) INDICATOR_##indicator,
enum { MODEL_STATES(PILEAD_STATE_INDEX) N_STATES };
enum { MODEL_EVENT_INDICATORS(PILEAD_INDICATOR_INDEX) N_EVENT_INDICATORS };
#undef PILEAD_STATE_INDEX
#undef PILEAD_INDICATOR_INDEX
#define PILEAD_STATE_VR(state, derivative) VR_##state,
#define PILEAD_DERIVATIVE_VR(state, derivative) VR_##derivative,
#define PILEAD_INDICATOR_VR(indicator) VR_##indicator,
#define PILEAD_DEFINE_MODEL_EXCHANGE                                                         \
    const int model_exchange = 1;                                                           \
    const unsigned model_n_states = N_STATES;                                               \
    const unsigned model_n_event_indicators = N_EVENT_INDICATORS;                           \
    const unsigned model_state_vr[] = {MODEL_STATES(PILEAD_STATE_VR) 0};                    \
    const unsigned model_derivative_vr[] = {MODEL_STATES(PILEAD_DERIVATIVE_VR) 0};          \
    const unsigned model_indicator_vr[] = {MODEL_EVENT_INDICATORS(PILEAD_INDICATOR_VR) 0};
#else
/* A co-simulation-only model: the glue refuses to instantiate it for Model Exchange. */
#define PILEAD_DEFINE_MODEL_EXCHANGE                                                         \
    const int model_exchange = 0;                                                           \
    const unsigned model_n_states = 0, model_n_event_indicators = 0;                        \
    const unsigned model_state_vr[] = {0}, model_derivative_vr[] = {0},                     \
                   model_indicator_vr[] = {0};                                              \
    Status model_evaluate(Instance *inst) { return (void)inst, ST_ERROR; }                  \
    Status model_event(Instance *inst, Event *event) { return (void)inst, (void)event, ST_ERROR; }
#endif

/* Optional: MODEL_STEP_SIZE, the step the FMU's DefaultExperiment names (default the loop's
 * tick, 1e-4 s), and MODEL_FIXED_STEP 1 for a model that takes no other step (a sampled
 * controller): its FMU says it cannot handle a variable communication step size. */
#ifndef MODEL_STEP_SIZE
#define MODEL_STEP_SIZE 1e-4
#endif
#ifndef MODEL_FIXED_STEP
#define MODEL_FIXED_STEP 0
#endif

/* Expands, once in the model file, into the tables that the glue and the builder read. */
#define PILEAD_DEFINE_MODEL                                                         \
    const ModelVariable model_variables[] = {MODEL_VARIABLES(PILEAD_VAR_INFO)};     \
    const unsigned model_n_variables = N_VARIABLES;                                 \
    const char *const model_name = MODEL_NAME;                                      \
    const char *const model_description = MODEL_DESCRIPTION;                        \
    const double model_stop_time = MODEL_STOP_TIME;                                 \
    const double model_step_size = MODEL_STEP_SIZE;                                 \
    const int model_fixed_step = MODEL_FIXED_STEP;                                  \
    PILEAD_DEFINE_MODEL_EXCHANGE
#endif

#endif
