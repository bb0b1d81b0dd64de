/* fmi2.c: the FMI 2.0 API (Model Exchange and Co-Simulation), written once.
 *
 * Every function checks its arguments and the instance's state, logs the reason
 * and returns fmi2Error instead of crashing. The physics lives in model.c. There is
 * no global state: any number of instances can live in one process.
 *
 * The FMI 2.0 headers (fmi2Functions.h and friends, 2-clause BSD, Modelica
 * Association) are not copied here; the build takes them from fmpy's c-code folder.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

enum {
    S_INSTANTIATED = 1 << 0,
    S_INIT = 1 << 1,
    S_EVENT = 1 << 2,
    S_CONT = 1 << 3,
    S_STEP = 1 << 4,
    S_TERMINATED = 1 << 5,
    S_ERROR = 1 << 6,
};
#define S_ANY (S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP | S_TERMINATED | S_ERROR)
#define S_LIVE (S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP | S_TERMINATED)
#define S_RUNNING (S_INIT | S_EVENT | S_CONT | S_STEP)
/* getters stay allowed in the error state, to look at the last good state (FMI 2.0) */
#define S_READ (S_LIVE | S_ERROR)

#define SNAPSHOT_MAGIC 0x464c5950u /* "FLYP" */

typedef struct {
    unsigned int magic;
    unsigned int size;
    ModelData m;
    int mode;
    int terminated; /* CS: doStep stopped at a drop */
    int type;       /* fmi2Type of the instance it was taken from */
} Snapshot;

typedef struct {
    ModelData m;
    int mode;
    int terminated;
    fmi2Type type;
    fmi2CallbackFunctions cb;
    int logging_on;
    char name[128];
} Instance;

static const char *mode_name(int mode)
{
    switch (mode) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_EVENT: return "EventMode";
    case S_CONT: return "ContinuousTimeMode";
    case S_STEP: return "StepComplete";
    case S_TERMINATED: return "Terminated";
    case S_ERROR: return "Error";
    default: return "unknown";
    }
}

static void logmsg(Instance *c, fmi2Status status, const char *category, const char *fmt, ...)
{
    if (!c || !c->cb.logger) return;
    if (status < fmi2Discard && !c->logging_on) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    /* The logger treats the message as a printf format. Pass the finished text with
     * every '%' doubled and no arguments: then a logger that formats prints it right,
     * and one that cannot read variadic arguments (ctypes) still gets readable text. */
    char esc[2 * sizeof buf];
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; i++) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = '\0';
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, esc);
}

/* Check the instance and that its mode is in `allowed`. */
static int bad_state(Instance *c, const char *fn, int allowed)
{
    if (!c) return 1;
    if (!(c->mode & allowed)) {
        logmsg(c, fmi2Error, "logStatusError", "%s: not allowed in state %s", fn,
               mode_name(c->mode));
        return 1;
    }
    return 0;
}

static fmi2Status fail(Instance *c, const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    logmsg(c, fmi2Error, "logStatusError", "%s", buf);
    return fmi2Error;
}

#define CHECK(fn, allowed)                                                                 \
    Instance *c = (Instance *)component;                                                   \
    if (bad_state(c, fn, allowed)) return fmi2Error

