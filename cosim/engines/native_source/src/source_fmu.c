/* A native (C, Python-free) FMI 2.0 co-simulation FMU of sampled signals: the set-point source of an exported
 * closed loop (cosim/engines/native_source). Every output is piecewise constant on the sampling instants
 * t = T0 + k te: the value of signal s from its change sample k on (source_model.c, generated from Python by
 * cosim.engines.native_source.generate); at time t an output is the value of the last instant at or before t
 * (within 1e-9 te), before T0 the first value, after the last change the last one. The semantics are those of the
 * pythonfmu source cosim/engines/setpoint_slave.py: after initialisation the outputs are the values at the start
 * time, after fmi2DoStep(t, h) those at t + h.
 *
 * Every entry point checks its arguments (NULL pointers, unknown value references, wrong types, calls out of
 * order: Error; a step that does not continue the previous one, a step size that is not finite and > 0: Discard);
 * the FMU state is the phase and the time behind a header (magic, GUID hash, size, FNV-1a checksum). */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "source_model.h"

#define MSG 512
#define TIME_TOL 1e-9
#define STATE_MAGIC 0x57534f5552434531ull /* "WSOURCE1" */

enum { INSTANTIATED = 0, INITIALIZATION = 1, STEPPING = 2, TERMINATED = 3 };
static const char *const PHASE_NAMES[] = {"instantiated", "initialization", "stepping", "terminated"};

typedef struct {
    int32_t phase, setup_done;
    double t_start, t_now;
} persist;

typedef struct {
    uint64_t magic, guid_hash, size, checksum;
    persist s;
} state_t;

typedef struct {
    fmi2CallbackFunctions cb;
    char name[256];
    int logging;
    persist s;
    double values[WS_NSIG]; /* the outputs at s.t_now */
} Inst;

