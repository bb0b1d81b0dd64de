"""The paper's controller: observer, mode logic, LQR designs and command conversion.

:class:`PendulumController` implements :class:`~flypend.controllers.interface.Controller`
for both scenarios. All designs, gains and observer matrices are computed in the
constructor; :meth:`~PendulumController.observe` and :meth:`~PendulumController.step`
only do float arithmetic.

Command path at ``step(t)``: the estimate is projected to ``t + command_latency``, the
time the command will act (VI-A); the mode machine picks the law; the law's output is
converted to body rates and thrust and clipped to :class:`~flypend.controllers.params.Limits`;
the command is recorded for later projections.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from . import layout
from .conversion import body_rates_from_w_rates, to_rotating, yaw_rate_hold
from .dynamics import body_rates_from_euler_rates, euler_rates_from_body_rates
from .interface import Command, MocapSample
from .layout import I_ALPHA, I_BETA, I_GAMMA, I_R, I_RD, I_S, I_SD, I_VZ, I_X, I_Y, I_Z
from .learning import LapLearner
from .lqr import SolutionCache, circle_design, hover_design
from .modes import Mode, ModeMachine
from .nominal import CircleNominal, circle_nominal
from .observer import REFUSED_POSITION, REINITIALISED, Observer, measurer
from .params import (
    CircleTuning,
    GateTuning,
    HoverTuning,
    IntegralTuning,
    LearningTuning,
    LiftoffTuning,
    Limits,
    ModeTuning,
    ObserverTuning,
    PlantModel,
    ThrustEstimatorTuning,
    Timing,
)
from .trajectories import TrajectoryConfig, TrajectoryPlan, build_plan

__all__ = ["ControllerConfig", "PendulumController", "DIAGNOSTIC_KEYS", "REFUSAL_REASONS"]

Scenario = Literal["hover", "circle", "trajectory"]
Design = Literal["continuous", "discrete"]

_NESTED = {
    "plant": PlantModel,
    "hover_tuning": HoverTuning,
    "circle_tuning": CircleTuning,
    "observer": ObserverTuning,
    "timing": Timing,
    "limits": Limits,
    "modes": ModeTuning,
    "integral_tuning": IntegralTuning,
    "learning_tuning": LearningTuning,
    "thrust_tuning": ThrustEstimatorTuning,
    "liftoff": LiftoffTuning,
    "gate": GateTuning,
    "trajectory": TrajectoryConfig,
}


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything a :class:`PendulumController` needs.

    Attributes
    ----------
    scenario : {"hover", "circle", "trajectory"}
        Balance at the setpoint only, or switch to the circle at ``circle_start``;
        beyond the paper, "trajectory": fly the path ``trajectory`` from
        ``circle_start`` with a time-varying LQR (:mod:`~flypend.controllers.trajectories`;
        ``radius``, ``p0``, ``omega`` set its circle_smooth).
    setpoint : 3 floats
        Hover position in O [m]. The circle starts there: its centre is
        ``setpoint - (radius, 0, 0)`` and its phase is zero at the switch.
    radius : float or None
        Circle radius R [m] (circle only; required there). Source: paper VI-C uses 0.1.
    p0 : float or None
        Pendulum offset [m] (circle only); default -R/2 (paper VI-C).
    omega : float or None
        Circle rate [rad/s] (circle only), instead of p0.
    circle_start : float
        Ground time of the switch from hover balancing to the circle [s]. Source: paper
        VI-C (t = 2 s).
    circle_delay : float or None
        Beyond the paper: switch to the circle (or the trajectory) this long after
        balancing first engages [s], instead of at the ground time ``circle_start``: for
        a vehicle whose pendulum is placed at a time nobody knows in advance (a real
        autopilot's take-off and steady hover, a hand in the lab). None (default): at
        ``circle_start``.
    plant, hover_tuning, circle_tuning, observer, timing, limits, modes
        The parameter groups of :mod:`flypend.controllers.params`.
    integral : bool
        Beyond the paper: add integrated position-error states to the balancing and
        circle LQRs (weights ``integral_tuning``). At hover the integrals of x~, y~, z~;
        on the circle the integrals of the error in O, fed through the rotation into C,
        so a constant inertial offset is removed.
    design : {"continuous", "discrete"}
        ``"continuous"`` is the paper's LQR (V). ``"discrete"``: the same cost minimised
        over zero-order-hold inputs at ``timing.command_rate`` (sampled-data LQR), applied
        to the state predicted over ``timing.command_latency`` (as VI-A), so the design
        knows the hold and the latency.
    learning : bool
        Beyond the paper (VII): learn a feed-forward correction of the circle's nominal
        inputs lap by lap from the measured errors (``learning_tuning``; circle only;
        not with ``integral``).
    mount_model : bool
        Beyond the paper: the model knows the pendulum base ``plant.mount_offset`` above
        the centre of mass (the measurement always does): the circle's nominal solves (33)
        about the base's circle, the observer drives the pendulum with the base's
        acceleration, and the law sees the pendulum from the centre of mass.
    integral_tuning, learning_tuning
        The option groups of :mod:`flypend.controllers.params`.
    thrust_estimator : bool
        Beyond the paper: estimate the thrust gain k (actual specific thrust
        over commanded) with a scalar Kalman filter (``thrust_tuning``) in every mode,
        and command ``a / k_est``; the observer is driven by ``k_est`` times the command,
        so its latency projection uses the estimate too. Frozen on the ground. With
        ``integral`` it replaces the integral of z~ (and w~ on the circle).
    hover_thrust : float or None
        First guess of the commanded specific thrust that hovers the vehicle [m/s^2]
        (wire hover fraction times full thrust, e.g. from MOT_THST_HOVER or
        MPC_THR_HOVER): k_est starts at ``g / hover_thrust``. None: k = 1. Used with or
        without the estimator. Source: assumed.
    start_on_ground : bool
        Beyond the paper: the vehicle starts on the ground (a real autopilot): the
        observer's translation is pinned to the measurement and the estimator frozen
        until lift-off (``liftoff``). False: in the air, as the co-simulation starts.
    thrust_tuning, liftoff, gate
        :class:`~flypend.controllers.params.ThrustEstimatorTuning`,
        :class:`~flypend.controllers.params.LiftoffTuning` and the motion-capture
        plausibility gate :class:`~flypend.controllers.params.GateTuning` (always on).
    trajectory : TrajectoryConfig
        The path of the "trajectory" scenario (beyond the paper).
    """

    scenario: Scenario = "hover"
    setpoint: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius: float | None = None
    p0: float | None = None
    omega: float | None = None
    circle_start: float = 2.0
    circle_delay: float | None = None
    plant: PlantModel = field(default_factory=PlantModel)
    hover_tuning: HoverTuning = field(default_factory=HoverTuning)
    circle_tuning: CircleTuning = field(default_factory=CircleTuning)
    observer: ObserverTuning = field(default_factory=ObserverTuning)
    timing: Timing = field(default_factory=Timing)
    limits: Limits = field(default_factory=Limits)
    modes: ModeTuning = field(default_factory=ModeTuning)
    integral: bool = False
    design: Design = "continuous"
    learning: bool = False
    mount_model: bool = False
    integral_tuning: IntegralTuning = field(default_factory=IntegralTuning)
    learning_tuning: LearningTuning = field(default_factory=LearningTuning)
    thrust_estimator: bool = False
    hover_thrust: float | None = None
    start_on_ground: bool = False
    thrust_tuning: ThrustEstimatorTuning = field(default_factory=ThrustEstimatorTuning)
    liftoff: LiftoffTuning = field(default_factory=LiftoffTuning)
    gate: GateTuning = field(default_factory=GateTuning)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)

    def __post_init__(self) -> None:
        for name in ("integral", "learning", "mount_model", "thrust_estimator", "start_on_ground"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.design not in ("continuous", "discrete"):
            raise ValueError(f"design must be 'continuous' or 'discrete', got {self.design!r}")
        for name, cls in _NESTED.items():  # first: the checks below read the groups
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__name__}")
        if self.scenario not in ("hover", "circle", "trajectory"):
            raise ValueError(
                f"scenario must be 'hover', 'circle' or 'trajectory', got {self.scenario!r}"
            )
        if self.hover_thrust is not None:
            _hover_gain(self.hover_thrust, self.plant.g, self.thrust_tuning)  # validates

        sp = tuple(self.setpoint)
        if len(sp) != 3 or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in sp):
            raise ValueError(f"setpoint must be 3 finite numbers [m], got {self.setpoint!r}")
        object.__setattr__(self, "setpoint", tuple(float(c) for c in sp))
        for name in ("circle_start", "radius", "p0", "omega"):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not (ok or (v is None and name != "circle_start")):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        d = self.circle_delay
        if d is not None and not (
            isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d) and d >= 0
        ):
            raise ValueError(f"circle_delay must be a finite number >= 0 [s] or unset, got {d!r}")
        if self.scenario == "circle":
            if self.radius is None:
                raise ValueError("the circle scenario needs a radius [m]")
            self.circle()  # validates
        elif self.scenario == "trajectory":
            if self.learning or self.integral or self.mount_model:
                raise ValueError(
                    "the trajectory scenario takes neither learning, integral nor mount_model"
                )
            if self.trajectory.kind != "circle_smooth" and any(
                v is not None for v in (self.radius, self.p0, self.omega)
            ):
                raise ValueError("radius, p0 and omega apply to trajectory.kind = circle_smooth")
        elif any(v is not None for v in (self.radius, self.p0, self.omega)):
            raise ValueError("radius, p0 and omega apply to the circle scenario only")
        elif self.learning:
            raise ValueError("learning applies to the circle scenario only")
        if self.learning and self.integral:
            # the integrals null the closed loop's response at 0 and Omega in C, exactly
            # the harmonics the learner inverts: together they diverge (0.7 m laps)
            raise ValueError(
                "learning and integral cannot be combined: the integrators remove the "
                "loop's response at the harmonics the learner inverts; choose one"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ControllerConfig:
        """Build from a plain mapping (e.g. a TOML table); nested groups are mappings.

        Raises
        ------
        ValueError
            For unknown keys, at the top level or in a group.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown controller config keys {unknown}; known: {sorted(known)}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in _NESTED and isinstance(value, Mapping):
                group = _NESTED[key]
                gknown = {f.name for f in fields(group)}
                bad = sorted(set(value) - gknown)
                if bad:
                    raise ValueError(f"unknown keys {bad} in {key}; known: {sorted(gknown)}")
                value = group(**value)
            elif key == "setpoint":
                value = tuple(value)
            kwargs[key] = value
        return cls(**kwargs)

    def circle(self) -> CircleNominal | None:
        """The circle nominal of this config, or None for hover."""
        if self.scenario != "circle":
            return None
        d = self.plant.mount_offset if self.mount_model else 0.0
        return circle_nominal(self.radius, self.p0, self.omega, self.plant, mount_offset=d)  # type: ignore[arg-type]

    @property
    def design_period(self) -> float | None:
        """The sample period of the LQR designs [s]; None for the continuous design."""
        return 1.0 / self.timing.command_rate if self.design == "discrete" else None


# estimated errors (estimate minus nominal); the true ones are timeseries.csv's *_err
_ERROR_KEYS = ("x_est_err", "y_est_err", "z_est_err", "r_est_err", "s_est_err")
_CIRCLE_KEYS = ("u_est_err", "v_est_err", "w_est_err", "p_est_err", "q_est_err")
_NOMINAL_KEYS = ("nom_x", "nom_y", "nom_z", "nom_r", "nom_s")
_CMD_KEYS = ("cmd_omega_x", "cmd_omega_y", "cmd_omega_z", "cmd_a")
REFUSAL_REASONS: tuple[str, ...] = (
    "stamp_back",
    "stamp_ahead",
    "implausible",
    "position",
    "attitude",
)
"""Why the motion-capture gate refuses a sample (see
:class:`~flypend.controllers.params.GateTuning`); the diagnostics count each as
``refused_<reason>``."""
_GATE_KEYS = tuple(f"refused_{r}" for r in REFUSAL_REASONS)
DIAGNOSTIC_KEYS: tuple[str, ...] = (
    ("mode", "pendulum_seen", "rejected_samples")
    + tuple(f"est_{n}" for n in layout.STATE_NAMES)
    + _ERROR_KEYS
    + _CIRCLE_KEYS
    + _NOMINAL_KEYS
    + _CMD_KEYS
    + ("est_thrust_gain", "est_hover_thrust", "on_ground", "mocap_refused", "gate_reinits")
    + _GATE_KEYS
)
"""The keys of :meth:`PendulumController.diagnostics`, always all present (NaN where a
value does not apply, e.g. the circle errors while hovering)."""


_M_R = layout.MEASURED_NAMES.index("r")
_M_S = layout.MEASURED_NAMES.index("s")
_C_MU = layout.CIRCLE_STATES.index("mu")
_C_NU = layout.CIRCLE_STATES.index("nu")
_N_ERR = layout.CIRCLE_STATES.index("q") + 1  # u, v, w, p, q
# positions in DIAGNOSTIC_KEYS: step() stores the values in a list, diagnostics() names them
_D_MODE = DIAGNOSTIC_KEYS.index("mode")
_D_SEEN = DIAGNOSTIC_KEYS.index("pendulum_seen")
_D_REJ = DIAGNOSTIC_KEYS.index("rejected_samples")
_D_EST = slice(DIAGNOSTIC_KEYS.index("est_x"), DIAGNOSTIC_KEYS.index("est_x") + layout.N_STATES)
_D_ERR = slice(DIAGNOSTIC_KEYS.index(_ERROR_KEYS[0]), DIAGNOSTIC_KEYS.index(_ERROR_KEYS[0]) + 5)
_D_CIRC = slice(DIAGNOSTIC_KEYS.index(_CIRCLE_KEYS[0]), DIAGNOSTIC_KEYS.index(_CIRCLE_KEYS[0]) + 5)
_D_NOM = slice(DIAGNOSTIC_KEYS.index("nom_x"), DIAGNOSTIC_KEYS.index("nom_x") + 5)
_D_CMD = slice(DIAGNOSTIC_KEYS.index("cmd_omega_x"), DIAGNOSTIC_KEYS.index("cmd_omega_x") + 4)
# est_*, *_est_err (x..s, then u..q) and nom_*, one after the other (Observer.project_circle)
_D_STEP = slice(_D_EST.start, _D_NOM.stop)
_D_GAIN = DIAGNOSTIC_KEYS.index("est_thrust_gain")
_D_HOVER = DIAGNOSTIC_KEYS.index("est_hover_thrust")
_D_GROUND = DIAGNOSTIC_KEYS.index("on_ground")
_D_REFUSED = DIAGNOSTIC_KEYS.index("mocap_refused")
_D_REINITS = DIAGNOSTIC_KEYS.index("gate_reinits")
_D_REASON = {r: DIAGNOSTIC_KEYS.index(f"refused_{r}") for r in REFUSAL_REASONS}
assert DIAGNOSTIC_KEYS[_D_EST] == tuple(f"est_{n}" for n in layout.STATE_NAMES)
assert DIAGNOSTIC_KEYS[_D_ERR] == _ERROR_KEYS and DIAGNOSTIC_KEYS[_D_CIRC] == _CIRCLE_KEYS
assert DIAGNOSTIC_KEYS[_D_NOM] == _NOMINAL_KEYS and DIAGNOSTIC_KEYS[_D_CMD] == _CMD_KEYS
assert _D_EST.stop == _D_ERR.start and _D_ERR.stop == _D_CIRC.start == _D_NOM.start - 5
_NAN5 = (math.nan,) * 5
_TWO_PI = 2.0 * math.pi
_NEG_INF = -math.inf
_isfinite = math.isfinite
_BALANCING, _CIRCLING, _NO_MOCAP = Mode.BALANCING, Mode.CIRCLING, Mode.NO_MOCAP


def _hover_gain(hover_thrust: float, g: float, tuning: ThrustEstimatorTuning) -> float:
    """The thrust gain ``g / hover_thrust`` [-], checked against the estimator's clip."""
    ok = isinstance(hover_thrust, (int, float)) and not isinstance(hover_thrust, bool)
    if not (ok and math.isfinite(hover_thrust) and hover_thrust > 0.0):
        raise ValueError(f"hover_thrust must be a finite number > 0 [m/s^2], got {hover_thrust!r}")
    k = g / float(hover_thrust)
    if not tuning.gain_min <= k <= tuning.gain_max:
        raise ValueError(
            f"hover_thrust {hover_thrust!r} m/s^2 means a thrust gain g/hover_thrust = {k:.3g}, "
            f"outside thrust_tuning [gain_min, gain_max] = [{tuning.gain_min}, {tuning.gain_max}]"
        )
    return k


def _row(design) -> tuple[float, ...]:
    """The single gain row of a one-input design, as floats."""
    return tuple(float(v) for v in design.K[0])


def _split(design) -> tuple[tuple[float, ...], float, float]:
    """A one-input design's gains: on the paper's states, on the acting-input lag state
    (``*_act``, 0 if none) and on the integral state (``*_int``, 0 if none)."""
    row = _row(design)
    names = design.model.states
    extra = [i for i, n in enumerate(names) if n.endswith(("_act", "_int"))]
    n = extra[0] if extra else len(names)
    lag = next((row[i] for i, s in enumerate(names) if s.endswith("_act")), 0.0)
    integ = next((row[i] for i, s in enumerate(names) if s.endswith("_int")), 0.0)
    return row[:n], lag, integ


def _dot(k: tuple[float, ...], x) -> float:
    """``sum(k_i x_i)``, summed left to right from 0.0 with plain additions, as the C
    kernels sum (the builtin ``sum`` of floats is compensated from Python 3.12 on)."""
    acc = 0.0
    for a, b in zip(k, x, strict=True):
        acc += a * b
    return acc


class PendulumController:
    """The paper's controller for the "hover" and "circle" scenarios.

    Parameters
    ----------
    config : ControllerConfig
    design_cache : SolutionCache, optional
        Keeps the LQR designs' Riccati solutions between processes (the harness passes
        one on disk); without it every process solves them again.

    Attributes
    ----------
    mode : Mode
        The current mode (the mode machine's, kept by :meth:`reset` and :meth:`step`;
        read it, don't set it).
    events : deque of (float, str)
        What the controller wants a log to show, oldest first (the latest 256): runs of
        refused motion-capture samples, re-initialisations, lift-off, a forgotten
        estimate. Each is (controller time [s], text). A consumer may clear it.
    """

    # the gate's and the sample's state, in slots: read and written at their offsets by
    # the compiled accepted sample (_kernels.observe), and by attribute access without a
    # dict look-up; every other attribute in the instance __dict__
    __slots__ = (
        "_run", "_stamp_offset", "_c_gate", "observer", "_last_sample", "_t_step", "_meas",
        "_seen", "_last_seen", "_on_ground", "_estimate", "_learn_from", "__dict__",
        "__weakref__",
    )  # fmt: skip

    def __init__(
        self, config: ControllerConfig | None = None, *, design_cache: SolutionCache | None = None
    ) -> None:
        self.config = config = config or ControllerConfig()
        plant = config.plant
        self._g = plant.g
        self._latency = config.timing.command_latency
        self._mount_d = plant.mount_offset if config.mount_model else 0.0
        dt = config.design_period
        itune = config.integral_tuning if config.integral else None
        cache = design_cache
        self.hover = hover_design(plant, config.hover_tuning, integral=itune, dt=dt, cache=cache)
        self.nominal = config.circle()
        self.circle = (
            None
            if self.nominal is None
            else circle_design(
                self.nominal, config.circle_tuning, integral=itune, dt=dt, cache=cache
            )
        )
        h = self.hover
        # gains on the paper's states, then on the lag (discrete) and integral states
        self._kx, self._klx, self._kix = _split(h.x)
        self._ky, self._kly, self._kiy = _split(h.y)
        self._kz, self._klz, self._kiz = _split(h.z)
        self._khx, self._klhx, _ = _split(h.hold_x)
        self._khy, self._klhy, _ = _split(h.hold_y)
        self._lag = any(n.endswith("_act") for n in h.x.model.states + h.z.model.states)
        self._integral = config.integral
        if self._integral:
            self._ilimit = config.integral_tuning.limit
            self._imax_dt = 2.0 / config.timing.command_rate
        self._get_x = operator.itemgetter(*layout.index(layout.HOVER_X_STATES))
        self._get_y = operator.itemgetter(*layout.index(layout.HOVER_Y_STATES))
        self._get_hx = operator.itemgetter(*layout.index(layout.HOLD_X_STATES))
        self._get_hy = operator.itemgetter(*layout.index(layout.HOLD_Y_STATES))
        if self.circle is not None:
            nom = self.nominal
            self._kc = tuple(tuple(float(v) for v in r[:12]) for r in self.circle.K)
            self._kci = tuple(tuple(float(v) for v in r[12:]) for r in self.circle.K)
            xc0 = nom.rotating_state(0.0)
            # mount_model: the law sees the pendulum from the centre of mass (_to_com)
            if self._mount_d:
                xc0[layout.CIRCLE_STATES.index("p")] += self._mount_d * math.sin(nom.mu0)
            self._xc0 = tuple(float(v) for v in xc0)
            sp = config.setpoint
            self._center = (sp[0] - nom.radius, sp[1], sp[2])
        self.plan: TrajectoryPlan | None = None
        if config.scenario == "trajectory":
            self.plan = build_plan(
                config.trajectory,
                config.setpoint,
                plant,
                config.circle_tuning,
                config.radius,
                config.p0,
                config.omega,
            )
            self._path_center = self.plan.nominal.center
        # per-config constants of the hot path, bound once
        self._L = plant.L
        self._tau_rate = plant.tau_rate
        self._yaw_gain = config.hover_tuning.yaw_gain
        self._marker_tolerance = config.modes.marker_tolerance
        self._mocap_timeout = config.modes.mocap_timeout
        self._meas_plant = plant
        self._measure = measurer(plant, self._marker_tolerance)
        # measurer's arguments, for the C kernel's whole accepted sample (observe_values)
        self._measure_args = (
            plant.mount_offset, plant.pendulum_length, plant.L, self._marker_tolerance
        )  # fmt: skip
        self._setpoint = config.setpoint
        lim = config.limits
        self._limits = (lim.max_rate_xy, lim.max_rate_z, lim.a_min, lim.a_max)
        tm = config.timing
        self.observer = Observer(
            plant,
            tm,
            config.observer,
            mount_dynamics=config.mount_model,
            # at least the longest span a step projects over (low command rates)
            min_horizon=2.0 * (config.modes.mocap_timeout + tm.command_latency)
            + 4.0 / tm.command_rate,
            design_cache=cache,
        )
        # an accepted sample in one C call (_kernels.observe: observe_values' steps and
        # _taken's bookkeeping) where the observer runs its C kernels, unless a subclass
        # changed _taken; observe_values' Python (_observe_python) is its twin
        plain = getattr(type(self), "_taken", None) is PendulumController._taken
        compiled = self.observer.compiled and plain
        self._c_observe = self.observer.kernels.observe if compiled else None
        moving = config.scenario in ("circle", "trajectory")
        self.machine = ModeMachine(
            config.modes,
            config.circle_start if moving else None,
            circle_delay=config.circle_delay if moving else None,
        )
        self.learner = (
            LapLearner(self.circle, self.nominal.omega, config.learning_tuning)
            if config.learning and self.circle is not None
            else None
        )
        # the circle law without integral action or learning: circle_law of the
        # observer's kernels (C, or its Python twin: the same floats)
        self._circle_kernel = None
        if self.circle is not None and not self._integral and self.learner is None:
            self._circle_kernel = self.observer.kernels.circle_law
        # and with the pendulum seen from its base (no mount_model): the projection and
        # that law in one call (Observer.project_circle); the constants bound once
        self._circle_step_law = None
        if self._circle_kernel is not None and not self._mount_d:
            self._circle_step_law = (
                self.nominal, self._center, self._xc0, self._kc, self._tau_rate, self._yaw_gain
            )  # fmt: skip
        tt = config.thrust_tuning
        self._estimate = config.thrust_estimator
        # with the estimator, it is the vertical channel's integral action: `integral`
        # keeps only the horizontal integrals (two integrators on z would fight)
        self._zi = 0.0 if config.thrust_estimator else 1.0
        self._k_seed = (
            1.0 if config.hover_thrust is None else _hover_gain(config.hover_thrust, plant.g, tt)
        )
        self._p0, self._q, self._r = tt.gain_std**2, tt.gain_noise**2, tt.accel_noise**2
        self._kmin, self._kmax, self._kgate2 = tt.gain_min, tt.gain_max, tt.gate**2
        self._settle = config.liftoff.settle_time
        self._climb = config.liftoff.climb
        gate = config.gate
        self._g_lead, self._g_maxp = gate.max_lead, gate.max_position
        self._g_pj, self._g_v = gate.position_jump, gate.max_speed
        self._g_aj, self._g_w = gate.attitude_jump, gate.max_rate
        self._g_n, self._g_report = gate.recover_samples, gate.report_after
        # the gate's and the measurement's constants for _kernels.observe (G_* in
        # _kernels.c), bound once
        self._c_gate = (
            self._g_maxp, self._g_lead, self._mocap_timeout, self._g_pj, self._g_v, self._g_aj,
            self._g_w, *self._measure_args,
        )  # fmt: skip
        self.events: deque[tuple[float, str]] = deque(maxlen=256)
        self.reset()

    # -- Controller protocol -----------------------------------------------------------
    def reset(self) -> None:
        """Back to WAITING; forget estimates and command history."""
        self.observer.reset()
        self.machine.reset()
        self.mode = self.machine.mode
        self._meas = (math.nan,) * len(layout.MEASURED_NAMES)
        self._seen = False
        self._last_seen = -math.inf
        self._last_sample = -math.inf
        self._circle_t0 = math.nan
        self._integ = [0.0, 0.0, 0.0]  # integrals of the position error in O [m s]
        self._cinteg = [0.0, 0.0]  # integrals of u~, v~ in C [m s] (circle)
        self._t_integ = math.nan
        self._integ_h = 0.0
        if self.learner is not None:
            self.learner.reset()
        # the diagnostics' values in DIAGNOSTIC_KEYS order (see diagnostics())
        self._dv = [math.nan] * len(DIAGNOSTIC_KEYS)
        self._dv[_D_MODE] = float(Mode.WAITING)
        self._dv[_D_SEEN] = 0.0
        self._dv[_D_REJ] = 0.0
        # thrust gain, motion-capture gate, ground
        self._k = self._k_seed
        self._kp = self._p0
        self._learn_from = -math.inf
        self._t_step = -math.inf
        self._stamp_offset = 0.0
        self._cands: list[tuple[float, tuple[float, ...], bool]] = []
        self._run = 0
        self._reinits = 0
        self._on_ground = False
        self.set_on_ground(self.config.start_on_ground)
        self.events.clear()
        dv = self._dv
        dv[_D_GAIN] = self._k
        dv[_D_HOVER] = self._g / self._k
        dv[_D_REFUSED] = dv[_D_REINITS] = 0.0
        for i in _D_REASON.values():
            dv[i] = 0.0

    # -- thrust gain, ground, gate: the API beyond the paper ------------------------------
    def set_hover_thrust(self, hover_thrust: float) -> None:
        """Seed the thrust estimate: ``hover_thrust`` is the commanded specific thrust
        [m/s^2] that hovers the vehicle (the autopilot's hover throttle, MOT_THST_HOVER or
        MPC_THR_HOVER, times the full thrust the commands are scaled with).

        The thrust gain becomes ``g / hover_thrust`` with the initial uncertainty
        ``thrust_tuning.gain_std``; kept across :meth:`reset`. Without the estimator
        (``thrust_estimator = False``) the gain stays there.

        Raises
        ------
        ValueError
            If not finite and > 0, or if the gain leaves [gain_min, gain_max].
        """
        self._k_seed = self._k = _hover_gain(hover_thrust, self._g, self.config.thrust_tuning)
        self._kp = self._p0
        self._dv[_D_GAIN] = self._k
        self._dv[_D_HOVER] = self._g / self._k

    @property
    def thrust_gain(self) -> float:
        """The estimated thrust gain k [-]: actual specific thrust over commanded."""
        return self._k

    @property
    def hover_thrust(self) -> float:
        """The commanded specific thrust that hovers the vehicle, ``g / k`` [m/s^2]."""
        return self._g / self._k

    @property
    def on_ground(self) -> bool:
        """True until lift-off is detected (see :meth:`set_on_ground`)."""
        return self._on_ground

    def nominal_path(self, step_s: float = 0.05) -> list[tuple[float, float, float]]:
        """The vehicle positions the scenario will ask for [m, O]: the set point, then on
        the circle one lap of it, on a trajectory its whole path, every ``step_s`` of the
        path's time (a fence check before the flight; :meth:`nominal_at` is the nominal
        at a ground time once flying)."""
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s}")
        out = [tuple(self._setpoint)]
        if self.plan is not None:
            n = int(self.plan.duration / step_s) + 1
            out += [tuple(self.plan.row(k * step_s)[56:59]) for k in range(n)]
        elif self.nominal is not None:
            n = max(8, int(2.0 * math.pi / (abs(self.nominal.omega) * step_s)) + 1)
            turns = [2.0 * math.pi * k / n for k in range(n)]
            out += [self._circle_point(math.cos(a), math.sin(a))[:3] for a in turns]
        return out  # type: ignore[return-value]

    def set_on_ground(self, on_ground: bool = True) -> None:
        """Declare the vehicle on the ground (True) or flying (False).

        On the ground the observer's translation is pinned to the measured position
        with zero velocity and the thrust estimator is frozen. Lift-off is detected by
        itself (``liftoff``): a command above hover thrust sent on the ground, and a
        measured climb of ``liftoff.climb`` above the lowest height measured there (or
        a fall of as much below the first). :meth:`reset` calls it with
        ``config.start_on_ground``.
        """
        self._on_ground = bool(on_ground)
        self.observer.hold = self._on_ground
        self._z_first = self._z_rest = math.nan
        self._pushed = False
        self._dv[_D_GROUND] = 1.0 if self._on_ground else 0.0

    def refusals(self) -> dict[str, int]:
        """Motion-capture samples refused so far, by reason (:data:`REFUSAL_REASONS`)."""
        return {r: int(self._dv[i]) for r, i in _D_REASON.items()}

    def _now(self) -> float:
        ts = self._t_step
        return ts if ts > -math.inf else self._last_sample

    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))

    def observe(self, sample: MocapSample) -> None:
        """Take one motion-capture sample (frame O, quaternion body to O, w first).

        A sample with a non-finite time, position or quaternion, or a zero quaternion,
        is dropped and counted in the ``rejected_samples`` diagnostic; a missing marker
        (NaN) is normal and only means no pendulum is seen. A sample no newer than the
        latest one taken (a duplicated datagram, or one overtaken by a later sample) is
        dropped without a count.
        """
        self.observe_values(sample.t, sample.position, sample.quaternion, sample.marker)

    def observe_values(
        self,
        t: float,
        p: tuple[float, float, float],
        q: tuple[float, float, float, float],
        marker: tuple[float, float, float],
    ) -> None:
        """:meth:`observe` of the sample ``MocapSample(t, p, q, marker)``, without
        building it (the ground node's hot path): capture time [s, ground clock],
        position [m, O], quaternion body to O (w first), marker [m, O]."""
        fast = self._c_observe
        if fast is None or not fast(self, t, p, q, marker):
            self._observe_python(t, p, q, marker)

    def observe_parts(self) -> tuple[Callable[..., bool | None] | None, Callable[..., None]]:
        """What :meth:`observe_values` runs, for a caller that binds it once: the compiled
        kernel or None, and the Python.

        ``kernel(controller, t, p, q, marker)`` (``_kernels.observe``) takes a sample
        that the gates accept and returns True, or returns None, nothing changed; then
        ``python(t, p, q, marker)`` takes the sample (any sample: it is the kernel's
        twin, and the only path where the kernels are not compiled).
        """
        return self._c_observe, self._observe_python

    def capture_kernel(self) -> Callable[..., bool | None] | None:
        """:meth:`observe_parts`' kernel for a decoded capture, or None where that is
        None: ``kernel(controller, (time_usec, p, q, marker, quality))``
        (``_kernels.observe_capture``) takes the sample at ``time_usec * 1e-6`` [s]
        (its marker NaN for ``quality`` 0) as the kernel does, or returns None."""
        return None if self._c_observe is None else self.observer.kernels.observe_capture

    def _observe_python(
        self,
        t: float,
        p: tuple[float, float, float],
        q: tuple[float, float, float, float],
        marker: tuple[float, float, float],
    ) -> None:
        """:meth:`observe_values` in Python: the twin of ``_kernels.observe``, which
        takes the accepted samples where the kernels are compiled."""
        q0, q1, q2, q3 = q
        qn = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
        x, y, z = p
        if not (_isfinite(t) and _isfinite(x + y + z) and _isfinite(qn) and qn > 1e-12):
            self._dv[_D_REJ] += 1.0
            return
        t += self._stamp_offset
        mp = self._g_maxp
        if not (abs(x) <= mp and abs(y) <= mp and abs(z) <= mp):
            self._refuse("implausible", t, None, False)
            return
        meas, seen = self._measure(p, q, marker)
        obs = self.observer
        t_obs = obs.t
        last = self._last_sample
        if t_obs is not None and t <= t_obs:
            if t != last:  # (a duplicate is dropped silently)
                self._refuse("stamp_back", t, meas, seen)
            return
        ts = self._t_step
        clock = ts if t_obs is None or ts > t_obs else t_obs
        if t - clock > self._g_lead and clock > _NEG_INF:
            self._refuse("stamp_ahead", t, meas, seen)
            return
        if t < ts - self._mocap_timeout:
            self._refuse("stamp_back", t, meas, seen)
            return
        if t_obs is None:
            res = obs.update(t, meas, seen)
        else:
            gap = t - last
            res = obs.update(
                t, meas, seen, (self._g_pj + self._g_v * gap, self._g_aj + self._g_w * gap)
            )
            if res and res != REINITIALISED:
                self._refuse("position" if res == REFUSED_POSITION else "attitude", t, meas, seen)
                return
        if self._run:
            self._accept_again(t)
        if res:  # REINITIALISED
            self._event(t, "observer: re-initialised from a sample beyond its horizon")
            self._learn_from = t + self._settle
        self._taken(t, meas, seen)

    def _taken(self, t: float, meas: tuple[float, ...], seen: bool) -> None:
        """An accepted sample's bookkeeping: the sample at ``t`` [s, controller clock]
        and its measurement kept, then the ground check or the thrust estimate."""
        self._meas = meas
        self._seen = seen
        self._last_sample = t
        if seen:
            self._last_seen = t
        if self._on_ground:
            self._ground_check(t, meas[2])
        elif self._estimate and t >= self._learn_from:
            self._learn_thrust()

    def _learn_thrust(self) -> None:
        """One scalar Kalman update of the thrust gain from the latest observer update:
        the vertical-velocity correction per second is the vertical acceleration the
        model missed, ``H (k - k_est)`` with ``H`` the acting commanded thrust times
        ``cos(beta) cos(gamma)``."""
        obs = self.observer
        dt = obs.dt_update
        if not 0.0 < dt <= self._mocap_timeout:
            return
        x = obs.estimate
        k = self._k
        h = obs.acting_input[3] / k * math.cos(x[I_BETA]) * math.cos(x[I_GAMMA])
        p = self._kp + self._q * dt
        y = obs.dvz / dt
        s = h * h * p + self._r
        if y * y > self._kgate2 * s:  # an outlier (or a transient): not learned from
            self._kp = p
            return
        kg = p * h / s
        k += kg * y
        self._k = self._kmax if k > self._kmax else (self._kmin if k < self._kmin else k)
        self._kp = (1.0 - kg * h) * p

    def _ground_check(self, t: float, z: float) -> None:
        """Lift-off detection on an accepted sample at height ``z`` [m]."""
        if self._z_first != self._z_first:  # the first sample on the ground
            self._z_first = self._z_rest = z
            return
        if z < self._z_rest:
            self._z_rest = z
        climbed = self._pushed and z - self._z_rest > self._climb
        if climbed or z < self._z_first - self._climb:
            how = "climbed" if climbed else "fell"
            self._event(t, f"lift-off: {how} to z = {z:.3f} m (rest {self._z_rest:.3f} m)")
            self.set_on_ground(False)
            self._learn_from = t + self._settle

    def _refuse(self, reason: str, t: float, meas: tuple[float, ...] | None, seen: bool) -> None:
        """Count a refused sample (stamp ``t`` [s] on the controller's clock); a run of
        ``recover_samples`` consistent ones re-initialises the estimate from them."""
        dv = self._dv
        dv[_D_REASON[reason]] += 1.0
        dv[_D_REFUSED] += 1.0
        self._run += 1
        if self._run == self._g_report:
            self._event(
                self._now(),
                f"mocap gate: refusing samples ({reason}; stamp {t:.6g} s on the "
                f"controller's clock, {self._now():.6g} s)",
            )
        if meas is None:  # implausible: never the start of a new feed
            return
        cands = self._cands
        if cands:
            tc, mc, _ = cands[-1]
            dt = t - tc
            lp = self._g_pj + self._g_v * dt
            la = self._g_aj + self._g_w * dt
            da = meas[3] - mc[3]
            da = abs(da - _TWO_PI * round(da / _TWO_PI))
            if not (
                0.0 < dt <= self._g_lead
                and abs(meas[0] - mc[0]) <= lp
                and abs(meas[1] - mc[1]) <= lp
                and abs(meas[2] - mc[2]) <= lp
                and da <= la
                and abs(meas[4] - mc[4]) <= la
                and abs(meas[5] - mc[5]) <= la
            ):
                cands.clear()
        cands.append((t, meas, seen))
        if len(cands) >= self._g_n:
            self._reinit()

    def _reinit(self) -> None:
        """The feed really jumped: restart the estimate from the consistent refused
        samples (velocity from the first and the last), and if their stamps left the
        controller's clock, shift this and every later stamp onto it."""
        cands = self._cands
        t_last, m_last, seen = cands[-1]
        t_first, m_first, _ = cands[0]
        ts = self._t_step
        shift = 0.0
        if ts > -math.inf and not (ts - self._mocap_timeout <= t_last <= ts + self._g_lead):
            shift = ts - t_last
            self._stamp_offset += shift
        span = t_last - t_first
        vel = tuple((m_last[i] - m_first[i]) / span for i in range(3)) if span > 0.0 else None
        t = t_last + shift
        self.observer.initialise(t, m_last, seen, vel)  # type: ignore[arg-type]
        self._meas, self._seen = m_last, seen
        self._last_sample = t
        if seen:
            self._last_seen = t
        self._learn_from = t + self._settle
        self._reinits += 1
        self._dv[_D_REINITS] = float(self._reinits)
        n, self._run = self._run, 0
        cands.clear()
        text = f"mocap gate: estimate re-initialised from {self._g_n} consistent samples"
        if shift:
            text += f", their stamps shifted by {shift:+.6g} s onto the controller's clock"
        self._event(t, f"{text} ({n} refused)")

    def _accept_again(self, t: float) -> None:
        if self._run >= self._g_report:
            self._event(t, f"mocap gate: accepting samples again after {self._run} refused")
        self._run = 0
        self._cands.clear()

    def step(self, t: float) -> Command:
        """Return the command to send at ground time ``t`` [s] (acting at t + latency).

        Raises
        ------
        ValueError
            If ``t`` is not finite, or earlier than the previous step's ``t``.
        """
        return Command(*self.step_values(t))

    def step_values(self, t: float) -> tuple[float, float, float, float]:
        """:meth:`step` as the tuple ``(omega_x, omega_y, omega_z, a)`` [rad/s, body;
        m/s^2], without building the :class:`Command` (the ground node's hot path);
        the same floats and the same errors."""
        if not math.isfinite(t):  # a NaN would pass the history's time-order check
            raise ValueError(f"step time must be finite [s], got {t!r}")
        g = self._g
        obs = self.observer
        dv = self._dv
        kk = self._k
        if obs.t is not None and t - obs.t > self._mocap_timeout:
            jump = t - obs.t  # no samples: dead-reckon, boundedly
            obs.predict(t - self._mocap_timeout)
            if obs.t is None:  # beyond the observer's horizon: it forgot the estimate
                self._event(t, f"observer: estimate forgotten, {jump:.6g} s without a sample")
        if obs.t is None:  # nothing measured yet: zero rates, hover thrust
            a = g if kk == 1.0 else g / kk
            obs.record_command(t + self._latency, (0.0, 0.0, 0.0, a * kk))
            cmd = (0.0, 0.0, 0.0, a)
            dv[_D_CMD] = cmd
            dv[_D_GAIN] = kk
            dv[_D_HOVER] = g / kk
            self._t_step = t
            return cmd
        t_act = t + self._latency
        meas = self._meas
        seen = self._seen
        r_m, s_m = meas[_M_R], meas[_M_S]
        angle = math.nan
        if seen:
            L = self._L
            # max(-1, min(1, sqrt(max(0, .)) / L)) spelled out (the same floats, NaN too)
            h2 = L * L - r_m**2 - s_m**2
            c = math.sqrt(h2 if h2 > 0.0 else 0.0) / L
            c = c if c < 1.0 else 1.0
            angle = math.acos(c if c > -1.0 else -1.0)
        # (the mode does not depend on the projection, which changes nothing)
        prev = self.mode
        self.mode = mode = self.machine.update_values(
            t, seen, self._last_seen, r_m, s_m, angle, self._last_sample
        )
        if mode is _CIRCLING and prev is not _CIRCLING and prev is not _NO_MOCAP:
            self._circle_t0 = t  # (back from NO_MOCAP the circle's clock runs on)
        law = self._circle_step_law
        if mode is _CIRCLING and law is not None:  # projection and law in one kernel call
            r = obs.project_circle(t_act, t_act - self._circle_t0, law)
            wx, wy, wz, a = r[0], r[1], r[2], r[3]
            dv[_D_STEP] = r[4:]
        else:
            xs, ua = obs.project_with_input(t_act)  # with the acting (lagged) inputs
            if self._mount_d:
                xs = self._to_com(xs, ua)
            alpha_dot = -self._yaw_gain * xs[I_ALPHA]
            if mode is _CIRCLING:
                if self.plan is not None:
                    wx, wy, wz, a = self._path_law(xs, t_act, alpha_dot, dv)
                else:
                    wx, wy, wz, a = self._circle_law(xs, t_act, alpha_dot, dv)
            elif mode is _NO_MOCAP:
                wx, wy, wz, a = self._level_law(xs, alpha_dot, dv)
            else:
                sp = self._setpoint
                ex, ey, ez = xs[I_X] - sp[0], xs[I_Y] - sp[1], xs[I_Z] - sp[2]
                beta, gamma = xs[I_BETA], xs[I_GAMMA]
                err = list(xs)
                err[I_X], err[I_Y], err[I_Z] = ex, ey, ez
                if mode is _BALANCING:
                    bd = -_dot(self._kx, self._get_x(err))
                    gd = -_dot(self._ky, self._get_y(err))
                else:
                    bd = -_dot(self._khx, self._get_hx(err))
                    gd = -_dot(self._khy, self._get_hy(err))
                kz = self._kz
                a = g - (kz[0] * ez + kz[1] * xs[I_VZ])
                if self._lag:  # feedback of the acting Euler rates and thrust (discrete)
                    _, bda, gda = euler_rates_from_body_rates(beta, gamma, ua[0], ua[1], ua[2])
                    if mode is _BALANCING:
                        bd -= self._klx * bda
                        gd -= self._kly * gda
                    else:
                        bd -= self._klhx * bda
                        gd -= self._klhy * gda
                    a -= self._klz * (ua[3] - g)
                if self._integral:
                    if mode is _BALANCING:
                        ix, iy, iz = self._integrate(t, ex, ey, self._zi * ez)
                        bd -= self._kix * ix
                        gd -= self._kiy * iy
                        a -= self._kiz * iz
                    else:  # position hold or dropped: no integral action, start afresh
                        self._integ = [0.0, 0.0, 0.0]
                        self._t_integ = math.nan
                wx, wy, wz = body_rates_from_euler_rates(beta, gamma, alpha_dot, bd, gd)
                dv[_D_NOM] = (*sp, 0.0, 0.0)
                dv[_D_ERR] = (ex, ey, ez, xs[I_R], xs[I_S])
                dv[_D_CIRC] = _NAN5
            dv[_D_EST] = xs
        mx, mz, a_min, a_max = self._limits
        wx = mx if wx > mx else (-mx if wx < -mx else wx)
        wy = mx if wy > mx else (-mx if wy < -mx else wy)
        wz = mz if wz > mz else (-mz if wz < -mz else wz)
        if self._on_ground and a >= g:
            self._pushed = True
        if kk != 1.0:  # the law's specific thrust, in the vehicle's command units
            a = a / kk
        a = a_max if a > a_max else (a_min if a < a_min else a)
        cmd = (wx, wy, wz, a)
        # the observer is driven by the thrust the estimate says acts
        obs.record_command(t_act, cmd if kk == 1.0 else (wx, wy, wz, a * kk))
        self._t_step = t
        dv[_D_GAIN] = kk
        dv[_D_HOVER] = g / kk
        dv[_D_MODE] = float(mode)
        dv[_D_SEEN] = 1.0 if seen else 0.0
        dv[_D_CMD] = cmd
        return cmd

    def _level_law(
        self, xs: list[float], alpha_dot: float, dv: list[float]
    ) -> tuple[float, float, float, float]:
        """NO_MOCAP: the position-hold law on the attitude alone (position, velocity and
        pendulum unknown, their errors taken as zero) at hover thrust: the vehicle levels
        on its dead-reckoned attitude."""
        err = [0.0] * layout.N_STATES
        beta, gamma = xs[I_BETA], xs[I_GAMMA]
        err[I_ALPHA], err[I_BETA], err[I_GAMMA] = xs[I_ALPHA], beta, gamma
        bd = -_dot(self._khx, self._get_hx(err))
        gd = -_dot(self._khy, self._get_hy(err))
        if self._integral:
            self._integ = [0.0, 0.0, 0.0]
            self._t_integ = math.nan
        wx, wy, wz = body_rates_from_euler_rates(beta, gamma, alpha_dot, bd, gd)
        dv[_D_NOM] = (*self._setpoint, 0.0, 0.0)
        dv[_D_ERR] = _NAN5
        dv[_D_CIRC] = _NAN5
        return wx, wy, wz, self._g

    def _circle_law(
        self, xs: list[float], t_act: float, alpha_dot: float, dv: list[float]
    ) -> tuple[float, float, float, float]:
        nom = self.nominal
        assert nom is not None
        tau_c = t_act - self._circle_t0  # time on the circle
        law = self._circle_kernel
        if law is not None:  # no integral action, no learning: the law in one call
            r = law(xs, tau_c, nom, self._center, self._xc0, self._kc, self._tau_rate, alpha_dot)
            dv[_D_NOM] = r[4:9]
            dv[_D_ERR] = r[9:14]
            dv[_D_CIRC] = r[14:19]
            return r[0], r[1], r[2], r[3]
        omega = nom.omega
        theta = omega * tau_c
        xc = to_rotating(xs, theta, omega, self._center)
        err = list(map(operator.sub, xc, self._xc0))
        k0, k1, k2 = self._kc
        mu_dot, nu_dot = -_dot(k0, err), -_dot(k1, err)
        a = nom.a0 - _dot(k2, err)
        c, s = math.cos(theta), math.sin(theta)
        if self._integral:
            cx, cy, cz = self._center
            ex = xs[I_X] - cx - nom.radius * c
            ey = xs[I_Y] - cy - nom.radius * s
            ix, iy, iz = self._integrate(t_act - self._latency, ex, ey, self._zi * (xs[I_Z] - cz))
            ci = self._cinteg  # the integrals of u~, v~ in C
            h = self._integ_h
            lim = self._ilimit
            for i in (0, 1):
                v = ci[i] + h * err[i]
                ci[i] = lim if v > lim else (-lim if v < -lim else v)
            # the O integrals seen in C, then the C integrals
            ic = (c * ix + s * iy, -s * ix + c * iy, iz, ci[0], ci[1])
            j0, j1, j2 = self._kci
            mu_dot -= _dot(j0, ic)
            nu_dot -= _dot(j1, ic)
            a -= _dot(j2, ic)
        learner = self.learner
        if learner is not None and tau_c >= 0.0:
            learner.record(theta, err[0], err[1], err[2])
            fm, fn, fa = learner.correction(theta)
            mu_dot += fm
            nu_dot += fn
            a += fa
        lead = nom.body_rate_derivatives(tau_c) if self._tau_rate > 0.0 else None
        wx, wy, wz = self._body_rates(xs, xc, mu_dot, nu_dot, theta, omega, alpha_dot, lead)
        dv[_D_NOM] = nx, ny, cz, nr, ns = self._circle_point(c, s)
        dv[_D_ERR] = (
            xs[I_X] - nx,
            xs[I_Y] - ny,
            xs[I_Z] - cz,
            xs[I_R] - nr,
            xs[I_S] - ns,
        )
        dv[_D_CIRC] = err[:_N_ERR]
        return wx, wy, wz, a

    def _body_rates(
        self,
        xs: list[float],
        xc: list[float],
        mu_dot: float,
        nu_dot: float,
        theta: float,
        omega: float,
        alpha_dot: float,
        lead: tuple[float, float, float] | None,
    ) -> tuple[float, float, float]:
        """Body rates [rad/s] from the W-frame rates ``mu_dot, nu_dot`` of the circle and
        path laws, yaw held, plus ``tau_rate`` times ``lead`` (d/dt of the nominal body
        rates [rad/s^2]): the nominal rates turn, so a first-order loop would trail them."""
        alpha, beta, gamma = xs[I_ALPHA], xs[I_BETA], xs[I_GAMMA]
        wx, wy = body_rates_from_w_rates(
            alpha, beta, gamma, xc[_C_MU], xc[_C_NU], mu_dot, nu_dot, theta, omega
        )
        wz = yaw_rate_hold(beta, gamma, wy, alpha_dot)
        tau = self._tau_rate
        if tau > 0.0:
            wx += tau * lead[0]
            wy += tau * lead[1]
            wz += tau * lead[2]
        return wx, wy, wz

    def _path_law(
        self, xs: list[float], t_act: float, alpha_dot: float, dv: list[float]
    ) -> tuple[float, float, float, float]:
        """The time-varying LQR along ``self.plan``: the circle law with the nominal,
        the frame's phase and rate and the gain interpolated at the time on the path."""
        row = self.plan.row(t_act - self._circle_t0)  # type: ignore[union-attr]
        theta, omega = row[0], row[1]
        xc = to_rotating(xs, theta, omega, self._path_center)
        err = list(map(operator.sub, xc, row[2:14]))
        k = row[17:53]
        mu_dot = row[14] - _dot(k[0:12], err)
        nu_dot = row[15] - _dot(k[12:24], err)
        a = row[16] - _dot(k[24:36], err)
        wx, wy, wz = self._body_rates(xs, xc, mu_dot, nu_dot, theta, omega, alpha_dot, row[53:56])
        nom = row[56:61]
        dv[_D_NOM] = nom
        dv[_D_ERR] = (
            xs[I_X] - nom[0],
            xs[I_Y] - nom[1],
            xs[I_Z] - nom[2],
            xs[I_R] - nom[3],
            xs[I_S] - nom[4],
        )
        dv[_D_CIRC] = err[:_N_ERR]
        return wx, wy, wz, a

    def _to_com(self, xs: list[float], ua: list[float]) -> list[float]:
        """The pendulum states seen from the centre of mass (option ``mount_model``).

        The observer estimates (r, s) from the base, which sits ``d`` along the thrust
        axis ``n = R e_z``; the law takes ``(r, s) + d (n_x, n_y)`` and their rates with
        ``n' = R (omega_y, -omega_x, 0)``, omega the acting body rates. In these
        coordinates the paper's model (12) holds to first order without the base's
        angular-acceleration terms (``r'' = g/L r - g (1 + d/L) beta`` at hover).
        """
        d = self._mount_d
        ca, sa = math.cos(xs[I_ALPHA]), math.sin(xs[I_ALPHA])
        cb, sb = math.cos(xs[I_BETA]), math.sin(xs[I_BETA])
        cg, sg = math.cos(xs[I_GAMMA]), math.sin(xs[I_GAMMA])
        wx, wy = ua[0], ua[1]
        r00, r01 = ca * cb, ca * sb * sg - sa * cg
        r10, r11 = sa * cb, sa * sb * sg + ca * cg
        xs[I_R] += d * (ca * sb * cg + sa * sg)
        xs[I_S] += d * (sa * sb * cg - ca * sg)
        xs[I_RD] += d * (r00 * wy - r01 * wx)
        xs[I_SD] += d * (r10 * wy - r11 * wx)
        return xs

    def _integrate(self, t: float, ex: float, ey: float, ez: float) -> list[float]:
        """Advance the O-frame error integrals to step time ``t`` [s] and return them.

        Forward Euler over the time since the last step (at most two command periods,
        so a gap does not wind up), each integral clipped to +-limit [m s].
        """
        integ = self._integ
        last = self._t_integ
        self._t_integ = t
        self._integ_h = 0.0
        if last == last:  # not NaN
            self._integ_h = h = min(t - last, self._imax_dt)
            lim = self._ilimit
            for i, e in enumerate((ex, ey, ez)):
                v = integ[i] + h * e
                integ[i] = lim if v > lim else (-lim if v < -lim else v)
        return integ

    def nominal_at(self, t: float) -> tuple[float, float, float, float, float, float]:
        """The nominal trajectory of the current mode at ground time ``t`` [s].

        Returns
        -------
        tuple of 6 float
            Vehicle position (x, y, z) in O [m], pendulum offset (r, s) in O [m] and
            the circle phase eta [rad] (0 off the circle): the same nominal the
            diagnostics' ``nom_*`` give at the command's acting time.
        """
        if self.mode is not _CIRCLING:
            sx, sy, sz = self._setpoint
            return sx, sy, sz, 0.0, 0.0, 0.0
        nom = self.nominal
        if nom is None:
            if self.plan is None:
                sx, sy, sz = self._setpoint
                return sx, sy, sz, 0.0, 0.0, 0.0
            row = self.plan.row(t - self._circle_t0)
            return (*row[56:61], row[0])
        eta = nom.omega * (t - self._circle_t0)
        c, s = math.cos(eta), math.sin(eta)
        cx, cy, cz = self._center  # (_circle_point, spelled out)
        rad, p0 = nom.radius, nom.p0
        return cx + rad * c, cy + rad * s, cz, p0 * c, p0 * s, eta

    def _circle_point(self, c: float, s: float) -> tuple[float, float, float, float, float]:
        """The circle's nominal (x, y, z, r, s) in O [m] at the phase with cosine ``c``
        and sine ``s``."""
        nom = self.nominal
        cx, cy, cz = self._center
        return cx + nom.radius * c, cy + nom.radius * s, cz, nom.p0 * c, nom.p0 * s  # type: ignore[union-attr]

    def diagnostics(self) -> Mapping[str, float]:
        """Named floats of the latest step: see :data:`DIAGNOSTIC_KEYS`.

        ``mode`` is ``int(Mode)`` as a float; ``pendulum_seen`` 1.0 if the latest sample
        had a valid marker; ``rejected_samples`` the count of malformed samples dropped;
        ``est_<name>`` the projected estimate used by the law (at t + latency); ``*_est_err``
        the estimated errors, estimate minus nominal (the paper's r~, s~, x~, y~, z~ in O
        [m]; on the circle also p~, q~, u~, v~, w~ in the rotating frame C), which the law
        feeds back (``timeseries.csv``'s ``*_err`` are the true ones, from the plant);
        ``nom_*`` the nominal vehicle position and pendulum offset in O;
        ``cmd_*`` the command sent. Beyond the paper: ``est_thrust_gain`` the thrust
        gain k (actual over commanded specific thrust) and ``est_hover_thrust`` = g / k
        [m/s^2], the commanded thrust that hovers; ``on_ground`` 1.0 until lift-off;
        ``mocap_refused`` the samples the plausibility gate refused and
        ``refused_<reason>`` per reason (:data:`REFUSAL_REASONS`); ``gate_reinits`` the
        re-initialisations from a feed that jumped. A new dict on every call (the values
        are kept in a list in key order, so :meth:`step` does not build one).
        """
        return dict(zip(DIAGNOSTIC_KEYS, self._dv, strict=True))

    def estimate_values(self) -> list[float]:
        """The ``est_<state>`` values of :meth:`diagnostics` (:data:`layout.STATE_NAMES`
        order): the projected estimate the latest step's law used (a new list)."""
        return self._dv[_D_EST]

    def diagnostic_values(self) -> list[float]:
        """The values of :meth:`diagnostics` as a list in :data:`DIAGNOSTIC_KEYS` order
        (a new list; cheaper than the dict for a logger that reads them every step)."""
        return self._dv[:]
