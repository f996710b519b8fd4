/* FMI 2.0 Co-Simulation interface of the DriverVehicle model (model.c).
 *
 * Exports every FMI 2.0 common and Co-Simulation function. Model Exchange is not provided. What the
 * FMI 3.0 interface does as well (initialization, the variable checks, the FMU state) is in cosimulation.c.
 * Build: gcc -shared -fPIC -fvisibility=default -I<FMI 2.0 headers> model.c physics.c cosimulation.c
 *        fmi2Functions.c -lm
 */

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cosimulation.h"
#include "fmi2Functions.h"
#include "model.h"

#define MODEL_GUID "{8c4e810f-3df3-4a00-8276-176fa3c9d7e1}"
#define STATE_MAGIC 0x44560001u

typedef enum {
    MODE_INSTANTIATED,
    MODE_INITIALIZATION,
    MODE_STEP_COMPLETE,
    MODE_TERMINATED,
    MODE_ERROR
} Mode;

typedef struct {
    char *instance_name;
    fmi2CallbackFunctions callbacks;
    fmi2Boolean logging_on;
    Mode mode;
    ModelData data;
} Instance;

/* Pass `text` as the logger's message with no variadic arguments (importers written in other
 * languages often cannot read those); a '%' in it is doubled so that a printf-style logger prints it. */
static void send_log(const fmi2CallbackFunctions *callbacks, fmi2String instance_name, fmi2Status status,
                     const char *category, const char *text) {
    char escaped[512];
    if (!callbacks || !callbacks->logger) return;
    cosim_log_text(text, escaped, sizeof(escaped));
    callbacks->logger(callbacks->componentEnvironment, instance_name, status, category, escaped);
}

static void log_message(Instance *inst, fmi2Status status, const char *category, const char *text) {
    if (!inst) return;
    if (status == fmi2OK && !inst->logging_on) return;
    send_log(&inst->callbacks, inst->instance_name, status, category, text);
}

static fmi2Status error(Instance *inst, const char *text) {
    log_message(inst, fmi2Error, "logStatusError", text);
    return fmi2Error;
}

/* fmi2OK, or fmi2Error with "<function>: <problem>" logged (the results of cosimulation.c). */
static fmi2Status result(Instance *inst, const char *function, const char *problem) {
    char text[200];
    if (!problem) return fmi2OK;
    snprintf(text, sizeof(text), "%s: %s", function, problem);
    return error(inst, text);
}

static fmi2Status not_supported(fmi2Component c, const char *function) {
    char text[160];
    snprintf(text, sizeof(text), "%s is not supported by DriverVehicle", function);
    return error((Instance *)c, text);
}

/* ------------------------------------------------------------------------------------ common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    if (!c) return fmi2Error;
    ((Instance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !instanceName) return NULL;
    if (fmuType != fmi2CoSimulation) {
        send_log(functions, instanceName, fmi2Error, "logStatusError", "DriverVehicle supports Co-Simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        char text[200];
        snprintf(text, sizeof(text), "GUID %s does not match this binary (%s)", fmuGUID ? fmuGUID : "(null)",
                 MODEL_GUID);
        send_log(functions, instanceName, fmi2Error, "logStatusError", text);
        return NULL;
    }
    inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->instance_name = cosim_copy_name(instanceName);
    if (!inst->instance_name) {
        free(inst);
        return NULL;
    }
    inst->callbacks = *functions;
    inst->logging_on = loggingOn;
    inst->mode = MODE_INSTANTIATED;
    model_set_defaults(&inst->data);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return;
    free(inst->instance_name);
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_INSTANTIATED) return error(inst, "fmi2SetupExperiment: only after fmi2Instantiate");
    inst->data.time_s = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_INSTANTIATED) return error(inst, "fmi2EnterInitializationMode: wrong state");
    inst->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    char message[200];
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_INITIALIZATION) return error(inst, "fmi2ExitInitializationMode: wrong state");
    if (cosim_initialize(&inst->data, message, sizeof(message))) {
        inst->mode = MODE_ERROR;
        return error(inst, message);
    }
    inst->mode = MODE_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    inst->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    model_set_defaults(&inst->data);
    inst->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------ get and set */

