"""Differential flatness: from a path of the pendulum's centre of mass to the vehicle's.

With the pendulum's reaction on the vehicle neglected (as the paper does), the centre of
mass ``P = X + rho`` (``X`` the vehicle, ``rho = (r, s, zeta)``, ``|rho| = L``) obeys
``P'' = -g e_z + lam rho``: the rod only pushes along itself (the Newton form of (12),
:func:`~flypend.controllers.dynamics.pendulum_accel_newton`; the symbolic proof from the
Lagrangian (9) is ``fmu/derive_flat.py``). So a smooth path ``P(t)`` and the yaw
``alpha(t) = 0`` give everything:

    rho = L f / |f|,  f = P'' + g e_z        (pendulum upright: f_z > 0)
    X = P - rho,      a n = X'' + g e_z      (thrust a = |X'' + g e_z|, direction n)
    n = R e_z  ->  beta = atan2(n_x, n_z),  gamma = -asin(n_y)   (alpha = 0)
    body rates from (beta', gamma') through (6)

X needs P'''' and the body rates P^(5); the rate loop's lead one more. The derivatives
are carried exactly as Taylor jets (arrays of the derivatives d^k/dt^k, k = 0..N, over
the time samples): no numerical differentiation.

Frames: O (z up), body FLU, as in :mod:`~flypend.controllers.dynamics`. Units SI.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from .conversion import to_rotating
from .params import PlantModel

__all__ = [
    "ORDER",
    "jmul",
    "jdiv",
    "jsqrt",
    "jsincos",
    "jatan2",
    "jasin",
    "smoothstep",
    "step_polynomial",
    "FlatNominal",
    "flat_map",
]

ORDER = 7
"""Derivatives of the flat output the map needs, P .. P^(7) (rates and their lead)."""


# -- Taylor jets: arrays of shape (K, n), row k the k-th derivative ----------------------
def _trim(*jets: np.ndarray) -> tuple[np.ndarray, ...]:
    k = min(j.shape[0] for j in jets)
    return tuple(j[:k] for j in jets)


def jmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product of two jets (Leibniz)."""
    a, b = _trim(a, b)
    out = np.zeros_like(a)
    for n in range(a.shape[0]):
        out[n] = sum(comb(n, k) * a[k] * b[n - k] for k in range(n + 1))
    return out


