/* DriverVehicle: longitudinal vehicle dynamics and a driver (feed-forward + PI) in plain C.
 *
 * Vehicle (SI units), with effective mass m_eff = rotating_inertia_factor * mass_kg:
 *
 *     m_eff dv/dt = F_trac - F_brake - F_road(v),      F_road(v) = f0 + f1 v + f2 v^2 + F_grade  (v > 0)
 *     F_grade = m g sin(atan(grade))  (test mass m, grade an input, default 0; physics.c)
 *     F_trac  = acc_applied * F_avail(v),              F_avail(v) = min(F_max, P_max / v)
 *     F_brake = brake_applied * F_brake_max
 *
 * At standstill (v = 0) the vehicle moves off only if F_trac - F_brake > f0 + F_grade (static rolling
 * resistance and the grade); it never rolls backwards: a substep that would end below zero ends at v = 0.
 * Integration: Heun (explicit trapezoidal rule) with the pedals held over each fixed substep.
 *
 * Driver: the target speed v_ref(t) = v_ref + a_ref (t - t_k) inside a communication step
 * [t_k, t_k + H] (first-order hold by the given target acceleration), and
 *
 *     F_des = ff_gain (m_eff a_ff + F_road(v_ref)) + K_p e + I,      e = v_ref - v,
 *     K_p = m_eff / tau,   dI/dt = (K_p / T_i) e   (not integrated while the command is beyond a
 *                                                   pedal stop in the direction of e: anti-windup)
 *
 * a_ff is the driver's anticipation: the target acceleration smoothed and read ahead by the preview
 * time, computed by the importer from the whole trace (dynotools/fmu/simulate.py).
 * The command u_cmd = F_des / F_avail(v) (F_des >= 0) or F_des / F_brake_max (F_des < 0) moves one
 * signed pedal u (> 0 accelerator, < 0 brake, |u| <= 1) through an actuator:
 * du/dt = clamp((u_cmd - u) / pedal_tau_s, +-pedal_rate_max_per_s). The powertrain and the brakes
 * answer the pedals with a first-order lag (actuator_tau_s; 0 = at once): the force applied is
 * acc_applied F_avail(v) and brake_applied F_brake_max, with
 * d(acc_applied)/dt = (pedal_acc - acc_applied) / actuator_tau_s (likewise for the brake), integrated
 * exactly over each substep. Standing with v_ref = 0 and a_ref <= 0, the driver commands the brake
 * at brake_hold_fraction and resets I. With driver_enable < 0.5 both pedals are released at once
 * (the vehicle coasts) and I is reset. See README.md, Driver, for the defaults and their source.
 */

#include "model.h"
#include "physics.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

void model_set_defaults(ModelData *m) {
    memset(m, 0, sizeof(*m));
    /* Nyberg, Frisk, Nielsen (IEEE TVT 2017) Table I with c_r = 0.013 */
    m->mass_kg = 1600.0;
    m->rotating_inertia_factor = 1.0;
    m->f0_n = 204.048;          /* m g c_r */
    m->f1_n_per_mps = 0.0;
    m->f2_n_per_mps2 = 0.55470; /* rho c_d A_f / 2 */
    m->max_tractive_force_n = 6000.0;
    m->max_power_w = 120000.0;
    m->max_brake_force_n = 16000.0;
    m->v_start_mps = 0.0;
    m->substep_s = 0.001;
    m->driver_tau_s = 0.5;
    m->driver_ti_s = 4.0;
    m->driver_ff_gain = 1.0;
    m->brake_hold_fraction = 0.2;
    m->actuator_tau_s = 0.15;
    m->pedal_tau_s = 0.05;       /* README.md, Driver: how the pedal defaults were chosen */
    m->pedal_rate_max_per_s = 4.0;
    m->v_ref = 0.0;
    m->a_ref = 0.0;
    m->a_ff = 0.0;
    m->driver_enable = 1.0;
    m->grade = 0.0;
}

