/* model.c: physics of the flying inverted pendulum plant; see model.h. */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "pendulum_eom.h"

#define P(name) (m->real[VR_##name])

void model_defaults(ModelData *m)
{
    memset(m, 0, sizeof *m);
    for (int i = 0; i < FP_N_REAL; i++) m->real[i] = FP_REAL_START[i];
    for (int i = 0; i < FP_N_BOOL; i++) m->boolean[i] = FP_BOOL_START[i];
    m->boolean[VRB_pendulum_dropped] = 0;
    m->cos_max_angle = cos(P(max_pendulum_angle));
}

static void quat_to_rot(const double q[4], double R[3][3])
{
    const double w = q[0], x = q[1], y = q[2], z = q[3];
    R[0][0] = 1 - 2 * (y * y + z * z);
    R[0][1] = 2 * (x * y - w * z);
    R[0][2] = 2 * (x * z + w * y);
    R[1][0] = 2 * (x * y + w * z);
    R[1][1] = 1 - 2 * (x * x + z * z);
    R[1][2] = 2 * (y * z - w * x);
    R[2][0] = 2 * (x * z - w * y);
    R[2][1] = 2 * (y * z + w * x);
    R[2][2] = 1 - 2 * (x * x + y * y);
}

/* Unit quaternion from the (possibly drifted) state; identity if degenerate. */
static void unit_quat(const double *x, double q[4])
{
    const double n2 = x[SX_qw] * x[SX_qw] + x[SX_qx] * x[SX_qx] + x[SX_qy] * x[SX_qy] +
                      x[SX_qz] * x[SX_qz];
    if (!(n2 > 0.0)) {
        q[0] = 1.0;
        q[1] = q[2] = q[3] = 0.0;
        return;
    }
    const double k = 1.0 / sqrt(n2);
    q[0] = x[SX_qw] * k;
    q[1] = x[SX_qx] * k;
    q[2] = x[SX_qy] * k;
    q[3] = x[SX_qz] * k;
}

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static int pendulum_free(const ModelData *m)
{
    return !m->boolean[VRB_pendulum_held] && !m->boolean[VRB_pendulum_dropped];
}