static fmi2Status wrong_type(Instance *inst, const char *function, fmi2ValueReference vr, const char *type) {
    char text[160];
    snprintf(text, sizeof(text), "%s: value reference %u (%s) is not a %s variable", function, vr,
             model_variable_name(vr), type);
    return error(inst, text);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        double *p = model_variable(&inst->data, vr[i], NULL);
        if (cosim_is_boolean(vr[i])) return wrong_type(inst, "fmi2GetReal", vr[i], "Real");
        if (!p) {
            char text[96];
            snprintf(text, sizeof(text), "fmi2GetReal: unknown value reference %u", vr[i]);
            return error(inst, text);
        }
        value[i] = *p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    int parameters_fixed;
    if (!inst) return fmi2Error;
    parameters_fixed = inst->mode != MODE_INSTANTIATED && inst->mode != MODE_INITIALIZATION;
    for (i = 0; i < nvr; i++) {
        char problem[160];
        double *p;
        if (cosim_is_boolean(vr[i])) return wrong_type(inst, "fmi2SetReal", vr[i], "Real");
        p = cosim_settable_real(&inst->data, vr[i], model_variable_name(vr[i]), parameters_fixed, problem,
                                sizeof(problem));
        if (!p) return result(inst, "fmi2SetReal", problem);
        *p = value[i];
    }
    return fmi2OK;
}

static fmi2Status no_variables(fmi2Component c, size_t nvr, const char *function) {
    char text[120];
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    snprintf(text, sizeof(text), "%s: DriverVehicle has no variables of this type", function);
    return error((Instance *)c, text);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return no_variables(c, nvr, "fmi2GetInteger");
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (!cosim_is_boolean(vr[i])) return wrong_type(inst, "fmi2GetBoolean", vr[i], "Boolean");
        value[i] = *model_variable(&inst->data, vr[i], NULL) >= 0.5 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_variables(c, nvr, "fmi2GetString");
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return no_variables(c, nvr, "fmi2SetInteger");
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (!inst) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (!cosim_is_boolean(vr[i])) return wrong_type(inst, "fmi2SetBoolean", vr[i], "Boolean");
        *model_variable(&inst->data, vr[i], NULL) = value[i] ? 1.0 : 0.0;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_variables(c, nvr, "fmi2SetString");
}

/* -------------------------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = (Instance *)c;
    if (!inst || !FMUstate) return fmi2Error;
    return result(inst, "fmi2GetFMUstate", cosim_state_get(FMUstate, STATE_MAGIC, &inst->data));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    return result(inst, "fmi2SetFMUstate", cosim_state_set(FMUstate, STATE_MAGIC, &inst->data));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    if (!c || !FMUstate) return fmi2Error;
    cosim_state_free(FMUstate);
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    if (!c || !size) return fmi2Error;
    *size = cosim_state_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    return result(inst, "fmi2SerializeFMUstate", cosim_state_serialize(FMUstate, STATE_MAGIC, serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *inst = (Instance *)c;
    if (!inst || !FMUstate) return fmi2Error;
    return result(inst, "fmi2DeSerializeFMUstate",
                  cosim_state_deserialize(serializedState, size, STATE_MAGIC, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return not_supported(c, "fmi2GetDirectionalDerivative");
}

/* ---------------------------------------------------------------------------- Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return not_supported(c, "fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return not_supported(c, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    char message[200];
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (inst->mode != MODE_STEP_COMPLETE) return error(inst, "fmi2DoStep: not initialized or already failed");
    (void)currentCommunicationPoint; /* the model keeps its own time; steps are contiguous */
    if (model_do_step(&inst->data, communicationStepSize, message, sizeof(message))) {
        inst->mode = MODE_ERROR;
        return error(inst, message);
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return not_supported(c, "fmi2CancelStep (steps never run asynchronously)"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    if (!c) return fmi2Error;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = (Instance *)c;
    if (!inst || !value) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->data.time_s;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    if (!c) return fmi2Error;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *inst = (Instance *)c;
    if (!inst || !value) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    if (!c) return fmi2Error;
    return fmi2Discard;
}
