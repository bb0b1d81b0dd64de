/* model.h: the flying inverted pendulum plant (Hehn & D'Andrea, ICRA 2011, Section II).
 *
 * This is the model half of the FMU (like a Reference-FMUs model.c/config.h): states,
 * parameters, derivatives, validation and the Co-Simulation step. It knows nothing of
 * the FMI API, which lives once in fmi2.c. Variable names, value references and start
 * values come from fmu_vars.h, generated from fmu/spec.py by fmu/build.py.
 *
 * Frames: O inertial, z up, gravity -g along z; body x forward, y left, z up; thrust
 * along body +z; quaternion (qw, qx, qy, qz) rotates body vectors into O.
 *
 * Actuation (String parameter actuation): "rates", the paper's body-rate and thrust
 * loops; or "motors", four rotors on a rigid body, quad X in ArduPilot's and PX4's order:
 * 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW.
 */
#ifndef FLYPEND_MODEL_H
#define FLYPEND_MODEL_H

#include <stddef.h>

#include "fmu_vars.h"

/* The pendulum is also taken as fallen when it comes within this fraction of L of
 * the horizontal plane through its base (zeta/L below it), where (r, s) is singular. */
#define FP_MIN_ZETA_RATIO 0.05
/* Gain [1/s] pulling the quaternion back to unit norm in Model Exchange. */
#define FP_QUAT_STAB 1.0
/* Motors: time constant [s] of the damper with which the ground stops a vehicle pressed
 * into it (its velocity and body rates), as a landing gear does. */
#define FP_GROUND_TAU 0.01
/* Motors, Co-Simulation: on the ground, speeds whose sum |v| + |omega| is below this
 * [m/s + rad/s] are set to rest. */
#define FP_GROUND_REST 1e-6

typedef struct {
    double real[FP_N_REAL];   /* every Real variable, indexed by value reference */
    int boolean[FP_N_BOOL];   /* every Boolean variable, indexed by value reference */
    int string[FP_N_STRING];  /* every String variable: the index of its choice */
    double time;              /* [s] */
    double drop_time;         /* [s], valid once boolean[VRB_pendulum_dropped] */
    double cos_max_angle;     /* cos(max_pendulum_angle), set by model_initialize */
    int states_changed;       /* an input changed continuous states (ME: report at event) */
    int ground_step;          /* the last CS step touched the ground (motors) */
    double step_dv[3];        /* [m/s, O] that step's velocity change */
    double step_h;            /* [s] that step's length */
} ModelData;

/* Start values from the spec. */
void model_defaults(ModelData *m);

/* Check every parameter, start value and input before initialisation: all finite,
 * each parameter in its range from the spec, the relations between them, a usable
 * start quaternion and pendulum. On error write a message that names the variable
 * into msg and return nonzero. */
int model_validate(const ModelData *m, char *msg, size_t n);

/* Check a state restored from outside (fmi2SetFMUstate, fmi2DeSerializeFMUstate) the
 * same way, for a state at any time: parameters as in model_validate, every
 * parameter, input, state and time finite, a non-zero quaternion, r^2 + s^2 <= L^2,
 * flags 0 or 1. initialized: 0 for a state from before fmi2ExitInitializationMode
 * (then only finiteness: the parameters are checked on exit). */
int model_validate_state(const ModelData *m, int initialized, char *msg, size_t n);

/* After a successful validation: normalise the quaternion, cache derived constants. */
void model_initialize(ModelData *m);

/* Time derivative dx of the state vector x (FP_N_STATES, order of FP_STATE_VR). */
void model_derivatives(const ModelData *m, const double *x, double *dx);

/* Drop event indicator at state x: > 0 while the pendulum is on, <= 0 once it falls;
 * a constant 1 while it is held or after it has dropped. */
double model_event_indicator(const ModelData *m, const double *x);

/* Latch the drop at the current time: pendulum rates zeroed, pendulum frozen. */
void model_latch_drop(ModelData *m);

/* Held by hand: zero the pendulum rates (r and s then stay put). Sets states_changed
 * if that changed a state. */
void model_set_held(ModelData *m, int held);

/* Fill the calculated outputs (Euler angles, tip, accelerometer, gyro) and optionally
 * the derivative variables from the current state. */
void model_calculate(ModelData *m, int with_derivatives);

/* The number of RK4 substeps model_do_step takes for a step h > 0 (a double: it may
 * be far beyond FP_MAX_SUBSTEPS, or inf). */
double model_substeps(const ModelData *m, double h);

enum {
    FP_STEP_OK = 0,
    FP_STEP_DROPPED = 1,   /* stopped at a drop with terminate_on_drop */
    FP_STEP_TOO_LONG = 2,  /* more than FP_MAX_SUBSTEPS substeps: nothing done */
    FP_STEP_NONFINITE = 3, /* a state became non-finite (or the quaternion degenerate) */
};

/* Advance from m->time by h > 0 with RK4 substeps of at most max_solver_step.
 * Returns FP_STEP_OK; FP_STEP_DROPPED (m->time is then the drop time); or, with a
 * reason in msg, FP_STEP_TOO_LONG (nothing changed) or FP_STEP_NONFINITE (the state
 * and m->time are those at the start of the substep that failed). */
int model_do_step(ModelData *m, double h, char *msg, size_t n);

/* actuation = "motors": four motor commands on a rigid body (else the paper's rates). */
static inline int model_motors(const ModelData *m)
{
    return m->string[VRS_actuation] == FPS_actuation_motors;
}

/* Pointer to the state vector inside m->real. */
static inline double *model_states(ModelData *m) { return &m->real[FP_STATE_VR0]; }
static inline const double *model_states_c(const ModelData *m) { return &m->real[FP_STATE_VR0]; }

#endif /* FLYPEND_MODEL_H */