static int fail(char *message, size_t size, const char *text, const char *name, double value) {
    snprintf(message, size, "%s = %g: %s", name, value, text);
    return 1;
}

int model_check_parameters(const ModelData *m, char *message, size_t size) {
    struct { const char *name; double value; double low; double high; int low_open; } checks[] = {
        {"mass_kg", m->mass_kg, 0.0, 1e6, 1},
        {"rotating_inertia_factor", m->rotating_inertia_factor, 1.0, 10.0, 0},
        {"f0_n", m->f0_n, 0.0, 1e6, 0},
        {"f1_n_per_mps", m->f1_n_per_mps, 0.0, 1e6, 0},
        {"f2_n_per_mps2", m->f2_n_per_mps2, 0.0, 1e6, 0},
        {"max_tractive_force_n", m->max_tractive_force_n, 0.0, 1e8, 1},
        {"max_power_w", m->max_power_w, 0.0, 1e9, 1},
        {"max_brake_force_n", m->max_brake_force_n, 0.0, 1e8, 1},
        {"v_start_mps", m->v_start_mps, 0.0, 200.0, 0},
        {"substep_s", m->substep_s, 0.0, 0.1, 1},
        {"driver_tau_s", m->driver_tau_s, 0.0, 1e3, 1},
        {"driver_ti_s", m->driver_ti_s, 0.0, 1e6, 1},
        {"driver_ff_gain", m->driver_ff_gain, 0.0, 2.0, 0},
        {"brake_hold_fraction", m->brake_hold_fraction, 0.0, 1.0, 0},
        {"actuator_tau_s", m->actuator_tau_s, 0.0, 10.0, 0},
        {"pedal_tau_s", m->pedal_tau_s, 0.0, 10.0, 0},
        {"pedal_rate_max_per_s", m->pedal_rate_max_per_s, 0.0, 1e6, 1},
    };
    size_t i;
    for (i = 0; i < sizeof(checks) / sizeof(checks[0]); i++) {
        double x = checks[i].value;
        if (!isfinite(x)) return fail(message, size, "must be finite", checks[i].name, x);
        if (checks[i].low_open ? !(x > checks[i].low) : !(x >= checks[i].low)) {
            char text[64];
            snprintf(text, sizeof(text), "must be %s %g", checks[i].low_open ? ">" : ">=", checks[i].low);
            return fail(message, size, text, checks[i].name, x);
        }
        if (x > checks[i].high) {
            char text[64];
            snprintf(text, sizeof(text), "must be <= %g", checks[i].high);
            return fail(message, size, text, checks[i].name, x);
        }
    }
    return 0;
}

static double road_load(const ModelData *m, double v) {
    return physics_road_load_n(m->f0_n, m->f1_n_per_mps, m->f2_n_per_mps2, m->mass_kg, m->grade, v);
}

/* Largest tractive force the powertrain delivers at speed v: min(F_max, P_max / v). */
static double available_force(const ModelData *m, double v) {
    if (v * m->max_tractive_force_n > m->max_power_w) return m->max_power_w / v;
    return m->max_tractive_force_n;
}

void model_initialize(ModelData *m) {
    m->time_s = 0.0;
    m->v = m->v_start_mps;
    m->s = 0.0;
    m->integral_n = 0.0;
    /* a vehicle that starts moving starts cruising: the powertrain already delivers the road load */
    m->acc_applied = m->v > 0.0 ? road_load(m, m->v) / available_force(m, m->v) : 0.0;
    if (m->acc_applied > 1.0) m->acc_applied = 1.0;
    if (m->acc_applied < 0.0) m->acc_applied = 0.0; /* downhill: the grade alone keeps it rolling */
    m->brake_applied = 0.0;
    m->pedal = m->acc_applied;
    if (m->v <= 0.0) {
        /* a vehicle that starts at rest starts with the brake held */
        m->pedal = -m->brake_hold_fraction;
        m->brake_applied = m->brake_hold_fraction;
    }
    m->a = 0.0;
    m->F_wheel = 0.0;
    m->P_wheel = 0.0;
    m->pedal_acc = 0.0;
    m->pedal_brake = 0.0;
    m->F_road = m->v > 0.0 ? road_load(m, m->v) : 0.0;
    m->F_available = available_force(m, m->v);
    m->limit_power = m->limit_force = m->limit_brake = 0.0;
    m->E_traction_j = m->E_brake_j = 0.0;
}