#define CHECK_PTR(fn, p, n)                                                                \
    if ((n) > 0 && !(p)) return fail(c, "%s: %s is NULL", fn, #p)

/* ---------------------------------------------------------------- common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[])
{
    CHECK("fmi2SetDebugLogging", S_ANY);
    CHECK_PTR("fmi2SetDebugLogging", categories, nCategories);
    for (size_t i = 0; i < nCategories; i++) {
        const char *k = categories[i];
        if (!k || (strcmp(k, "logEvents") && strcmp(k, "logStatusError") && strcmp(k, "logAll")))
            return fail(c, "fmi2SetDebugLogging: unknown log category \"%s\"", k ? k : "(null)");
    }
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.cb = *functions;
    tmp.logging_on = loggingOn ? 1 : 0;
    snprintf(tmp.name, sizeof tmp.name, "%s", instanceName ? instanceName : "");
    if (!instanceName || !instanceName[0]) {
        logmsg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: instanceName is empty");
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        logmsg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: unknown fmuType %d",
               (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, FP_GUID) != 0) {
        logmsg(&tmp, fmi2Error, "logStatusError",
               "fmi2Instantiate: GUID \"%s\" does not match this binary's \"%s\"",
               fmuGUID ? fmuGUID : "(null)", FP_GUID);
        return NULL;
    }
    Instance *c = functions->allocateMemory ? functions->allocateMemory(1, sizeof *c)
                                            : calloc(1, sizeof *c);
    if (!c) {
        logmsg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    memcpy(c, &tmp, sizeof tmp);
    c->type = fmuType;
    model_defaults(&c->m);
    c->mode = S_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component component)
{
    Instance *c = (Instance *)component;
    if (!c) return;
    if (c->cb.freeMemory) c->cb.freeMemory(c);
    else if (!c->cb.allocateMemory) free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CHECK("fmi2SetupExperiment", S_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance;
    if (!isfinite(startTime)) return fail(c, "fmi2SetupExperiment: startTime is not finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return fail(c, "fmi2SetupExperiment: stopTime %g < startTime %g", stopTime, startTime);
    c->m.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component)
{
    CHECK("fmi2EnterInitializationMode", S_INSTANTIATED);
    c->mode = S_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component)
{
    CHECK("fmi2ExitInitializationMode", S_INIT);
    char msg[400];
    if (model_validate(&c->m, msg, sizeof msg)) {
        c->mode = S_ERROR;
        return fail(c, "fmi2ExitInitializationMode: %s", msg);
    }
    model_initialize(&c->m);
    c->terminated = 0;
    c->mode = c->type == fmi2ModelExchange ? S_EVENT : S_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component)
{
    CHECK("fmi2Terminate", S_EVENT | S_CONT | S_STEP);
    c->mode = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component)
{
    CHECK("fmi2Reset", S_ANY);
    model_defaults(&c->m);
    c->terminated = 0;
    c->mode = S_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ get and set */

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    CHECK("fmi2GetReal", S_READ);
    CHECK_PTR("fmi2GetReal", vr, nvr);
    CHECK_PTR("fmi2GetReal", value, nvr);
    int calc = 0, der = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_REAL)
            return fail(c, "fmi2GetReal: no Real variable with value reference %u", vr[i]);
        calc |= FP_REAL_KIND[vr[i]] == 'c';
        der |= FP_REAL_KIND[vr[i]] == 'd';
    }
    if (calc || der) model_calculate(&c->m, der);
    for (size_t i = 0; i < nvr; i++) value[i] = c->m.real[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    CHECK("fmi2GetInteger", S_LIVE);
    (void)value;
    if (nvr > 0) return fail(c, "fmi2GetInteger: the model has no Integer variables");
    (void)vr;
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    CHECK("fmi2GetBoolean", S_READ);
    CHECK_PTR("fmi2GetBoolean", vr, nvr);
    CHECK_PTR("fmi2GetBoolean", value, nvr);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_BOOL)
            return fail(c, "fmi2GetBoolean: no Boolean variable with value reference %u", vr[i]);
        value[i] = c->m.boolean[vr[i]] ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    CHECK("fmi2GetString", S_READ);
    CHECK_PTR("fmi2GetString", vr, nvr);
    CHECK_PTR("fmi2GetString", value, nvr);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_STRING)
            return fail(c, "fmi2GetString: no String variable with value reference %u", vr[i]);
        value[i] = FP_STRING_CHOICES[vr[i]][c->m.string[vr[i]]];
    }
    return fmi2OK;
}

