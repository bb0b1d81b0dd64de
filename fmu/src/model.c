/* model.c: physics of the flying inverted pendulum plant; see model.h. */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "pendulum_eom.h"

#define P(name) (m->real[VR_##name])

/* The air's and the pushes' code off the hot path: kept out of line (and cold), so the
 * paper's plant (air off) runs the instructions it ran before the air existed. */
#if defined(__GNUC__)
#define FP_COLD __attribute__((noinline, cold))
#else
#define FP_COLD
#endif

void model_defaults(ModelData *m)
{
    memset(m, 0, sizeof *m);
    for (int i = 0; i < FP_N_REAL; i++) m->real[i] = FP_REAL_START[i];
    for (int i = 0; i < FP_N_BOOL; i++) m->boolean[i] = FP_BOOL_START[i];
    for (int i = 0; i < FP_N_STRING; i++) m->string[i] = FP_STRING_START[i];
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

/* ---------------------------------------------------------------- the air and pushes */

static int air_on(const ModelData *m) { return m->boolean[VRB_air]; }

static int pole_pushed(const ModelData *m)
{
    return P(pole_push_x) != 0.0 || P(pole_push_y) != 0.0 || P(pole_push_z) != 0.0;
}

static int vehicle_pushed(const ModelData *m)
{
    return P(vehicle_push_x) != 0.0 || P(vehicle_push_y) != 0.0 || P(vehicle_push_z) != 0.0;
}

static double dot3(const double a[3], const double b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* With air: the air's and a push's forces on the vehicle per unit mass [m/s2], added to
 * acc (in O): the linear drag against the wind (acc already holds -drag v), the body
 * drag 0.5 rho CdA |u| u and the rotor momentum drag c sqrt(T rho A) u_p, u the air
 * velocity relative to the vehicle and u_p its part in the rotor plane (normal to body
 * z), T >= 0 the total thrust [N]; a push on the vehicle, force / mass. */
static FP_COLD void vehicle_air(const ModelData *m, const double *x, double R[3][3],
                                double thrust, double acc[3])
{
    const double im = 1.0 / P(mass);
    const double w[3] = {P(wind_x), P(wind_y), P(wind_z)};
    const double u[3] = {w[0] - x[SX_vx], w[1] - x[SX_vy], w[2] - x[SX_vz]};
    const double rho = P(air_density), drag = P(drag);
    const double kb = 0.5 * rho * P(body_drag_area) * sqrt(dot3(u, u)) * im;
    const double km =
        P(momentum_drag_coef) * sqrt((thrust > 0.0 ? thrust : 0.0) * rho * P(disc_area)) * im;
    const double b3[3] = {R[0][2], R[1][2], R[2][2]};
    const double un = dot3(u, b3);
    for (int i = 0; i < 3; i++) acc[i] += drag * w[i] + kb * u[i] + km * (u[i] - un * b3[i]);
    if (vehicle_pushed(m)) {
        acc[0] += P(vehicle_push_x) * im;
        acc[1] += P(vehicle_push_y) * im;
        acc[2] += P(vehicle_push_z) * im;
    }
}

/* Gauss-Legendre, 8 nodes on [-1, 1] (nodes > 0; the rule is symmetric). */
static const double GL8_X[4] = {0.1834346424956498, 0.5255324099163290, 0.7966664774136267,
                                0.9602898564975363};
static const double GL8_W[4] = {0.3626837833783620, 0.3137066458778873, 0.2223810344533745,
                                0.1012285362903763};

/* J1 = int_0^l t |a - t b| dt and J2 = int_0^l t^2 |a - t b| dt for vectors a, b.
 *
 * With |b| l <= |a| / 2 (the tube turns slowly against the air): 8-point Gauss-Legendre.
 * |a - t b| = sqrt(Q(t)) is analytic off the zeros of the quadratic Q, which lie at
 * |t| = |a| / |b| >= 2 l, outside the Bernstein ellipse rho = 3 + sqrt(8) of [0, l];
 * on rho = 5 the integrands are below 1.8^n 1.9 |a| l^n while J_n >= |a| l^(n+1) /
 * (2 (n + 1)), so Trefethen's bound (ATAP, Thm 19.3: 64 M / (15 (rho^2 - 1) rho^16),
 * times l/2) gives a relative error below 3e-11 for J1 and J2, and below 1e-10 for
 * a J1 - b J2. Otherwise the closed form in t - t0 (t0 = a.b / |b|^2 the closest
 * approach, d its distance / |b|): int sqrt(t^2 + d^2) = (t S + d^2 asinh(t / d)) / 2,
 * int t S = S^3 / 3, int t^2 S = t S^3 / 4 - d^2 / 4 int S, with S = sqrt(t^2 + d^2);
 * there |t0|, d < 2 l, so no cancellation beyond a few digits. */
static void tube_moments(const double a[3], const double b[3], double l, double *j1,
                         double *j2)
{
    const double A = dot3(b, b), B = dot3(a, b), C = dot3(a, a);
    if (A * l * l <= 0.25 * C) {
        double s1 = 0.0, s2 = 0.0;
        const double h = 0.5 * l;
        for (int i = 0; i < 4; i++) {
            for (int sgn = -1; sgn <= 1; sgn += 2) {
                const double t = h * (1.0 + sgn * GL8_X[i]);
                const double q = C - 2.0 * B * t + A * t * t;
                const double f = GL8_W[i] * t * sqrt(q > 0.0 ? q : 0.0);
                s1 += f;
                s2 += f * t;
            }
        }
        *j1 = h * s1;
        *j2 = h * s2;
        return;
    }
    const double c[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]};
    const double t0 = B / A, d2 = dot3(c, c) / (A * A), d = sqrt(d2);
    const int use_d = d > 1e-150 * l; /* else d^2 asinh(t / d) is below any rounding */
    double k0 = 0.0, k1 = 0.0, k2 = 0.0;
    for (int end = 0; end < 2; end++) {
        const double t = end ? l - t0 : -t0, sign = end ? 1.0 : -1.0;
        const double S = sqrt(t * t + d2);
        const double p0 = 0.5 * (t * S + (use_d ? d2 * asinh(t / d) : 0.0));
        const double p1 = S * S * S / 3.0;
        k0 += sign * p0;
        k1 += sign * p1;
        k2 += sign * (t * p1 * 0.75 - 0.25 * d2 * p0);
    }
    const double sa = sqrt(A);
    *j1 = sa * (k1 + t0 * k0);
    *j2 = sa * (k2 + 2.0 * t0 * k1 + t0 * t0 * k0);
}

/* With air: the forces on the tube as their equivalent at the centre of mass per unit
 * pendulum mass, (1 / (m L)) sum l_i f_i [m/s2] in O (fmu/derive.py): the drag of the
 * air velocity normal to the tube, 0.5 rho Cd D |u_n| u_n per unit length along it; a
 * push at pole_push_height. vb: the base's velocity in O; zeta > 0 as in (12). */
static void tube_forces(const ModelData *m, const double *x, const double vb[3], double zeta,
                        double f[3])
{
    const double L = P(L), r = x[SX_r], s = x[SX_s];
    const double k = 1.0 / (P(pendulum_mass) * L);
    const double e[3] = {r / L, s / L, zeta / L};
    const double rd = x[SX_r_dot], sd = x[SX_s_dot];
    /* the tube's points move at vb + l b, l from the base along it (b normal to it) */
    const double b[3] = {rd / L, sd / L, -(r * rd + s * sd) / (zeta * L)};
    const double u0[3] = {P(wind_x) - vb[0], P(wind_y) - vb[1], P(wind_z) - vb[2]};
    const double ue = dot3(u0, e);
    const double a[3] = {u0[0] - ue * e[0], u0[1] - ue * e[1], u0[2] - ue * e[2]};
    double j1, j2;
    tube_moments(a, b, P(pendulum_length), &j1, &j2);
    const double kd = 0.5 * P(air_density) * P(pendulum_drag_coef) * P(pendulum_diameter) * k;
    for (int i = 0; i < 3; i++) f[i] = kd * (a[i] * j1 - b[i] * j2);
    if (pole_pushed(m)) {
        const double h = clamp(P(pole_push_height), 0.0, P(pendulum_length)) * k;
        f[0] += P(pole_push_x) * h;
        f[1] += P(pole_push_y) * h;
        f[2] += P(pole_push_z) * h;
    }
}

/* Attitude: q' = q (x) (0, omega) / 2, plus a pull back to unit norm. */
static void attitude_derivatives(const double *x, double *dx)
{
    const double wx = x[SX_omega_x], wy = x[SX_omega_y], wz = x[SX_omega_z];
    const double n2 = x[SX_qw] * x[SX_qw] + x[SX_qx] * x[SX_qx] + x[SX_qy] * x[SX_qy] +
                      x[SX_qz] * x[SX_qz];
    const double ks = FP_QUAT_STAB * (1.0 - n2);
    const double qw = x[SX_qw], qx = x[SX_qx], qy = x[SX_qy], qz = x[SX_qz];
    dx[SX_qw] = 0.5 * (-qx * wx - qy * wy - qz * wz) + ks * qw;
    dx[SX_qx] = 0.5 * (qw * wx + qy * wz - qz * wy) + ks * qx;
    dx[SX_qy] = 0.5 * (qw * wy - qx * wz + qz * wx) + ks * qy;
    dx[SX_qz] = 0.5 * (qw * wz + qx * wy - qy * wx) + ks * qz;
}

typedef struct {
    double r, s;
} Accel2;

/* What the forces on the tube add to (r_dd, s_dd) [m/s2] (fmu/derive.py): the base moves
 * at v + R (omega x d). */
static FP_COLD Accel2 tube_accel(const ModelData *m, const double *x, double R[3][3],
                                 double zeta)
{
    const double d = P(mount_offset), wx = x[SX_omega_x], wy = x[SX_omega_y];
    const double cx = wy * d, cy = -wx * d;
    const double vb[3] = {x[SX_vx] + R[0][0] * cx + R[0][1] * cy,
                          x[SX_vy] + R[1][0] * cx + R[1][1] * cy,
                          x[SX_vz] + R[2][0] * cx + R[2][1] * cy};
    double f[3];
    Accel2 out;
    tube_forces(m, x, vb, zeta, f);
    pendulum_force_eom(P(L), x[SX_r], x[SX_s], zeta, f[0], f[1], f[2], &out.r, &out.s);
    return out;
}

/* Pendulum (12), driven by the acceleration of its base at d = (0, 0, mount_offset) in
 * the body: the vehicle's (ax, ay, az) in O plus omega_dot x d + omega x (omega x d),
 * rotated into O. dx[SX_omega_*] must hold omega_dot. */
static void pendulum_derivatives(const ModelData *m, const double *x, double *dx,
                                 double R[3][3], double ax, double ay, double az)
{
    if (!pendulum_free(m)) {
        dx[SX_r] = dx[SX_s] = dx[SX_r_dot] = dx[SX_s_dot] = 0.0;
        return;
    }
    const double wx = x[SX_omega_x], wy = x[SX_omega_y], wz = x[SX_omega_z];
    const double wdx = dx[SX_omega_x], wdy = dx[SX_omega_y];
    const double g = P(g), d = P(mount_offset);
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
    if (air_on(m)) {
        const Accel2 f = tube_accel(m, x, R, zeta);
        rdd += f.r;
        sdd += f.s;
    }
    dx[SX_r] = rd;
    dx[SX_s] = sd;
    dx[SX_r_dot] = rdd;
    dx[SX_s_dot] = sdd;
}

/* The paper's model: on-board rate and thrust loops. */
static void rates_derivatives(const ModelData *m, const double *x, double *dx)
{
    double q[4], R[3][3];
    unit_quat(x, q);
    quat_to_rot(q, R);

    /* on-board rate loop: first order towards omega_cmd - gyro bias, saturated */
    const double wx = x[SX_omega_x], wy = x[SX_omega_y], wz = x[SX_omega_z];
    const double amax = P(max_angular_accel), itau = 1.0 / P(tau_rate);
    dx[SX_omega_x] = clamp((P(omega_x_cmd) - P(gyro_bias_x) - wx) * itau, -amax, amax);
    dx[SX_omega_y] = clamp((P(omega_y_cmd) - P(gyro_bias_y) - wy) * itau, -amax, amax);
    dx[SX_omega_z] = clamp((P(omega_z_cmd) - P(gyro_bias_z) - wz) * itau, -amax, amax);

    /* thrust: first order, faster up than down, command clipped to [a_min, a_max] */
    const double a = x[SX_a];
    const double ac = clamp(P(a_cmd), P(a_min), P(a_max));
    dx[SX_a] = (ac - a) / (ac > a ? P(tau_thrust_up) : P(tau_thrust_down));

    attitude_derivatives(x, dx);

    /* translation (5) plus linear drag; the air and a push */
    const double g = P(g), drag = P(drag);
    double ax = R[0][2] * a - drag * x[SX_vx];
    double ay = R[1][2] * a - drag * x[SX_vy];
    double az = R[2][2] * a - g - drag * x[SX_vz];
    dx[SX_x] = x[SX_vx];
    dx[SX_y] = x[SX_vy];
    dx[SX_z] = x[SX_vz];
    dx[SX_vx] = ax;
    dx[SX_vy] = ay;
    dx[SX_vz] = az;
    if (air_on(m)) {
        vehicle_air(m, x, R, P(mass) * a, &dx[SX_vx]);
        ax = dx[SX_vx];
        ay = dx[SX_vy];
        az = dx[SX_vz];
    }
    for (int i = 0; i < 4; i++) dx[SX_rotor_speed_1 + i] = 0.0; /* no rotors here */

    pendulum_derivatives(m, x, dx, R, ax, ay, az);
}

/* The quad X of the motors mode, as spec.MOTOR_LAYOUT: body x and y signs of each
 * rotor, and its spin seen from above (+1 CCW, -1 CW). */
static const double ROTOR_SX[4] = {+1.0, -1.0, +1.0, -1.0};
static const double ROTOR_SY[4] = {-1.0, +1.0, +1.0, -1.0};
static const double ROTOR_CCW[4] = {+1.0, +1.0, -1.0, -1.0};

/* The rotor speed [rad/s] that motor command u settles at: u clipped to [0, 1], scaled
 * between spin_min and spin_max to c in [0, 1]; thrust fraction (1 - e) c + e c^2. */
static double rotor_target(const ModelData *m, double u)
{
    const double c =
        clamp((clamp(u, 0.0, 1.0) - P(spin_min)) / (P(spin_max) - P(spin_min)), 0.0, 1.0);
    const double e = P(thrust_expo);
    return P(motor_speed_max) * sqrt((1.0 - e) * c + e * c * c);
}

/* Thrust of one rotor [N]: k w |w|, k = motor_thrust_max / motor_speed_max^2. */
static double rotor_thrust(const ModelData *m, double w)
{
    const double wm = P(motor_speed_max);
    return P(motor_thrust_max) / (wm * wm) * w * fabs(w);
}

/* Mass-normalised collective thrust [m/s2] of the rotors at speeds w[0..3]. */
static double rotors_specific_thrust(const ModelData *m, const double *w)
{
    double t = 0.0;
    for (int i = 0; i < 4; i++) t += rotor_thrust(m, w[i]);
    return t / P(mass);
}

/* y = I^-1 b for the symmetric inertia tensor (positive definite, checked). */
static void inertia_solve(const ModelData *m, const double b[3], double y[3])
{
    const double a = P(inertia_xx), d = P(inertia_yy), f = P(inertia_zz);
    const double bb = P(inertia_xy), c = P(inertia_xz), e = P(inertia_yz);
    const double c00 = d * f - e * e, c01 = c * e - bb * f, c02 = bb * e - c * d;
    const double c11 = a * f - c * c, c12 = bb * c - a * e, c22 = a * d - bb * bb;
    const double det = a * c00 + bb * c01 + c * c02;
    y[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) / det;
    y[1] = (c01 * b[0] + c11 * b[1] + c12 * b[2]) / det;
    y[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det;
}

/* Four rotors on a rigid body, a ground plane at ground_z. */
static void motors_derivatives(const ModelData *m, const double *x, double *dx)
{
    double q[4], R[3][3];
    unit_quat(x, q);
    quat_to_rot(q, R);

    /* rotors: first-order speed lags, faster up than down */
    const double *w = &x[SX_rotor_speed_1];
    double thrust[4];
    for (int i = 0; i < 4; i++) {
        const double target = rotor_target(m, m->real[VR_motor_1 + i]);
        dx[SX_rotor_speed_1 + i] =
            (target - w[i]) / (target > w[i] ? P(tau_thrust_up) : P(tau_thrust_down));
        thrust[i] = rotor_thrust(m, w[i]);
    }

    /* body torques [N m], FLU: a rotor's thrust at (x, y) in the body gives
     * (y T, -x T, 0); its drag torque is -moment_constant T for CCW, + for CW */
    double tau[3] = {0.0, 0.0, 0.0}, t_sum = 0.0, t_dot = 0.0;
    const double wm = P(motor_speed_max), kt = P(motor_thrust_max) / (wm * wm);
    for (int i = 0; i < 4; i++) {
        tau[0] += ROTOR_SY[i] * P(rotor_y) * thrust[i];
        tau[1] -= ROTOR_SX[i] * P(rotor_x) * thrust[i];
        tau[2] -= ROTOR_CCW[i] * P(moment_constant) * thrust[i];
        t_sum += thrust[i];
        t_dot += 2.0 * kt * fabs(w[i]) * dx[SX_rotor_speed_1 + i];
    }
    const double a = t_sum / P(mass);
    dx[SX_a] = t_dot / P(mass); /* the state a follows the rotors' thrust */

    /* rigid body: I omega' = tau - omega x I omega, minus rotational air resistance */
    const double wx = x[SX_omega_x], wy = x[SX_omega_y], wz = x[SX_omega_z];
    const double hx = P(inertia_xx) * wx + P(inertia_xy) * wy + P(inertia_xz) * wz;
    const double hy = P(inertia_xy) * wx + P(inertia_yy) * wy + P(inertia_yz) * wz;
    const double hz = P(inertia_xz) * wx + P(inertia_yz) * wy + P(inertia_zz) * wz;
    const double rhs[3] = {tau[0] - (wy * hz - wz * hy), tau[1] - (wz * hx - wx * hz),
                           tau[2] - (wx * hy - wy * hx)};
    double wd[3];
    inertia_solve(m, rhs, wd);
    const double cd = P(angular_drag);
    dx[SX_omega_x] = wd[0] - cd * wx;
    dx[SX_omega_y] = wd[1] - cd * wy;
    dx[SX_omega_z] = wd[2] - cd * wz;

    attitude_derivatives(x, dx);

    /* translation plus linear drag, the air and a push, as with rates */
    const double g = P(g), drag = P(drag);
    double ax = R[0][2] * a - drag * x[SX_vx];
    double ay = R[1][2] * a - drag * x[SX_vy];
    double az = R[2][2] * a - g - drag * x[SX_vz];
    if (air_on(m)) {
        dx[SX_vx] = ax;
        dx[SX_vy] = ay;
        dx[SX_vz] = az;
        vehicle_air(m, x, R, t_sum, &dx[SX_vx]);
        ax = dx[SX_vx];
        ay = dx[SX_vy];
        az = dx[SX_vz];
    }
    dx[SX_x] = x[SX_vx];
    dx[SX_y] = x[SX_vy];
    dx[SX_z] = x[SX_vz];
    if (x[SX_z] <= P(ground_z) && az <= 0.0) {
        /* pressed into the ground: it stops the vehicle and holds its attitude as it is */
        ax = -x[SX_vx] / FP_GROUND_TAU;
        ay = -x[SX_vy] / FP_GROUND_TAU;
        az = -x[SX_vz] / FP_GROUND_TAU;
        dx[SX_omega_x] = -wx / FP_GROUND_TAU;
        dx[SX_omega_y] = -wy / FP_GROUND_TAU;
        dx[SX_omega_z] = -wz / FP_GROUND_TAU;
    }
    dx[SX_vx] = ax;
    dx[SX_vy] = ay;
    dx[SX_vz] = az;

    pendulum_derivatives(m, x, dx, R, ax, ay, az);
}

void model_derivatives(const ModelData *m, const double *x, double *dx)
{
    if (model_motors(m)) motors_derivatives(m, x, dx);
    else rates_derivatives(m, x, dx);
}

/* Motors, after a Co-Simulation substep: a vehicle that went through the ground is put
 * back on it (then *hit = 1 if hit is given), its speed left to the derivatives' damper
 * (FP_GROUND_TAU, as in ME) and set to rest below FP_GROUND_REST; the state a is the
 * rotors' thrust again (not its integral). */
static void motors_after_substep(const ModelData *m, double *x, int *hit)
{
    if (x[SX_z] < P(ground_z)) {
        if (hit) *hit = 1;
        x[SX_z] = P(ground_z);
    }
    if (x[SX_z] == P(ground_z)) {
        double *v = &x[SX_vx], *w = &x[SX_omega_x];
        if (fabs(v[0]) + fabs(v[1]) + fabs(v[2]) + fabs(w[0]) + fabs(w[1]) + fabs(w[2]) <
            FP_GROUND_REST)
            v[0] = v[1] = v[2] = w[0] = w[1] = w[2] = 0.0;
    }
    x[SX_a] = rotors_specific_thrust(m, &x[SX_rotor_speed_1]);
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
    REQUIRE(P(spin_max) > P(spin_min), spin_max, "must be > spin_min");
#undef REQUIRE
    /* Sylvester: the inertia tensor is positive definite */
    const double a = P(inertia_xx), d = P(inertia_yy), f = P(inertia_zz);
    const double b = P(inertia_xy), c = P(inertia_xz), e = P(inertia_yz);
    const double det = a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d);
    if (!(a * d - b * b > 0.0 && det > 0.0)) {
        snprintf(msg, n, "inertia_xx..inertia_yz = (%g, %g, %g; %g, %g, %g) kg.m2: the inertia "
                 "tensor is not positive definite", a, d, f, b, c, e);
        return 1;
    }
    return 0;
}

static double quat_norm2(const double *x)
{
    return x[SX_qw] * x[SX_qw] + x[SX_qx] * x[SX_qx] + x[SX_qy] * x[SX_qy] + x[SX_qz] * x[SX_qz];
}

/* Each String holds one of its choices. */
static int check_strings(const ModelData *m, char *msg, size_t n)
{
    for (int i = 0; i < FP_N_STRING; i++) {
        int k = 0;
        while (k < 8 && FP_STRING_CHOICES[i][k]) k++;
        if (m->string[i] < 0 || m->string[i] >= k) {
            snprintf(msg, n, "%s: choice %d is not one of its %d", FP_STRING_NAME[i],
                     m->string[i], k);
            return 1;
        }
    }
    return 0;
}

/* Motors, the start values: rotor speeds in [0, motor_speed_max], the vehicle not below
 * the ground. */
static int check_motors_state(const ModelData *m, char *msg, size_t n)
{
    if (!model_motors(m)) return 0;
    for (int i = 0; i < 4; i++) {
        const double w = m->real[VR_rotor_speed_1 + i];
        if (!(w >= 0.0 && w <= P(motor_speed_max))) {
            snprintf(msg, n, "%s = %g rad/s is outside [0, motor_speed_max = %g] rad/s",
                     FP_REAL_NAME[VR_rotor_speed_1 + i], w, P(motor_speed_max));
            return 1;
        }
    }
    if (!(P(z) >= P(ground_z))) {
        snprintf(msg, n, "z = %g m is below ground_z = %g m", P(z), P(ground_z));
        return 1;
    }
    return 0;
}

int model_validate(const ModelData *m, char *msg, size_t n)
{
    if (check_finite(m, 0, msg, n) || check_strings(m, msg, n) || check_parameters(m, msg, n) ||
        check_motors_state(m, msg, n))
        return 1;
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
    if (m->ground_step != 0 && m->ground_step != 1) {
        snprintf(msg, n, "ground_step = %d is not 0 or 1", m->ground_step);
        return 1;
    }
    if (m->ground_step && !(isfinite(m->step_dv[0] + m->step_dv[1] + m->step_dv[2]) &&
                            m->step_h > 0.0 && isfinite(m->step_h))) {
        snprintf(msg, n, "the last ground step's velocity change (%g, %g, %g) m/s over %g s "
                 "is not finite", m->step_dv[0], m->step_dv[1], m->step_dv[2], m->step_h);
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
    if (check_strings(m, msg, n)) return 1;
    if (!initialized) return 0; /* its parameters are checked on leaving initialisation */
    /* not check_motors_state: ME lets the vehicle sink into the ground by a little */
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
    if (model_motors(m)) x[SX_a] = rotors_specific_thrust(m, &x[SX_rotor_speed_1]);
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
    /* accelerometer: R^T (v' + g e_z), the specific force in the body; gyro: omega + bias */
    double dxl[FP_N_STATES];
    double *dx = with_derivatives ? &m->real[FP_DER_VR0] : dxl;
    model_derivatives(m, x, dx);
    /* after a CS step on or into the ground (motors), the step's mean instead: the
     * ground's impact within the step is in no derivative, and an IMU integrating the
     * specific force over that step measures it */
    double fx = dx[SX_vx], fy = dx[SX_vy], fz = dx[SX_vz] + P(g);
    if (m->ground_step) {
        fx = m->step_dv[0] / m->step_h;
        fy = m->step_dv[1] / m->step_h;
        fz = m->step_dv[2] / m->step_h + P(g);
    }
    P(accel_x) = R[0][0] * fx + R[1][0] * fy + R[2][0] * fz;
    P(accel_y) = R[0][1] * fx + R[1][1] * fy + R[2][1] * fz;
    P(accel_z) = R[0][2] * fx + R[1][2] * fy + R[2][2] * fz;
    P(gyro_x) = x[SX_omega_x] + P(gyro_bias_x);
    P(gyro_y) = x[SX_omega_y] + P(gyro_bias_y);
    P(gyro_z) = x[SX_omega_z] + P(gyro_bias_z);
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

/* One Co-Simulation substep: RK4, then (motors) the ground (*hit = 1 if it stopped the
 * vehicle) and the thrust state. */
static int substep(const ModelData *m, const double *x, double h, double *out, int *hit)
{
    const int ok = rk4(m, x, h, out);
    if (ok && model_motors(m)) motors_after_substep(m, out, hit);
    return ok;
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
    /* motors: a step on or into the ground keeps its velocity change for the
     * accelerometer (model_calculate) */
    int hit = model_motors(m) && x[SX_z] <= P(ground_z);
    const double v0[3] = {x[SX_vx], x[SX_vy], x[SX_vz]};
    m->ground_step = 0;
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
                if (!substep(m, x, hk, xn, &hit) || !states_finite(xn))
                    return step_failed(xn, ts, msg, n);
                const double e1 = model_event_indicator(m, xn);
                if (e1 <= 0.0) {
                    const double tau = find_crossing(m, x, e0, hk, e1, xn);
                    if (model_motors(m)) motors_after_substep(m, xn, &hit);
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
        if (!substep(m, x, hk, xn, &hit) || !states_finite(xn))
            return step_failed(xn, m->time, msg, n);
        memcpy(x, xn, sizeof xn);
        m->time = te;
    }
    m->time = t0 + h;
    if (hit) {
        m->ground_step = 1;
        m->step_dv[0] = x[SX_vx] - v0[0];
        m->step_dv[1] = x[SX_vy] - v0[1];
        m->step_dv[2] = x[SX_vz] - v0[2];
        m->step_h = h;
    }
    return FP_STEP_OK;
}
