/*
 * FMI 2.0 Co-Simulation and Model Exchange API over fmu_core. All 44 functions are
 * exported, as importers (fmpy among them) look every one of an interface's functions up
 * when they load a binary; the features this FMU does not offer return fmi2Error with a
 * log message. A model without the Model Exchange part refuses fmi2ModelExchange at
 * instantiation.
 */
#include <math.h>
#include <stdlib.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

#define INST ((Instance *)c)
#define MAX_VALUES 64

static void glue_log(Instance *inst, Status status, const char *category, const char *message) {
    const fmi2CallbackFunctions *cb = inst->callback;
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, inst->name, (fmi2Status)status, category, message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    INST->logging_on = loggingOn;
    return fmi2OK;
}

/* The callbacks struct must outlive the instance (FMI 2.0, 2.1.5), so a pointer is kept. */
fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    return core_instantiate(instanceName, fmuGUID,
                            fmuType == fmi2ModelExchange ? MODEL_EXCHANGE : CO_SIMULATION,
                            glue_log, functions ? functions->componentEnvironment : NULL,
                            (void *)functions, loggingOn);
}

void fmi2FreeInstance(fmi2Component c) { core_free(INST); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    INST->time = startTime;
    INST->v[0] = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return (fmi2Status)core_enter_initialization(INST, INST->time);
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return (fmi2Status)core_exit_initialization(INST);
}
fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)core_terminate(INST); }
fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)core_reset(INST); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    return (fmi2Status)core_get(INST, vr, nvr, value, REAL);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    return (fmi2Status)core_set(INST, vr, nvr, value, REAL);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    double buf[MAX_VALUES];
    for (size_t done = 0; done < nvr; done += MAX_VALUES) {
        size_t n = nvr - done < MAX_VALUES ? nvr - done : MAX_VALUES;
        Status status = core_get(INST, vr + done, n, buf, BOOLEAN);
        if (status != ST_OK) return (fmi2Status)status;
        for (size_t k = 0; k < n; k++) value[done + k] = buf[k] != 0.0;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    double buf[MAX_VALUES];
    for (size_t done = 0; done < nvr; done += MAX_VALUES) {
        size_t n = nvr - done < MAX_VALUES ? nvr - done : MAX_VALUES;
        for (size_t k = 0; k < n; k++) buf[k] = value[done + k] ? 1.0 : 0.0;
        Status status = core_set(INST, vr + done, n, buf, BOOLEAN);
        if (status != ST_OK) return (fmi2Status)status;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    (void)value;
    return nvr ? (fmi2Status)core_unsupported(INST, "fmi2GetInteger") : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)value;
    return nvr ? (fmi2Status)core_unsupported(INST, "fmi2SetInteger") : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)value;
    return nvr ? (fmi2Status)core_unsupported(INST, "fmi2GetString") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)value;
    return nvr ? (fmi2Status)core_unsupported(INST, "fmi2SetString") : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)core_do_step(INST, currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return (fmi2Status)core_unsupported(INST, "fmi2CancelStep");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) {
        *value = INST->time;
        return fmi2OK;
    }
    return (fmi2Status)core_unsupported(INST, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2GetStringStatus");
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return (fmi2Status)core_unsupported(INST, "fmi2GetFMUstate");
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    return (fmi2Status)core_unsupported(INST, "fmi2SetFMUstate");
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return (fmi2Status)core_unsupported(INST, "fmi2FreeFMUstate");
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    return (fmi2Status)core_unsupported(INST, "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serialized[],
                                 size_t size) {
    (void)FMUstate;
    (void)serialized;
    (void)size;
    return (fmi2Status)core_unsupported(INST, "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serialized[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serialized;
    (void)size;
    (void)FMUstate;
    return (fmi2Status)core_unsupported(INST, "fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return (fmi2Status)core_unsupported(INST, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return (fmi2Status)core_unsupported(INST, "fmi2GetRealOutputDerivatives");
}

/* Model Exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) { return (fmi2Status)core_enter_event_mode(INST); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    Event event;
    fmi2Status status = (fmi2Status)core_update_discrete_states(INST, &event);
    eventInfo->newDiscreteStatesNeeded = event.need_update;
    eventInfo->terminateSimulation = event.terminate;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = event.values_changed;
    eventInfo->nextEventTimeDefined = isfinite(event.next_time);
    eventInfo->nextEventTime = isfinite(event.next_time) ? event.next_time : 0.0;
    return status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return (fmi2Status)core_enter_continuous_time_mode(INST);
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    int enter = 0, terminate = 0;
    fmi2Status status = (fmi2Status)core_completed_integrator_step(INST, &enter, &terminate);
    *enterEventMode = enter;
    *terminateSimulation = terminate;
    return status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    return (fmi2Status)core_set_time(INST, time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    return (fmi2Status)core_set_states(INST, x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    return (fmi2Status)core_get_derivatives(INST, derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    return (fmi2Status)core_get_event_indicators(INST, eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    return (fmi2Status)core_get_states(INST, x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    return (fmi2Status)core_get_nominals(INST, x_nominal, nx);
}
