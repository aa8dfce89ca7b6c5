/* FMI 2.0 co-simulation interface of the native controllers: a thin wrapper over ctrl_core.c. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "ctrl_core.h"
#include "ctrl_model.h"

typedef struct {
    wc_ctrl *core;
    fmi2CallbackFunctions cb;
    char name[256];
} Inst;

static void *core_alloc(void *env, size_t n, size_t size) {
    Inst *inst = (Inst *)env;
    if (inst->cb.allocateMemory) return inst->cb.allocateMemory(n, size);
    return calloc(n, size);
}

static void core_free(void *env, void *p) {
    Inst *inst = (Inst *)env;
    if (inst->cb.freeMemory) inst->cb.freeMemory(p);
    else free(p);
}

static void core_log(void *env, wc_status status, const char *category, const char *message) {
    Inst *inst = (Inst *)env;
    if (inst->cb.logger) inst->cb.logger(inst->cb.componentEnvironment, inst->name, (fmi2Status)status, category, "%s", message);
}

#define INST(c) Inst *inst = (Inst *)(c); if (!inst || !inst->core) return fmi2Error
#define CORE inst->core

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};
    INST(c);
    if (nCategories > 0 && !categories) return (fmi2Status)wc_refuse(CORE, "setDebugLogging: NULL categories for %zu names", nCategories);
    for (size_t k = 0; k < nCategories; k++) {
        int ok = 0;
        for (size_t q = 0; q < sizeof known / sizeof known[0]; q++) ok |= categories[k] && strcmp(categories[k], known[q]) == 0;
        if (!ok) return (fmi2Status)wc_refuse(CORE, "setDebugLogging: unknown log category %s", categories[k] ? categories[k] : "(NULL)");
    }
    wc_set_logging(CORE, loggingOn ? 1 : 0);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; /* the controller needs no resources: any unpack path works */
    (void)visible;
    if (!functions) return NULL;
    const char *name = instanceName ? instanceName : "(NULL)";
    if (!functions->allocateMemory != !functions->freeMemory) {
        if (functions->logger) functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s",
                                                 "fmi2Instantiate: allocateMemory and freeMemory must be given together");
        return NULL;
    }
    const char *why = NULL;
    if (!instanceName || !instanceName[0]) why = "fmi2Instantiate: the instance name must be a non-empty string";
    else if (fmuType != fmi2CoSimulation) why = "fmi2Instantiate: this FMU supports co-simulation only";
    else if (!fmuGUID || strcmp(fmuGUID, WC_GUID) != 0) why = "fmi2Instantiate: the GUID is not this FMU's (" WC_GUID ")";
    if (why) {
        if (functions->logger) functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s", why);
        return NULL;
    }
    Inst *inst = (Inst *)(functions->allocateMemory ? functions->allocateMemory(1, sizeof(Inst)) : calloc(1, sizeof(Inst)));
    if (!inst) return NULL;
    inst->cb = *functions;
    snprintf(inst->name, sizeof inst->name, "%s", instanceName);
    inst->core = wc_new("fmi2", core_log, core_alloc, core_free, inst);
    if (!inst->core) {
        if (functions->freeMemory) functions->freeMemory(inst);
        else free(inst);
        return NULL;
    }
    wc_set_logging(inst->core, loggingOn ? 1 : 0);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Inst *inst = (Inst *)c;
    if (!inst) return;
    wc_free(inst->core);
    inst->core = NULL;
    if (inst->cb.freeMemory) inst->cb.freeMemory(inst);
    else free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    INST(c);
    (void)toleranceDefined; /* a fixed-step exact propagation has no tolerance */
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    return (fmi2Status)wc_setup(CORE, startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { INST(c); return (fmi2Status)wc_enter_initialization(CORE); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { INST(c); return (fmi2Status)wc_exit_initialization(CORE); }
fmi2Status fmi2Terminate(fmi2Component c) { INST(c); return (fmi2Status)wc_terminate(CORE); }
fmi2Status fmi2Reset(fmi2Component c) { INST(c); return (fmi2Status)wc_reset(CORE); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    INST(c);
    return (fmi2Status)wc_get_real(CORE, "getReal", vr, nvr, value);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    INST(c);
    return (fmi2Status)wc_set_real(CORE, "setReal", vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    INST(c);
    return (fmi2Status)wc_get_int(CORE, "getInteger", vr, nvr, (int32_t *)value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    INST(c);
    if (nvr && value) memset(value, 0, nvr * sizeof(fmi2Boolean));
    return (fmi2Status)wc_wrong_type(CORE, "getBoolean", "Boolean", vr, nvr);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    INST(c);
    if (nvr && value) for (size_t k = 0; k < nvr; k++) value[k] = "";
    return (fmi2Status)wc_wrong_type(CORE, "getString", "String", vr, nvr);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    INST(c);
    return (fmi2Status)wc_set_int(CORE, "setInteger", vr, nvr, (const int32_t *)value);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    INST(c);
    (void)value;
    return (fmi2Status)wc_wrong_type(CORE, "setBoolean", "Boolean", vr, nvr);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    INST(c);
    (void)value;
    return (fmi2Status)wc_wrong_type(CORE, "setString", "String", vr, nvr);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    INST(c);
    return (fmi2Status)wc_get_state(CORE, "getFMUstate", (wc_state **)FMUstate);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    INST(c);
    return (fmi2Status)wc_set_state(CORE, "setFMUstate", (const wc_state *)FMUstate);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    INST(c);
    return (fmi2Status)wc_free_state(CORE, "freeFMUstate", (wc_state **)FMUstate);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    INST(c);
    return (fmi2Status)wc_state_size(CORE, "serializedFMUstateSize", (const wc_state *)FMUstate, size);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    INST(c);
    return (fmi2Status)wc_serialize(CORE, "serializeFMUstate", (const wc_state *)FMUstate, (unsigned char *)serializedState, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    INST(c);
    return (fmi2Status)wc_deserialize(CORE, "deSerializeFMUstate", (const unsigned char *)serializedState, size,
                                      (wc_state **)FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    INST(c);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return (fmi2Status)wc_refuse(CORE, "getDirectionalDerivative: not provided (providesDirectionalDerivative is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return (fmi2Status)wc_refuse(CORE, "setRealInputDerivatives: not supported (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return (fmi2Status)wc_refuse(CORE, "getRealOutputDerivatives: not supported (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    INST(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)wc_do_step(CORE, currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    INST(c);
    return (fmi2Status)wc_refuse(CORE, "cancelStep: doStep is never asynchronous here");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    INST(c);
    (void)s;
    if (!value) return (fmi2Status)wc_refuse(CORE, "getStatus: NULL value pointer");
    wc_log(CORE, WC_DISCARD, "getStatus: doStep is never asynchronous here; no status to report");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    INST(c);
    if (!value) return (fmi2Status)wc_refuse(CORE, "getRealStatus: NULL value pointer");
    if (s != fmi2LastSuccessfulTime) {
        wc_log(CORE, WC_DISCARD, "getRealStatus: only fmi2LastSuccessfulTime is available");
        return fmi2Discard;
    }
    *value = wc_time(CORE);
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    INST(c);
    (void)s;
    (void)value;
    wc_log(CORE, WC_DISCARD, "getIntegerStatus: no integer status is available");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    INST(c);
    if (!value) return (fmi2Status)wc_refuse(CORE, "getBooleanStatus: NULL value pointer");
    if (s != fmi2Terminated) {
        wc_log(CORE, WC_DISCARD, "getBooleanStatus: only fmi2Terminated is available");
        return fmi2Discard;
    }
    *value = fmi2False; /* the controller never asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    INST(c);
    (void)s;
    (void)value;
    wc_log(CORE, WC_DISCARD, "getStringStatus: no string status is available");
    return fmi2Discard;
}
