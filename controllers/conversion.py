"""Conversions between O/V and the rotating frames C/W, and to vehicle commands.

The circle design works in C (19), (29) and W (20)-(21); the vehicle takes body rates
and thrust. These pure functions do the mapping both ways; tests round-trip them.
"""

from __future__ import annotations

import math

from . import layout
from .dynamics import thrust_direction_w

# to_rotating unpacks the state by position
assert layout.STATE_NAMES == (
    "x", "y", "z", "vx", "vy", "vz", "alpha", "beta", "gamma", "r", "s", "r_dot", "s_dot"
)  # fmt: skip

__all__ = ["to_rotating", "from_rotating", "body_rates_from_w_rates", "yaw_rate_hold"]


def to_rotating(
    xs: list[float] | tuple[float, ...],
    theta: float,
    omega: float,
    center: tuple[float, float, float],
) -> list[float]:
    """Map a 13-state vector in O to the 12 C/W states (``CIRCLE_STATES`` order).

    Parameters
    ----------
    xs : 13 floats
        State in ``STATE_NAMES`` order.
    theta : float
        Phase of C, ``Omega t`` [rad].
    omega : float
        Omega [rad/s].
    center : 3 floats
        Circle centre in O [m]; ``w`` is the height above it.
    """
    c, s = math.cos(theta), math.sin(theta)
    x, y, z, vx, vy, vz, alpha, beta, gamma, r, s_, rd, sd = xs  # STATE_NAMES order
    X = x - center[0]
    Y = y - center[1]
    u = c * X + s * Y
    v = -s * X + c * Y
    p = c * r + s * s_
    q = -s * r + c * s_
    ud = c * vx + s * vy + omega * v
    vd = -s * vx + c * vy - omega * u
    pd = c * rd + s * sd + omega * q
    qd = -s * rd + c * sd - omega * p
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    dx = ca * sb * cg + sa * sg
    dy = sa * sb * cg - ca * sg
    dz = cb * cg
    dwx = c * dx + s * dy
    dwy = -s * dx + c * dy
    nu = -math.asin(max(-1.0, min(1.0, dwy)))
    mu = math.atan2(dwx, dz)
    return [u, v, z - center[2], p, q, ud, vd, vz, pd, qd, mu, nu]


def from_rotating(
    xc: list[float] | tuple[float, ...],
    theta: float,
    omega: float,
    center: tuple[float, float, float],
    alpha: float = 0.0,
) -> list[float]:
    """Inverse of :func:`to_rotating` for a given yaw ``alpha`` [rad] (W fixes only the
    thrust direction). Returns 13 floats in ``STATE_NAMES`` order."""
    u, v, w, p, q, ud, vd, wd, pd, qd, mu, nu = xc
    c, s = math.cos(theta), math.sin(theta)
    X, Y = c * u - s * v, s * u + c * v
    vu, vv = ud - omega * v, vd + omega * u
    pu, pv = pd - omega * q, qd + omega * p
    # thrust direction in O, then solve Rz(alpha)(sb cg, -sg, cb cg) for beta, gamma
    dwx, dwy, dwz = thrust_direction_w(mu, nu)
    dx, dy = c * dwx - s * dwy, s * dwx + c * dwy
    ca, sa = math.cos(alpha), math.sin(alpha)
    bx, by = ca * dx + sa * dy, -sa * dx + ca * dy
    gamma = -math.asin(max(-1.0, min(1.0, by)))
    beta = math.atan2(bx, dwz)
    return [
        center[0] + X,
        center[1] + Y,
        center[2] + w,
        c * vu - s * vv,
        s * vu + c * vv,
        wd,
        alpha,
        beta,
        gamma,
        c * p - s * q,
        s * p + c * q,
        c * pu - s * pv,
        s * pu + c * pv,
    ]


def body_rates_from_w_rates(
    alpha: float,
    beta: float,
    gamma: float,
    mu: float,
    nu: float,
    mu_dot: float,
    nu_dot: float,
    theta: float,
    omega: float,
) -> tuple[float, float]:
    """Body rates (omega_x, omega_y) [rad/s] that turn the thrust direction as W asks.

    The thrust direction is ``d = Rz(theta) Ry(mu) Rx(nu) e_z`` (21) with ``theta`` the
    phase ``eta = Omega t``; its rate ``d'`` follows from (mu', nu') and Omega. Since
    ``d = R e_z`` for the vehicle attitude R, ``d' = R (omega_y, -omega_x, 0)``.
    """
    cm, sm = math.cos(mu), math.sin(mu)
    cn, sn = math.cos(nu), math.sin(nu)
    # d_W and its rate in W
    dwx, dwy = sm * cn, -sn
    ddx = cm * cn * mu_dot - sm * sn * nu_dot - omega * dwy
    ddy = -cn * nu_dot + omega * dwx
    ddz = -sm * cn * mu_dot - cm * sn * nu_dot
    c, s = math.cos(theta), math.sin(theta)
    ox, oy, oz = c * ddx - s * ddy, s * ddx + c * ddy, ddz
    # body frame: b = R^T d'
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    bx = ca * cb * ox + sa * cb * oy - sb * oz
    by = (ca * sb * sg - sa * cg) * ox + (sa * sb * sg + ca * cg) * oy + cb * sg * oz
    return -by, bx


def yaw_rate_hold(beta: float, gamma: float, omega_y: float, alpha_dot: float) -> float:
    """omega_z [rad/s] that gives yaw rate ``alpha_dot`` with ``omega_y``, from (6)/(7)."""
    return (math.cos(beta) * alpha_dot - math.sin(gamma) * omega_y) / math.cos(gamma)
