"""The controller's own nonlinear model: paper (5), (7) and (12), in plain floats.

Frames: O inertial, z up, gravity -g along z. Attitude ZYX Euler angles,
``R = Rz(alpha) Ry(beta) Rx(gamma)`` (paper (1)), body to O; thrust along body +z.
Body rates (omega_x, omega_y, omega_z) are the angular velocity in the body frame,
``dR/dt = R [omega]x``; their relation to the Euler rates is paper (6). (The printed
(7) lists the rates in reverse order, (omega_z, omega_y, omega_x) against
(alpha', beta', gamma'); the code follows (6).)

The pendulum equations (12) are derived here, not copied from the damaged (13)-(14):
with the base acceleration (ax, ay, az) and ``zeta = sqrt(L^2 - r^2 - s^2)``, the
Lagrange equations (10)-(11) of the Lagrangian (9) are linear in (r'', s''):

    (I + J J^T) [r'', s'']^T = -[ax, ay]^T - J (az + g + qd^T H qd)

where ``J = grad zeta = -(r, s)/zeta``, ``H`` is the Hessian of zeta and
``qd = (r', s')``. The terms ``(z' + zeta') dJ/dt`` and ``dL/dq`` of the velocity part
cancel because ``d(zeta')/dq = dJ/dt``. With the base at rest this reduces to (15)-(16).

All functions take and return Python floats or tuples for speed (the observer runs them
at 200 Hz); :func:`full_dynamics_array` wraps them for numpy users.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "rot_zyx",
    "quat_to_euler",
    "euler_to_quat",
    "euler_rates_from_body_rates",
    "body_rates_from_euler_rates",
    "pendulum_accel",
    "pendulum_accel_newton",
    "vehicle_dynamics",
    "mount_accel",
    "mount_point",
    "full_dynamics",
    "full_dynamics_array",
    "rotating_dynamics",
    "rotating_dynamics_array",
    "thrust_direction_w",
]


def rot_zyx(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Rotation matrix body to O, paper (1)-(4): ``Rz(alpha) Ry(beta) Rx(gamma)``."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return np.array(
        [
            [ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
            [sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg],
            [-sb, cb * sg, cb * cg],
        ]
    )


def quat_to_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX Euler angles (alpha, beta, gamma) [rad] of a unit quaternion (scalar first).

    The quaternion need not be normalised; it must not be zero.
    """
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not n > 0.0:
        raise ValueError("quaternion has zero norm")
    qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
    alpha = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    sb = 2.0 * (qw * qy - qz * qx)
    beta = math.asin(1.0 if sb > 1.0 else (-1.0 if sb < -1.0 else sb))
    gamma = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    return alpha, beta, gamma


