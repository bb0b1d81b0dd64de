"""State observer with latency compensation, paper VI-A.

A Luenberger observer on the nonlinear model: between samples the estimate is propagated
with :func:`~flypend.controllers.dynamics.full_dynamics` (RK2 substeps) driven by the
commands the vehicle was actually executing: each command acts from its send time plus
the command latency, reached through the first-order lags ``PlantModel.tau_rate`` (body
rates) and ``tau_thrust`` (thrust) of the on-board loops (zero for the paper's ideal
tracking, II-A). At each sample it is corrected with a constant gain. The gain is
the steady-state Kalman gain of the hover linearisation (13 states) discretised at the
motion-capture period, so the observer is the steady-state Kalman filter as a special
case of a Luenberger observer.

Measurements (from :func:`measure`): position (x, y, z) [m], ZYX Euler angles (alpha,
beta, gamma) [rad] from the quaternion, and (r, s) [m] from the pendulum marker:
``marker = base + (pendulum_length / L) (r, s, zeta)``, ``base = p + R (0, 0, d)``.

While no pendulum is seen the pendulum states are held at zero and only the vehicle is
estimated (with the vehicle-only Kalman gain); the pendulum estimate starts from the
first valid marker with zero rates.

:meth:`Observer.project` returns the estimate projected to a later time with the inputs
already sent: that is the latency compensation.

Bounded work (beyond the paper): no call propagates over more than
``ObserverTuning.max_horizon``. A sample further after the estimate re-initialises it,
a prediction further ahead forgets it, a projection further ahead raises
:class:`HorizonError`. With :attr:`Observer.hold` (a vehicle on the ground) the
translation is pinned to the measured position with zero velocity.
"""

from __future__ import annotations

import functools
import math
import os
from bisect import bisect_right
from collections.abc import Callable

import numpy as np

from . import _kernels_py, layout
from .dynamics import mount_point
from .linear import hover_full
from .lqr import (
    CHECK_TOL,
    NoDesignError,
    SolutionCache,
    cached_solution,
    dare_defect,
    solution_key,
)
from .params import ObserverTuning, PlantModel, Timing

try:  # the propagation, correction and measurement in C, built where a compiler was found
    from . import _kernels as _kernels_c
except ImportError:  # pragma: no cover - installs without a C compiler
    _kernels_c = None
#: True if observers use the C kernels by default: they are built in this install and
#: the environment variable ``FLYPEND_NO_C_KERNELS`` is unset or empty.
COMPILED: bool = _kernels_c is not None and not os.environ.get("FLYPEND_NO_C_KERNELS")
#: A flight log's row of tracking errors (``_kernels_py.track_row``): in C where COMPILED
track_row = (_kernels_c if COMPILED else _kernels_py).track_row

__all__ = [
    "COMPILED",
    "HorizonError",
    "Observer",
    "measure",
    "measurer",
    "marker_position",
    "kalman_gain",
    "observer_gains",
]

#: ``Observer.update`` results: corrected, refused for a position or an attitude jump,
#: re-initialised from the sample (it came more than ``max_horizon`` after the estimate).
ACCEPTED, REFUSED_POSITION, REFUSED_ATTITUDE, REINITIALISED = 0, 1, 2, 3


class HorizonError(ValueError):
    """A propagation or projection was asked to span more than ``max_horizon``."""


_MEAS = layout.index(layout.MEASURED_NAMES)
_VEHICLE = layout.index(("x", "y", "z", "vx", "vy", "vz", "alpha", "beta", "gamma"))
_VEHICLE_MEAS = layout.index(("x", "y", "z", "alpha", "beta", "gamma"))
_PEND = (layout.I_R, layout.I_S, layout.I_RD, layout.I_SD)
_I_R, _I_S, _I_RD, _I_SD = _PEND
_I_X, _I_Y, _I_Z = layout.I_X, layout.I_Y, layout.I_Z
_I_VX, _I_VY, _I_VZ = layout.I_VX, layout.I_VY, layout.I_VZ
_I_ALPHA, _I_BETA, _I_GAMMA = layout.I_ALPHA, layout.I_BETA, layout.I_GAMMA
_J_R = layout.MEASURED_NAMES.index("r")
_J_S = layout.MEASURED_NAMES.index("s")
# the vehicle measurements come first, so a prefix of MEASURED_NAMES is the vehicle set
assert _VEHICLE_MEAS == _MEAS[: len(_VEHICLE_MEAS)]
# update() spells these layouts out: the measured states, the vehicle states first
assert _MEAS == (
    layout.I_X, layout.I_Y, layout.I_Z, layout.I_ALPHA, layout.I_BETA, layout.I_GAMMA, _I_R, _I_S
)  # fmt: skip
assert _VEHICLE == tuple(range(len(_VEHICLE)))
# the kernels (_kernels_py.py, _kernels.c) spell both layouts out by position
assert layout.STATE_NAMES == (
    "x", "y", "z", "vx", "vy", "vz", "alpha", "beta", "gamma", "r", "s", "r_dot", "s_dot"
)  # fmt: skip
assert layout.MEASURED_NAMES == ("x", "y", "z", "alpha", "beta", "gamma", "r", "s")
_N_VEHICLE = len(_VEHICLE)
# what the pendulum model raises once r^2 + s^2 reaches L^2 (sqrt < 0, or a division by
# zero at the horizontal), in the Python and the C kernels alike
_FALLEN = (ValueError, ZeroDivisionError)


