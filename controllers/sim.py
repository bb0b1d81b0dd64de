"""A pure-Python closed loop on the controller's own model, for tuning and tests.

This is not the plant (that is the FMU, run by the harness). It integrates
:func:`~flypend.controllers.dynamics.full_dynamics` with RK4, samples it for the
controller at the mocap rate with a feed delay, and applies each command after the
uplink delay (zero-order hold) — the same timing the harness emulates, minus the
radio and the on-board loops.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from . import layout
from .dynamics import euler_to_quat, full_dynamics
from .interface import Command, Controller, MocapSample
from .params import PlantModel

__all__ = ["SimResult", "simulate"]


@dataclass(frozen=True, slots=True)
class SimResult:
    """Logged closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (k,)
        Command times [s].
    states : ndarray, shape (k, 13)
        True model state at those times (``STATE_NAMES`` order).
    commands : ndarray, shape (k, 4)
        Commands sent (omega_x, omega_y, omega_z, a).
    diagnostics : list of dict
        ``controller.diagnostics()`` after each step.
    fell_at : float or None
        Time [s] the pendulum passed ``fall_angle`` (the run stops there), else None.
    """

    t: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    diagnostics: list[dict[str, float]]
    fell_at: float | None = None


def _rk4(x: list[float], u: tuple[float, ...], h: float, g: float, L: float) -> list[float]:
    k1 = full_dynamics(x, u, g, L)
    k2 = full_dynamics([a + 0.5 * h * b for a, b in zip(x, k1, strict=False)], u, g, L)
    k3 = full_dynamics([a + 0.5 * h * b for a, b in zip(x, k2, strict=False)], u, g, L)
    k4 = full_dynamics([a + h * b for a, b in zip(x, k3, strict=False)], u, g, L)
    return [
        a + h / 6.0 * (b + 2 * c + 2 * d + e)
        for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=False)
    ]


def simulate(
    controller: Controller,
    x0: np.ndarray,
    duration: float,
    plant: PlantModel | None = None,
    command_rate: float = 50.0,
    mocap_rate: float = 200.0,
    mocap_delay: float = 0.01,
    uplink_delay: float = 0.02,
    substeps: int = 5,
    noise: float = 0.0,
    seed: int = 0,
    tau_rate: float = 0.0,
    fall_angle: float = math.radians(50.0),
    thrust_gain: float = 1.0,
    ground_z: float | None = None,
    clamped_until: float = 0.0,
    marker: bool = True,
) -> SimResult:
    """Run ``controller`` against the model from ``x0`` for ``duration`` [s].

    Mocap samples (position, quaternion, top marker, with Gaussian ``noise`` [m] on
    position and marker) reach the controller ``mocap_delay`` after capture; commands
    act ``uplink_delay`` after ``step``. With ``tau_rate`` > 0 [s] the body rates and
    thrust follow the command through a first-order lag (the on-board loops, paper II-A),
    (the controller assumes ``PlantModel.tau_rate``, ``tau_thrust``; a mismatch is a
    robustness check). The marker sits ``plant.pendulum_length`` from the pendulum base,
    which is ``plant.mount_offset`` along body +z from the centre of mass; the dynamics
    neglect that offset, as the paper's model does. Time is ``k * dt``, never
    accumulated. The run stops when the pendulum leans past ``fall_angle`` [rad] from
    the vertical (paper VI-A: about 50 degrees).

    Beyond the paper: the vehicle's specific thrust is ``thrust_gain`` times the
    commanded one (a mis-set full thrust). With ``ground_z`` [m] the vehicle rests on a
    ground at that height (position, velocity and attitude held) until the thrust
    lifts it, and is held there whatever the thrust until ``clamped_until`` [s] (an
    autopilot spooling up). ``marker=False``: no pendulum on the vehicle (its states
    held at zero, the marker NaN).
    """
    plant = plant or PlantModel()
    g, L, ell, d = plant.g, plant.L, plant.pendulum_length, plant.mount_offset
    rng = np.random.default_rng(seed)
    base = 1.0 / mocap_rate
    per_cmd = round(mocap_rate / command_rate)
    if abs(per_cmd * command_rate - mocap_rate) > 1e-9:
        raise ValueError("mocap_rate must be a multiple of command_rate")
    h = base / substeps
    x = [float(v) for v in x0]
    u: tuple[float, ...] = (0.0, 0.0, 0.0, g)
    u_cmd = u
    pending: deque[tuple[float, tuple[float, ...]]] = deque()
    samples: deque[MocapSample] = deque()
    ts, xs_log, us_log, diags = [], [], [], []
    n = int(round(duration * mocap_rate))
    fall2 = (L * math.sin(fall_angle)) ** 2
    fell_at = None
    for k in range(n):
        t = k * base
        # capture
        a_, b_, c_ = x[layout.I_ALPHA], x[layout.I_BETA], x[layout.I_GAMMA]
        q = euler_to_quat(a_, b_, c_)
        r, s = x[layout.I_R], x[layout.I_S]
        zeta = math.sqrt(max(0.0, L * L - r * r - s * s))
        kk = ell / L
        pos = tuple(x[i] + noise * rng.standard_normal() for i in range(3))
        bx, by, bz = x[0], x[1], x[2]
        if d != 0.0:  # base = p + R (0, 0, d): the third column of R (paper (1))
            cb, cg, sg = math.cos(b_), math.cos(c_), math.sin(c_)
            ca, sa, sb = math.cos(a_), math.sin(a_), math.sin(b_)
            bx += d * (ca * sb * cg + sa * sg)
            by += d * (sa * sb * cg - ca * sg)
            bz += d * cb * cg
        mk = (
            bx + kk * r + noise * rng.standard_normal(),
            by + kk * s + noise * rng.standard_normal(),
            bz + kk * zeta + noise * rng.standard_normal(),
        )
        if not marker:
            mk = (math.nan, math.nan, math.nan)
        samples.append(MocapSample(t, pos, q, mk))  # type: ignore[arg-type]
        while samples and samples[0].t + mocap_delay <= t + 1e-12:
            controller.observe(samples.popleft())
        if k % per_cmd == 0:
            cmd: Command = controller.step(t)
            cu = (cmd.omega_x, cmd.omega_y, cmd.omega_z, cmd.a)
            pending.append((t + uplink_delay, (*cu[:3], cu[3] * thrust_gain)))
            ts.append(t)
            xs_log.append(list(x))
            us_log.append(cu)
            diags.append(dict(controller.diagnostics()))
        for j in range(substeps):
            tj = t + j * h
            while pending and pending[0][0] <= tj + 1e-12:
                u_cmd = pending.popleft()[1]
            if tau_rate > 0.0:
                lag = math.exp(-h / tau_rate)
                u = tuple(c + (a - c) * lag for a, c in zip(u, u_cmd, strict=True))
            else:
                u = u_cmd
            x0_ = x
            x = _rk4(x, u, h, g, L)
            if ground_z is not None and (
                tj < clamped_until
                or (x0_[layout.I_Z] <= ground_z and u[3] <= g)
                or x[layout.I_Z] < ground_z
            ):  # on the ground (or clamped): the vehicle does not move
                x = list(x0_[:9]) + x[9:]
                x[layout.I_Z] = ground_z
                x[layout.I_VX] = x[layout.I_VY] = x[layout.I_VZ] = 0.0
            if not marker:  # no pendulum on the vehicle
                x[layout.I_R] = x[layout.I_S] = x[layout.I_RD] = x[layout.I_SD] = 0.0
            if x[layout.I_R] ** 2 + x[layout.I_S] ** 2 > fall2:
                fell_at = tj + h
                break
        if fell_at is not None:
            break
    return SimResult(np.array(ts), np.array(xs_log), np.array(us_log), diags, fell_at)
