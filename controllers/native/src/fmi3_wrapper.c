/* FMI 3.0 interface of the native controllers: a thin wrapper over ctrl_core.c.
 *
 * Co-simulation (fmi3DoStep: the sampled-data semantics of FMI 2.0) or, in the clocked variant
 * (WC_SCHEDULED 1), Scheduled Execution: the input clock `sample` (interval te, constant) activates the control
 * law, one sample per fmi3ActivateModelPartition with the inputs set before it. Every variable is a scalar with
 * its FMI 2.0 name and value reference (flat naming); `time` is the independent variable, value reference
 * WC_NVARS, and the clock WC_NVARS + 1. No Model Exchange, events or intermediate updates: those calls answer
 * fmi3Error with a message. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "ctrl_core.h"
#include "ctrl_model.h"

#define WC_TIME_VR WC_NVARS
#define WC_CLOCK_VR (WC_NVARS + 1)

typedef struct {
    wc_ctrl *core;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int scheduled;
} Inst;

static void *core_alloc(void *env, size_t n, size_t size) { (void)env; return calloc(n, size); }
static void core_free(void *env, void *p) { (void)env; free(p); }
static void core_log(void *env, wc_status status, const char *category, const char *message) {
    Inst *inst = (Inst *)env;
    if (inst->log) inst->log(inst->env, (fmi3Status)status, category, message);
}

#define INST Inst *inst = (Inst *)instance; if (!inst || !inst->core) return fmi3Error
#define CORE inst->core
#define UNSUPPORTED(what) return (fmi3Status)wc_refuse(CORE, "%s: not supported by this FMU (no event mode, no Model Exchange)", what)

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};
    INST;
    if (nCategories > 0 && !categories) return (fmi3Status)wc_refuse(CORE, "setDebugLogging: NULL categories for %zu names", nCategories);
    for (size_t k = 0; k < nCategories; k++) {
        int ok = 0;
        for (size_t q = 0; q < sizeof known / sizeof known[0]; q++) ok |= categories[k] && strcmp(categories[k], known[q]) == 0;
        if (!ok) return (fmi3Status)wc_refuse(CORE, "setDebugLogging: unknown log category %s", categories[k] ? categories[k] : "(NULL)");
    }
    wc_set_logging(CORE, loggingOn ? 1 : 0);
    return fmi3OK;
}

static void say(fmi3InstanceEnvironment env, fmi3LogMessageCallback log, const char *msg) {
    if (log) log(env, fmi3Error, "logStatusError", msg);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    say(instanceEnvironment, logMessage, "fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    return NULL;
}

static Inst *create(const char *call, fmi3String instanceName, fmi3String instantiationToken, fmi3Boolean loggingOn,
                    fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage, int scheduled) {
    char msg[256];
    if (!instanceName || !instanceName[0]) { snprintf(msg, sizeof msg, "%s: the instance name must be a non-empty string", call); say(env, logMessage, msg); return NULL; }
    if (!instantiationToken || strcmp(instantiationToken, WC_GUID) != 0) {
        snprintf(msg, sizeof msg, "%s: the instantiation token is not this FMU's (" WC_GUID ")", call);
        say(env, logMessage, msg);
        return NULL;
    }
    if (scheduled != WC_SCHEDULED) {
        snprintf(msg, sizeof msg, "%s: this FMU supports %s only", call, WC_SCHEDULED ? "Scheduled Execution" : "co-simulation");
        say(env, logMessage, msg);
        return NULL;
    }
    Inst *inst = (Inst *)calloc(1, sizeof(Inst));
    if (!inst) return NULL;
    inst->env = env;
    inst->log = logMessage;
    inst->scheduled = scheduled;
    inst->core = wc_new("fmi3", core_log, core_alloc, core_free, inst);
    if (!inst->core) { free(inst); return NULL; }
    wc_set_logging(inst->core, loggingOn ? 1 : 0);
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)resourcePath; (void)visible; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    return create("fmi3InstantiateScheduledExecution", instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 1);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; /* the controller needs no resources: any unpack path works */
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables; (void)intermediateUpdate;
    if (eventModeUsed) { say(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: this FMU has no event mode (hasEventMode is false)"); return NULL; }
    if (nRequiredIntermediateVariables) { say(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: this FMU provides no intermediate updates"); return NULL; }
    return create("fmi3InstantiateCoSimulation", instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 0);
}

void fmi3FreeInstance(fmi3Instance instance) {
    Inst *inst = (Inst *)instance;
    if (!inst) return;
    wc_free(inst->core);
    inst->core = NULL;
    free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    INST;
    (void)toleranceDefined; (void)tolerance;
    (void)stopTimeDefined; (void)stopTime;
    wc_status st = wc_setup(CORE, startTime);
    if (st > WC_WARNING) return (fmi3Status)st;
    wc_status st2 = wc_enter_initialization(CORE);
    return (fmi3Status)(st2 > st ? st2 : st);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { INST; return (fmi3Status)wc_exit_initialization(CORE); }
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { INST; UNSUPPORTED("enterEventMode"); }
fmi3Status fmi3Terminate(fmi3Instance instance) { INST; return (fmi3Status)wc_terminate(CORE); }
fmi3Status fmi3Reset(fmi3Instance instance) { INST; return (fmi3Status)wc_reset(CORE); }

/* Every variable is a scalar: one value per value reference. */
static fmi3Status check_count(Inst *inst, const char *call, size_t nvr, size_t nValues) {
    if (nvr != nValues)
        return (fmi3Status)wc_refuse(CORE, "%s: nValues is %zu, but the %zu value references hold %zu values", call, nValues, nvr, nvr);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues) {
    INST;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return (fmi3Status)wc_refuse(CORE, "getFloat64: NULL %s array", vr ? "values" : "value reference");
    fmi3Status st = check_count(inst, "getFloat64", nvr, nValues);
    for (size_t k = 0; k < nvr && st == fmi3OK; k++) {
        if (vr[k] == WC_TIME_VR) { values[k] = wc_time(CORE); continue; }
        st = (fmi3Status)wc_get_real(CORE, "getFloat64", &vr[k], 1, values + k);
    }
    return st;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues) {
    INST;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return (fmi3Status)wc_refuse(CORE, "setFloat64: NULL %s array", vr ? "values" : "value reference");
    fmi3Status st = check_count(inst, "setFloat64", nvr, nValues);
    if (st != fmi3OK) return st;
    for (size_t k = 0; k < nvr; k++)
        if (vr[k] == WC_TIME_VR) return (fmi3Status)wc_refuse(CORE, "setFloat64: time (value reference %u) is the independent variable", (unsigned)vr[k]);
    return (fmi3Status)wc_set_real(CORE, "setFloat64", vr, nvr, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[], size_t nValues) {
    INST;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return (fmi3Status)wc_refuse(CORE, "getInt32: NULL %s array", vr ? "values" : "value reference");
    fmi3Status st = check_count(inst, "getInt32", nvr, nValues);
    if (st != fmi3OK) return st;
    return (fmi3Status)wc_get_int(CORE, "getInt32", vr, nvr, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[], size_t nValues) {
    INST;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return (fmi3Status)wc_refuse(CORE, "setInt32: NULL %s array", vr ? "values" : "value reference");
    fmi3Status st = check_count(inst, "setInt32", nvr, nValues);
    if (st != fmi3OK) return st;
    return (fmi3Status)wc_set_int(CORE, "setInt32", vr, nvr, values);
}

#define WRONG_GET(Name, T)                                                                                                \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[], size_t nValues) { \
        INST;                                                                                                             \
        (void)values; (void)nValues;                                                                                      \
        return (fmi3Status)wc_wrong_type(CORE, "get" #Name, #Name, vr, nvr);                                              \
    }
#define WRONG_SET(Name, T)                                                                                                      \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], size_t nValues) { \
        INST;                                                                                                                   \
        (void)values; (void)nValues;                                                                                            \
        return (fmi3Status)wc_wrong_type(CORE, "set" #Name, #Name, vr, nvr);                                                    \
    }
WRONG_GET(Float32, fmi3Float32)
WRONG_GET(Int8, fmi3Int8)
WRONG_GET(UInt8, fmi3UInt8)
WRONG_GET(Int16, fmi3Int16)
WRONG_GET(UInt16, fmi3UInt16)
WRONG_GET(UInt32, fmi3UInt32)
WRONG_GET(Int64, fmi3Int64)
WRONG_GET(UInt64, fmi3UInt64)
WRONG_GET(Boolean, fmi3Boolean)
WRONG_GET(String, fmi3String)
WRONG_SET(Float32, fmi3Float32)
WRONG_SET(Int8, fmi3Int8)
WRONG_SET(UInt8, fmi3UInt8)
WRONG_SET(Int16, fmi3Int16)
WRONG_SET(UInt16, fmi3UInt16)
WRONG_SET(UInt32, fmi3UInt32)
WRONG_SET(Int64, fmi3Int64)
WRONG_SET(UInt64, fmi3UInt64)
WRONG_SET(Boolean, fmi3Boolean)
WRONG_SET(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    INST;
    (void)valueSizes; (void)values; (void)nValues;
    return (fmi3Status)wc_wrong_type(CORE, "getBinary", "Binary", vr, nvr);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    INST;
    (void)valueSizes; (void)values; (void)nValues;
    return (fmi3Status)wc_wrong_type(CORE, "setBinary", "Binary", vr, nvr);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    INST;
    (void)values;
    return (fmi3Status)wc_wrong_type(CORE, "getClock", "Clock", vr, nvr);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    INST;
    (void)values;
    return (fmi3Status)wc_wrong_type(CORE, "setClock", "Clock", vr, nvr);
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies) {
    INST;
    (void)valueReference; (void)nDependencies;
    UNSUPPORTED("getNumberOfVariableDependencies (the ModelStructure lists them)");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    INST;
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    UNSUPPORTED("getVariableDependencies (the ModelStructure lists them)");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    INST;
    return (fmi3Status)wc_get_state(CORE, "getFMUState", (wc_state **)FMUState);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    INST;
    return (fmi3Status)wc_set_state(CORE, "setFMUState", (const wc_state *)FMUState);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    INST;
    return (fmi3Status)wc_free_state(CORE, "freeFMUState", (wc_state **)FMUState);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    INST;
    return (fmi3Status)wc_state_size(CORE, "serializedFMUStateSize", (const wc_state *)FMUState, size);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    INST;
    return (fmi3Status)wc_serialize(CORE, "serializeFMUState", (const wc_state *)FMUState, (unsigned char *)serializedState, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState) {
    INST;
    return (fmi3Status)wc_deserialize(CORE, "deserializeFMUState", (const unsigned char *)serializedState, size, (wc_state **)FMUState);
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    INST;
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    UNSUPPORTED("getDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    INST;
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    UNSUPPORTED("getAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { INST; UNSUPPORTED("enterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { INST; UNSUPPORTED("exitConfigurationMode"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    INST; (void)vr; (void)nvr; (void)intervals; (void)qualifiers; UNSUPPORTED("getIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    INST; (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers; UNSUPPORTED("getIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    INST; (void)vr; (void)nvr; (void)shifts; UNSUPPORTED("getShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    INST; (void)vr; (void)nvr; (void)counters; (void)resolutions; UNSUPPORTED("getShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[]) {
    INST; (void)vr; (void)nvr; (void)intervals; UNSUPPORTED("setIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    INST; (void)vr; (void)nvr; (void)counters; (void)resolutions; UNSUPPORTED("setIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]) {
    INST; (void)vr; (void)nvr; (void)shifts; UNSUPPORTED("setShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    INST; (void)vr; (void)nvr; (void)counters; (void)resolutions; UNSUPPORTED("setShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { INST; UNSUPPORTED("evaluateDiscreteStates"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    INST;
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    UNSUPPORTED("updateDiscreteStates");
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { INST; UNSUPPORTED("enterContinuousTimeMode (Model Exchange)"); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    INST; (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation; UNSUPPORTED("completedIntegratorStep (Model Exchange)");
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) { INST; (void)time; UNSUPPORTED("setTime (Model Exchange)"); }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    INST; (void)continuousStates; (void)nContinuousStates; UNSUPPORTED("setContinuousStates (Model Exchange)");
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates) {
    INST; (void)derivatives; (void)nContinuousStates; UNSUPPORTED("getContinuousStateDerivatives (Model Exchange)");
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    INST; (void)eventIndicators; (void)nEventIndicators; UNSUPPORTED("getEventIndicators (Model Exchange)");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    INST; (void)continuousStates; (void)nContinuousStates; UNSUPPORTED("getContinuousStates (Model Exchange)");
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    INST; (void)nominals; (void)nContinuousStates; UNSUPPORTED("getNominalsOfContinuousStates (Model Exchange)");
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    INST;
    if (!nEventIndicators) return (fmi3Status)wc_refuse(CORE, "getNumberOfEventIndicators: NULL pointer");
    *nEventIndicators = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    INST;
    if (!nContinuousStates) return (fmi3Status)wc_refuse(CORE, "getNumberOfContinuousStates: NULL pointer");
    *nContinuousStates = 0;
    return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    INST;
    if (!wc_is_stepping(CORE)) return (fmi3Status)wc_refuse(CORE, "enterStepMode: only after fmi3ExitInitializationMode");
    return fmi3OK;
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    INST; (void)vr; (void)nvr; (void)orders; (void)values; (void)nValues; UNSUPPORTED("getOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    INST;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return (fmi3Status)wc_refuse(CORE, "doStep: NULL output pointer (eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime)");
    if (inst->scheduled) return (fmi3Status)wc_refuse(CORE, "doStep: this is a Scheduled Execution instance (fmi3ActivateModelPartition runs the control law)");
    fmi3Status st = (fmi3Status)wc_do_step(CORE, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = wc_time(CORE);
    return st;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    INST;
    if (!inst->scheduled) return (fmi3Status)wc_refuse(CORE, "activateModelPartition: this is a co-simulation instance (fmi3DoStep runs the control law)");
    if (clockReference != WC_CLOCK_VR)
        return (fmi3Status)wc_refuse(CORE, "activateModelPartition: no clock has value reference %u (the clock `sample` has %u)",
                                     (unsigned)clockReference, (unsigned)WC_CLOCK_VR);
    return (fmi3Status)wc_activate(CORE, activationTime);
}