def measure(
    position: tuple[float, float, float],
    quaternion: tuple[float, float, float, float],
    marker: tuple[float, float, float],
    plant: PlantModel,
    tolerance: float = 0.1,
) -> tuple[tuple[float, ...], bool]:
    """Convert one motion-capture sample into the measured states.

    In C (``_kernels.measure``, the same floats) for tuples of floats where the
    kernels are built and :data:`COMPILED`; else ``_kernels_py.measure``.

    Parameters
    ----------
    position : 3 floats
        Vehicle centre of mass in O [m].
    quaternion : 4 floats
        Attitude body to O, scalar first.
    marker : 3 floats
        Pendulum top marker in O [m]; NaN if not seen.
    plant : PlantModel
        Geometry: L, pendulum_length, mount_offset.
    tolerance : float
        Largest relative mismatch of the base-to-marker distance against
        ``pendulum_length`` for the marker to count as the pendulum on its base.

    Returns
    -------
    values : tuple of 8 floats
        (x, y, z, alpha, beta, gamma, r, s) in the order of ``MEASURED_NAMES``;
        r, s are NaN if the marker is not valid.
    pendulum_seen : bool
        True if the marker is finite, above the base and at the expected distance.
    """
    args = (plant.mount_offset, plant.pendulum_length, plant.L, tolerance)
    if COMPILED:
        res = _kernels_c.measure(position, quaternion, marker, *args)
        if res is not None:
            return res
    return _kernels_py.measure(position, quaternion, marker, *args)


def measurer(
    plant: PlantModel, tolerance: float = 0.1
) -> Callable[
    [tuple[float, float, float], tuple[float, float, float, float], tuple[float, float, float]],
    tuple[tuple[float, ...], bool],
]:
    """:func:`measure` with ``plant`` and ``tolerance`` bound once: a callable of
    ``(position, quaternion, marker)`` with the same results (the hot path: one
    controller, one geometry), the C kernel chosen by :data:`COMPILED` now."""
    args = (plant.mount_offset, plant.pendulum_length, plant.L, tolerance)
    py = _kernels_py.measure
    if not COMPILED:
        return lambda position, quaternion, marker: py(position, quaternion, marker, *args)
    c = _kernels_c.measure
    d, ell, L, tol = args

    def measure_bound(position, quaternion, marker):  # noqa: ANN001, ANN202
        res = c(position, quaternion, marker, d, ell, L, tol)
        return py(position, quaternion, marker, *args) if res is None else res

    return measure_bound


def marker_position(
    position: tuple[float, float, float],
    quaternion: tuple[float, float, float, float],
    r: float,
    s: float,
    plant: PlantModel,
) -> tuple[float, float, float]:
    """Where the pendulum's marker is for a vehicle pose and pendulum state: the inverse
    of :func:`measure`, ``marker = base + (pendulum_length / L) (r, s, zeta)``.

    Parameters
    ----------
    position : 3 floats
        Vehicle centre of mass in O [m].
    quaternion : 4 floats
        Attitude body to O, scalar first (the mount offset's direction).
    r, s : float
        Pendulum centre of mass relative to its base, in O [m]; ``r^2 + s^2 < L^2``.
    plant : PlantModel
        Geometry: L, pendulum_length, mount_offset.

    Returns
    -------
    3 floats
        The marker in O [m] (NaN if ``(r, s)`` lies outside the pendulum's reach).
    """
    x, y, z = float(position[0]), float(position[1]), float(position[2])
    x, y, z = mount_point(x, y, z, quaternion, plant.mount_offset)
    L = plant.L
    zeta2 = L * L - r * r - s * s
    if not zeta2 > 0.0:
        return (math.nan, math.nan, math.nan)
    k = plant.pendulum_length / L
    return (x + k * r, y + k * s, z + k * math.sqrt(zeta2))


