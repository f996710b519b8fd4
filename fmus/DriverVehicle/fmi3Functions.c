/* FMI 3.0 Co-Simulation interface of the DriverVehicle model (model.c), beside fmi2Functions.c.
 *
 * The same model functions as the FMI 2.0 interface, behind the FMI 3.0 API: Float64 for the Real
 * variables, Boolean for driver_enable, the independent variable `time` at value reference 0.
 * Exports every function that fmi3Functions.h declares; Model Exchange, Scheduled Execution, event
 * mode, clocks and the types the model has no variables of return fmi3Error with a log line. What the
 * FMI 2.0 interface does as well (initialization, the variable checks, the FMU state) is in cosimulation.c.
 * Build: gcc -shared -fPIC -fvisibility=default -I<FMI 3.0 headers> model.c physics.c cosimulation.c
 *        fmi3Functions.c -lm
 */

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cosimulation.h"
#include "fmi3Functions.h"
#include "model.h"

#define MODEL_TOKEN "{8c4e810f-3df3-4a00-8276-176fa3c9d7e1}"
#define STATE_MAGIC 0x44560003u
#define VR_TIME 0

typedef enum {
    MODE_INSTANTIATED,
    MODE_INITIALIZATION,
    MODE_STEP,
    MODE_TERMINATED,
    MODE_ERROR
} Mode;

typedef struct {
    char *instance_name;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
    fmi3Boolean logging_on;
    Mode mode;
    ModelData data;
} Instance;

/* Pass `text` with no format arguments; '%' is doubled for loggers that treat it as a format. */
static void send_log(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment environment, fmi3Status status,
                     const char *category, const char *text) {
    char escaped[512];
    if (!log_message) return;
    cosim_log_text(text, escaped, sizeof(escaped));
    log_message(environment, status, category, escaped);
}

static fmi3Status error(Instance *inst, const char *text) {
    if (inst) send_log(inst->log_message, inst->environment, fmi3Error, "logStatusError", text);
    return fmi3Error;
}

/* fmi3OK, or fmi3Error with "<function>: <problem>" logged (the results of cosimulation.c). */
static fmi3Status result(Instance *inst, const char *function, const char *problem) {
    char text[200];
    if (!problem) return fmi3OK;
    snprintf(text, sizeof(text), "%s: %s", function, problem);
    return error(inst, text);
}

static fmi3Status not_supported(fmi3Instance instance, const char *function) {
    char text[200];
    snprintf(text, sizeof(text), "%s is not supported by DriverVehicle", function);
    return error((Instance *)instance, text);
}

/* The functions DriverVehicle does not provide, by their parameters: each logs "<function> (<why>) is
 * not supported by DriverVehicle" and returns fmi3Error. CONST is `const` for a setter's arrays. */
#define NOT_SUPPORTED(NAME, WHY)                                                                            \
    fmi3Status fmi3##NAME(fmi3Instance instance) { return not_supported(instance, "fmi3" #NAME " (" WHY ")"); }