def jdiv(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quotient ``a / b`` of two jets."""
    a, b = _trim(a, b)
    h = np.zeros_like(a)
    for n in range(a.shape[0]):
        h[n] = (a[n] - sum(comb(n, k) * b[k] * h[n - k] for k in range(1, n + 1))) / b[0]
    return h


def jsqrt(a: np.ndarray) -> np.ndarray:
    """Square root of a positive jet."""
    h = np.zeros_like(a)
    h[0] = np.sqrt(a[0])
    for n in range(1, a.shape[0]):
        h[n] = (a[n] - sum(comb(n, k) * h[k] * h[n - k] for k in range(1, n))) / (2.0 * h[0])
    return h


def jsincos(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sin a, cos a) of a jet: ``s' = c a'``, ``c' = -s a'``."""
    s = np.zeros_like(a)
    c = np.zeros_like(a)
    s[0], c[0] = np.sin(a[0]), np.cos(a[0])
    d = a[1:]
    for n in range(1, a.shape[0]):
        m = n - 1
        s[n] = sum(comb(m, k) * c[k] * d[m - k] for k in range(n))
        c[n] = -sum(comb(m, k) * s[k] * d[m - k] for k in range(n))
    return s, c


def _integrate(value: np.ndarray, rate: np.ndarray) -> np.ndarray:
    return np.vstack([value[None, :], rate])


def jatan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """atan2(y, x) of two jets."""
    y, x = _trim(y, x)
    rate = jdiv(jmul(x, y[1:]) - jmul(y, x[1:]), jmul(x, x) + jmul(y, y))
    return _integrate(np.arctan2(y[0], x[0]), rate)


def jasin(a: np.ndarray) -> np.ndarray:
    """asin(a) of a jet, |a| < 1."""
    rate = jdiv(a[1:], jsqrt(_const(1.0, a) - jmul(a, a)))
    return _integrate(np.arcsin(a[0]), rate)


def _const(value: float, like: np.ndarray) -> np.ndarray:
    out = np.zeros_like(like)
    out[0] = value
    return out


def smoothstep(u: np.ndarray, order: int = ORDER) -> np.ndarray:
    """Jet (d^k/du^k, k = 0..order) of the rest-to-rest step 0 -> 1 on u in [0, 1].

    The polynomial of degree ``2 order + 1`` whose derivatives 1..order vanish at both
    ends: it minimises the integral of its squared (order+1)-th derivative, the
    minimum-jerk construction carried to the order the flat map differentiates. Constant
    outside [0, 1], so paths built from it are ``order`` times differentiable.
    """
    poly = step_polynomial(order)
    uc = np.clip(u, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    out = np.zeros((order + 1, len(u)))
    out[0] = poly(uc)
    for k in range(1, order + 1):
        out[k] = np.where(inside, poly.deriv(k)(uc), 0.0)
    return out


def step_polynomial(order: int = ORDER) -> np.polynomial.Polynomial:
    """The polynomial of :func:`smoothstep` (degree ``2 order + 1``, exact coefficients)."""
    n = order
    coef = np.zeros(2 * n + 2)
    for k in range(n + 1):
        coef[n + 1 + k] = comb(n + k, k) * comb(2 * n + 1, n - k) * (-1) ** k
    return np.polynomial.Polynomial(coef)


@dataclass(frozen=True)
class FlatNominal:
    """A nominal trajectory sampled on ``t`` (the flat map's output).

    Attributes
    ----------
    t : (n,) array
        Time on the path [s].
    state : (n, 13) array
        The nominal 13-state in O (``STATE_NAMES`` order; alpha = 0).
    inputs : (n, 4) array
        Body rates (omega_x, omega_y, omega_z) [rad/s] and thrust a [m/s^2].
    rate_dot : (n, 3) array
        Time derivative of the body rates [rad/s^2] (the rate loop's lead).
    eta, omega, omega_dot : (n,) arrays
        Phase of the frame C the design works in [rad], its rate [rad/s] and
        acceleration [rad/s^2] (0 for paths designed in O).
    rotating : (n, 12) array
        The state in C/W (``CIRCLE_STATES`` order) about ``center``.
    w_inputs : (n, 3) array
        (mu', nu') [rad/s] in W and a [m/s^2].
    pendulum : (n, 3) array
        The flat output, the pendulum's centre of mass in O [m].
    center : 3 floats
        Origin of C in O [m].
    """

    t: np.ndarray
    state: np.ndarray
    inputs: np.ndarray
    rate_dot: np.ndarray
    eta: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray
    rotating: np.ndarray
    w_inputs: np.ndarray
    pendulum: np.ndarray
    center: tuple[float, float, float]


def flat_map(
    t: np.ndarray,
    pendulum: list[np.ndarray],
    eta: np.ndarray | None = None,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
    plant: PlantModel | None = None,
) -> FlatNominal:
    """The nominal vehicle trajectory, attitude, body rates and thrust of a pendulum path.

    Parameters
    ----------
    t : (n,) array
        Sample times [s].
    pendulum : 3 jets of shape (K, n), K >= ORDER + 1
        x, y, z of the pendulum's centre of mass in O [m] and their derivatives.
    eta : jet of shape (K, n), optional
        Phase of the design frame C [rad] (the circle's ``Omega t``); None: C = O.
    center : 3 floats
        Origin of C in O [m].
    plant : PlantModel, optional
        g and L.

    Raises
    ------
    ValueError
        If the jets are too short, or the path asks for a pendulum that is not upright
        (``P_z'' + g <= 0``) or a thrust direction beyond 90 degrees.
    """
    plant = plant or PlantModel()
    g, L = plant.g, plant.L
    px, py, pz = (np.asarray(j, dtype=float) for j in pendulum)
    if min(px.shape[0], py.shape[0], pz.shape[0]) < ORDER + 1:
        raise ValueError(f"the flat map needs the path's derivatives up to order {ORDER}")
    n = len(t)
    eta = np.zeros((ORDER + 1, n)) if eta is None else np.asarray(eta, dtype=float)
    fx, fy, fz = px[2:], py[2:], pz[2:] + _const(g, pz[2:])
    if np.any(fz[0] <= 0.0):
        raise ValueError("the path needs P_z'' > -g (an upright pendulum)")
    nf = jsqrt(jmul(fx, fx) + jmul(fy, fy) + jmul(fz, fz))
    rho = [L * jdiv(f, nf) for f in (fx, fy, fz)]
    vx, vy, vz = (p[: r.shape[0]] - r for p, r in zip((px, py, pz), rho, strict=True))
    ax, ay, az = vx[2:], vy[2:], vz[2:] + _const(g, vz[2:])
    a = jsqrt(jmul(ax, ax) + jmul(ay, ay) + jmul(az, az))
    nx, ny, nz = jdiv(ax, a), jdiv(ay, a), jdiv(az, a)
    if np.any(nz[0] <= 0.0):
        raise ValueError("the path asks for a thrust direction beyond 90 degrees")
    beta = jatan2(nx, nz)
    gamma = -jasin(ny)
    sg, cg = jsincos(gamma)
    # (6) with alpha' = 0: (gamma', cos(gamma) beta', -sin(gamma) beta')
    w_x, w_y, w_z = gamma[1:], jmul(cg, beta[1:]), -jmul(sg, beta[1:])
    state = np.column_stack(
        [
            vx[0],
            vy[0],
            vz[0],
            vx[1],
            vy[1],
            vz[1],
            np.zeros(n),
            beta[0],
            gamma[0],
            rho[0][0],
            rho[1][0],
            rho[0][1],
            rho[1][1],
        ]
    )
    inputs = np.column_stack([w_x[0], w_y[0], w_z[0], a[0]])
    rate_dot = np.column_stack([w_x[1], w_y[1], w_z[1]])
    # the thrust direction in C: mu, nu and their rates
    se, ce = jsincos(eta)
    ncx = jmul(ce, nx) + jmul(se, ny)
    ncy = jmul(ce, ny) - jmul(se, nx)
    mu = jatan2(ncx, nz)
    nu = -jasin(ncy)
    rotating = np.array(
        [to_rotating(row, e, w, center) for row, e, w in zip(state, eta[0], eta[1], strict=True)]
    )
    w_inputs = np.column_stack([mu[1], nu[1], a[0]])
    return FlatNominal(
        t=np.asarray(t, dtype=float),
        state=state,
        inputs=inputs,
        rate_dot=rate_dot,
        eta=eta[0].copy(),
        omega=eta[1].copy(),
        omega_dot=eta[2].copy(),
        rotating=rotating,
        w_inputs=w_inputs,
        pendulum=np.column_stack([px[0], py[0], pz[0]]),
        center=tuple(float(c) for c in center),
    )
