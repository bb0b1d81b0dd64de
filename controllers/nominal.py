"""Nominal trajectories, paper Section III.

Hover (III-A): the vehicle at a fixed position, level, a0 = g, all body rates zero and the
pendulum upright, r0 = s0 = 0 (17)-(18).

Circle (III-B): the vehicle flies a circle of radius R at rate Omega and constant height.
In the rotating frame C (19) and the virtual body frame W (20)-(21) everything is
constant: u0 = R, v0 = 0, q0 = 0 (32), p0 from the equilibrium (33)

    Omega^2 (R + p0) + g p0 / zeta0 = 0,   zeta0 = sqrt(L^2 - p0^2),

mu0 = arctan(-Omega^2 R / g) (23), nu0 = 0 (24), a0 = sqrt(g^2 + (Omega^2 R)^2) (25).
With alpha0 = 0 the nominal attitude in O follows from (26) and the body rates from its
derivative, (27)-(28), and (6).

The circle's phase is ``Omega t`` with ``t`` measured from the start of the circle; the
vehicle is at ``center + R (cos, sin, 0)`` of that phase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import body_rates_from_euler_rates
from .layout import CIRCLE_STATES, N_STATES, STATE_NAMES
from .params import PlantModel

__all__ = [
    "HoverNominal",
    "CircleNominal",
    "hover_nominal",
    "omega_from_p0",
    "p0_from_omega",
    "circle_nominal",
    "com_referenced_p0",
]


@dataclass(frozen=True, slots=True)
class HoverNominal:
    """The standstill equilibrium (III-A) at ``position`` [m] in O; a0 = g [m/s^2]."""

    position: tuple[float, float, float]
    a0: float

    def state(self) -> np.ndarray:
        """Nominal 13-state vector (order :data:`~flypend.controllers.layout.STATE_NAMES`)."""
        x = np.zeros(N_STATES)
        x[[STATE_NAMES.index(n) for n in ("x", "y", "z")]] = self.position
        return x

    def inputs(self) -> np.ndarray:
        """Nominal inputs (omega_x, omega_y, omega_z, a) = (0, 0, 0, g)."""
        return np.array([0.0, 0.0, 0.0, self.a0])


def hover_nominal(
    position: tuple[float, float, float] = (0.0, 0.0, 1.0), plant: PlantModel | None = None
) -> HoverNominal:
    """Return the hover equilibrium (17)-(18) at ``position`` [m] in O."""
    plant = plant or PlantModel()
    pos = tuple(float(c) for c in position)
    if len(pos) != 3 or not all(math.isfinite(c) for c in pos):
        raise ValueError(f"position must be 3 finite numbers [m], got {position!r}")
    return HoverNominal(position=pos, a0=plant.g)  # type: ignore[arg-type]


def _check_radius(radius: float) -> float:
    radius = float(radius)
    if not math.isfinite(radius) or radius <= 0.0:
        raise ValueError(f"circle radius must be > 0 m, got {radius!r}")
    return radius


def omega_from_p0(radius: float, p0: float, plant: PlantModel | None = None) -> float:
    """Rotation rate Omega > 0 [rad/s] that makes ``p0`` an equilibrium, from (33).

    ``Omega^2 = -g p0 / (zeta0 (R + p0))``.

    Raises
    ------
    ValueError
        If R <= 0, or p0 is not strictly inside (-min(R, L), 0): at p0 = 0 Omega is zero
        (no circle), at p0 = -R it is infinite, beyond -R or -L no real Omega exists.
    """
    plant = plant or PlantModel()
    radius = _check_radius(radius)
    p0 = float(p0)
    if not math.isfinite(p0) or not (-radius < p0 < 0.0):
        raise ValueError(
            f"p0 = {p0!r} m has no circular equilibrium for R = {radius} m: "
            f"p0 must lie strictly inside (-R, 0) = ({-radius}, 0) (paper III-B, (33))"
        )
    if p0 <= -plant.L:
        raise ValueError(f"|p0| = {-p0} m must be below the pendulum's L = {plant.L} m")
    zeta0 = math.sqrt(plant.L**2 - p0**2)
    return math.sqrt(-plant.g * p0 / (zeta0 * (radius + p0)))


def p0_from_omega(radius: float, omega: float, plant: PlantModel | None = None) -> float:
    """Pendulum offset p0 [m] in (-min(R, L), 0) in equilibrium at ``omega``, from (33).

    The left side of (33) rises monotonically in p0 (its derivative is
    ``Omega^2 + g L^2 / zeta0^3 > 0``), is ``Omega^2 R > 0`` at p0 = 0 and negative at the
    other end, so the root is unique; it is found with Brent's method.

    Raises
    ------
    ValueError
        If R <= 0 or Omega is zero or not finite (no circle at Omega = 0).
    """
    plant = plant or PlantModel()
    radius = _check_radius(radius)
    omega = float(omega)
    if not math.isfinite(omega) or omega == 0.0:
        raise ValueError(f"Omega = {omega!r} rad/s has no circular equilibrium: it must be nonzero")
    g, L, w2 = plant.g, plant.L, omega * omega

    def f(p: float) -> float:
        return w2 * (radius + p) + g * p / math.sqrt(L * L - p * p)

    lo = -min(radius, L * (1.0 - 1e-12))
    if f(lo) >= 0.0:  # pragma: no cover - excluded by the argument above
        raise ValueError(f"no equilibrium p0 for R = {radius} m, Omega = {omega} rad/s")
    from scipy.optimize import brentq  # only here: scipy.optimize costs start-up time

    return float(brentq(f, lo, 0.0, xtol=1e-15, rtol=4 * np.finfo(float).eps))


@dataclass(frozen=True, slots=True)
class CircleNominal:
    """The circular equilibrium (III-B); all values are constant in C and W.

    Attributes
    ----------
    radius : float
        R [m].
    omega : float
        Omega [rad/s]; positive is counter-clockwise seen from above.
    p0 : float
        Pendulum offset along u, towards the centre (negative) [m].
    zeta0 : float
        ``sqrt(L^2 - p0^2)`` [m].
    mu0, nu0 : float
        Virtual body frame angles [rad], (23)-(24).
    a0 : float
        Nominal thrust [m/s^2], (25).
    g, L : float
        The plant numbers it was computed with [m/s^2], [m].
    mount_offset : float
        Pendulum base above the vehicle centre of mass along the thrust axis [m] that
        the equilibrium accounts for (0: the paper's model, base at the centre of mass).
        With ``d != 0`` the base flies the circle of radius :attr:`base_radius`, and p0
        is the pendulum's offset from the base.
    """

    radius: float
    omega: float
    p0: float
    zeta0: float
    mu0: float
    nu0: float
    a0: float
    g: float
    L: float
    mount_offset: float = 0.0

    @property
    def base_radius(self) -> float:
        """Radius of the pendulum base's circle [m]: ``R + d sin(mu0)`` (the base sits
        ``d`` along the tilted thrust axis, which leans towards the centre)."""
        return self.radius + self.mount_offset * math.sin(self.mu0)

    def rotating_state(self, w0: float = 0.0) -> np.ndarray:
        """Nominal 12-state vector in C/W (order ``CIRCLE_STATES``), height ``w0`` [m]."""
        x = np.zeros(len(CIRCLE_STATES))
        x[CIRCLE_STATES.index("u")] = self.radius
        x[CIRCLE_STATES.index("w")] = w0
        x[CIRCLE_STATES.index("p")] = self.p0
        x[CIRCLE_STATES.index("mu")] = self.mu0
        x[CIRCLE_STATES.index("nu")] = self.nu0
        return x

    def rotating_inputs(self) -> np.ndarray:
        """Nominal (mu', nu', a) = (0, 0, a0)."""
        return np.array([0.0, 0.0, self.a0])

    def thrust_direction(self, t: float) -> tuple[float, float, float]:
        """Nominal thrust direction in O at circle time ``t`` [s], right side of (26)."""
        c, s = math.cos(self.omega * t), math.sin(self.omega * t)
        sm, cm = math.sin(self.mu0), math.cos(self.mu0)
        sn, cn = math.sin(self.nu0), math.cos(self.nu0)
        return c * sm * cn + s * sn, s * sm * cn - c * sn, cm * cn

    def attitude(self, t: float) -> tuple[float, float, float]:
        """Nominal (alpha0, beta0, gamma0) [rad] from (26) with alpha0 = 0."""
        dx, dy, dz = self.thrust_direction(t)
        gamma0 = -math.asin(max(-1.0, min(1.0, dy)))
        beta0 = math.atan2(dx, dz)
        return 0.0, beta0, gamma0

    def euler_rates(self, t: float) -> tuple[float, float, float]:
        """Nominal (alpha0', beta0', gamma0') [rad/s], the derivative of (26).

        The thrust direction d turns about z at Omega, so ``d' = Omega (-dy, dx, 0)``;
        from (26) ``gamma0' = -dy' / cos(gamma0)`` and
        ``beta0' = dx' dz / (dx^2 + dz^2)``. These equal (27)-(28).
        """
        dx, dy, dz = self.thrust_direction(t)
        ddx, ddy = -self.omega * dy, self.omega * dx
        _, _, gamma0 = self.attitude(t)
        return 0.0, ddx * dz / (dx * dx + dz * dz), -ddy / math.cos(gamma0)

    def body_rates(self, t: float) -> tuple[float, float, float]:
        """Nominal body rates (omega_x0, omega_y0, omega_z0) [rad/s], via (6)."""
        _, beta0, gamma0 = self.attitude(t)
        ad, bd, gd = self.euler_rates(t)
        return body_rates_from_euler_rates(beta0, gamma0, ad, bd, gd)

    def body_rate_derivatives(self, t: float) -> tuple[float, float, float]:
        """Time derivative of :meth:`body_rates` [rad/s^2], analytic.

        With alpha0 = 0, (6) gives ``omega0 = (gamma0', cos(gamma0) beta0',
        -sin(gamma0) beta0')``; the thrust direction turns at Omega, so
        ``d'' = -Omega^2 (dx, dy, 0)`` fixes gamma0'' and beta0''.
        """
        W = self.omega
        dx, dy, dz = self.thrust_direction(t)
        ddx, ddy = -W * dy, W * dx
        dddx, dddy = -W * W * dx, -W * W * dy
        cg = math.sqrt(max(0.0, 1.0 - dy * dy))  # cos(gamma0), gamma0 = -asin(dy)
        sg = -dy
        gd = -ddy / cg
        gdd = (gd * gd * sg - dddy) / cg
        n = dx * dx + dz * dz
        bd = ddx * dz / n
        bdd = (dddx * dz * n - ddx * dz * 2.0 * dx * ddx) / (n * n)
        return gdd, cg * bdd - sg * gd * bd, -sg * bdd - cg * gd * bd

    def state(self, t: float, center: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
        """Nominal 13-state vector in O at circle time ``t`` [s] about ``center`` [m]."""
        c, s = math.cos(self.omega * t), math.sin(self.omega * t)
        R, W, p0 = self.radius, self.omega, self.p0
        alpha0, beta0, gamma0 = self.attitude(t)
        values = {
            "x": center[0] + R * c,
            "y": center[1] + R * s,
            "z": center[2],
            "vx": -W * R * s,
            "vy": W * R * c,
            "vz": 0.0,
            "alpha": alpha0,
            "beta": beta0,
            "gamma": gamma0,
            "r": p0 * c,
            "s": p0 * s,
            "r_dot": -W * p0 * s,
            "s_dot": W * p0 * c,
        }
        return np.array([values[n] for n in STATE_NAMES])

    def inputs(self, t: float) -> np.ndarray:
        """Nominal inputs (omega_x0, omega_y0, omega_z0, a0) in O at circle time ``t``."""
        return np.array([*self.body_rates(t), self.a0])


def com_referenced_p0(nominal: CircleNominal, pendulum_length: float) -> float:
    """The pendulum offset p0 as measured from the vehicle's centre of mass [m].

    At the equilibrium the base sits ``d`` along the thrust axis ``(sin mu0, 0, cos mu0)``
    (in C) above the centre of mass and the marker ``pendulum_length / L (p0, 0, zeta0)``
    beyond the base; :func:`~flypend.controllers.observer.measure` with a zero offset
    returns ``L D_u / |D|`` for the centre-of-mass-to-marker vector D. Equal to p0 when
    d = 0.
    """
    d, L = nominal.mount_offset, nominal.L
    k = pendulum_length / L
    du = k * nominal.p0 + d * math.sin(nominal.mu0)
    dw = k * nominal.zeta0 + d * math.cos(nominal.mu0)
    return L * du / math.hypot(du, dw)


def _base_radius(radius: float, omega: float, d: float, g: float) -> float:
    w2r = omega * omega * radius
    return radius - d * w2r / math.sqrt(g * g + w2r * w2r)  # R + d sin(mu0)


def _mounted_omega(radius: float, p0: float, d: float, plant: PlantModel) -> float:
    """Omega with the base at ``d`` along the thrust axis: (33) about the base's circle,
    ``Omega^2 (R_b(Omega) + p0) + g p0 / zeta0 = 0``, ``R_b = R + d sin(mu0(Omega))``."""
    w_paper = omega_from_p0(radius, p0, plant)  # validates p0
    zeta0 = math.sqrt(plant.L**2 - p0 * p0)
    g = plant.g

    def f(w: float) -> float:
        return w * w * (_base_radius(radius, w, d, g) + p0) + g * p0 / zeta0

    hi = w_paper
    while f(hi) <= 0.0:
        hi *= 1.5
        if hi > 1e3 * w_paper:
            raise ValueError(
                f"no circular equilibrium for R = {radius} m, p0 = {p0} m with the pendulum "
                f"base {d} m above the centre of mass"
            )
    lo = hi
    while f(lo) >= 0.0:
        lo *= 0.5
        if lo < 1e-6:
            raise ValueError(f"no circular equilibrium for R = {radius} m, p0 = {p0} m, d = {d} m")
    from scipy.optimize import brentq

    return float(brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps))


def circle_nominal(
    radius: float,
    p0: float | None = None,
    omega: float | None = None,
    plant: PlantModel | None = None,
    *,
    mount_offset: float = 0.0,
) -> CircleNominal:
    """Return the circular equilibrium of radius ``radius`` [m].

    Give at most one of ``p0`` [m] and ``omega`` [rad/s]; with neither, p0 = -R/2 as in
    the paper's experiment (VI-C).

    ``mount_offset`` d [m] (beyond the paper, option ``mount_model``): the pendulum base
    sits d along the thrust axis above the centre of mass, so it flies a circle of
    radius ``R + d sin(mu0)`` and (33) holds about that circle (p0 is then the offset
    from the base). The centre of mass still flies radius R, so mu0 and a0 are unchanged
    in form; Omega (given p0) or p0 (given Omega) follow from the base's circle.

    Raises
    ------
    ValueError
        For both p0 and omega, or any input without an equilibrium (see
        :func:`omega_from_p0` and :func:`p0_from_omega`).
    """
    plant = plant or PlantModel()
    radius = _check_radius(radius)
    if p0 is not None and omega is not None:
        raise ValueError("give p0 or omega, not both: each fixes the other through (33)")
    d = float(mount_offset)
    if not math.isfinite(d):
        raise ValueError(f"mount_offset must be finite, got {mount_offset!r}")
    if omega is None:
        p0 = -radius / 2.0 if p0 is None else float(p0)
        if d == 0.0:
            omega = omega_from_p0(radius, p0, plant)
        else:
            omega = _mounted_omega(radius, p0, d, plant)
    elif d == 0.0:
        p0 = p0_from_omega(radius, omega, plant)
    else:
        p0_from_omega(radius, omega, plant)  # validates omega
        p0 = p0_from_omega(_base_radius(radius, float(omega), d, plant.g), omega, plant)
    g = plant.g
    return CircleNominal(
        radius=radius,
        omega=float(omega),
        p0=float(p0),
        zeta0=math.sqrt(plant.L**2 - p0**2),
        mu0=math.atan(-(omega**2) * radius / g),
        nu0=0.0,
        a0=math.sqrt(g * g + (omega**2 * radius) ** 2),
        g=g,
        L=plant.L,
        mount_offset=d,
    )