#define NO_DERIVATIVES(NAME)                                                                                \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,     \
                          const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],      \
                          size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {                   \
        (void)unknowns;                                                                                     \
        (void)nUnknowns;                                                                                    \
        (void)knowns;                                                                                       \
        (void)nKnowns;                                                                                      \
        (void)seed;                                                                                         \
        (void)nSeed;                                                                                        \
        (void)sensitivity;                                                                                  \
        (void)nSensitivity;                                                                                 \
        return not_supported(instance, "fmi3" #NAME);                                                       \
    }
#define NO_CLOCK_DECIMAL(NAME, CONST)                                                                       \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST fmi3Float64 values[]) {                            \
        (void)valueReferences;                                                                              \
        (void)nValueReferences;                                                                             \
        (void)values;                                                                                       \
        return not_supported(instance, "fmi3" #NAME " (no clocks)");                                        \
    }
#define NO_CLOCK_FRACTION(NAME, CONST)                                                                      \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST fmi3UInt64 counters[],                             \
                          CONST fmi3UInt64 resolutions[]) {                                                 \
        (void)valueReferences;                                                                              \
        (void)nValueReferences;                                                                             \
        (void)counters;                                                                                     \
        (void)resolutions;                                                                                  \
        return not_supported(instance, "fmi3" #NAME " (no clocks)");                                        \
    }
#define NO_MODEL_EXCHANGE(NAME, CONST)                                                                      \
    fmi3Status fmi3##NAME(fmi3Instance instance, CONST fmi3Float64 values[], size_t nValues) {              \
        (void)values;                                                                                       \
        (void)nValues;                                                                                      \
        return not_supported(instance, "fmi3" #NAME " (Co-Simulation only)");                               \
    }

static fmi3Status wrong_type(Instance *inst, const char *function, fmi3ValueReference vr, const char *type) {
    char text[160];
    snprintf(text, sizeof(text), "%s: value reference %u (%s) is not a %s variable", function, vr,
             vr == VR_TIME ? "time" : model_variable_name(vr), type);
    return error(inst, text);
}

static fmi3Status wrong_size(Instance *inst, const char *function, size_t nvr, size_t n_values) {
    char text[160];
    snprintf(text, sizeof(text), "%s: %lu value references but %lu values (all variables are scalars)", function,
             (unsigned long)nvr, (unsigned long)n_values);
    return error(inst, text);
}

/* -------------------------------------------------------------------------------------- common */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    if (!instance) return fmi3Error;
    ((Instance *)instance)->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    send_log(logMessage, instanceEnvironment, fmi3Error, "logStatusError", "DriverVehicle supports Co-Simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance *inst;
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed; /* steps never return early */
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate; /* providesIntermediateUpdate is false */
    if (!instanceName) return NULL;
    if (eventModeUsed) {
        send_log(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
                 "DriverVehicle has no event mode (hasEventMode is false)");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, MODEL_TOKEN) != 0) {
        char text[200];
        snprintf(text, sizeof(text), "instantiation token %s does not match this binary (%s)",
                 instantiationToken ? instantiationToken : "(null)", MODEL_TOKEN);
        send_log(logMessage, instanceEnvironment, fmi3Error, "logStatusError", text);
        return NULL;
    }
    inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->instance_name = cosim_copy_name(instanceName);
    if (!inst->instance_name) {
        free(inst);
        return NULL;
    }
    inst->environment = instanceEnvironment;
    inst->log_message = logMessage;
    inst->logging_on = loggingOn;
    inst->mode = MODE_INSTANTIATED;
    model_set_defaults(&inst->data);
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    send_log(logMessage, instanceEnvironment, fmi3Error, "logStatusError", "DriverVehicle supports Co-Simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (!inst) return;
    free(inst->instance_name);
    free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *inst = (Instance *)instance;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!inst) return fmi3Error;
    if (inst->mode != MODE_INSTANTIATED) return error(inst, "fmi3EnterInitializationMode: wrong state");
    inst->data.time_s = startTime;
    inst->mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    char message[200];
    if (!inst) return fmi3Error;
    if (inst->mode != MODE_INITIALIZATION) return error(inst, "fmi3ExitInitializationMode: wrong state");
    if (cosim_initialize(&inst->data, message, sizeof(message))) {
        inst->mode = MODE_ERROR;
        return error(inst, message);
    }
    inst->mode = MODE_STEP;
    return fmi3OK;
}

NOT_SUPPORTED(EnterEventMode, "hasEventMode is false")

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    inst->mode = MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    model_set_defaults(&inst->data);
    inst->mode = MODE_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------------------------- get and set */

/* One element of each typed access, by the function it is part of: fmi3OK or the error, logged. */

static fmi3Status get_float64(Instance *inst, fmi3ValueReference vr, fmi3Float64 *value) {
    const double *p;
    if (vr == VR_TIME) {
        *value = inst->data.time_s;
        return fmi3OK;
    }
    p = cosim_is_boolean(vr) ? NULL : model_variable(&inst->data, vr, NULL);
    if (!p) return wrong_type(inst, "fmi3GetFloat64", vr, "Float64");
    *value = *p;
    return fmi3OK;
}

static fmi3Status set_float64(Instance *inst, fmi3ValueReference vr, fmi3Float64 value) {
    const int parameters_fixed = inst->mode != MODE_INSTANTIATED && inst->mode != MODE_INITIALIZATION;
    char problem[160];
    double *p = cosim_settable_real(&inst->data, vr, vr == VR_TIME ? "time" : model_variable_name(vr),
                                    parameters_fixed, problem, sizeof(problem));
    if (!p) return result(inst, "fmi3SetFloat64", problem);
    *p = value;
    return fmi3OK;
}