def euler_to_quat(alpha: float, beta: float, gamma: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), body to O, of ZYX Euler angles [rad]."""
    ca, sa = math.cos(alpha / 2), math.sin(alpha / 2)
    cb, sb = math.cos(beta / 2), math.sin(beta / 2)
    cg, sg = math.cos(gamma / 2), math.sin(gamma / 2)
    return (
        ca * cb * cg + sa * sb * sg,
        ca * cb * sg - sa * sb * cg,
        ca * sb * cg + sa * cb * sg,
        sa * cb * cg - ca * sb * sg,
    )


def euler_rates_from_body_rates(
    beta: float, gamma: float, wx: float, wy: float, wz: float
) -> tuple[float, float, float]:
    """Euler rates (alpha', beta', gamma') [rad/s] from body rates, inverse of paper (6)."""
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    alpha_dot = (sg * wy + cg * wz) / cb
    beta_dot = cg * wy - sg * wz
    gamma_dot = wx + sb * alpha_dot
    return alpha_dot, beta_dot, gamma_dot


def body_rates_from_euler_rates(
    beta: float, gamma: float, alpha_dot: float, beta_dot: float, gamma_dot: float
) -> tuple[float, float, float]:
    """Body rates (omega_x, omega_y, omega_z) [rad/s] from Euler rates, paper (6)."""
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return (
        gamma_dot - sb * alpha_dot,
        cg * beta_dot + sg * cb * alpha_dot,
        -sg * beta_dot + cg * cb * alpha_dot,
    )


def pendulum_accel(
    r: float,
    s: float,
    rd: float,
    sd: float,
    ax: float,
    ay: float,
    az: float,
    g: float,
    L: float,
) -> tuple[float, float]:
    """Pendulum accelerations (r'', s'') [m/s^2], paper (12), from the Lagrangian (9).

    Parameters
    ----------
    r, s : float
        Pendulum centre of mass relative to its base, along x and y of O [m];
        ``r^2 + s^2 < L^2``.
    rd, sd : float
        Their rates [m/s].
    ax, ay, az : float
        Acceleration of the pendulum base in O [m/s^2].
    g, L : float
        Gravity [m/s^2] and base to centre of mass [m].
    """
    zeta2 = L * L - r * r - s * s
    zeta = math.sqrt(zeta2)
    jr, js = -r / zeta, -s / zeta
    # qd^T H qd with H the Hessian of zeta
    rs_dot = r * rd + s * sd
    quad = -(rd * rd + sd * sd) / zeta - rs_dot * rs_dot / (zeta2 * zeta)
    c = az + g + quad
    b1 = -ax - jr * c
    b2 = -ay - js * c
    m11 = 1.0 + jr * jr
    m12 = jr * js
    m22 = 1.0 + js * js
    det = m11 * m22 - m12 * m12
    return (m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det


def pendulum_accel_newton(
    r: float, s: float, rd: float, sd: float, ax: float, ay: float, az: float, g: float, L: float
) -> tuple[float, float]:
    """(r'', s'') from Newton's law with a constraint force: an independent check of
    :func:`pendulum_accel` (the same arguments and units).

    The centre of mass ``rho = (r, s, zeta)`` relative to the base obeys
    ``rho'' = -(a_base + g e_z) + lam * rho`` with ``lam`` fixed by ``|rho| = L``.
    """
    zeta = math.sqrt(L * L - r * r - s * s)
    zd = -(r * rd + s * sd) / zeta
    lam = (r * ax + s * ay + zeta * (az + g) - (rd * rd + sd * sd + zd * zd)) / (L * L)
    return -ax + lam * r, -ay + lam * s


def vehicle_dynamics(
    alpha: float, beta: float, gamma: float, wx: float, wy: float, wz: float, a: float, g: float
) -> tuple[float, float, float, float, float, float]:
    """The vehicle's accelerations and Euler rates, paper (5) and (6).

    Parameters
    ----------
    alpha, beta, gamma : float
        ZYX Euler angles [rad], body to O.
    wx, wy, wz : float
        Body rates [rad/s].
    a : float
        Mass-normalised thrust along body +z [m/s^2].
    g : float
        Gravity [m/s^2], along -z of O.

    Returns
    -------
    (ax, ay, az, alpha_dot, beta_dot, gamma_dot)
        Acceleration of the centre of mass in O [m/s^2] and the Euler rates [rad/s].
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    ax = a * (ca * sb * cg + sa * sg)
    ay = a * (sa * sb * cg - ca * sg)
    az = a * cb * cg - g
    alpha_dot = (sg * wy + cg * wz) / cb
    beta_dot = cg * wy - sg * wz
    gamma_dot = wx + sb * alpha_dot
    return ax, ay, az, alpha_dot, beta_dot, gamma_dot


def mount_accel(
    ax: float,
    ay: float,
    az: float,
    alpha: float,
    beta: float,
    gamma: float,
    wx: float,
    wy: float,
    wz: float,
    wx_dot: float,
    wy_dot: float,
    d: float,
) -> tuple[float, float, float]:
    """Acceleration in O [m/s^2] of the point ``d`` [m] along body +z (beyond the paper:
    the pendulum's base on its mount, as the FMU models it): the centre of mass's
    ``(ax, ay, az)`` plus ``R (omega' x d + omega x (omega x d))``.

    Parameters
    ----------
    ax, ay, az : float
        Acceleration of the centre of mass in O [m/s^2].
    alpha, beta, gamma : float
        ZYX Euler angles [rad], body to O.
    wx, wy, wz : float
        Body rates omega [rad/s].
    wx_dot, wy_dot : float
        Their rates [rad/s^2] (omega_z' does not enter).
    d : float
        The point's offset along body +z [m].
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    bx = (wy_dot + wz * wx) * d
    by = (-wx_dot + wz * wy) * d
    bz = -(wx * wx + wy * wy) * d
    return (
        ax + ca * cb * bx + (ca * sb * sg - sa * cg) * by + (ca * sb * cg + sa * sg) * bz,
        ay + sa * cb * bx + (sa * sb * sg + ca * cg) * by + (sa * sb * cg - ca * sg) * bz,
        az - sb * bx + cb * sg * by + cb * cg * bz,
    )


def mount_point(
    x: float, y: float, z: float, quaternion: tuple[float, float, float, float], d: float
) -> tuple[float, float, float]:
    """The point ``d`` [m] along body +z from the centre of mass ``(x, y, z)`` [m, O]:
    ``p + R (0, 0, d)``, the third column of R from the quaternion (body to O, scalar
    first, need not be normalised). ``d = 0`` returns ``(x, y, z)`` as they are."""
    if d == 0.0:
        return x, y, z
    qw, qx, qy, qz = quaternion
    f = 2.0 * d / (qw * qw + qx * qx + qy * qy + qz * qz)
    return x + f * (qx * qz + qw * qy), y + f * (qy * qz - qw * qx), z + d - f * (qx * qx + qy * qy)


def full_dynamics(
    state: tuple[float, ...] | list[float],
    inputs: tuple[float, ...] | list[float],
    g: float,
    L: float,
) -> tuple[float, ...]:
    """Time derivative of the 13-state model, paper (5), (7), (12).

    Parameters
    ----------
    state : sequence of 13 float
        In the order of :data:`flypend.controllers.layout.STATE_NAMES`.
    inputs : sequence of 4 float
        (omega_x, omega_y, omega_z) [rad/s] body rates and a [m/s^2] thrust.
    g, L : float
        Gravity [m/s^2], base to pendulum centre of mass [m].

    Returns
    -------
    tuple of 13 float
        The derivative, same order as ``state``.
    """
    _, _, _, vx, vy, vz, alpha, beta, gamma, r, s, rd, sd = state
    wx, wy, wz, a = inputs
    ax, ay, az, alpha_dot, beta_dot, gamma_dot = vehicle_dynamics(
        alpha, beta, gamma, wx, wy, wz, a, g
    )
    rdd, sdd = pendulum_accel(r, s, rd, sd, ax, ay, az, g, L)
    return (vx, vy, vz, ax, ay, az, alpha_dot, beta_dot, gamma_dot, rd, sd, rdd, sdd)


def full_dynamics_array(state: np.ndarray, inputs: np.ndarray, g: float, L: float) -> np.ndarray:
    """:func:`full_dynamics` on numpy arrays, shape (13,) and (4,) to (13,)."""
    return np.array(full_dynamics(tuple(map(float, state)), tuple(map(float, inputs)), g, L))


def thrust_direction_w(mu: float, nu: float) -> tuple[float, float, float]:
    """Thrust direction ``Ry(mu) Rx(nu) e_z`` in the rotating frame (eta removed), (21)."""
    cm, sm = math.cos(mu), math.sin(mu)
    cn, sn = math.cos(nu), math.sin(nu)
    return sm * cn, -sn, cm * cn


def rotating_dynamics(
    state: tuple[float, ...] | list[float],
    inputs: tuple[float, ...] | list[float],
    omega: float,
    g: float,
    L: float,
) -> tuple[float, ...]:
    """Time derivative in the rotating frame C and virtual body frame W (paper III-B).

    The vehicle position is ``(x, y, z) = Rz(Omega t) (u, v, w)`` (19), the pendulum
    ``(r, s) = Rz(Omega t) (p, q)`` (29), the attitude enters only through the thrust
    direction ``Rz(eta) Ry(mu) Rx(nu) e_z`` with ``eta = Omega t`` (20)-(21). The model is
    time invariant; it is evaluated at ``t = 0`` by mapping to O, applying (5) and (12),
    and mapping the accelerations back. This gives (22) and the damaged (30)-(31).

    Parameters
    ----------
    state : sequence of 12 float
        In the order of :data:`flypend.controllers.layout.CIRCLE_STATES`.
    inputs : sequence of 3 float
        (mu', nu') [rad/s] and a [m/s^2].
    omega : float
        Rotation rate Omega of C [rad/s].
    g, L : float
        Gravity [m/s^2], base to pendulum centre of mass [m].
    """
    u, v, _, p, q, ud, vd, wd, pd, qd, mu, nu = state
    mu_dot, nu_dot, a = inputs
    dx, dy, dz = thrust_direction_w(mu, nu)
    # accelerations in O at t = 0 (C and O coincide)
    ax, ay, az = a * dx, a * dy, a * dz - g
    rd = pd - omega * q
    sd = qd + omega * p
    rdd, sdd = pendulum_accel(p, q, rd, sd, ax, ay, az, g, L)
    w2 = omega * omega
    udd = ax + w2 * u + 2.0 * omega * vd
    vdd = ay + w2 * v - 2.0 * omega * ud
    pdd = rdd + w2 * p + 2.0 * omega * qd
    qdd = sdd + w2 * q - 2.0 * omega * pd
    return (ud, vd, wd, pd, qd, udd, vdd, az, pdd, qdd, mu_dot, nu_dot)


def rotating_dynamics_array(
    state: np.ndarray, inputs: np.ndarray, omega: float, g: float, L: float
) -> np.ndarray:
    """:func:`rotating_dynamics` on numpy arrays, shape (12,) and (3,) to (12,)."""
    return np.array(
        rotating_dynamics(tuple(map(float, state)), tuple(map(float, inputs)), omega, g, L)
    )