/* ------------------------------------------------------------------------------------------------ */
static const char *category(fmi2Status st) {
    switch (st) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

#if defined(__GNUC__)
__attribute__((format(printf, 3, 4)))
#endif
static fmi2Status say(Inst *inst, fmi2Status st, const char *fmt, ...) {
    char msg[MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (inst->cb.logger && (inst->logging || st >= fmi2Warning))
        inst->cb.logger(inst->cb.componentEnvironment, inst->name, st, category(st), "%s", msg);
    return st;
}

/* the shortest text that reads back as x */
static const char *repr(double x, char *buf, size_t n) {
    if (isnan(x)) return "nan";
    if (isinf(x)) return x > 0 ? "inf" : "-inf";
    for (int prec = 1; prec <= 17; prec++) {
        snprintf(buf, n, "%.*g", prec, x);
        if (strtod(buf, NULL) == x) break;
    }
    return buf;
}

/* the sample index of time t: floor((t - T0) / te + 1e-9), at least 0 (setpoint_slave.py, _at) */
static double sample_of(double t) {
    double k = floor((t - WS_T0) / WS_TE + TIME_TOL);
    return k > 0.0 ? k : 0.0;
}

/* every output at time t: the value of the last change sample <= k (binary search in each signal's changes) */
static void evaluate(Inst *inst, double t) {
    const double k = sample_of(t);
    for (int s = 0; s < WS_NSIG; s++) {
        int lo = ws_offset[s], hi = ws_offset[s + 1] - 1; /* ws_samples[lo] == 0 <= k */
        while (lo < hi) {
            int mid = lo + (hi - lo + 1) / 2;
            if (ws_samples[mid] <= k) lo = mid;
            else hi = mid - 1;
        }
        inst->values[s] = ws_values[lo];
    }
}

static void defaults(Inst *inst) {
    memset(&inst->s, 0, sizeof inst->s);
    inst->s.t_start = inst->s.t_now = WS_T0;
    evaluate(inst, inst->s.t_now);
}

static int close_to(double a, double b, double tol) {
    double d = fabs(a - b), m = fmax(fabs(a), fabs(b));
    return d <= fmax(1e-12 * m, tol);
}

#define INST(c) Inst *inst = (Inst *)(c); if (!inst) return fmi2Error

/* ------------------------------------------------------------------------------------------------ */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};
    INST(c);
    if (nCategories > 0 && !categories) return say(inst, fmi2Error, "setDebugLogging: NULL categories for %zu names", nCategories);
    for (size_t k = 0; k < nCategories; k++) {
        int ok = 0;
        for (size_t q = 0; q < sizeof known / sizeof known[0]; q++) ok |= categories[k] && strcmp(categories[k], known[q]) == 0;
        if (!ok) return say(inst, fmi2Error, "setDebugLogging: unknown log category %s", categories[k] ? categories[k] : "(NULL)");
    }
    inst->logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; /* the signals are compiled in: any unpack path works */
    (void)visible;
    if (!functions) return NULL;
    const char *name = instanceName ? instanceName : "(NULL)";
    const char *why = NULL;
    if (!functions->allocateMemory != !functions->freeMemory) why = "fmi2Instantiate: allocateMemory and freeMemory must be given together";
    else if (!instanceName || !instanceName[0]) why = "fmi2Instantiate: the instance name must be a non-empty string";
    else if (fmuType != fmi2CoSimulation) why = "fmi2Instantiate: this FMU supports co-simulation only";
    else if (!fmuGUID || strcmp(fmuGUID, WS_GUID) != 0) why = "fmi2Instantiate: the GUID is not this FMU's (" WS_GUID ")";
    if (why) {
        if (functions->logger) functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s", why);
        return NULL;
    }
    Inst *inst = (Inst *)(functions->allocateMemory ? functions->allocateMemory(1, sizeof(Inst)) : calloc(1, sizeof(Inst)));
    if (!inst) return NULL;
    memset(inst, 0, sizeof *inst);
    inst->cb = *functions;
    snprintf(inst->name, sizeof inst->name, "%s", instanceName);
    inst->logging = loggingOn ? 1 : 0;
    defaults(inst);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Inst *inst = (Inst *)c;
    if (!inst) return;
    if (inst->cb.freeMemory) inst->cb.freeMemory(inst);
    else free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    char r1[32];
    INST(c);
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (inst->s.phase != INSTANTIATED)
        return say(inst, fmi2Error, "setupExperiment: not allowed in phase '%s' (only before fmi2EnterInitializationMode); ignored",
                   PHASE_NAMES[inst->s.phase]);
    if (!isfinite(startTime))
        return say(inst, fmi2Error, "setupExperiment: start time must be finite, got %s; ignored", repr(startTime, r1, sizeof r1));
    inst->s.setup_done = 1;
    inst->s.t_start = inst->s.t_now = startTime;
    evaluate(inst, startTime);
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    INST(c);
    if (inst->s.phase != INSTANTIATED)
        return say(inst, fmi2Error, "enterInitializationMode: not allowed in phase '%s'; ignored", PHASE_NAMES[inst->s.phase]);
    inst->s.phase = INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    INST(c);
    if (inst->s.phase != INITIALIZATION)
        return say(inst, fmi2Error, "exitInitializationMode: not allowed in phase '%s'; ignored", PHASE_NAMES[inst->s.phase]);
    inst->s.phase = STEPPING;
    inst->s.t_now = inst->s.t_start;
    evaluate(inst, inst->s.t_now);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    INST(c);
    if (inst->s.phase != STEPPING)
        return say(inst, fmi2Error, "terminate: not allowed in phase '%s' (only after exitInitializationMode); ignored",
                   PHASE_NAMES[inst->s.phase]);
    inst->s.phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    INST(c);
    defaults(inst);
    return fmi2OK;
}

/* 0 if the value references are this FMU's Reals, else the reason */
static fmi2Status check_refs(Inst *inst, const char *call, const fmi2ValueReference vr[], size_t nvr, const void *value) {
    if (nvr == 0) return fmi2OK;
    if (!vr) return say(inst, fmi2Error, "%s: NULL value references for %zu values", call, nvr);
    if (!value) return say(inst, fmi2Error, "%s: NULL value array for %zu values", call, nvr);
    for (size_t k = 0; k < nvr; k++)
        if (vr[k] >= WS_NSIG) return say(inst, fmi2Error, "%s: unknown value reference %u (this FMU has 0..%d)", call, (unsigned)vr[k], WS_NSIG - 1);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    INST(c);
    fmi2Status st = check_refs(inst, "getReal", vr, nvr, value);
    if (st != fmi2OK) return st;
    for (size_t k = 0; k < nvr; k++) value[k] = inst->values[vr[k]];
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    INST(c);
    fmi2Status st = check_refs(inst, "setReal", vr, nvr, value);
    if (st != fmi2OK || nvr == 0) return st;
    return say(inst, fmi2Error, "setReal: %s is an output and cannot be set; value not applied", ws_names[vr[0]]);
}