def kalman_gain(Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, Rd: np.ndarray) -> np.ndarray:
    """Steady-state Kalman update gain ``M = P C^T (C P C^T + Rd)^-1`` of the prior DARE.

    :func:`kalman_solution` gives the prior covariance ``P`` too.

    Raises
    ------
    NoDesignError
        If the DARE has no stabilising solution for these matrices, or the error
        dynamics it gives are not stable (a ValueError).
    """
    return kalman_solution(Ad, C, Qd, Rd)[0]


def kalman_solution(
    Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, Rd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(M, P)``: the steady-state Kalman update gain and the prior covariance ``P`` of
    ``P = Ad P Ad^T - Ad P C^T (C P C^T + Rd)^-1 C P Ad^T + Qd``.

    Raises
    ------
    NoDesignError
        As :func:`kalman_gain`.
    """
    import scipy.linalg  # only here: it costs start-up time

    try:
        P = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qd, Rd)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NoDesignError(f"observer gain: no stabilising Riccati solution ({exc})") from None
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rd)
    err = np.linalg.eigvals((np.eye(Ad.shape[0]) - M @ C) @ Ad)
    if not np.all(np.abs(err) < 1.0):
        raise NoDesignError(f"observer error dynamics not stable: |eig| max {np.abs(err).max()}")
    return M, P


def kalman_defect(Ad, C, Qd, Rd, M, P) -> str | None:  # noqa: ANN001
    """Why ``(M, P)`` is not :func:`kalman_solution`'s for these matrices, or None.

    Checked: shapes, finite values, the filter DARE's residual
    (:func:`~flypend.controllers.lqr.dare_defect` with ``Ad^T``, ``C^T``),
    ``M = P C^T G^-1`` with ``G = C P C^T + Rd`` against ``|P| |C^T| |G^-1|`` times
    cond(G), and stable error dynamics ``(I - M C) Ad``. numpy only.
    """
    n, p = Ad.shape[0], C.shape[0]
    if M.shape != (n, p):
        return f"M has shape {M.shape}, not {(n, p)}"
    if not np.all(np.isfinite(M)):
        return "M is not finite"
    why = dare_defect(Ad.T, C.T, Qd, Rd, np.zeros((n, p)), P)
    if why is not None:
        return why
    G = C @ P @ C.T + Rd
    Ginv = np.linalg.inv(G)
    ref = P @ C.T @ Ginv
    off = np.linalg.norm(M - ref)
    if not off <= CHECK_TOL * np.linalg.cond(G) * np.linalg.norm(abs(P) @ abs(C.T) @ abs(Ginv)):
        return f"M is not P C^T G^-1 (off by {off:.3g} of {np.linalg.norm(ref):.3g})"
    err = np.abs(np.linalg.eigvals((np.eye(n) - M @ C) @ Ad))
    if not np.all(err < 1.0):
        return f"the error dynamics are not stable (largest |eig| {err.max():.3g})"
    return None


def expm_taylor(M: np.ndarray) -> np.ndarray:
    """``exp(M)`` by scaling and squaring of its Taylor series, numpy only.

    For checking a cached solution without importing scipy.linalg (0.3 s of start-up);
    solves use ``scipy.linalg.expm``. ``M`` is scaled by ``2^-s`` to a 1-norm of at most
    1/2, where the series is summed until its terms stop changing the sum (at most 30
    terms: ``0.5^30 / 30!`` is far below eps); then squared ``s`` times. The result
    agrees with ``scipy.linalg.expm`` to rounding level for the small ``A dt`` here
    (tested).
    """
    norm = float(np.abs(M).sum(axis=0).max()) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    X = M / 2.0**s
    out = np.eye(M.shape[0]) + X
    term = X
    for k in range(2, 31):
        term = term @ X / k
        new = out + term
        if np.array_equal(new, out):
            break
        out = new
    for _ in range(s):
        out = out @ out
    return out


@functools.lru_cache(maxsize=64)
def observer_gains(
    plant: PlantModel,
    timing: Timing,
    tuning: ObserverTuning,
    cache: SolutionCache | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state Kalman update gains (cached, read-only).

    ``cache`` keeps them between processes (see
    :class:`~flypend.controllers.lqr.SolutionCache`), keyed by
    :func:`~flypend.controllers.lqr.solution_key` of every input: the continuous hover
    model, the period, the noise covariances and the measurement matrices. A hit
    computes nothing (and imports no scipy.linalg).

    Returns
    -------
    gain : ndarray, shape (13, 8)
        All states from all measurements (``MEASURED_NAMES``), for the hover
        linearisation discretised at the mocap period.
    gain_vehicle : ndarray, shape (9, 6)
        The vehicle states (x y z vx vy vz alpha beta gamma) from the vehicle
        measurements alone, used while no pendulum is seen.
    """
    dt = 1.0 / timing.mocap_rate
    lin = hover_full(plant)
    n = layout.N_STATES
    q = np.zeros(n)
    q[[layout.I_VX, layout.I_VY, layout.I_VZ]] = (tuning.accel_noise * dt) ** 2
    q[[layout.I_ALPHA, layout.I_BETA, layout.I_GAMMA]] = (tuning.rate_noise * dt) ** 2
    q[[layout.I_RD, layout.I_SD]] = (tuning.pendulum_accel_noise * dt) ** 2
    Qd = np.diag(q)
    rv = np.array(
        [tuning.position_noise] * 3 + [tuning.angle_noise] * 3 + [tuning.pendulum_noise] * 2
    )
    C = np.zeros((len(_MEAS), n))
    C[np.arange(len(_MEAS)), _MEAS] = 1.0
    iv = list(_VEHICLE)
    Cv = C[: len(_VEHICLE_MEAS)][:, iv]  # prefix rows, see above
    inputs = {
        "A": lin.A,
        "dt": np.array([dt]),
        "Qd": Qd,
        "Rd": np.diag(rv**2),
        "C": C,
        "vehicle": np.array(iv, dtype=float),
        "Cv": Cv,
        "Rdv": np.diag(rv[:6] ** 2),
    }
    gains = _cached_gains(inputs, cache)
    if gains is None:
        M, Mv, P, Pv = _solve_gains(inputs)
        gains = M, Mv
        if cache is not None and _gains_defect(inputs, M, Mv, P, Pv) is None:
            cache.save(solution_key("kalman", inputs), {"M": M, "Mv": Mv, "P": P, "Pv": Pv})
    gain, gain_vehicle = gains
    gain.setflags(write=False)
    gain_vehicle.setflags(write=False)
    return gain, gain_vehicle


def _solve_gains(inputs: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """``(M, Mv, P, Pv)``: both Kalman gains and their prior covariances."""
    import scipy.linalg  # only here: it costs start-up time

    Ad = scipy.linalg.expm(inputs["A"] * inputs["dt"][0])
    Qd = inputs["Qd"]
    iv = inputs["vehicle"].astype(int)
    M, P = kalman_solution(Ad, inputs["C"], Qd, inputs["Rd"])
    sub = np.ix_(iv, iv)
    Mv, Pv = kalman_solution(Ad[sub], inputs["Cv"], Qd[sub], inputs["Rdv"])
    return M, Mv, P, Pv


def _gains_defect(inputs: dict[str, np.ndarray], M, Mv, P, Pv) -> str | None:  # noqa: ANN001
    """Why the gains are not the observer's for ``inputs`` (:func:`kalman_defect` of
    both), or None."""
    Ad = expm_taylor(inputs["A"] * inputs["dt"][0])
    iv = inputs["vehicle"].astype(int)
    sub = np.ix_(iv, iv)
    Qd = inputs["Qd"]
    why = kalman_defect(Ad, inputs["C"], Qd, inputs["Rd"], M, P)
    if why is None:
        why = kalman_defect(Ad[sub], inputs["Cv"], Qd[sub], inputs["Rdv"], Mv, Pv)
        return None if why is None else f"vehicle-only gain: {why}"
    return why


def _cached_gains(
    inputs: dict[str, np.ndarray], cache: SolutionCache | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """The gains in ``cache`` when its entry for ``inputs`` solves their equations
    (:func:`_gains_defect`); else None, and the cache is told why."""
    if cache is None:
        return None
    key = solution_key("kalman", inputs)
    names = ("M", "Mv", "P", "Pv")
    hit = cached_solution(cache, key, names, lambda *a: _gains_defect(inputs, *a))
    return None if hit is None else hit[:2]


#: Commands the history holds before it is trimmed to what the estimate can still need.
HISTORY_MAX = 256


class Observer:
    """Luenberger observer of the 13-state model with latency projection.

    Parameters
    ----------
    plant : PlantModel
    timing : Timing
        Sample period and command latency.
    tuning : ObserverTuning
        Noise model of the Kalman gain.
    max_substep : float
        Largest RK2 substep of the propagation [s].
    mount_dynamics : bool
        Beyond the paper: drive the pendulum with the acceleration of its base at
        ``plant.mount_offset`` along body +z, ``R (omega' x d + omega x (omega x d))``
        added to the centre of mass's, with omega the lagged body rate and omega' its
        first-order rate (``_kernels.propagate``'s ``based``). False: the paper's model (base at
        the centre of mass), whatever ``mount_offset``.
    compiled : bool or None
        Propagate with the C kernel (``flypend.controllers._kernels``, built at install
        where a compiler is found; the same floats as the Python kernels, about 5x
        faster). None: :data:`COMPILED` (use it if it is built, unless the environment
        sets ``FLYPEND_NO_C_KERNELS``). True without it raises ValueError.
    min_horizon : float
        Lower bound on :attr:`max_horizon` [s]: the controller passes the longest span
        its steps need (twice mocap timeout + latency, plus four command periods), so
        low command rates still work.
    design_cache : SolutionCache, optional
        Keeps the Kalman gains between processes (:func:`observer_gains`).

    Attributes
    ----------
    compiled : bool
        Whether the C kernels propagate and correct.
    kernels : module
        The kernels it runs: ``flypend.controllers._kernels`` (C) if :attr:`compiled`,
        else ``_kernels_py`` (the same floats); the controller's circle law too.
    max_horizon : float
        ``max(tuning.max_horizon, min_horizon)`` [s]: the largest span of one propagation.
    hold : bool
        True while the vehicle sits on the ground: position pinned to the last
        measurement, velocity zero (set by the controller; False by default).
    dvz : float
        The vertical-velocity correction of the latest :meth:`update` [m/s] (0 after an
        initialisation).
    dt_update : float
        Time from the previous estimate to the latest update [s] (0 after an
        initialisation).
    """

    # the state a sample changes, in slots: read and written at their offsets by the
    # compiled controller's accepted sample (_kernels.observe), and by attribute access
    # without a dict look-up; every other attribute in the instance __dict__
    __slots__ = (
        "t", "_x", "_ua", "pendulum_valid", "dvz", "dt_update", "hold", "max_horizon",
        "max_substep", "_c_model", "_hist_t", "_hist_u", "__dict__", "__weakref__",
    )  # fmt: skip

    def __init__(
        self,
        plant: PlantModel,
        timing: Timing,
        tuning: ObserverTuning,
        max_substep: float = 0.02,
        *,
        mount_dynamics: bool = False,
        compiled: bool | None = None,
        min_horizon: float = 0.0,
        design_cache: SolutionCache | None = None,
    ) -> None:
        self.plant = plant
        self.mount_dynamics = bool(mount_dynamics) and plant.mount_offset != 0.0
        itau = 1.0 / plant.tau_rate if plant.tau_rate > 0.0 else 0.0
        self._mount = (plant.mount_offset, itau) if self.mount_dynamics else (0.0, 0.0)
        if compiled and _kernels_c is None:
            raise ValueError("the compiled observer kernel is not built in this install")
        self.compiled = COMPILED if compiled is None else bool(compiled)
        self.kernels = kernels = _kernels_c if self.compiled else _kernels_py
        self._kernel_propagate = kernels.propagate
        self._kernel_circle_step = kernels.circle_step
        # project_circle's kernel call on these attributes in C (None: the Python's)
        self._kernel_project_circle = _kernels_c.project_circle if self.compiled else None
        self._kernel_update = kernels.update
        self._kernel_record = _kernels_c.record if self.compiled else None
        self.timing = timing
        self.tuning = tuning
        self.max_substep = float(max_substep)
        if not (math.isfinite(self.max_substep) and self.max_substep > 0.0):
            raise ValueError(f"max_substep must be > 0 s, got {max_substep!r}")
        self.max_horizon = max(float(tuning.max_horizon), float(min_horizon))
        self.hold = False
        self.gain, self.gain_vehicle = observer_gains(plant, timing, tuning, design_cache)
        if self.compiled:  # as memoryviews: a kernel gets their buffer faster than numpy's
            self._k_full, self._k_vehicle = memoryview(self.gain), memoryview(self.gain_vehicle)
        else:
            self._k_full = tuple(map(tuple, self.gain.tolist()))
            self._k_vehicle = tuple(map(tuple, self.gain_vehicle.tolist()))
        self._pend_limit2 = 0.9 * plant.L**2
        self._g, self._L = plant.g, plant.L
        self._tau_rate, self._tau_thrust = plant.tau_rate, plant.tau_thrust
        self._hover_inputs = (0.0, 0.0, 0.0, plant.g)
        # the model constants of update() for the controller's compiled accepted sample
        # (_kernels.observe; M_* in _kernels.c), bound once
        self._c_model = (
            self._pend_limit2, self._hover_inputs, self._g, self._L, self._tau_rate,
            self._tau_thrust, *self._mount, self.mount_dynamics, self._k_full, self._k_vehicle,
        )  # fmt: skip
        # command history: apply times (sorted) and inputs, trimmed to the recent past
        self._hist_t: list[float] = []
        self._hist_u: list[tuple[float, float, float, float]] = []
        self.reset()

    # -- state ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the estimate and the command history."""
        self._x = [0.0] * layout.N_STATES
        self.t: float | None = None
        self.pendulum_valid = False
        self._hist_t.clear()
        self._hist_u.clear()
        self._ua = list(self._hover_inputs)  # input acting at self.t
        self.dvz = 0.0
        self.dt_update = 0.0

    def forget(self) -> None:
        """Forget the estimate (as before the first sample) but keep the command history."""
        self._x = [0.0] * layout.N_STATES
        self.t = None
        self.pendulum_valid = False
        self.dvz = 0.0
        self.dt_update = 0.0

    @property
    def x(self) -> np.ndarray:
        """The estimate at :attr:`t` (a copy), ``STATE_NAMES`` order."""
        return np.array(self._x)

    @property
    def estimate(self) -> list[float]:
        """The estimate at :attr:`t`, ``STATE_NAMES`` order: the observer's own list, not
        a copy (read it, don't change it; :attr:`x` is a copy)."""
        return self._x

    @property
    def acting_input(self) -> list[float]:
        """The inputs (omega_x, omega_y, omega_z, a) acting at :attr:`t`: the observer's
        own list, not a copy (read it, don't change it)."""
        return self._ua

    @property
    def initialised(self) -> bool:
        """True once a first sample has been taken."""
        return self.t is not None

    def record_command(self, t_apply: float, inputs: tuple[float, float, float, float]) -> None:
        """Remember that ``inputs`` (omega_x, omega_y, omega_z, a) act from ``t_apply`` [s].

        ``_kernels.record`` where :attr:`compiled` (the usual command: an exact float and
        a tuple of four, in time order, the history short of its trim); the Python below,
        its twin, for anything else."""
        fast = self._kernel_record
        if fast is not None and fast(self._hist_t, self._hist_u, t_apply, inputs, HISTORY_MAX):
            return
        ht = self._hist_t
        if ht and t_apply < ht[-1]:
            raise ValueError("commands must be recorded in time order")
        wx, wy, wz, a = inputs  # (four, or a clear error; cheaper than a map)
        u = (float(wx), float(wy), float(wz), float(a))  # (both lists, or neither)
        ht.append(float(t_apply))
        self._hist_u.append(u)
        if len(ht) > HISTORY_MAX:  # keep what the estimate time can still need
            # (no estimate yet: the first sample can only need the latest commands)
            keep = len(ht) - 2 if self.t is None else max(0, bisect_right(ht, self.t) - 2)
            del ht[:keep]
            del self._hist_u[:keep]

    def input_at(self, t: float) -> tuple[float, float, float, float]:
        """The inputs acting on the vehicle at time ``t`` [s] (hover thrust before any)."""
        i = bisect_right(self._hist_t, t)
        return self._hist_u[i - 1] if i else self._hover_inputs

    # -- propagation ------------------------------------------------------------
    def _propagate(
        self, xs: list[float], ua: list[float], t0: float, t1: float, pend: bool
    ) -> tuple[list[float], list[float]]:
        """Integrate from t0 to t1; ``ua`` is the input actually acting at t0 (it follows
        the commands through the first-order lags ``tau_rate``, ``tau_thrust``).

        ``_kernels.propagate`` when :attr:`compiled`, else ``_kernels_py.propagate`` (the
        same floats): piecewise between command apply times, midpoint RK2 substeps of at
        most :attr:`max_substep`. Returns new lists.

        Raises
        ------
        HorizonError
            If ``t1 - t0`` exceeds :attr:`max_horizon` (no substep is run).
        """
        if t1 - t0 > self.max_horizon:
            raise HorizonError(
                f"propagation over {t1 - t0:g} s exceeds max_horizon = {self.max_horizon:g} s"
            )
        d, itau = self._mount
        return self._kernel_propagate(
            xs, ua, t0, t1, self._hist_t, self._hist_u, self._hover_inputs, pend,
            self.max_substep, self._g, self._L, self._tau_rate, self._tau_thrust,
            d, itau, self.mount_dynamics,
        )  # fmt: skip

    def _pendulum_ok(self, xs: list[float]) -> bool:
        r, s = xs[_I_R], xs[_I_S]
        return r * r + s * s < self._pend_limit2

    def _advance(self, t: float) -> tuple[list[float], list[float], bool]:
        """The estimate and acting input propagated from :attr:`t` to ``t`` [s], and
        whether the pendulum was propagated (the vehicle alone once it falls on the way,
        r^2 + s^2 reaching L^2). Changes nothing."""
        xs = self._x
        pend = self.pendulum_valid and self._pendulum_ok(xs)
        try:
            xs, ua = self._propagate(xs, self._ua, self.t, t, pend)
        except _FALLEN:
            pend = False
            xs, ua = self._propagate(xs, self._ua, self.t, t, False)
        if self.hold:  # on the ground: the vehicle does not move
            x0 = self._x
            xs[_I_X], xs[_I_Y], xs[_I_Z] = x0[_I_X], x0[_I_Y], x0[_I_Z]
            xs[_I_VX] = xs[_I_VY] = xs[_I_VZ] = 0.0
        return xs, ua, pend

    def initialise(
        self,
        t: float,
        meas: tuple[float, ...],
        pendulum_seen: bool,
        velocity: tuple[float, float, float] | None = None,
    ) -> None:
        """Start the estimate at time ``t`` [s] from ``meas`` (see :func:`measure`).

        Rates zero, the vehicle's velocity ``velocity`` in O [m/s] (zero if None); the
        command history is kept. The first :meth:`update` does this.
        """
        x = [0.0] * layout.N_STATES
        for j in range(len(_VEHICLE_MEAS)):
            x[_MEAS[j]] = meas[j]
        if pendulum_seen:
            x[_I_R], x[_I_S] = meas[_J_R], meas[_J_S]
        if velocity is not None and not self.hold:
            x[_I_VX], x[_I_VY], x[_I_VZ] = (float(v) for v in velocity)
        self._x = _wrap_alpha(x)
        self.pendulum_valid = pendulum_seen
        self.t = float(t)
        self._ua = list(self.input_at(self.t)) if self._hist_t else list(self._hover_inputs)
        self.dvz = 0.0
        self.dt_update = 0.0

    def update(
        self,
        t: float,
        meas: tuple[float, ...],
        pendulum_seen: bool,
        limits: tuple[float, float] | None = None,
    ) -> int:
        """Predict to sample time ``t`` [s] and correct with ``meas`` (see :func:`measure`).

        Parameters
        ----------
        limits : (float, float) or None
            Largest innovation accepted in each position coordinate [m] and in each
            Euler angle [rad]; beyond it the sample is refused and nothing changes.
            None: no limit.

        Returns
        -------
        int
            :data:`ACCEPTED` (also for the first sample, and for an out-of-order one,
            which is dropped), :data:`REFUSED_POSITION`, :data:`REFUSED_ATTITUDE`, or
            :data:`REINITIALISED` when ``t`` is more than :attr:`max_horizon` after the
            estimate (the estimate restarts from ``meas``).
        """
        if self.t is None:
            self.initialise(t, meas, pendulum_seen)
            return ACCEPTED
        if t < self.t:
            return ACCEPTED  # out-of-order sample: older than the estimate, drop it
        t = float(t)
        if t - self.t > self.max_horizon:
            self.initialise(t, meas, pendulum_seen)
            return REINITIALISED
        d, itau = self._mount
        x0, t0 = self._x, self.t
        pend = False
        if self.pendulum_valid:  # (_pendulum_ok, spelled out: the hot path)
            r, s = x0[_I_R], x0[_I_S]
            pend = r * r + s * s < self._pend_limit2
        code, xs, ua, valid, dvz = self._kernel_update(
            x0, self._ua, t0, t, self._hist_t, self._hist_u, self._hover_inputs, pend,
            self.max_substep, self._g, self._L, self._tau_rate, self._tau_thrust, d, itau,
            self.mount_dynamics, meas, pendulum_seen, self._k_full, self._k_vehicle, limits,
            self.hold,
        )  # fmt: skip
        if code:
            return code  # REFUSED_POSITION, REFUSED_ATTITUDE: nothing changes
        self._x, self._ua, self.pendulum_valid, self.dvz = xs, ua, valid, dvz
        self.dt_update = t - t0
        self.t = t
        return ACCEPTED

    def predict(self, t: float) -> None:
        """Advance the estimate to time ``t`` [s] with the recorded inputs and no
        measurement (dead reckoning while the motion capture is away).

        Later projections then start from ``t``, so their cost and the command history
        stay bounded however long the samples are missing. Samples older than ``t``
        are dropped as out of order. Does nothing before the first sample or if ``t``
        is not after :attr:`t`. More than :attr:`max_horizon` ahead it forgets the
        estimate instead (:meth:`forget`: dead reckoning that long means nothing).
        """
        if self.t is None or not t > self.t:
            return
        t = float(t)
        if t - self.t > self.max_horizon:
            self.forget()
            return
        xs, self._ua, self.pendulum_valid = self._advance(t)
        self._x = _wrap_alpha(xs)
        self.t = t

    def project(self, t: float) -> list[float]:
        """The estimate projected to time ``t`` [s] with the recorded inputs (VI-A).

        Does not change the estimate. Returns a list of 13 floats in ``STATE_NAMES`` order.
        """
        return self.project_with_input(t)[0]

    def project_with_input(self, t: float) -> tuple[list[float], list[float]]:
        """:meth:`project` and the (lagged) input acting at ``t``: (omega_x, omega_y,
        omega_z, a) as the on-board loops have followed the commands.

        Raises
        ------
        ValueError
            Before the first sample; :class:`HorizonError` if ``t`` is more than
            :attr:`max_horizon` after the estimate.
        """
        t0 = self.t
        if t0 is None:
            raise ValueError("observer has no sample yet")
        if t <= t0:
            return list(self._x), list(self._ua)
        # _advance(t) spelled out (the command's hot path: one frame, the same floats)
        t = float(t)
        if t - t0 > self.max_horizon:
            raise HorizonError(
                f"propagation over {t - t0:g} s exceeds max_horizon = {self.max_horizon:g} s"
            )
        x0 = self._x
        pend = False
        if self.pendulum_valid:  # (_pendulum_ok)
            r, s = x0[_I_R], x0[_I_S]
            pend = r * r + s * s < self._pend_limit2
        d, itau = self._mount
        try:
            xs, ua = self._kernel_propagate(
                x0, self._ua, t0, t, self._hist_t, self._hist_u, self._hover_inputs, pend,
                self.max_substep, self._g, self._L, self._tau_rate, self._tau_thrust, d, itau,
                self.mount_dynamics,
            )  # fmt: skip
        except _FALLEN:
            xs, ua = self._propagate(x0, self._ua, t0, t, False)
        if self.hold:  # on the ground: the vehicle does not move
            xs[_I_X], xs[_I_Y], xs[_I_Z] = x0[_I_X], x0[_I_Y], x0[_I_Z]
            xs[_I_VX] = xs[_I_VY] = xs[_I_VZ] = 0.0
        return xs, ua

    def project_circle(self, t: float, tau_c: float, law: tuple) -> tuple[float, ...]:
        """The estimate projected to ``t`` [s] (:meth:`project`) and the circle law at
        ``tau_c`` [s] on the circle applied to it, in one kernel call
        (``kernels.circle_step``; the command step of ``PendulumController``), which
        ``_kernels.project_circle`` makes on these attributes in C where compiled.

        ``law`` is ``(nom, center, xc0, kc, tau_rate, yaw_gain)``: the
        ``CircleNominal``, its centre in O [m], the rotating-frame nominal (12 floats),
        the gain rows (3 of 12), the rate lag [s] the law leads and the yaw gain [1/s]
        (the yaw rate ``-yaw_gain * alpha`` held). Returns the 32 floats of
        ``_kernels_py.circle_step``: the command, the projection (13), the errors
        (x..s in O, then u..q in C) [m] and the nominal (x, y, z, r, s) in O [m].

        Raises
        ------
        ValueError
            Before the first sample; :class:`HorizonError` if ``t`` is more than
            :attr:`max_horizon` after the estimate.
        """
        fast = self._kernel_project_circle  # (the steps below in one C call)
        if fast is not None:
            r = fast(self, t, tau_c, law)
            if r is not None:
                return r
        t0 = self.t
        if t0 is not None and t0 < t and t - t0 <= self.max_horizon:
            x0 = self._x
            pend = False
            if self.pendulum_valid:  # (_pendulum_ok)
                r, s = x0[_I_R], x0[_I_S]
                pend = r * r + s * s < self._pend_limit2
            d, itau = self._mount
            step = self._kernel_circle_step  # (an attribute: called from a local)
            return step(
                x0, self._ua, t0, float(t), self._hist_t, self._hist_u, self._hover_inputs,
                pend, self.max_substep, self._g, self._L, self._tau_rate, self._tau_thrust,
                d, itau, self.mount_dynamics, self.hold, tau_c, law,
            )  # fmt: skip
        # no span to propagate over (or too long a one: project_with_input raises)
        xs, _ = self.project_with_input(t)
        nom, center, xc0, kc, tau_rate, yaw_gain = law
        r = self.kernels.circle_law(
            xs, tau_c, nom, center, xc0, kc, tau_rate, -yaw_gain * xs[_I_ALPHA]
        )
        return (*r[:4], *xs, *r[9:19], *r[4:9])


def _wrap_alpha(xs: list[float]) -> list[float]:
    """``xs`` with the yaw angle alpha wrapped to [-pi, pi] (in place)."""
    xs[_I_ALPHA] = _kernels_py.wrap_angle(xs[_I_ALPHA])
    return xs
