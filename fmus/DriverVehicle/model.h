/* DriverVehicle: a longitudinal vehicle and the driver who follows a driving cycle with it.
 *
 * Plain C, no FMI types: fmi2Functions.c wraps this for FMI 2.0 Co-Simulation.
 * All quantities are SI (m, s, kg, N, W). See README.md for the equations.
 */

#ifndef DRIVER_VEHICLE_MODEL_H
#define DRIVER_VEHICLE_MODEL_H

#include <stddef.h>

/* Value references: the numbers in modelDescription.xml. */
enum {
    /* inputs */
    VR_V_REF = 1,
    VR_A_REF = 2,
    VR_DRIVER_ENABLE = 3,
    VR_GRADE = 4,
    VR_A_FF = 5,
    /* outputs */
    VR_V = 10,
    VR_A = 11,
    VR_S = 12,
    VR_F_WHEEL = 13,
    VR_P_WHEEL = 14,
    VR_PEDAL_ACC = 15,
    VR_PEDAL_BRAKE = 16,
    VR_F_ROAD = 17,
    VR_F_AVAILABLE = 18,
    VR_LIMIT_POWER = 19,
    VR_LIMIT_FORCE = 20,
    VR_LIMIT_BRAKE = 21,
    VR_E_TRACTION = 22,
    VR_E_BRAKE = 23,
    /* parameters */
    VR_MASS = 100,
    VR_ROTATING_INERTIA_FACTOR = 101,
    VR_F0 = 102,
    VR_F1 = 103,
    VR_F2 = 104,
    VR_MAX_TRACTIVE_FORCE = 105,
    VR_MAX_POWER = 106,
    VR_MAX_BRAKE_FORCE = 107,
    VR_V_START = 108,
    VR_SUBSTEP = 109,
    VR_DRIVER_TAU = 110,
    VR_DRIVER_TI = 111,
    VR_DRIVER_FF_GAIN = 112,
    VR_BRAKE_HOLD_FRACTION = 113,
    VR_ACTUATOR_TAU = 114,
    VR_PEDAL_TAU = 115,
    VR_PEDAL_RATE_MAX = 116
};

typedef enum { KIND_UNKNOWN = 0, KIND_INPUT, KIND_OUTPUT, KIND_PARAMETER } VariableKind;

/* Everything an FMU state snapshot has to hold: plain data, no pointers. */
typedef struct {
    /* parameters */
    double mass_kg;
    double rotating_inertia_factor;
    double f0_n;
    double f1_n_per_mps;
    double f2_n_per_mps2;
    double max_tractive_force_n;
    double max_power_w;
    double max_brake_force_n;
    double v_start_mps;
    double substep_s;
    double driver_tau_s;
    double driver_ti_s;
    double driver_ff_gain;
    double brake_hold_fraction;
    double actuator_tau_s;      /* first-order lag of tractive and brake force behind the pedals, s */
    double pedal_tau_s;         /* first-order lag of the pedals behind the driver's command, s */
    double pedal_rate_max_per_s; /* largest pedal speed, full travel per s */

    /* inputs (held over a communication step; v_ref is extrapolated with a_ref inside it) */
    double v_ref;
    double a_ref;
    double a_ff;        /* driver's feed-forward acceleration: the target smoothed and read ahead, m/s^2 */
    double driver_enable;
    double grade;       /* road grade, rise over run as a fraction, positive uphill (default 0) */

    /* states */
    double time_s;
    double v;           /* speed, m/s, never < 0 */
    double s;           /* distance, m */
    double integral_n;  /* driver's PI integral term, N */
    double pedal;       /* the pedal the driver's foot is on: > 0 accelerator, < 0 brake, -1..1 */
    double acc_applied;   /* accelerator fraction the powertrain delivers (lags the pedal), 0..1 */
    double brake_applied; /* brake pedal fraction the brakes deliver (lags the pedal), 0..1 */

    /* outputs over the last communication step */
    double a;           /* mean acceleration, m/s^2 */
    double F_wheel;     /* mean wheel force (traction - brake), N */
    double P_wheel;     /* mean wheel power, W */
    double pedal_acc;   /* mean accelerator pedal, 0..1 */
    double pedal_brake; /* mean brake pedal, 0..1 */
    double F_road;      /* road load at the current speed, N */
    double F_available; /* powertrain force available at the current speed, N */
    double limit_power; /* fraction of the step the driver asked for more than the power limit */
    double limit_force; /* fraction of the step the driver asked for more than the force limit */
    double limit_brake; /* fraction of the step the driver asked for more than the brake limit */
    double E_traction_j; /* wheel energy delivered by the powertrain since the start, J */
    double E_brake_j;    /* energy taken by the brakes since the start, J */
} ModelData;

/* Start values (the same as in modelDescription.xml). */
void model_set_defaults(ModelData *m);

/* Check the parameters; on failure write a one-line message to `message` and return nonzero. */
int model_check_parameters(const ModelData *m, char *message, size_t size);

/* Put the vehicle at its initial state (after the parameters are set). */
void model_initialize(ModelData *m);

/* Advance by `step_s` with fixed internal substeps. Returns nonzero (and a message) on failure. */
int model_do_step(ModelData *m, double step_s, char *message, size_t size);

/* The variable behind a value reference, or NULL; `kind` says its causality. */
double *model_variable(ModelData *m, unsigned int vr, VariableKind *kind);

/* Name of a variable for messages ("?" if unknown). */
const char *model_variable_name(unsigned int vr);

#endif
