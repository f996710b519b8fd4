/* What the FMI 2.0 and the FMI 3.0 Co-Simulation interfaces of DriverVehicle both do, written once.
 *
 * Plain C over model.h, no FMI types: fmi2Functions.c and fmi3Functions.c call these functions and turn
 * their results into the status codes and log messages of their FMI version. A function that can fail
 * returns NULL when it succeeds and otherwise a short text that says what is wrong (without the FMI
 * function's name, which the interface puts in front: "fmi2SetFMUstate: not a DriverVehicle state").
 */

#ifndef DRIVER_VEHICLE_COSIMULATION_H
#define DRIVER_VEHICLE_COSIMULATION_H

#include <stddef.h>

#include "model.h"

/* ------------------------------------------------------------------------------------ logging */

/* `text` for an FMI logger, which is called without format arguments: every '%' doubled, so that a
 * printf-style logger prints it as it is; cut to fit `size` bytes. */
void cosim_log_text(const char *text, char *out, size_t size);

/* ----------------------------------------------------------------------------- the instance */

/* A copy of an instance name on the heap (free() it), or NULL when out of memory. */
char *cosim_copy_name(const char *name);

/* What leaving initialization mode does: check the parameters and put the vehicle at its initial
 * state, at the start time already in `m`. Nonzero and a one-line message on failure. */
int cosim_initialize(ModelData *m, char *message, size_t size);

/* ------------------------------------------------------------------------------ variables */

/* driver_enable is a Boolean in the model descriptions; model.c keeps it as a double (1 or 0). */
int cosim_is_boolean(unsigned int vr);

/* The Real (Float64) variable behind `vr` that an importer may set now, or NULL with the reason in
 * `problem` ("value reference 10 (v) cannot be set"): outputs, Booleans and unknown references cannot
 * be set, parameters only until initialization is done (`parameters_fixed` nonzero after it). `name`
 * names `vr` in the reason. */
double *cosim_settable_real(ModelData *m, unsigned int vr, const char *name, int parameters_fixed,
                            char *problem, size_t size);

/* ------------------------------------------------------------------------------ FMU state */

/* An FMU state is a copy of the ModelData behind a magic number that names the interface that made it
 * (each FMI version has its own, so a state of one is refused by the other). The FMI state handle
 * (fmi2FMUstate, fmi3FMUState) is a `void *` to it; its serialized form is its bytes. */

/* Copy `data` into `*state`, allocating it if `*state` is NULL. */
const char *cosim_state_get(void **state, unsigned int magic, const ModelData *data);

/* Copy a state back into `data`. */
const char *cosim_state_set(const void *state, unsigned int magic, ModelData *data);

/* Free a state and set the handle to NULL. */
void cosim_state_free(void **state);

/* The size of a serialized state in bytes. */
size_t cosim_state_size(void);

/* Write a state's bytes to `bytes` (at least cosim_state_size() of them). */
const char *cosim_state_serialize(const void *state, unsigned int magic, void *bytes, size_t size);

/* Make a new state from serialized bytes; it replaces (and frees) `*state`. */
const char *cosim_state_deserialize(const void *bytes, size_t size, unsigned int magic, void **state);

#endif