static fmi3Status get_boolean(Instance *inst, fmi3ValueReference vr, fmi3Boolean *value) {
    if (!cosim_is_boolean(vr)) return wrong_type(inst, "fmi3GetBoolean", vr, "Boolean");
    *value = *model_variable(&inst->data, vr, NULL) >= 0.5;
    return fmi3OK;
}

static fmi3Status set_boolean(Instance *inst, fmi3ValueReference vr, fmi3Boolean value) {
    if (!cosim_is_boolean(vr)) return wrong_type(inst, "fmi3SetBoolean", vr, "Boolean");
    *model_variable(&inst->data, vr, NULL) = value ? 1.0 : 0.0;
    return fmi3OK;
}

/* A typed getter or setter: check the instance and that there is one value a value reference (every
 * variable is a scalar), then access one element after the other; the first error ends the call.
 * CONST is empty for a getter; VALUE is what ELEMENT takes of values[i]. */
#define TYPED_ACCESS(NAME, CONST, TYPE, ELEMENT, VALUE)                                                     \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST TYPE values[], size_t nValues) {                   \
        Instance *inst = (Instance *)instance;                                                              \
        size_t i;                                                                                           \
        if (!inst) return fmi3Error;                                                                        \
        if (nValues != nValueReferences) return wrong_size(inst, "fmi3" #NAME, nValueReferences, nValues);  \
        for (i = 0; i < nValueReferences; i++) {                                                            \
            const fmi3Status status = ELEMENT(inst, valueReferences[i], VALUE);                             \
            if (status != fmi3OK) return status;                                                            \
        }                                                                                                   \
        return fmi3OK;                                                                                      \
    }

TYPED_ACCESS(GetFloat64, , fmi3Float64, get_float64, &values[i])
TYPED_ACCESS(SetFloat64, const, fmi3Float64, set_float64, values[i])
TYPED_ACCESS(GetBoolean, , fmi3Boolean, get_boolean, &values[i])
TYPED_ACCESS(SetBoolean, const, fmi3Boolean, set_boolean, values[i])

static fmi3Status no_variables(fmi3Instance instance, size_t nvr, const char *function) {
    char text[120];
    if (!instance) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    snprintf(text, sizeof(text), "%s: DriverVehicle has no variables of this type", function);
    return error((Instance *)instance, text);
}

/* The getter or setter of a type DriverVehicle has no variables of (CONST as in TYPED_ACCESS). */
#define NO_VARIABLES_ACCESS(NAME, CONST, TYPE)                                                              \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST TYPE values[], size_t nValues) {                   \
        (void)valueReferences;                                                                              \
        (void)values;                                                                                       \
        (void)nValues;                                                                                      \
        return no_variables(instance, nValueReferences, "fmi3" #NAME);                                      \
    }
#define NO_VARIABLES(NAME, TYPE) NO_VARIABLES_ACCESS(Get##NAME, , TYPE) NO_VARIABLES_ACCESS(Set##NAME, const, TYPE)

NO_VARIABLES(Float32, fmi3Float32)
NO_VARIABLES(Int8, fmi3Int8)
NO_VARIABLES(UInt8, fmi3UInt8)
NO_VARIABLES(Int16, fmi3Int16)
NO_VARIABLES(UInt16, fmi3UInt16)
NO_VARIABLES(Int32, fmi3Int32)
NO_VARIABLES(UInt32, fmi3UInt32)
NO_VARIABLES(Int64, fmi3Int64)
NO_VARIABLES(UInt64, fmi3UInt64)
NO_VARIABLES(String, fmi3String)

/* Binary values come with their sizes, clock values without nValues. */
#define NO_BINARY_ACCESS(NAME, CONST)                                                                       \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST size_t valueSizes[], CONST fmi3Binary values[],    \
                          size_t nValues) {                                                                 \
        (void)valueReferences;                                                                              \
        (void)valueSizes;                                                                                   \
        (void)values;                                                                                       \
        (void)nValues;                                                                                      \
        return no_variables(instance, nValueReferences, "fmi3" #NAME);                                      \
    }
#define NO_CLOCK_ACCESS(NAME, CONST)                                                                        \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, CONST fmi3Clock values[]) {                              \
        (void)valueReferences;                                                                              \
        (void)values;                                                                                       \
        return no_variables(instance, nValueReferences, "fmi3" #NAME);                                      \
    }

NO_BINARY_ACCESS(GetBinary, )
NO_BINARY_ACCESS(SetBinary, const)
NO_CLOCK_ACCESS(GetClock, )
NO_CLOCK_ACCESS(SetClock, const)

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    return not_supported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return not_supported(instance, "fmi3GetVariableDependencies");
}