void model_derivatives(const ModelData *m, const double *x, double *dx)
{
    double q[4], R[3][3];
    unit_quat(x, q);
    quat_to_rot(q, R);

    /* on-board rate loop: first order towards omega_cmd - gyro bias, saturated */
    const double wx = x[SX_omega_x], wy = x[SX_omega_y], wz = x[SX_omega_z];
    const double amax = P(max_angular_accel), itau = 1.0 / P(tau_rate);
    const double wdx = clamp((P(omega_x_cmd) - P(gyro_bias_x) - wx) * itau, -amax, amax);
    const double wdy = clamp((P(omega_y_cmd) - P(gyro_bias_y) - wy) * itau, -amax, amax);
    const double wdz = clamp((P(omega_z_cmd) - P(gyro_bias_z) - wz) * itau, -amax, amax);
    dx[SX_omega_x] = wdx;
    dx[SX_omega_y] = wdy;
    dx[SX_omega_z] = wdz;

    /* thrust: first order, faster up than down, command clipped to [a_min, a_max] */
    const double a = x[SX_a];
    const double ac = clamp(P(a_cmd), P(a_min), P(a_max));
    dx[SX_a] = (ac - a) / (ac > a ? P(tau_thrust_up) : P(tau_thrust_down));

    /* attitude: q' = q (x) (0, omega) / 2, plus a pull back to unit norm */
    const double n2 = x[SX_qw] * x[SX_qw] + x[SX_qx] * x[SX_qx] + x[SX_qy] * x[SX_qy] +
                      x[SX_qz] * x[SX_qz];
    const double ks = FP_QUAT_STAB * (1.0 - n2);
    const double qw = x[SX_qw], qx = x[SX_qx], qy = x[SX_qy], qz = x[SX_qz];
    dx[SX_qw] = 0.5 * (-qx * wx - qy * wy - qz * wz) + ks * qw;
    dx[SX_qx] = 0.5 * (qw * wx + qy * wz - qz * wy) + ks * qx;
    dx[SX_qy] = 0.5 * (qw * wy - qx * wz + qz * wx) + ks * qy;
    dx[SX_qz] = 0.5 * (qw * wz + qx * wy - qy * wx) + ks * qz;

    /* translation (5) plus linear drag */
    const double g = P(g), drag = P(drag);
    const double ax = R[0][2] * a - drag * x[SX_vx];
    const double ay = R[1][2] * a - drag * x[SX_vy];
    const double az = R[2][2] * a - g - drag * x[SX_vz];
    dx[SX_x] = x[SX_vx];
    dx[SX_y] = x[SX_vy];
    dx[SX_z] = x[SX_vz];
    dx[SX_vx] = ax;
    dx[SX_vy] = ay;
    dx[SX_vz] = az;

    /* pendulum (12), driven by the acceleration of its base at d = (0, 0, mount_offset)
     * in the body: omega_dot x d + omega x (omega x d), rotated into O */
    if (!pendulum_free(m)) {
        dx[SX_r] = dx[SX_s] = dx[SX_r_dot] = dx[SX_s_dot] = 0.0;
        return;
    }
    const double d = P(mount_offset);
    const double bx = (wdy + wz * wx) * d, by = (-wdx + wz * wy) * d;
    const double bz = -(wx * wx + wy * wy) * d;
    const double xdd = ax + R[0][0] * bx + R[0][1] * by + R[0][2] * bz;
    const double ydd = ay + R[1][0] * bx + R[1][1] * by + R[1][2] * bz;
    const double zdd = az + R[2][0] * bx + R[2][1] * by + R[2][2] * bz;
    const double L = P(L), r = x[SX_r], s = x[SX_s], rd = x[SX_r_dot], sd = x[SX_s_dot];
    const double zeta2 = L * L - r * r - s * s;
    const double zeta = sqrt(zeta2 > 1e-12 * L * L ? zeta2 : 1e-12 * L * L);
    double rdd, sdd;
    pendulum_eom(L, g, r, s, rd, sd, zeta, xdd, ydd, zdd, &rdd, &sdd);
    dx[SX_r] = rd;
    dx[SX_s] = sd;
    dx[SX_r_dot] = rdd;
    dx[SX_s_dot] = sdd;
}

double model_event_indicator(const ModelData *m, const double *x)
{
    if (!pendulum_free(m)) return 1.0;
    double q[4], R[3][3];
    unit_quat(x, q);
    quat_to_rot(q, R);
    const double L = P(L), r = x[SX_r], s = x[SX_s];
    const double zeta2 = L * L - r * r - s * s;
    const double zeta = zeta2 > 0.0 ? sqrt(zeta2) : 0.0;
    /* cos of the angle between (r, s, zeta) and body +z, minus cos(max angle) */
    const double c = (R[0][2] * r + R[1][2] * s + R[2][2] * zeta) / L - m->cos_max_angle;
    const double h = zeta / L - FP_MIN_ZETA_RATIO;
    return c < h ? c : h;
}

void model_latch_drop(ModelData *m)
{
    m->boolean[VRB_pendulum_dropped] = 1;
    m->drop_time = m->time;
    m->real[VR_r_dot] = 0.0;
    m->real[VR_s_dot] = 0.0;
}

void model_set_held(ModelData *m, int held)
{
    m->boolean[VRB_pendulum_held] = held ? 1 : 0;
    if (held) {
        if (m->real[VR_r_dot] != 0.0 || m->real[VR_s_dot] != 0.0) m->states_changed = 1;
        m->real[VR_r_dot] = 0.0;
        m->real[VR_s_dot] = 0.0;
    }
}

static int bad(char *msg, size_t n, const char *fmt, const char *name, double v)
{
    snprintf(msg, n, fmt, name, v);
    return 1;
}

/* Every Real but the calculated outputs and derivatives finite. */
static int check_finite(const ModelData *m, int all, char *msg, size_t n)
{
    for (int i = 0; i < FP_N_REAL; i++) {
        if (!all && (FP_REAL_KIND[i] == 'c' || FP_REAL_KIND[i] == 'd')) continue;
        if (!isfinite(m->real[i]))
            return bad(msg, n, "%s = %g is not a finite number", FP_REAL_NAME[i], m->real[i]);
    }
    return 0;
}