static fmi2Status wrong_type(Inst *inst, const char *call, const char *type, const fmi2ValueReference vr[], size_t nvr) {
    if (nvr == 0) return fmi2OK;
    if (!vr) return say(inst, fmi2Error, "%s: NULL value references for %zu values", call, nvr);
    return say(inst, fmi2Error, "%s: this FMU has no %s variables (value reference %u)", call, type, (unsigned)vr[0]);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    INST(c);
    if (nvr && value) memset(value, 0, nvr * sizeof(fmi2Integer));
    return wrong_type(inst, "getInteger", "Integer", vr, nvr);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    INST(c);
    if (nvr && value) memset(value, 0, nvr * sizeof(fmi2Boolean));
    return wrong_type(inst, "getBoolean", "Boolean", vr, nvr);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    INST(c);
    if (nvr && value) for (size_t k = 0; k < nvr; k++) value[k] = "";
    return wrong_type(inst, "getString", "String", vr, nvr);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    INST(c);
    (void)value;
    return wrong_type(inst, "setInteger", "Integer", vr, nvr);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    INST(c);
    (void)value;
    return wrong_type(inst, "setBoolean", "Boolean", vr, nvr);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    INST(c);
    (void)value;
    return wrong_type(inst, "setString", "String", vr, nvr);
}

/* ------------------------------------------------------------------------------------------------ */
/* FMU state                                                                                        */
/* ------------------------------------------------------------------------------------------------ */
static uint64_t fnv1a(const unsigned char *p, size_t n) {
    uint64_t h = 0xcbf29ce484222325ull;
    for (size_t k = 0; k < n; k++) h = (h ^ p[k]) * 0x100000001b3ull;
    return h;
}

static void seal(state_t *st) {
    st->magic = STATE_MAGIC;
    st->guid_hash = fnv1a((const unsigned char *)WS_GUID, sizeof WS_GUID - 1);
    st->size = sizeof(state_t);
    st->checksum = fnv1a((const unsigned char *)&st->s, sizeof st->s);
}