/* May variable kind k be set in mode? p parameter, s state start, i input. */
static int settable(char k, int mode)
{
    switch (k) {
    case 'p':
    case 's': return (mode & (S_INSTANTIATED | S_INIT)) != 0;
    case 'i': return (mode & (S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP)) != 0;
    default: return 0;
    }
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    CHECK("fmi2SetReal", S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP);
    CHECK_PTR("fmi2SetReal", vr, nvr);
    CHECK_PTR("fmi2SetReal", value, nvr);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_REAL)
            return fail(c, "fmi2SetReal: no Real variable with value reference %u", vr[i]);
        const char k = FP_REAL_KIND[vr[i]];
        if (!settable(k, c->mode))
            return fail(c, "fmi2SetReal: %s cannot be set in state %s", FP_REAL_NAME[vr[i]],
                        mode_name(c->mode));
        if (!isfinite(value[i]))
            return fail(c, "fmi2SetReal: %s = %g is not a finite number", FP_REAL_NAME[vr[i]],
                        value[i]);
    }
    for (size_t i = 0; i < nvr; i++) c->m.real[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    CHECK("fmi2SetInteger", S_LIVE);
    (void)vr;
    (void)value;
    if (nvr > 0) return fail(c, "fmi2SetInteger: the model has no Integer variables");
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    CHECK("fmi2SetBoolean", S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP);
    CHECK_PTR("fmi2SetBoolean", vr, nvr);
    CHECK_PTR("fmi2SetBoolean", value, nvr);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_BOOL)
            return fail(c, "fmi2SetBoolean: no Boolean variable with value reference %u", vr[i]);
        if (!settable(FP_BOOL_KIND[vr[i]], c->mode))
            return fail(c, "fmi2SetBoolean: %s cannot be set in state %s", FP_BOOL_NAME[vr[i]],
                        mode_name(c->mode));
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VRB_pendulum_held) model_set_held(&c->m, value[i] != fmi2False);
        else c->m.boolean[vr[i]] = value[i] != fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    CHECK("fmi2SetString", S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_STEP);
    CHECK_PTR("fmi2SetString", vr, nvr);
    CHECK_PTR("fmi2SetString", value, nvr);
    int choice[64];
    if (nvr > sizeof choice / sizeof choice[0])
        return fail(c, "fmi2SetString: %zu values, at most %zu at once", nvr,
                    sizeof choice / sizeof choice[0]);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= FP_N_STRING)
            return fail(c, "fmi2SetString: no String variable with value reference %u", vr[i]);
        const char *name = FP_STRING_NAME[vr[i]];
        if (!settable('p', c->mode))
            return fail(c, "fmi2SetString: %s cannot be set in state %s", name,
                        mode_name(c->mode));
        if (!value[i]) return fail(c, "fmi2SetString: %s = NULL", name);
        const char *const *choices = FP_STRING_CHOICES[vr[i]];
        choice[i] = -1;
        char known[200] = "";
        size_t k = 0;
        for (int j = 0; j < 8 && choices[j]; j++) {
            if (strcmp(value[i], choices[j]) == 0) choice[i] = j;
            if (k < sizeof known)
                k += (size_t)snprintf(known + k, sizeof known - k, "%s%s", j ? ", " : "",
                                      choices[j]);
        }
        if (choice[i] < 0)
            return fail(c, "fmi2SetString: %s = \"%.60s\" is not one of: %s", name, value[i],
                        known);
    }
    for (size_t i = 0; i < nvr; i++) c->m.string[vr[i]] = choice[i];
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state */

static void *mem_alloc(Instance *c, size_t n)
{
    return c->cb.allocateMemory ? c->cb.allocateMemory(1, n) : calloc(1, n);
}

static void mem_free(Instance *c, void *p)
{
    if (c->cb.freeMemory) c->cb.freeMemory(p);
    else if (!c->cb.allocateMemory) free(p);
}

static void snapshot_take(const Instance *c, Snapshot *s)
{
    s->magic = SNAPSHOT_MAGIC;
    s->size = (unsigned int)sizeof *s;
    s->m = c->m;
    s->mode = c->mode;
    s->terminated = c->terminated;
    s->type = (int)c->type;
}

/* Is s a state of this FMU that may be set: the right layout, a mode of its interface,
 * and a model state that passes the same checks as a parameter set? */