/* dv/dt at speed v with the pedals held: traction from the pedal, brake and road load. */
static double acceleration(const ModelData *m, double m_eff, double pedal_acc, double brake_n, double v) {
    if (v <= 0.0) {
        /* standstill: moves off only if the net force beats the static rolling resistance */
        double net = pedal_acc * available_force(m, 0.0) - brake_n - road_load(m, 0.0);
        return net > 0.0 ? net / m_eff : 0.0;
    }
    return (pedal_acc * available_force(m, v) - brake_n - road_load(m, v)) / m_eff;
}

/* What the driver asks of the pedal in one substep: the signed pedal command (> 0 accelerator, < 0
 * brake; beyond +-1 means "more than the stop"), with the PI integral advanced. `tau` is the time
 * since the start of the communication step. */
static double driver_command(ModelData *m, double m_eff, double tau, double h) {
    const double kp = m_eff / m->driver_tau_s;
    const double ki = kp / m->driver_ti_s;
    const double v = m->v;
    double v_ref = m->v_ref + m->a_ref * tau;
    double e, ff, f_des, command;
    int moving_target;
    if (v_ref < 0.0) v_ref = 0.0;
    if (v_ref <= 0.0 && m->a_ref <= 0.0 && v <= 0.0) {
        /* stopped at a stop: hold the brake, forget the integral */
        m->integral_n = 0.0;
        return -m->brake_hold_fraction;
    }
    e = v_ref - v;
    moving_target = v_ref > 0.0 || m->a_ref > 0.0;
    ff = m->driver_ff_gain * (m_eff * m->a_ff + (moving_target ? road_load(m, v_ref) : 0.0));
    f_des = ff + kp * e + m->integral_n;
    command = f_des >= 0.0 ? f_des / available_force(m, v) : f_des / m->max_brake_force_n;
    /* anti-windup: integrate only when it does not push further into saturation */
    if (!(command > 1.0 && e > 0.0) && !(command < -1.0 && e < 0.0))
        m->integral_n += ki * e * h;
    return command;
}

/* The pedal actuator over one substep: a first-order lag (pedal_tau_s) behind the command whose
 * speed is capped at pedal_rate_max_per_s, inside the pedal's stops -1..1. */
static void move_pedal(ModelData *m, double command, double lag, double h) {
    const double max_move = m->pedal_rate_max_per_s * h;
    double move = lag * (command - m->pedal);
    if (move > max_move) move = max_move;
    if (move < -max_move) move = -max_move;
    m->pedal += move;
    if (m->pedal > 1.0) m->pedal = 1.0;
    if (m->pedal < -1.0) m->pedal = -1.0;
}

static int check_inputs(const ModelData *m, double step_s, char *message, size_t size) {
    if (!(step_s > 0.0) || !isfinite(step_s))
        return fail(message, size, "communication step size must be > 0", "step", step_s);
    if (!isfinite(m->v_ref) || m->v_ref < 0.0)
        return fail(message, size, "target speed must be finite and >= 0 m/s", "v_ref", m->v_ref);
    if (!isfinite(m->a_ref) || fabs(m->a_ref) > 100.0)
        return fail(message, size, "target acceleration must be finite, |a_ref| <= 100 m/s^2", "a_ref", m->a_ref);
    if (!isfinite(m->a_ff) || fabs(m->a_ff) > 100.0)
        return fail(message, size, "feed-forward acceleration must be finite, |a_ff| <= 100 m/s^2", "a_ff", m->a_ff);
    if (!isfinite(m->grade) || fabs(m->grade) > 1.0)
        return fail(message, size, "road grade must be finite, |grade| <= 1 (rise over run, 1 = 45 degrees)",
                    "grade", m->grade);
    if (!isfinite(m->driver_enable))
        return fail(message, size, "must be finite (1 = driver on, 0 = pedals released)", "driver_enable",
                    m->driver_enable);
    return 0;
}