/* -------------------------------------------------------------------------------- FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *inst = (Instance *)instance;
    if (!inst || !FMUState) return fmi3Error;
    return result(inst, "fmi3GetFMUState", cosim_state_get(FMUState, STATE_MAGIC, &inst->data));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    return result(inst, "fmi3SetFMUState", cosim_state_set(FMUState, STATE_MAGIC, &inst->data));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    if (!instance || !FMUState) return fmi3Error;
    cosim_state_free(FMUState);
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    if (!instance || !size) return fmi3Error;
    *size = cosim_state_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    return result(inst, "fmi3SerializeFMUState", cosim_state_serialize(FMUState, STATE_MAGIC, serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    Instance *inst = (Instance *)instance;
    if (!inst || !FMUState) return fmi3Error;
    return result(inst, "fmi3DeserializeFMUState",
                  cosim_state_deserialize(serializedState, size, STATE_MAGIC, FMUState));
}

NO_DERIVATIVES(GetDirectionalDerivative)
NO_DERIVATIVES(GetAdjointDerivative)

/* --------------------------------------------------------- configuration, clocks, discrete states */

NOT_SUPPORTED(EnterConfigurationMode, "no structural parameters")

NOT_SUPPORTED(ExitConfigurationMode, "no structural parameters")

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    (void)qualifiers;
    return not_supported(instance, "fmi3GetIntervalDecimal (no clocks)");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return not_supported(instance, "fmi3GetIntervalFraction (no clocks)");
}

NO_CLOCK_DECIMAL(GetShiftDecimal, )
NO_CLOCK_FRACTION(GetShiftFraction, )
NO_CLOCK_DECIMAL(SetIntervalDecimal, const)
NO_CLOCK_FRACTION(SetIntervalFraction, const)
NO_CLOCK_DECIMAL(SetShiftDecimal, const)
NO_CLOCK_FRACTION(SetShiftFraction, const)

NOT_SUPPORTED(EvaluateDiscreteStates, "no event mode")

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
    return not_supported(instance, "fmi3UpdateDiscreteStates (no event mode)");
}

/* ----------------------------------------------------------------------------- Model Exchange */

NOT_SUPPORTED(EnterContinuousTimeMode, "Co-Simulation only")

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return not_supported(instance, "fmi3CompletedIntegratorStep (Co-Simulation only)");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return not_supported(instance, "fmi3SetTime (Co-Simulation only)");
}

NO_MODEL_EXCHANGE(SetContinuousStates, const)
NO_MODEL_EXCHANGE(GetContinuousStateDerivatives, )
NO_MODEL_EXCHANGE(GetEventIndicators, )
NO_MODEL_EXCHANGE(GetContinuousStates, )
NO_MODEL_EXCHANGE(GetNominalsOfContinuousStates, )

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    if (!instance || !nEventIndicators) return fmi3Error;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    if (!instance || !nContinuousStates) return fmi3Error;
    *nContinuousStates = 0;
    return fmi3OK;
}

/* ------------------------------------------------------------------------------ Co-Simulation */

NOT_SUPPORTED(EnterStepMode, "no event mode: the FMU is in step mode after initialization")

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    return not_supported(instance, "fmi3GetOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = (Instance *)instance;
    char message[200];
    (void)currentCommunicationPoint; /* the model keeps its own time; steps are contiguous */
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi3Error;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (inst->mode != MODE_STEP) return error(inst, "fmi3DoStep: not initialized or already failed");
    if (model_do_step(&inst->data, communicationStepSize, message, sizeof(message))) {
        inst->mode = MODE_ERROR;
        if (lastSuccessfulTime) *lastSuccessfulTime = inst->data.time_s;
        return error(inst, message);
    }
    if (lastSuccessfulTime) *lastSuccessfulTime = inst->data.time_s;
    return fmi3OK;
}

/* ----------------------------------------------------------------------- Scheduled Execution */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    return not_supported(instance, "fmi3ActivateModelPartition (Co-Simulation only)");
}