static int snapshot_ok(Instance *c, const char *fn, const Snapshot *s)
{
    if (!s || s->magic != SNAPSHOT_MAGIC || s->size != sizeof *s) {
        fail(c, "%s: not a state of this FMU", fn);
        return 0;
    }
    int modes = S_INSTANTIATED | S_INIT | S_TERMINATED;
    if (s->type == fmi2ModelExchange) modes |= S_EVENT | S_CONT;
    else if (s->type == fmi2CoSimulation) modes |= S_STEP;
    else {
        fail(c, "%s: the state's fmuType %d is neither Model Exchange nor Co-Simulation", fn,
             s->type);
        return 0;
    }
    if (!(s->mode & modes) || (s->mode & (s->mode - 1)) ||
        (s->terminated != 0 && s->terminated != 1)) {
        fail(c, "%s: the state's mode %d (terminated %d) is not one it can be taken in", fn,
             s->mode, s->terminated);
        return 0;
    }
    char msg[400];
    if (model_validate_state(&s->m, !(s->mode & (S_INSTANTIATED | S_INIT)), msg, sizeof msg)) {
        fail(c, "%s: refused: %s", fn, msg);
        return 0;
    }
    return 1;
}

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *state)
{
    CHECK("fmi2GetFMUstate", S_LIVE);
    CHECK_PTR("fmi2GetFMUstate", state, 1);
    Snapshot *s = *state ? (Snapshot *)*state : mem_alloc(c, sizeof *s);
    if (!s) return fail(c, "fmi2GetFMUstate: out of memory");
    snapshot_take(c, s);
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate state)
{
    CHECK("fmi2SetFMUstate", S_READ); /* also the way out of the error state */
    const Snapshot *s = (const Snapshot *)state;
    if (!snapshot_ok(c, "fmi2SetFMUstate", s)) return fmi2Error;
    if (s->type != (int)c->type) /* its mode belongs to the other interface */
        return fail(c, "fmi2SetFMUstate: a %s state cannot be set in a %s instance",
                    s->type == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation",
                    c->type == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation");
    c->m = s->m;
    c->m.cos_max_angle = cos(c->m.real[VR_max_pendulum_angle]);
    c->mode = s->mode;
    c->terminated = s->terminated;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *state)
{
    CHECK("fmi2FreeFMUstate", S_ANY);
    if (!state) return fail(c, "fmi2FreeFMUstate: state is NULL");
    if (*state) mem_free(c, *state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate state,
                                      size_t *size)
{
    CHECK("fmi2SerializedFMUstateSize", S_ANY);
    (void)state;
    CHECK_PTR("fmi2SerializedFMUstateSize", size, 1);
    *size = sizeof(Snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate state,
                                 fmi2Byte serializedState[], size_t size)
{
    CHECK("fmi2SerializeFMUstate", S_ANY);
    const Snapshot *s = (const Snapshot *)state;
    if (!s || s->magic != SNAPSHOT_MAGIC) return fail(c, "fmi2SerializeFMUstate: bad state");
    CHECK_PTR("fmi2SerializeFMUstate", serializedState, 1);
    if (size < sizeof *s)
        return fail(c, "fmi2SerializeFMUstate: buffer of %zu bytes, need %zu", size, sizeof *s);
    memcpy(serializedState, s, sizeof *s);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *state)
{
    CHECK("fmi2DeSerializeFMUstate", S_ANY);
    CHECK_PTR("fmi2DeSerializeFMUstate", serializedState, 1);
    CHECK_PTR("fmi2DeSerializeFMUstate", state, 1);
    Snapshot tmp;
    if (size != sizeof tmp)
        return fail(c, "fmi2DeSerializeFMUstate: %zu bytes, expected %zu", size, sizeof tmp);
    memcpy(&tmp, serializedState, sizeof tmp);
    if (tmp.magic != SNAPSHOT_MAGIC || tmp.size != sizeof tmp)
        return fail(c, "fmi2DeSerializeFMUstate: not a serialised state of this FMU");
    if (!snapshot_ok(c, "fmi2DeSerializeFMUstate", &tmp)) return fmi2Error;
    Snapshot *s = *state ? (Snapshot *)*state : mem_alloc(c, sizeof *s);
    if (!s) return fail(c, "fmi2DeSerializeFMUstate: out of memory");
    *s = tmp;
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component,
                                        const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    CHECK("fmi2GetDirectionalDerivative", S_ANY);
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown,
        (void)dvUnknown;
    return fail(c, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative "
                   "is false)");
}

/* ------------------------------------------------------------------ Model Exchange */

fmi2Status fmi2EnterEventMode(fmi2Component component)
{
    CHECK("fmi2EnterEventMode", S_EVENT | S_CONT);
    c->mode = S_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component component, fmi2EventInfo *info)
{
    CHECK("fmi2NewDiscreteStates", S_EVENT);
    CHECK_PTR("fmi2NewDiscreteStates", info, 1);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    if (c->m.states_changed) { /* pendulum_held zeroed the pendulum rates */
        info->valuesOfContinuousStatesChanged = fmi2True;
        c->m.states_changed = 0;
    }
    if (!c->m.boolean[VRB_pendulum_dropped] &&
        model_event_indicator(&c->m, model_states_c(&c->m)) <= 0.0) {
        model_latch_drop(&c->m);
        info->valuesOfContinuousStatesChanged = fmi2True;
        logmsg(c, fmi2OK, "logEvents", "pendulum dropped at t = %.9g s", c->m.time);
        if (c->m.boolean[VRB_terminate_on_drop]) {
            info->terminateSimulation = fmi2True;
            c->terminated = 1;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component component)
{
    CHECK("fmi2EnterContinuousTimeMode", S_EVENT);
    c->mode = S_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component component,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    CHECK("fmi2CompletedIntegratorStep", S_CONT);
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK_PTR("fmi2CompletedIntegratorStep", enterEventMode, 1);
    CHECK_PTR("fmi2CompletedIntegratorStep", terminateSimulation, 1);
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component component, fmi2Real time)
{
    CHECK("fmi2SetTime", S_EVENT | S_CONT);
    if (!isfinite(time)) return fail(c, "fmi2SetTime: time %g is not finite", time);
    c->m.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component component, const fmi2Real x[], size_t nx)
{
    CHECK("fmi2SetContinuousStates", S_EVENT | S_CONT);
    CHECK_PTR("fmi2SetContinuousStates", x, nx);
    if (nx != FP_N_STATES)
        return fail(c, "fmi2SetContinuousStates: nx = %zu, the model has %d states", nx,
                    FP_N_STATES);
    for (size_t i = 0; i < nx; i++)
        if (!isfinite(x[i]))
            return fail(c, "fmi2SetContinuousStates: %s = %g is not finite",
                        FP_REAL_NAME[FP_STATE_VR0 + i], x[i]);
    memcpy(model_states(&c->m), x, nx * sizeof *x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component component, fmi2Real derivatives[], size_t nx)
{
    CHECK("fmi2GetDerivatives", S_INIT | S_EVENT | S_CONT | S_TERMINATED);
    CHECK_PTR("fmi2GetDerivatives", derivatives, nx);
    if (nx != FP_N_STATES)
        return fail(c, "fmi2GetDerivatives: nx = %zu, the model has %d states", nx, FP_N_STATES);
    model_derivatives(&c->m, model_states_c(&c->m), derivatives);
    for (size_t i = 0; i < nx; i++)
        if (!isfinite(derivatives[i])) {
            c->mode = S_ERROR;
            return fail(c, "fmi2GetDerivatives: der(%s) = %g is not finite at t = %.9g s (the "
                        "state is out of any physical range); the instance is in the error "
                        "state", FP_REAL_NAME[FP_STATE_VR0 + i], derivatives[i], c->m.time);
        }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component component, fmi2Real eventIndicators[], size_t ni)
{
    CHECK("fmi2GetEventIndicators", S_INIT | S_EVENT | S_CONT | S_TERMINATED);
    CHECK_PTR("fmi2GetEventIndicators", eventIndicators, ni);
    if (ni != FP_N_EVENT_INDICATORS)
        return fail(c, "fmi2GetEventIndicators: ni = %zu, the model has %d", ni,
                    FP_N_EVENT_INDICATORS);
    eventIndicators[0] = c->m.boolean[VRB_pendulum_dropped]
                             ? 1.0
                             : model_event_indicator(&c->m, model_states_c(&c->m));
    if (!isfinite(eventIndicators[0])) {
        c->mode = S_ERROR;
        return fail(c, "fmi2GetEventIndicators: the drop indicator is %g at t = %.9g s; the "
                    "instance is in the error state", eventIndicators[0], c->m.time);
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component component, fmi2Real x[], size_t nx)
{
    CHECK("fmi2GetContinuousStates", S_READ);
    CHECK_PTR("fmi2GetContinuousStates", x, nx);
    if (nx != FP_N_STATES)
        return fail(c, "fmi2GetContinuousStates: nx = %zu, the model has %d states", nx,
                    FP_N_STATES);
    memcpy(x, model_states_c(&c->m), nx * sizeof *x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component component, fmi2Real x_nominal[],
                                             size_t nx)
{
    CHECK("fmi2GetNominalsOfContinuousStates", S_LIVE);
    CHECK_PTR("fmi2GetNominalsOfContinuousStates", x_nominal, nx);
    if (nx != FP_N_STATES)
        return fail(c, "fmi2GetNominalsOfContinuousStates: nx = %zu, the model has %d states",
                    nx, FP_N_STATES);
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ------------------------------------------------------------------ Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    CHECK("fmi2SetRealInputDerivatives", S_ANY);
    (void)vr, (void)nvr, (void)order, (void)value;
    return fail(c, "fmi2SetRealInputDerivatives: inputs are held constant over a step "
                   "(canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[])
{
    CHECK("fmi2GetRealOutputDerivatives", S_ANY);
    (void)vr, (void)nvr, (void)order, (void)value;
    return fail(c, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder 0)");
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint)
{
    CHECK("fmi2DoStep", S_STEP);
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    if (c->terminated)
        return fail(c, "fmi2DoStep: the simulation terminated at the drop, t = %.9g s",
                    c->m.drop_time);
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize))
        return fail(c, "fmi2DoStep: communicationStepSize = %g must be > 0",
                    communicationStepSize);
    const double t = c->m.time;
    if (!(fabs(currentCommunicationPoint - t) <= 1e-9 * (1.0 + fabs(t))))
        return fail(c, "fmi2DoStep: currentCommunicationPoint = %.17g is not the FMU time %.17g",
                    currentCommunicationPoint, t);
    c->m.time = currentCommunicationPoint;
    const int was_dropped = c->m.boolean[VRB_pendulum_dropped];
    char msg[300];
    switch (model_do_step(&c->m, communicationStepSize, msg, sizeof msg)) {
    case FP_STEP_OK: break;
    case FP_STEP_DROPPED:
        c->terminated = 1;
        logmsg(c, fmi2Discard, "logEvents",
               "fmi2DoStep: pendulum dropped at t = %.9g s (terminate_on_drop)",
               c->m.drop_time);
        return fmi2Discard;
    case FP_STEP_TOO_LONG:
        return fail(c, "fmi2DoStep: %s: take shorter communication steps", msg);
    default: /* FP_STEP_NONFINITE: the physics broke down, the state is kept at the last good */
        c->mode = S_ERROR;
        return fail(c, "fmi2DoStep: %s; the instance is in the error state, with the last "
                    "finite state at t = %.9g s (fmi2Reset or fmi2SetFMUstate)", msg, c->m.time);
    }
    if (!was_dropped && c->m.boolean[VRB_pendulum_dropped])
        logmsg(c, fmi2OK, "logEvents", "pendulum dropped at t = %.9g s", c->m.drop_time);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component component)
{
    CHECK("fmi2CancelStep", S_ANY);
    return fail(c, "fmi2CancelStep: doStep is synchronous, nothing to cancel");
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value)
{
    CHECK("fmi2GetStatus", S_LIVE);
    (void)value;
    return fail(c, "fmi2GetStatus: status kind %d not provided", (int)s);
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value)
{
    CHECK("fmi2GetRealStatus", S_READ);
    CHECK_PTR("fmi2GetRealStatus", value, 1);
    if (s != fmi2LastSuccessfulTime)
        return fail(c, "fmi2GetRealStatus: status kind %d not provided", (int)s);
    *value = c->m.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Integer *value)
{
    CHECK("fmi2GetIntegerStatus", S_LIVE);
    (void)value;
    return fail(c, "fmi2GetIntegerStatus: status kind %d not provided", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Boolean *value)
{
    CHECK("fmi2GetBooleanStatus", S_READ);
    CHECK_PTR("fmi2GetBooleanStatus", value, 1);
    if (s != fmi2Terminated)
        return fail(c, "fmi2GetBooleanStatus: status kind %d not provided", (int)s);
    *value = c->terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s,
                               fmi2String *value)
{
    CHECK("fmi2GetStringStatus", S_LIVE);
    (void)value;
    return fail(c, "fmi2GetStringStatus: status kind %d not provided", (int)s);
}