static const char *invalid(const state_t *st) {
    if (st->magic != STATE_MAGIC) return "not a state of a native signal source FMU";
    if (st->guid_hash != fnv1a((const unsigned char *)WS_GUID, sizeof WS_GUID - 1)) return "a state of another source FMU (its GUID differs)";
    if (st->size != sizeof(state_t)) return "a state of another build of this FMU (its size differs)";
    if (st->checksum != fnv1a((const unsigned char *)&st->s, sizeof st->s)) return "the state is corrupted (checksum)";
    if (st->s.phase < INSTANTIATED || st->s.phase > TERMINATED) return "the state is corrupted (phase)";
    if ((st->s.setup_done != 0 && st->s.setup_done != 1) || !isfinite(st->s.t_start) || !isfinite(st->s.t_now))
        return "the state is corrupted (time)";
    return NULL;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    INST(c);
    if (!FMUstate) return say(inst, fmi2Error, "getFMUstate: NULL state pointer");
    state_t *st = (state_t *)*FMUstate;
    if (st) {
        const char *why = invalid(st);
        if (why) return say(inst, fmi2Error, "getFMUstate: the given state cannot be reused: %s", why);
    } else {
        st = (state_t *)(inst->cb.allocateMemory ? inst->cb.allocateMemory(1, sizeof(state_t)) : calloc(1, sizeof(state_t)));
        if (!st) return say(inst, fmi2Error, "getFMUstate: out of memory");
    }
    memcpy(&st->s, &inst->s, sizeof st->s);
    seal(st);
    *FMUstate = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    INST(c);
    if (!FMUstate) return say(inst, fmi2Error, "setFMUstate: NULL state");
    const char *why = invalid((const state_t *)FMUstate);
    if (why) return say(inst, fmi2Error, "setFMUstate: %s; nothing changed", why);
    memcpy(&inst->s, &((const state_t *)FMUstate)->s, sizeof inst->s);
    evaluate(inst, inst->s.t_now);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    INST(c);
    if (!FMUstate) return say(inst, fmi2Error, "freeFMUstate: NULL state pointer");
    if (*FMUstate) {
        if (inst->cb.freeMemory) inst->cb.freeMemory(*FMUstate);
        else free(*FMUstate);
    }
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    INST(c);
    if (!FMUstate || !size) return say(inst, fmi2Error, "serializedFMUstateSize: NULL %s", FMUstate ? "size pointer" : "state");
    *size = sizeof(state_t);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    INST(c);
    if (!FMUstate || !serializedState) return say(inst, fmi2Error, "serializeFMUstate: NULL %s", FMUstate ? "buffer" : "state");
    if (size != sizeof(state_t))
        return say(inst, fmi2Error, "serializeFMUstate: the buffer must have %zu bytes, got %zu", sizeof(state_t), size);
    const char *why = invalid((const state_t *)FMUstate);
    if (why) return say(inst, fmi2Error, "serializeFMUstate: %s", why);
    memcpy(serializedState, FMUstate, sizeof(state_t));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    INST(c);
    if (!serializedState || !FMUstate) return say(inst, fmi2Error, "deSerializeFMUstate: NULL %s", serializedState ? "state pointer" : "bytes");
    if (size != sizeof(state_t))
        return say(inst, fmi2Error, "deSerializeFMUstate: a state of this FMU has %zu bytes, got %zu", sizeof(state_t), size);
    state_t probe;
    memcpy(&probe, serializedState, sizeof probe);
    const char *why = invalid(&probe);
    if (why) return say(inst, fmi2Error, "deSerializeFMUstate: %s; nothing changed", why);
    state_t *st = (state_t *)(inst->cb.allocateMemory ? inst->cb.allocateMemory(1, sizeof(state_t)) : calloc(1, sizeof(state_t)));
    if (!st) return say(inst, fmi2Error, "deSerializeFMUstate: out of memory");
    memcpy(st, &probe, sizeof probe);
    *FMUstate = st;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------------ */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    INST(c);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return say(inst, fmi2Error, "getDirectionalDerivative: not provided (providesDirectionalDerivative is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return say(inst, fmi2Error, "setRealInputDerivatives: this FMU has no inputs");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return say(inst, fmi2Error, "getRealOutputDerivatives: not supported (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    char r1[32], r2[32];
    INST(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst->s.phase != STEPPING)
        return say(inst, fmi2Error, "doStep: not allowed in phase '%s' (only after exitInitializationMode); ignored",
                   PHASE_NAMES[inst->s.phase]);
    if (!(isfinite(h) && h > 0))
        return say(inst, fmi2Discard, "doStep rejected: step size must be a finite number > 0 s, got %s", repr(h, r1, sizeof r1));
    if (!isfinite(t) || !close_to(t, inst->s.t_now, TIME_TOL * WS_TE))
        return say(inst, fmi2Discard,
                   "doStep rejected: communication point t = %s s does not continue the previous step, which ended at %s s "
                   "(restore a saved state to go back in time)", repr(t, r1, sizeof r1), repr(inst->s.t_now, r2, sizeof r2));
    if (!isfinite(t + h))
        return say(inst, fmi2Discard, "doStep rejected: t + h = %s s is not finite", repr(t + h, r1, sizeof r1));
    inst->s.t_now = t + h;
    evaluate(inst, inst->s.t_now);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    INST(c);
    return say(inst, fmi2Error, "cancelStep: doStep is never asynchronous here");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    INST(c);
    (void)s;
    if (!value) return say(inst, fmi2Error, "getStatus: NULL value pointer");
    return say(inst, fmi2Discard, "getStatus: doStep is never asynchronous here; no status to report");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    INST(c);
    if (!value) return say(inst, fmi2Error, "getRealStatus: NULL value pointer");
    if (s != fmi2LastSuccessfulTime) return say(inst, fmi2Discard, "getRealStatus: only fmi2LastSuccessfulTime is available");
    *value = inst->s.t_now;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    INST(c);
    (void)s; (void)value;
    return say(inst, fmi2Discard, "getIntegerStatus: no integer status is available");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    INST(c);
    if (!value) return say(inst, fmi2Error, "getBooleanStatus: NULL value pointer");
    if (s != fmi2Terminated) return say(inst, fmi2Discard, "getBooleanStatus: only fmi2Terminated is available");
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    INST(c);
    (void)s; (void)value;
    return say(inst, fmi2Discard, "getStringStatus: no string status is available");
}
