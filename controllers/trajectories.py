"""Paths of the pendulum beyond the paper's circle, and a time-varying LQR along them.

The paths (``TrajectoryConfig.kind``) are given for the flat output, the pendulum's
centre of mass in O, starting and (except the circle) ending at rest, upright above the
setpoint:

- ``circle_smooth``: the paper's circle (centre ``setpoint - (R, 0, 0)``, phase zero at
  the start) entered smoothly: the rate Omega(t) ramps from 0 with :func:`smoothstep`
  over ``ramp_s`` and the pendulum's lean inward ramps to the equilibrium p0 of (33)
  with it (the lean as ``p0 (Omega/Omega_f)^2``, the family (32)-(33) to first order);
  with ``exit_after_s`` it slows down the same way to rest on the circle, with
  ``radius_to`` it moves to a second radius about the same centre;
- ``figure8``: a lemniscate of Gerono ``(A sin phi, A/2 sin 2 phi)`` about the setpoint,
  the phase speeding up over ``ramp_s``, ``laps`` laps of ``period_s``, slowing down;
- ``waypoints``: rest-to-rest segments of ``segment_s`` through the points.

The nominal vehicle trajectory comes from :func:`~flypend.controllers.flat.flat_map`.
The design works in a frame C rotating at the path's phase rate (the circle) or in O
(the others, Omega = 0): the state is the paper's 12 C/W states, the inputs (mu', nu', a),
the cost the paper's (CircleTuning). Linearised by central differences of
:func:`rotating_dynamics_tv` at each sample; the Riccati equation is integrated backward
along the path from the algebraic solution at its end (RK4), so at constant Omega and R
the gain is the paper's circle design. Gains and nominal are precomputed on a grid;
:meth:`TrajectoryPlan.row` interpolates them linearly (no solve in the hot path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .dynamics import rotating_dynamics
from .flat import (
    ORDER,
    FlatNominal,
    flat_map,
    jdiv,
    jmul,
    jsincos,
    jsqrt,
    smoothstep,
    step_polynomial,
)
from .nominal import CircleNominal, circle_nominal, omega_from_p0, p0_from_omega
from .params import CircleTuning, PlantModel

__all__ = [
    "TrajectoryConfig",
    "TrajectoryPlan",
    "rotating_dynamics_tv",
    "linearise",
    "tvlqr",
    "pendulum_path",
    "build_plan",
]

Kind = Literal["circle_smooth", "figure8", "waypoints"]


@dataclass(frozen=True, slots=True)
class TrajectoryConfig:
    """The path of the ``trajectory`` scenario (ControllerConfig.trajectory).

    Attributes
    ----------
    kind : {"circle_smooth", "figure8", "waypoints"}
        The path. Source: assumed.
    ramp_s : float
        Time to speed up from rest (and to slow down) [s]. Source: assumed.
    max_lean_deg : float
        circle_smooth without p0 or omega: p0 = -min(R/2, L sin(max_lean)) [deg]
        (the paper's -R/2 where the lean allows it). Source: assumed.
    size_m : float
        figure8: half-length A of the lemniscate along x [m] (A/2 along y). Source: assumed.
    period_s : float
        figure8: time per lap at full speed [s]. Source: assumed.
    laps : int
        figure8: laps at full speed and the ramps (a whole number of laps). Source: assumed.
    waypoints : tuple of 3-tuples
        waypoints: the pendulum's centre of mass, offsets from its start above the
        setpoint, in O [m], visited in order. Source: assumed.
    segment_s : float
        waypoints: time per segment [s]. Source: assumed.
    sample_s : float
        Grid of the precomputed nominal and gains [s]. Source: assumed.
    exit_after_s : float or None
        circle_smooth: time on the path when it slows down again, the entry in reverse,
        to rest on the circle [s] (at least ``ramp_s``); None: circle on. Source: assumed.
    radius_to : float or None
        circle_smooth: a second radius [m]; from ``change_after_s`` [s] on the path, R,
        p0 and Omega move together over ``ramp_s`` to its equilibrium (its p0 by the
        ``max_lean_deg`` rule), about the same centre, Omega on the family (33) of the
        current R and p0. Source: assumed.
    """

    kind: Kind = "figure8"
    ramp_s: float = 3.0
    max_lean_deg: float = 30.0
    size_m: float = 0.5
    period_s: float = 6.0
    laps: int = 2
    waypoints: tuple[tuple[float, float, float], ...] = (
        (0.5, 0.0, 0.0),
        (0.5, 0.5, 0.2),
        (0.0, 0.0, 0.0),
    )
    segment_s: float = 2.5
    sample_s: float = 0.01
    exit_after_s: float | None = None
    radius_to: float | None = None
    change_after_s: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in ("circle_smooth", "figure8", "waypoints"):
            raise ValueError(
                f"trajectory.kind must be circle_smooth, figure8 or waypoints, got {self.kind!r}"
            )
        for name in ("ramp_s", "size_m", "period_s", "segment_s", "sample_s", "max_lean_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v == math.inf:
                raise ValueError(f"trajectory.{name} must be a positive finite number, got {v!r}")
        e = self.exit_after_s
        if e is not None and (
            isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 < e < math.inf
        ):
            raise ValueError(f"trajectory.exit_after_s must be a positive number, got {e!r}")
        for name in ("radius_to", "change_after_s"):
            v = getattr(self, name)
            if (v is not None or name == "change_after_s") and (
                isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf
            ):
                raise ValueError(f"trajectory.{name} must be a positive number [m or s], got {v!r}")
        if self.max_lean_deg >= 90.0:
            raise ValueError(f"trajectory.max_lean_deg must be below 90, got {self.max_lean_deg}")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int) or self.laps < 1:
            raise ValueError(f"trajectory.laps must be a whole number >= 1, got {self.laps!r}")
        pts = tuple(tuple(p) for p in self.waypoints)
        if not pts or not all(
            len(p) == 3 and all(isinstance(c, (int, float)) and math.isfinite(c) for c in p)
            for p in pts
        ):
            raise ValueError(
                "trajectory.waypoints must be a list of [x, y, z] offsets [m], "
                f"got {self.waypoints!r}"
            )
        object.__setattr__(self, "waypoints", tuple(tuple(float(c) for c in p) for p in pts))


def rotating_dynamics_tv(
    state, inputs, omega: float, omega_dot: float, g: float, L: float
) -> tuple[float, ...]:
    """:func:`~flypend.controllers.dynamics.rotating_dynamics` with a varying rate Omega(t).

    The frame's angular acceleration adds the Euler terms ``-Omega' e_z x (u, v)`` and
    ``-Omega' e_z x (p, q)``; at constant Omega the two models are the same.
    """
    d = list(rotating_dynamics(state, inputs, omega, g, L))
    u, v, _, p, q = state[:5]
    d[5] += omega_dot * v
    d[6] -= omega_dot * u
    d[8] += omega_dot * q
    d[9] -= omega_dot * p
    return tuple(d)


def linearise(
    x0, u0, omega: float, omega_dot: float, plant: PlantModel, step: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of :func:`rotating_dynamics_tv` at (x0, u0), by central differences."""
    g, L = plant.g, plant.L
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    A = np.empty((12, 12))
    B = np.empty((12, 3))
    for k in range(12):
        e = np.zeros(12)
        e[k] = step
        A[:, k] = (
            np.array(rotating_dynamics_tv(x0 + e, u0, omega, omega_dot, g, L))
            - np.array(rotating_dynamics_tv(x0 - e, u0, omega, omega_dot, g, L))
        ) / (2 * step)
    for k in range(3):
        e = np.zeros(3)
        e[k] = step
        B[:, k] = (
            np.array(rotating_dynamics_tv(x0, u0 + e, omega, omega_dot, g, L))
            - np.array(rotating_dynamics_tv(x0, u0 - e, omega, omega_dot, g, L))
        ) / (2 * step)
    return A, B


def weights(tuning: CircleTuning) -> tuple[np.ndarray, np.ndarray]:
    """The paper's circle cost (V-B) on the 12 C/W states and (mu', nu', a)."""
    Q = np.zeros((12, 12))
    Q[0, 0] = Q[1, 1] = tuning.horizontal_ratio
    Q[2, 2] = tuning.vertical_ratio
    return Q, np.diag([1.0, 1.0, tuning.thrust_weight])


def tvlqr(
    t: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    terminal: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Time-varying LQR: the Riccati equation backward along the samples.

    ``-S' = A^T S + S A - S B R^-1 B^T S + Q`` from ``S(t_end) = terminal`` (default:
    the algebraic solution at the last sample), RK4 on the sample grid with (A, B)
    linear between samples. Returns the gains ``K = R^-1 B^T S``, shape (n, m, 12), and S.
    """
    n = len(t)
    Ri = np.linalg.inv(R)
    if terminal is None:
        import scipy.linalg  # only here: it costs start-up time

        terminal = scipy.linalg.solve_continuous_are(A[-1], B[-1], Q, R)
    S = np.empty((n, *Q.shape))
    S[-1] = terminal

    def rhs(s, a, b):
        return -(a.T @ s + s @ a - s @ b @ Ri @ b.T @ s + Q)

    for i in range(n - 1, 0, -1):
        h = t[i - 1] - t[i]  # negative: backward
        a1, b1 = A[i], B[i]
        am, bm = 0.5 * (A[i] + A[i - 1]), 0.5 * (B[i] + B[i - 1])
        a2, b2 = A[i - 1], B[i - 1]
        s = S[i]
        k1 = rhs(s, a1, b1)
        k2 = rhs(s + 0.5 * h * k1, am, bm)
        k3 = rhs(s + 0.5 * h * k2, am, bm)
        k4 = rhs(s + h * k3, a2, b2)
        sn = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        S[i - 1] = 0.5 * (sn + sn.T)
    K = np.einsum("ij,nkj,nkl->nil", Ri, B, S)
    return K, S


def _ramp(t: np.ndarray, T: float) -> np.ndarray:
    """Jet of ``int_0^t S(tau/T) dtau`` (S the smoothstep), orders 0..ORDER."""
    poly = step_polynomial(ORDER)
    integral = poly.integ()
    u = t / T
    uc = np.clip(u, 0.0, 1.0)
    out = np.zeros((ORDER + 1, len(t)))
    out[0] = T * integral(uc) + T * np.maximum(u - 1.0, 0.0)
    st = smoothstep(u)
    for k in range(1, ORDER + 1):
        out[k] = st[k - 1] / T ** (k - 1)
    return out


def _scaled_step(t: np.ndarray, T: float) -> np.ndarray:
    """Jet in t of the smoothstep ``S(t / T)``."""
    st = smoothstep(t / T)
    for k in range(ORDER + 1):
        st[k] /= T**k
    return st


def _const(value, n: int) -> np.ndarray:
    out = np.zeros((ORDER + 1, n))
    out[0] = value
    return out


def circle_p0(radius: float, p0, omega, cfg: TrajectoryConfig, plant: PlantModel):
    """(p0 [m], Omega [rad/s]) of circle_smooth: given, or the default lean."""
    if omega is not None:
        return p0_from_omega(radius, omega, plant), float(omega)
    if p0 is None:
        p0 = -min(radius / 2.0, plant.L * math.sin(math.radians(cfg.max_lean_deg)))
    return float(p0), omega_from_p0(radius, p0, plant)


def pendulum_path(
    cfg: TrajectoryConfig,
    setpoint: tuple[float, float, float],
    plant: PlantModel,
    radius: float | None = None,
    p0: float | None = None,
    omega: float | None = None,
    duration: float | None = None,
):
    """Sample the path: (t, pendulum jets (3), eta jet or None, centre of C).

    ``duration`` [s] is how long to sample an open-ended path (the circle).
    """
    h = cfg.sample_s
    L = plant.L
    sx, sy, sz = setpoint
    if cfg.kind == "circle_smooth":
        if radius is None or not radius > 0:
            raise ValueError("circle_smooth needs a positive radius [m]")
        p0, w = circle_p0(radius, p0, omega, cfg, plant)
        if abs(p0) >= L:
            raise ValueError(f"p0 = {p0:g} m is beyond the pendulum (L = {L:g} m)")
        T = cfg.ramp_s
        out = cfg.exit_after_s
        if out is None:
            end = max(T + 2.0 * math.pi / w, duration or 0.0)
        elif out < T:
            raise ValueError(f"trajectory.exit_after_s ({out:g} s) must be at least ramp_s")
        else:
            end = out + T
        change = cfg.radius_to is not None
        if change:
            if out is not None:
                raise ValueError("trajectory: radius_to and exit_after_s cannot be combined")
            tc = cfg.change_after_s
            if tc < T:
                raise ValueError(f"trajectory.change_after_s ({tc:g} s) must be at least ramp_s")
            p2, w2 = circle_p0(cfg.radius_to, None, None, cfg, plant)
            end = max(tc + T + 2.0 * math.pi / w2, duration or 0.0)
        t = np.arange(0.0, end + 0.5 * h, h)
        n = len(t)
        if out is None:
            eta = w * _ramp(t, T)
            sig = _scaled_step(t, T)  # Omega / Omega_f
        else:  # and back: slow down along the same family from exit_after_s
            eta = w * (_ramp(t, T) - _ramp(t - out, T))
            sig = _scaled_step(t, T) - _scaled_step(t - out, T)
        lean = p0 * jmul(sig, sig)
        rad = _const(radius, n)
        if change:  # R and p0 move together, Omega stays on the family (33)
            sc = _scaled_step(t - tc, T)
            lean = lean + (p2 - p0) * sc
            rad = rad + (cfg.radius_to - radius) * sc
            zeta = jsqrt(_const(L * L, n) - jmul(lean, lean))
            with np.errstate(divide="ignore", invalid="ignore"):  # Omega = 0 at rest
                w_eq = jsqrt(jdiv(-plant.g * lean, jmul(zeta, rad + lean)))
            dw = w_eq - _const(w, n)  # zero with its derivatives before the change
            dw[:, t <= tc] = 0.0
            # its integral: trapezoid with the end correction (Euler-Maclaurin, O(h^4))
            step = np.diff(t)
            inc = 0.5 * step * (dw[0, 1:] + dw[0, :-1]) - step**2 / 12.0 * np.diff(dw[1])
            eta = eta + np.vstack([np.concatenate([[0.0], np.cumsum(inc)]), dw[:-1]])
        rad = rad + lean
        s_, c_ = jsincos(eta)
        cx = sx - radius
        px = _const(cx, n) + jmul(rad, c_)
        py = _const(sy, n) + jmul(rad, s_)
        pz = _const(sz, n) + jsqrt(_const(L * L, n) - jmul(lean, lean))
        return t, [px, py, pz], eta, (cx, sy, sz)
    if cfg.kind == "figure8":
        w = 2.0 * math.pi / cfg.period_s
        T = cfg.ramp_s
        mid = cfg.laps * cfg.period_s - T
        if mid < 0:
            raise ValueError(
                f"figure8: laps * period_s ({cfg.laps * cfg.period_s:g} s) must be at least "
                f"ramp_s ({T:g} s)"
            )
        end = mid + 2 * T
        t = np.arange(0.0, end + 0.5 * h, h)
        phi = w * (_ramp(t, T) - _ramp(t - mid - T, T))
        s1, _ = jsincos(phi)
        s2, _ = jsincos(2.0 * phi)
        A = cfg.size_m
        n = len(t)
        return (
            t,
            [_const(sx, n) + A * s1, _const(sy, n) + 0.5 * A * s2, _const(sz + L, n)],
            None,
            setpoint,
        )
    pts = [(0.0, 0.0, 0.0), *cfg.waypoints]
    T = cfg.segment_s
    end = T * (len(pts) - 1)
    t = np.arange(0.0, end + 0.5 * h, h)
    n = len(t)
    jets = [_const(c, n) for c in (sx, sy, sz + L)]
    for i in range(len(pts) - 1):
        st = _scaled_step(t - i * T, T)
        for c in range(3):
            jets[c] = jets[c] + (pts[i + 1][c] - pts[i][c]) * st
    return t, jets, None, setpoint


@dataclass(frozen=True)
class TrajectoryPlan:
    """The precomputed nominal and gains of a path, for the run-time law.

    Attributes
    ----------
    nominal : FlatNominal
    K : (n, 3, 12) array
        The time-varying gains on the C/W error.
    rows : list of tuples
        Per sample: eta, Omega, the 12 C/W nominal states, (mu', nu', a), the 36 gains,
        the body-rate derivatives (3) and the nominal (x, y, z, r, s) in O.
    final_circle : CircleNominal or None
        The circle the path ends on (circle_smooth): beyond the samples its body-rate
        derivatives, which turn with the phase, give the rate lead.
    """

    nominal: FlatNominal
    K: np.ndarray
    dt: float
    rows: list[tuple[float, ...]] = field(repr=False)
    final_circle: CircleNominal | None = None

    @property
    def duration(self) -> float:
        """Time the path is sampled over [s]; beyond, the last sample holds in C."""
        return float(self.nominal.t[-1])

    def row(self, tau: float) -> list[float]:
        """The interpolated row at time ``tau`` [s] on the path (see ``rows``)."""
        rows = self.rows
        x = tau / self.dt
        if x <= 0.0:
            return list(rows[0])
        i = int(x)
        last = len(rows) - 1
        if i >= last:
            out = list(rows[last])
            turn = out[1] * (tau - self.duration)
            if turn:  # C holds still; O sees it turn on at the last rate
                out[0] += turn
                c, s = math.cos(turn), math.sin(turn)
                cx, cy, _ = self.nominal.center
                x, y, r, s_ = out[56] - cx, out[57] - cy, out[59], out[60]
                out[56], out[57] = cx + c * x - s * y, cy + s * x + c * y
                out[59], out[60] = c * r - s * s_, s * r + c * s_
                fc = self.final_circle
                if fc is not None:
                    out[53:56] = fc.body_rate_derivatives(out[0] / out[1])
            return out
        w = x - i
        return [a + w * (b - a) for a, b in zip(rows[i], rows[i + 1], strict=True)]


def build_plan(
    cfg: TrajectoryConfig,
    setpoint: tuple[float, float, float],
    plant: PlantModel | None = None,
    tuning: CircleTuning | None = None,
    radius: float | None = None,
    p0: float | None = None,
    omega: float | None = None,
    duration: float | None = None,
) -> TrajectoryPlan:
    """Path, flat map, linearisation and time-varying LQR, on the grid ``cfg.sample_s``."""
    plant = plant or PlantModel()
    tuning = tuning or CircleTuning()
    t, jets, eta, center = pendulum_path(cfg, setpoint, plant, radius, p0, omega, duration)
    try:
        nom = flat_map(t, jets, eta, center, plant)
    except ValueError as exc:
        raise ValueError(f"trajectory {cfg.kind}: {exc}") from None
    n = len(t)
    A = np.empty((n, 12, 12))
    B = np.empty((n, 12, 3))
    for i in range(n):
        A[i], B[i] = linearise(
            nom.rotating[i], nom.w_inputs[i], nom.omega[i], nom.omega_dot[i], plant
        )
    Q, R = weights(tuning)
    K, _ = tvlqr(t, A, B, Q, R)
    st = nom.state
    rows = [
        (
            float(nom.eta[i]),
            float(nom.omega[i]),
            *map(float, nom.rotating[i]),
            *map(float, nom.w_inputs[i]),
            *map(float, K[i].ravel()),
            *map(float, nom.rate_dot[i]),
            float(st[i, 0]),
            float(st[i, 1]),
            float(st[i, 2]),
            float(st[i, 9]),
            float(st[i, 10]),
        )
        for i in range(n)
    ]
    final = None
    if cfg.kind == "circle_smooth" and cfg.exit_after_s is None:
        end = nom.rotating[-1]
        final = circle_nominal(float(end[0]), float(end[3]), None, plant)
    return TrajectoryPlan(nominal=nom, K=K, dt=float(t[1] - t[0]), rows=rows, final_circle=final)
