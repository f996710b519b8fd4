/* What the FMI 2.0 and the FMI 3.0 Co-Simulation interfaces of DriverVehicle both do (cosimulation.h). */

#include "cosimulation.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    unsigned int magic;
    ModelData data;
} State;

void cosim_log_text(const char *text, char *out, size_t size) {
    size_t i, j = 0;
    if (size == 0) return;
    for (i = 0; text[i] != '\0' && j + 2 < size; i++) {
        if (text[i] == '%') out[j++] = '%';
        out[j++] = text[i];
    }
    out[j] = '\0';
}

char *cosim_copy_name(const char *name) {
    char *copy = (char *)malloc(strlen(name) + 1);
    if (copy) strcpy(copy, name);
    return copy;
}

int cosim_initialize(ModelData *m, char *message, size_t size) {
    const double start = m->time_s;
    if (model_check_parameters(m, message, size)) return 1;
    model_initialize(m);
    m->time_s = start;
    return 0;
}

int cosim_is_boolean(unsigned int vr) { return vr == VR_DRIVER_ENABLE; }

double *cosim_settable_real(ModelData *m, unsigned int vr, const char *name, int parameters_fixed,
                            char *problem, size_t size) {
    VariableKind kind = KIND_UNKNOWN;
    double *p = cosim_is_boolean(vr) ? NULL : model_variable(m, vr, &kind);
    if (!p || kind == KIND_OUTPUT) {
        snprintf(problem, size, "value reference %u (%s) cannot be set", vr, name);
        return NULL;
    }
    if (kind == KIND_PARAMETER && parameters_fixed) {
        snprintf(problem, size, "parameter %s is fixed after initialization", name);
        return NULL;
    }
    return p;
}

static int is_state(const State *state, unsigned int magic) { return state && state->magic == magic; }

const char *cosim_state_get(void **state, unsigned int magic, const ModelData *data) {
    State *s = (State *)*state;
    if (!s) {
        s = (State *)calloc(1, sizeof(State));
        if (!s) return "out of memory";
    }
    s->magic = magic;
    s->data = *data;
    *state = s;
    return NULL;
}

const char *cosim_state_set(const void *state, unsigned int magic, ModelData *data) {
    const State *s = (const State *)state;
    if (!is_state(s, magic)) return "not a DriverVehicle state";
    *data = s->data;
    return NULL;
}

void cosim_state_free(void **state) {
    free(*state);
    *state = NULL;
}

size_t cosim_state_size(void) { return sizeof(State); }

const char *cosim_state_serialize(const void *state, unsigned int magic, void *bytes, size_t size) {
    if (!is_state((const State *)state, magic)) return "not a DriverVehicle state";
    if (size < sizeof(State)) return "buffer too small";
    memcpy(bytes, state, sizeof(State));
    return NULL;
}

const char *cosim_state_deserialize(const void *bytes, size_t size, unsigned int magic, void **state) {
    State *s;
    if (size != sizeof(State)) return "wrong size";
    s = (State *)calloc(1, sizeof(State));
    if (!s) return "out of memory";
    memcpy(s, bytes, sizeof(State));
    if (!is_state(s, magic)) {
        free(s);
        return "not a DriverVehicle state";
    }
    free(*state);
    *state = s;
    return NULL;
}