/* Each parameter in its range (generated from the spec), then the relations. */
static int check_parameters(const ModelData *m, char *msg, size_t n)
{
    for (int j = 0; j < FP_N_RANGES; j++) {
        const int vr = FP_RANGE_VR[j];
        const double v = m->real[vr];
        if (!(v >= FP_RANGE_MIN[j] && v <= FP_RANGE_MAX[j])) {
            const char *u = FP_REAL_UNIT[vr], *sp = u[0] ? " " : "";
            snprintf(msg, n, "%s = %g%s%s is outside [%g, %g]%s%s", FP_REAL_NAME[vr], v, sp, u,
                     FP_RANGE_MIN[j], FP_RANGE_MAX[j], sp, u);
            return 1;
        }
    }
#define REQUIRE(cond, name, what)                                                        \
    if (!(cond)) return bad(msg, n, "%s = %g " what, #name, P(name))
    REQUIRE(P(pendulum_length) >= P(L), pendulum_length, "m must be >= L (base to centre of mass)");
    REQUIRE(P(a_max) > P(a_min), a_max, "m/s2 must be > a_min");
    /* RK4 is stable and accurate only for substeps below the fastest time constant */
    REQUIRE(P(max_solver_step) <= P(tau_rate), max_solver_step, "s must be <= tau_rate");
    REQUIRE(P(max_solver_step) <= P(tau_thrust_up), max_solver_step, "s must be <= tau_thrust_up");
    REQUIRE(P(max_solver_step) <= P(tau_thrust_down), max_solver_step,
            "s must be <= tau_thrust_down");
#undef REQUIRE
    return 0;
}

static double quat_norm2(const double *x)
{
    return x[SX_qw] * x[SX_qw] + x[SX_qx] * x[SX_qx] + x[SX_qy] * x[SX_qy] + x[SX_qz] * x[SX_qz];
}

int model_validate(const ModelData *m, char *msg, size_t n)
{
    if (check_finite(m, 0, msg, n) || check_parameters(m, msg, n)) return 1;
    const double n2 = quat_norm2(model_states_c(m));
    if (!(n2 > 1e-12 && n2 < HUGE_VAL))
        return bad(msg, n, "%s = %g with qx, qy, qz: the start quaternion has zero or "
                   "overflowing norm", "qw", P(qw));
    const double L = P(L);
    if (P(r) * P(r) + P(s) * P(s) >= L * L * (1.0 - FP_MIN_ZETA_RATIO * FP_MIN_ZETA_RATIO)) {
        snprintf(msg, n, "r = %g, s = %g: the start pendulum is (nearly) horizontal, need "
                 "r^2 + s^2 < L^2 = %g", P(r), P(s), L * L);
        return 1;
    }
    return 0;
}

int model_validate_state(const ModelData *m, int initialized, char *msg, size_t n)
{
    if (check_finite(m, 1, msg, n)) return 1;
    if (!isfinite(m->time) || !isfinite(m->drop_time)) {
        snprintf(msg, n, "time = %g, drop_time = %g: not finite", m->time, m->drop_time);
        return 1;
    }
    for (int i = 0; i < FP_N_BOOL; i++)
        if (m->boolean[i] != 0 && m->boolean[i] != 1) {
            snprintf(msg, n, "%s = %d is not a Boolean", FP_BOOL_NAME[i], m->boolean[i]);
            return 1;
        }
    if (m->states_changed != 0 && m->states_changed != 1) {
        snprintf(msg, n, "states_changed = %d is not 0 or 1", m->states_changed);
        return 1;
    }
    if (!initialized) return 0; /* its parameters are checked on leaving initialisation */
    if (check_parameters(m, msg, n)) return 1;
    const double n2 = quat_norm2(model_states_c(m));
    if (!(n2 > 1e-12 && n2 < 1e12))
        return bad(msg, n, "%s = %g with qx, qy, qz: the quaternion is degenerate", "qw", P(qw));
    const double L = P(L);
    if (P(r) * P(r) + P(s) * P(s) > L * L) {
        snprintf(msg, n, "r = %g, s = %g: the pendulum's centre of mass is farther than L = %g "
                 "from its base", P(r), P(s), L);
        return 1;
    }
    return 0;
}

void model_initialize(ModelData *m)
{
    double q[4];
    double *x = model_states(m);
    unit_quat(x, q);
    x[SX_qw] = q[0];
    x[SX_qx] = q[1];
    x[SX_qy] = q[2];
    x[SX_qz] = q[3];
    m->cos_max_angle = cos(P(max_pendulum_angle));
    if (m->boolean[VRB_pendulum_held]) model_set_held(m, 1);
    m->boolean[VRB_pendulum_dropped] = 0;
    m->drop_time = 0.0;
    m->states_changed = 0;
}

void model_calculate(ModelData *m, int with_derivatives)
{
    const double *x = model_states_c(m);
    double q[4], R[3][3];
    unit_quat(x, q);
    quat_to_rot(q, R);
    /* ZYX Euler angles, R = Rz(alpha) Ry(beta) Rx(gamma), eq. (1) */
    P(alpha) = atan2(R[1][0], R[0][0]);
    P(beta) = asin(clamp(-R[2][0], -1.0, 1.0));
    P(gamma) = atan2(R[2][1], R[2][2]);
    const double L = P(L), r = x[SX_r], s = x[SX_s], d = P(mount_offset);
    const double zeta2 = L * L - r * r - s * s;
    const double zeta = zeta2 > 0.0 ? sqrt(zeta2) : 0.0;
    const double k = P(pendulum_length) / L;
    P(tip_x) = x[SX_x] + R[0][2] * d + k * r;
    P(tip_y) = x[SX_y] + R[1][2] * d + k * s;
    P(tip_z) = x[SX_z] + R[2][2] * d + k * zeta;
    if (with_derivatives) model_derivatives(m, x, &m->real[FP_DER_VR0]);
}

/* Unit quaternion in place (the same floats as unit_quat). Returns 0, leaving it as it
 * is, if it is zero or not finite. */
static int normalise(double *x)
{
    const double n2 = quat_norm2(x);
    if (!(n2 > 0.0 && n2 < HUGE_VAL)) return 0;
    const double k = 1.0 / sqrt(n2);
    x[SX_qw] *= k;
    x[SX_qx] *= k;
    x[SX_qy] *= k;
    x[SX_qz] *= k;
    return 1;
}

/* Every state finite: a sum of them is (inf and NaN propagate; finite states near 1e308
 * that overflow it are as wrong). */
static int states_finite(const double *x)
{
    double acc = 0.0;
    for (int i = 0; i < FP_N_STATES; i++) acc += x[i];
    return acc - acc == 0.0;
}

/* A state after a substep (its quaternion normalised): finite, with a unit quaternion. */
static int state_ok(const double *x)
{
    const double n2 = quat_norm2(x);
    return states_finite(x) && n2 > 0.5 && n2 < 2.0;
}

static int step_failed(const double *x, double t, char *msg, size_t n)
{
    char names[200] = "";
    size_t k = 0;
    for (int i = 0; i < FP_N_STATES && k < sizeof names; i++)
        if (!isfinite(x[i]))
            k += (size_t)snprintf(names + k, sizeof names - k, "%s%s", k ? ", " : "",
                                  FP_REAL_NAME[FP_STATE_VR0 + i]);
    const double n2 = quat_norm2(x);
    if (k)
        snprintf(msg, n, "the state became non-finite (%s) in the RK4 substep from t = %.9g s",
                 names, t);
    else if (!(n2 > 0.5 && n2 < 2.0))
        snprintf(msg, n, "the attitude quaternion became degenerate (|q|^2 = %g) in the RK4 "
                 "substep from t = %.9g s", n2, t);
    else
        snprintf(msg, n, "the state overflowed (states near 1e308) in the RK4 substep from "
                 "t = %.9g s", t);
    return FP_STEP_NONFINITE;
}

/* One classical RK4 step of length h from x into out (may not alias x). Returns 0 if the
 * quaternion could not be normalised. */
static int rk4(const ModelData *m, const double *x, double h, double *out)
{
    double k1[FP_N_STATES], k2[FP_N_STATES], k3[FP_N_STATES], k4[FP_N_STATES];
    double y[FP_N_STATES];
    model_derivatives(m, x, k1);
    for (int i = 0; i < FP_N_STATES; i++) y[i] = x[i] + 0.5 * h * k1[i];
    model_derivatives(m, y, k2);
    for (int i = 0; i < FP_N_STATES; i++) y[i] = x[i] + 0.5 * h * k2[i];
    model_derivatives(m, y, k3);
    for (int i = 0; i < FP_N_STATES; i++) y[i] = x[i] + h * k3[i];
    model_derivatives(m, y, k4);
    for (int i = 0; i < FP_N_STATES; i++)
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return normalise(out);
}

/* The indicator crossed zero inside (0, h]: find the crossing tau by the Illinois
 * variant of regula falsi on tau -> indicator(rk4(x, tau)), write the state there. */
static double find_crossing(const ModelData *m, const double *x, double e0, double h,
                            double e1, double *xc)
{
    double a = 0.0, fa = e0, b = h, fb = e1;
    double xb[FP_N_STATES];
    rk4(m, x, h, xb);
    int side = 0;
    for (int it = 0; it < 100 && b - a > 1e-14 * (1.0 + h); it++) {
        double c = (a * fb - b * fa) / (fb - fa);
        if (!(c > a && c < b)) c = 0.5 * (a + b);
        double xcand[FP_N_STATES];
        rk4(m, x, c, xcand);
        const double fc = model_event_indicator(m, xcand);
        if (fc <= 0.0) {
            b = c;
            fb = fc;
            memcpy(xb, xcand, sizeof xb);
            if (side == -1) fa *= 0.5;
            side = -1;
        } else {
            a = c;
            fa = fc;
            if (side == 1) fb *= 0.5;
            side = 1;
        }
        if (fabs(fc) < 1e-15) break;
    }
    memcpy(xc, xb, sizeof xb);
    return b; /* the first time with indicator <= 0, to within tolerance */
}

double model_substeps(const ModelData *m, double h)
{
    const double nd = ceil(h / P(max_solver_step) * (1.0 - 1e-12));
    return nd < 1.0 ? 1.0 : nd;
}

int model_do_step(ModelData *m, double h, char *msg, size_t n)
{
    const double t0 = m->time;
    const double nd = model_substeps(m, h);
    if (!(nd <= FP_MAX_SUBSTEPS)) { /* (long)nd would overflow first */
        snprintf(msg, n, "a step of %g s needs %g RK4 substeps of max_solver_step = %g s, "
                 "more than %g", h, nd, P(max_solver_step), FP_MAX_SUBSTEPS);
        return FP_STEP_TOO_LONG;
    }
    const long nsub = (long)nd;
    const double sub = h / (double)nsub;
    const int terminate = m->boolean[VRB_terminate_on_drop];
    double *x = model_states(m);
    double xn[FP_N_STATES];
    for (long k = 0; k < nsub; k++) {
        const double ts = t0 + (double)k * sub;
        const double te = (k + 1 == nsub) ? t0 + h : t0 + (double)(k + 1) * sub;
        double hk = te - ts; /* m->time is ts here */
        if (pendulum_free(m)) {
            const double e0 = model_event_indicator(m, x);
            if (e0 <= 0.0) { /* e.g. released beyond the limit */
                m->time = ts;
                model_latch_drop(m);
                if (terminate) return FP_STEP_DROPPED;
            } else {
                if (!rk4(m, x, hk, xn) || !states_finite(xn)) return step_failed(xn, ts, msg, n);
                const double e1 = model_event_indicator(m, xn);
                if (e1 <= 0.0) {
                    const double tau = find_crossing(m, x, e0, hk, e1, xn);
                    if (!state_ok(xn)) return step_failed(xn, ts, msg, n);
                    memcpy(x, xn, sizeof xn);
                    m->time = ts + tau;
                    model_latch_drop(m);
                    if (terminate) return FP_STEP_DROPPED;
                    hk = te - (ts + tau);
                    if (hk <= 0.0) {
                        m->time = te;
                        continue;
                    }
                } else {
                    memcpy(x, xn, sizeof xn);
                    m->time = te;
                    continue;
                }
            }
        }
        if (!rk4(m, x, hk, xn) || !states_finite(xn)) return step_failed(xn, m->time, msg, n);
        memcpy(x, xn, sizeof xn);
        m->time = te;
    }
    m->time = t0 + h;
    return FP_STEP_OK;
}