/* Sums over the substeps of a communication step, for the step's mean outputs. */
typedef struct {
    double f_wheel, p_wheel, acc, brake;
    long power, force, brake_limit;
} StepSums;

/* The vehicle over one substep of length h with the pedals where they are: Heun's method. */
static void advance_vehicle(ModelData *m, double m_eff, double lag, double h, StepSums *sums) {
    const double v = m->v;
    const double pedal_acc = m->pedal > 0.0 ? m->pedal : 0.0;
    const double pedal_brake = m->pedal < 0.0 ? -m->pedal : 0.0;
    double brake_n, k1, k2, v_pred, v_next, v_mid, f_trac, f_brake_applied, f_wheel;

    m->acc_applied += lag * (pedal_acc - m->acc_applied);
    m->brake_applied += lag * (pedal_brake - m->brake_applied);
    brake_n = m->brake_applied * m->max_brake_force_n;
    k1 = acceleration(m, m_eff, m->acc_applied, brake_n, v);
    v_pred = v + h * k1;
    if (v_pred < 0.0) v_pred = 0.0;
    k2 = acceleration(m, m_eff, m->acc_applied, brake_n, v_pred);
    v_next = v + 0.5 * h * (k1 + k2);
    if (v_next < 0.0) v_next = 0.0; /* stops within the substep; never rolls back */
    if (v <= 0.0 && k1 <= 0.0) v_next = 0.0;
    v_mid = 0.5 * (v + v_next);

    if (v <= 0.0 && v_next <= 0.0) {
        /* held at standstill: no wheel force, no work */
        f_trac = 0.0;
        f_brake_applied = 0.0;
    } else {
        f_trac = m->acc_applied * available_force(m, v_mid);
        /* the brakes take what is needed to stop, not more, in a substep that ends at rest */
        f_brake_applied = brake_n;
        if (v_next <= 0.0) {
            const double needed = f_trac - road_load(m, v_mid) + m_eff * v / h;
            if (needed < f_brake_applied) f_brake_applied = needed > 0.0 ? needed : 0.0;
        }
    }
    f_wheel = f_trac - f_brake_applied;

    m->v = v_next;
    m->s += v_mid * h;
    m->E_traction_j += f_trac * v_mid * h;
    m->E_brake_j += f_brake_applied * v_mid * h;
    sums->f_wheel += f_wheel;
    sums->p_wheel += f_wheel * v_mid;
    sums->acc += pedal_acc;
    sums->brake += pedal_brake;
}

int model_do_step(ModelData *m, double step_s, char *message, size_t size) {
    const double m_eff = m->rotating_inertia_factor * m->mass_kg;
    const int driver_on = m->driver_enable >= 0.5;
    double lag = 1.0;       /* fraction of the pedal change the actuators follow within one substep */
    double pedal_lag = 1.0; /* fraction of the command change the pedal follows within one substep */
    const double v_begin = m->v;
    StepSums sums = {0.0, 0.0, 0.0, 0.0, 0, 0, 0};
    long n, k;
    double h;

    if (check_inputs(m, step_s, message, size)) return 1;

    n = (long)ceil(step_s / m->substep_s - 1e-9);
    if (n < 1) n = 1;
    h = step_s / (double)n;
    if (m->actuator_tau_s > 0.0) lag = 1.0 - exp(-h / m->actuator_tau_s);
    if (m->pedal_tau_s > 0.0) pedal_lag = 1.0 - exp(-h / m->pedal_tau_s);

    for (k = 0; k < n; k++) {
        if (driver_on) {
            const double command = driver_command(m, m_eff, k * h, h);
            move_pedal(m, command, pedal_lag, h);
            /* the driver asks for more than a limit while the pedal is at its stop */
            if (command > 1.0 && m->pedal >= 1.0) {
                if (available_force(m, m->v) < m->max_tractive_force_n) sums.power++;
                else sums.force++;
            }
            if (command < -1.0 && m->pedal <= -1.0) sums.brake_limit++;
        } else {
            /* the foot is off both pedals; they spring back at once */
            m->integral_n = 0.0;
            m->pedal = 0.0;
        }
        advance_vehicle(m, m_eff, lag, h, &sums);
    }

    if (!isfinite(m->v) || !isfinite(m->s))
        return fail(message, size, "the vehicle state became non-finite (check the parameters)", "v", m->v);

    m->time_s += step_s;
    m->a = (m->v - v_begin) / step_s;
    m->F_wheel = sums.f_wheel / (double)n;
    m->P_wheel = sums.p_wheel / (double)n;
    m->pedal_acc = sums.acc / (double)n;
    m->pedal_brake = sums.brake / (double)n;
    m->F_road = m->v > 0.0 ? road_load(m, m->v) : 0.0;
    m->F_available = available_force(m, m->v);
    m->limit_power = (double)sums.power / (double)n;
    m->limit_force = (double)sums.force / (double)n;
    m->limit_brake = (double)sums.brake_limit / (double)n;
    return 0;
}

double *model_variable(ModelData *m, unsigned int vr, VariableKind *kind) {
    VariableKind k = KIND_UNKNOWN;
    double *p = NULL;
    switch (vr) {
    case VR_V_REF: k = KIND_INPUT; p = &m->v_ref; break;
    case VR_A_REF: k = KIND_INPUT; p = &m->a_ref; break;
    case VR_DRIVER_ENABLE: k = KIND_INPUT; p = &m->driver_enable; break;
    case VR_GRADE: k = KIND_INPUT; p = &m->grade; break;
    case VR_A_FF: k = KIND_INPUT; p = &m->a_ff; break;
    case VR_V: k = KIND_OUTPUT; p = &m->v; break;
    case VR_A: k = KIND_OUTPUT; p = &m->a; break;
    case VR_S: k = KIND_OUTPUT; p = &m->s; break;
    case VR_F_WHEEL: k = KIND_OUTPUT; p = &m->F_wheel; break;
    case VR_P_WHEEL: k = KIND_OUTPUT; p = &m->P_wheel; break;
    case VR_PEDAL_ACC: k = KIND_OUTPUT; p = &m->pedal_acc; break;
    case VR_PEDAL_BRAKE: k = KIND_OUTPUT; p = &m->pedal_brake; break;
    case VR_F_ROAD: k = KIND_OUTPUT; p = &m->F_road; break;
    case VR_F_AVAILABLE: k = KIND_OUTPUT; p = &m->F_available; break;
    case VR_LIMIT_POWER: k = KIND_OUTPUT; p = &m->limit_power; break;
    case VR_LIMIT_FORCE: k = KIND_OUTPUT; p = &m->limit_force; break;
    case VR_LIMIT_BRAKE: k = KIND_OUTPUT; p = &m->limit_brake; break;
    case VR_E_TRACTION: k = KIND_OUTPUT; p = &m->E_traction_j; break;
    case VR_E_BRAKE: k = KIND_OUTPUT; p = &m->E_brake_j; break;
    case VR_MASS: k = KIND_PARAMETER; p = &m->mass_kg; break;
    case VR_ROTATING_INERTIA_FACTOR: k = KIND_PARAMETER; p = &m->rotating_inertia_factor; break;
    case VR_F0: k = KIND_PARAMETER; p = &m->f0_n; break;
    case VR_F1: k = KIND_PARAMETER; p = &m->f1_n_per_mps; break;
    case VR_F2: k = KIND_PARAMETER; p = &m->f2_n_per_mps2; break;
    case VR_MAX_TRACTIVE_FORCE: k = KIND_PARAMETER; p = &m->max_tractive_force_n; break;
    case VR_MAX_POWER: k = KIND_PARAMETER; p = &m->max_power_w; break;
    case VR_MAX_BRAKE_FORCE: k = KIND_PARAMETER; p = &m->max_brake_force_n; break;
    case VR_V_START: k = KIND_PARAMETER; p = &m->v_start_mps; break;
    case VR_SUBSTEP: k = KIND_PARAMETER; p = &m->substep_s; break;
    case VR_DRIVER_TAU: k = KIND_PARAMETER; p = &m->driver_tau_s; break;
    case VR_DRIVER_TI: k = KIND_PARAMETER; p = &m->driver_ti_s; break;
    case VR_DRIVER_FF_GAIN: k = KIND_PARAMETER; p = &m->driver_ff_gain; break;
    case VR_BRAKE_HOLD_FRACTION: k = KIND_PARAMETER; p = &m->brake_hold_fraction; break;
    case VR_ACTUATOR_TAU: k = KIND_PARAMETER; p = &m->actuator_tau_s; break;
    case VR_PEDAL_TAU: k = KIND_PARAMETER; p = &m->pedal_tau_s; break;
    case VR_PEDAL_RATE_MAX: k = KIND_PARAMETER; p = &m->pedal_rate_max_per_s; break;
    default: break;
    }
    if (kind) *kind = k;
    return p;
}

const char *model_variable_name(unsigned int vr) {
    switch (vr) {
    case VR_V_REF: return "v_ref";
    case VR_A_REF: return "a_ref";
    case VR_DRIVER_ENABLE: return "driver_enable";
    case VR_GRADE: return "grade";
    case VR_A_FF: return "a_ff";
    case VR_V: return "v";
    case VR_A: return "a";
    case VR_S: return "s";
    case VR_F_WHEEL: return "F_wheel";
    case VR_P_WHEEL: return "P_wheel";
    case VR_PEDAL_ACC: return "pedal_acc";
    case VR_PEDAL_BRAKE: return "pedal_brake";
    case VR_F_ROAD: return "F_road";
    case VR_F_AVAILABLE: return "F_available";
    case VR_LIMIT_POWER: return "limit_power";
    case VR_LIMIT_FORCE: return "limit_force";
    case VR_LIMIT_BRAKE: return "limit_brake";
    case VR_E_TRACTION: return "E_traction";
    case VR_E_BRAKE: return "E_brake";
    case VR_MASS: return "mass_kg";
    case VR_ROTATING_INERTIA_FACTOR: return "rotating_inertia_factor";
    case VR_F0: return "f0_n";
    case VR_F1: return "f1_n_per_mps";
    case VR_F2: return "f2_n_per_mps2";
    case VR_MAX_TRACTIVE_FORCE: return "max_tractive_force_n";
    case VR_MAX_POWER: return "max_power_w";
    case VR_MAX_BRAKE_FORCE: return "max_brake_force_n";
    case VR_V_START: return "v_start_mps";
    case VR_SUBSTEP: return "substep_s";
    case VR_DRIVER_TAU: return "driver_tau_s";
    case VR_DRIVER_TI: return "driver_ti_s";
    case VR_DRIVER_FF_GAIN: return "driver_ff_gain";
    case VR_BRAKE_HOLD_FRACTION: return "brake_hold_fraction";
    case VR_ACTUATOR_TAU: return "actuator_tau_s";
    case VR_PEDAL_TAU: return "pedal_tau_s";
    case VR_PEDAL_RATE_MAX: return "pedal_rate_max_per_s";
    default: return "?";
    }
}
