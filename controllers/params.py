"""Parameters of the controllers: the plant model they assume and their tuning.

Every number the control design uses lives here, once, with its unit and source.
The plant numbers (g, L, pendulum length, mounting offset) default to the values in
:mod:`flypend.fmu.spec`, a pure-data module that is the one home of the plant's
defaults; the controller only reads it, it never talks to the FMU.

Sources are "paper, <section>" (Hehn & D'Andrea, ICRA 2011) or "assumed".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flypend.fmu import spec as _spec

__all__ = [
    "PlantModel",
    "HoverTuning",
    "CircleTuning",
    "ObserverTuning",
    "Timing",
    "Limits",
    "ModeTuning",
    "IntegralTuning",
    "LearningTuning",
    "ThrustEstimatorTuning",
    "LiftoffTuning",
    "GateTuning",
]


def _finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _nonnegative(name: str, value: float) -> None:
    _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")


def _spec_default(name: str) -> float:
    return float(_spec.default(name))


@dataclass(frozen=True, slots=True)
class PlantModel:
    """The controller's model of the plant.

    Attributes
    ----------
    g : float
        Gravitational acceleration [m/s^2], along -z of O. Source: fmu/spec.py (assumed).
    L : float
        Pendulum base to centre of mass [m]. Source: paper, VI-A (0.565 m).
    pendulum_length : float
        Pendulum base to top marker [m]. Source: paper, VI-A (1.15 m).
    mount_offset : float
        Pendulum base above the vehicle centre of mass along body +z [m]. The marker
        geometry (:func:`~flypend.controllers.observer.measure`) always uses it; the
        dynamics neglect it as the paper does (II-B) unless ``ControllerConfig.mount_model``
        is set. Source: fmu/spec.py.
    tau_rate : float
        Time constant of the on-board body-rate loop [s] the observer assumes when it
        propagates and projects the state; 0 is the paper's ideal rate tracking (II-A).
        Source: fmu/spec.py (paper II-A, about 20 ms).
    tau_thrust : float
        Time constant of the thrust response [s] the observer assumes; 0 is ideal.
        Source: assumed (mean of fmu/spec.py tau_thrust_up and tau_thrust_down).
    """

    g: float = field(default_factory=lambda: _spec_default("g"))
    L: float = field(default_factory=lambda: _spec_default("L"))
    pendulum_length: float = field(default_factory=lambda: _spec_default("pendulum_length"))
    mount_offset: float = field(default_factory=lambda: _spec_default("mount_offset"))
    tau_rate: float = field(default_factory=lambda: _spec_default("tau_rate"))
    tau_thrust: float = field(
        default_factory=lambda: (
            0.5 * (_spec_default("tau_thrust_up") + _spec_default("tau_thrust_down"))
        )
    )

    def __post_init__(self) -> None:
        _nonnegative("tau_rate", self.tau_rate)
        _nonnegative("tau_thrust", self.tau_thrust)
        _positive("g", self.g)
        _positive("L", self.L)
        _positive("pendulum_length", self.pendulum_length)
        _finite("mount_offset", self.mount_offset)
        if self.pendulum_length < self.L:
            raise ValueError(
                f"pendulum_length ({self.pendulum_length} m) must be >= L ({self.L} m): "
                "the marker sits at the top end, beyond the centre of mass"
            )


@dataclass(frozen=True, slots=True)
class HoverTuning:
    """LQR weights at standstill, paper V-A: only position and effort are penalised.

    The cost is ``integral(q * position^2 + effort^2)``, so each field is the ratio of
    the position penalty to the control-effort penalty.

    Attributes
    ----------
    lateral_ratio : float
        x (or y) penalty over omega_y (or omega_x) penalty [(rad/s)^2 / m^2].
        Source: assumed (tuned for 30 ms latency at 50 Hz, paper V-A tunes it by hand).
    vertical_ratio : float
        z penalty over thrust penalty [(m/s^2)^2 / m^2]. Source: assumed.
    hold_ratio : float
        Position penalty of the separate vehicle-only position-hold controller used
        before the pendulum is balanced [(rad/s)^2 / m^2] (paper VI-B names it, no value).
        Source: assumed.
    yaw_gain : float
        Proportional yaw hold, ``alpha_dot = -yaw_gain * alpha`` [1/s]; alpha0 = 0 as in
        paper III-A. Source: assumed.
    """

    lateral_ratio: float = 4.0
    vertical_ratio: float = 25.0
    hold_ratio: float = 4.0
    yaw_gain: float = 2.0

    def __post_init__(self) -> None:
        _positive("lateral_ratio", self.lateral_ratio)
        _positive("vertical_ratio", self.vertical_ratio)
        _positive("hold_ratio", self.hold_ratio)
        _nonnegative("yaw_gain", self.yaw_gain)


@dataclass(frozen=True, slots=True)
class CircleTuning:
    """LQR weights on the circle, paper V-B: penalise u~, v~, w~ and (mu', nu', a~).

    Attributes
    ----------
    horizontal_ratio : float
        u and v penalty over the mu' and nu' penalty [(rad/s)^2 / m^2]; carried over
        from the standstill lateral ratio (paper V-B). Source: assumed.
    vertical_ratio : float
        w penalty over the mu' penalty [(rad/s)^2 / m^2]. Source: assumed.
    thrust_weight : float
        a~ penalty over the mu' penalty [(rad/s)^2 / (m/s^2)^2]. The default keeps the
        w-to-thrust ratio ``vertical_ratio / thrust_weight = 25`` of the standstill
        vertical design (``HoverTuning.vertical_ratio``). Source: assumed.
    """

    horizontal_ratio: float = 4.0
    vertical_ratio: float = 4.0
    thrust_weight: float = 0.16

    def __post_init__(self) -> None:
        _positive("horizontal_ratio", self.horizontal_ratio)
        _positive("vertical_ratio", self.vertical_ratio)
        _positive("thrust_weight", self.thrust_weight)


@dataclass(frozen=True, slots=True)
class ObserverTuning:
    """Noise model of the steady-state Kalman gain (the Luenberger gain, paper VI-A).

    Attributes
    ----------
    accel_noise : float
        Process noise on the vehicle accelerations [m/s^2]: the velocity states get a
        random increment of standard deviation ``accel_noise * dt`` per sample period.
        Source: assumed.
    rate_noise : float
        Process noise on the Euler-angle rates (body-rate tracking error) [rad/s], the
        same way on the angles. Source: assumed.
    pendulum_accel_noise : float
        Process noise on r'' and s'' [m/s^2], the same way on r', s'. Source: assumed.
    position_noise : float
        Motion-capture position noise, standard deviation [m]. Source: assumed.
    angle_noise : float
        Motion-capture attitude noise, standard deviation [rad]. Source: assumed.
    pendulum_noise : float
        Noise of r and s derived from the marker, standard deviation [m]. Source: assumed.
    max_horizon : float
        Largest span one propagation may cover [s] (bounded work per call): a sample
        further than this after the estimate re-initialises it, a prediction further
        ahead forgets the estimate, a projection further ahead is an error. The
        controller raises it to twice ``ModeTuning.mocap_timeout +
        Timing.command_latency`` plus four command periods if that is longer (low command
        rates). Source: assumed (normal spans are below 0.15 s).
    """

    accel_noise: float = 1.0
    rate_noise: float = 0.3
    pendulum_accel_noise: float = 2.0
    position_noise: float = 1e-3
    angle_noise: float = 5e-3
    pendulum_noise: float = 2e-3
    max_horizon: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "max_horizon",
            "accel_noise",
            "rate_noise",
            "pendulum_accel_noise",
            "position_noise",
            "angle_noise",
            "pendulum_noise",
        ):
            _positive(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class Timing:
    """Rates and latencies the controller assumes.

    Attributes
    ----------
    command_rate : float
        Rate of :meth:`Controller.step` [Hz]. Source: paper, VI-A (50 Hz).
    mocap_rate : float
        Motion-capture sample rate [Hz]. Source: paper, VI-A (200 Hz).
    command_latency : float
        Time from ``step(t)`` to the command acting on the vehicle [s]: the radio uplink.
        Source: assumed (project latency split, 20 ms of the paper's 30 ms, VI-A).
    """

    command_rate: float = 50.0
    mocap_rate: float = 200.0
    command_latency: float = 0.02

    def __post_init__(self) -> None:
        _positive("command_rate", self.command_rate)
        _positive("mocap_rate", self.mocap_rate)
        _nonnegative("command_latency", self.command_latency)
        if self.command_latency > 0.5:
            raise ValueError(f"command_latency must be <= 0.5 s, got {self.command_latency}")


@dataclass(frozen=True, slots=True)
class Limits:
    """Command limits the controller respects (the paper gives none).

    Attributes
    ----------
    a_min, a_max : float
        Collective thrust range [m/s^2]. Source: fmu/spec.py (assumed).
    max_rate_xy : float
        Largest commanded roll/pitch body rate [rad/s]. Source: assumed.
    max_rate_z : float
        Largest commanded yaw body rate [rad/s]; holding alpha = 0 on an R = 0.5 m
        circle needs about 2.7 rad/s. Source: assumed.
    """

    a_min: float = field(default_factory=lambda: _spec_default("a_min"))
    a_max: float = field(default_factory=lambda: _spec_default("a_max"))
    max_rate_xy: float = 6.0
    max_rate_z: float = 4.0

    def __post_init__(self) -> None:
        _nonnegative("a_min", self.a_min)
        _positive("a_max", self.a_max)
        _positive("max_rate_xy", self.max_rate_xy)
        _positive("max_rate_z", self.max_rate_z)
        if self.a_max <= self.a_min:
            raise ValueError(f"a_max ({self.a_max}) must exceed a_min ({self.a_min})")


@dataclass(frozen=True, slots=True)
class ModeTuning:
    """Thresholds of the mode logic (paper VI-B).

    Attributes
    ----------
    engage_threshold : float
        |r~| and |s~| below this engage balancing [m]. Source: assumed (paper VI-B:
        "sufficiently small").
    engage_hold_time : float
        How long they must stay below it [s]. Source: paper, VI-B (0.5 s).
    drop_angle : float
        Pendulum angle from the vertical of O beyond which it is reported dropped [rad].
        Source: assumed (below the paper's 50 degree fall-off, VI-A).
    marker_tolerance : float
        Largest relative mismatch between the measured base-to-marker distance and
        ``pendulum_length`` for the marker to count as the pendulum [-]. Source: assumed.
    marker_timeout : float
        While balancing, a marker missing this long counts as a drop [s]. Source: assumed.
    mocap_timeout : float
        No motion-capture sample (pose) for this long: the estimate is dead-reckoned no
        further and the controller levels the vehicle (mode NO_MOCAP) [s]. Source:
        assumed (20 samples at 200 Hz; beyond the paper).
    """

    engage_threshold: float = 0.02
    engage_hold_time: float = 0.5
    drop_angle: float = math.radians(40.0)
    marker_tolerance: float = 0.1
    marker_timeout: float = 0.1
    mocap_timeout: float = 0.1

    def __post_init__(self) -> None:
        _positive("engage_threshold", self.engage_threshold)
        _nonnegative("engage_hold_time", self.engage_hold_time)
        _positive("drop_angle", self.drop_angle)
        if self.drop_angle >= math.pi / 2:
            raise ValueError(f"drop_angle must be below pi/2 rad, got {self.drop_angle}")
        _positive("marker_tolerance", self.marker_tolerance)
        _positive("marker_timeout", self.marker_timeout)
        _positive("mocap_timeout", self.mocap_timeout)


@dataclass(frozen=True, slots=True)
class IntegralTuning:
    """Weights of the integrated position-error states (option ``integral``; beyond the
    paper, which names the missing integral action as the cause of its offsets, VI-B).

    Each field is the LQR penalty on an integral state over the effort penalty, as in
    :class:`HoverTuning`, so its unit is the effort unit squared over [m s]^2.

    Attributes
    ----------
    hover_ratio : float
        Penalty on the integrals of x~ and y~ at hover [(rad/s)^2 / (m s)^2].
        Source: assumed (tuned in the FMU loop: about 4 s to remove a 5 cm offset).
    vertical_ratio : float
        Penalty on the integral of z~ (hover, over the thrust penalty
        [(m/s^2)^2 / (m s)^2]) and of w~ on the circle (over the mu' penalty
        [(rad/s)^2 / (m s)^2]). Source: assumed.
    circle_ratio : float
        Penalty on the integrals of the circle's horizontal error in O (seen in C as
        u_int, v_int) [(rad/s)^2 / (m s)^2]. Source: assumed.
    limit : float
        Anti-windup: each integral is clipped to +-limit [m s]. Source: assumed.
    """

    hover_ratio: float = 4.0
    vertical_ratio: float = 4.0
    circle_ratio: float = 4.0
    limit: float = 0.5

    def __post_init__(self) -> None:
        _positive("hover_ratio", self.hover_ratio)
        _positive("vertical_ratio", self.vertical_ratio)
        _positive("circle_ratio", self.circle_ratio)
        _positive("limit", self.limit)


@dataclass(frozen=True, slots=True)
class LearningTuning:
    """Iterative learning of the circle's feed-forward (option ``learning``; the paper
    proposes it in VII).

    The correction of the nominal inputs (mu', nu', a) is a Fourier series in the circle
    phase with ``harmonics`` + 1 terms (the Q-filter: everything above is never learned).
    After each lap every term is updated from the lap's measured position error with the
    inverse of the closed loop's frequency response at that harmonic, times ``gain``.

    Attributes
    ----------
    gain : float
        Learning gain in (0, 2) [-]; 1 would remove a repeating error in one lap if the
        loop were in steady state after each update. The circle's slowest closed-loop
        poles (about -0.5 1/s) outlast a lap (1.5 s at R = 0.1 m), so the lap after an
        update still carries its transient; above about 0.5 the learning overshoots.
        Source: assumed (0.3: linear-loop test and FMU runs).
    harmonics : int
        Highest harmonic of the lap learned (0 is the constant term). Source: assumed.
    forgetting : float
        Each update keeps ``1 - forgetting`` of the previous correction (robustness
        against non-repeating errors) [-]. Source: assumed.
    max_correction : float
        Clip of each learned rate term [rad/s] (the thrust term is clipped to 10 times
        this in m/s^2). Source: assumed.
    skip_laps : int
        Laps after the switch to the circle not learned from (the switch transient does
        not repeat). Source: assumed.
    """

    gain: float = 0.3
    harmonics: int = 2
    forgetting: float = 0.0
    max_correction: float = 0.5
    skip_laps: int = 1

    def __post_init__(self) -> None:
        _finite("gain", self.gain)
        if not 0.0 < self.gain < 2.0:
            raise ValueError(f"gain must be in (0, 2), got {self.gain!r}")
        if not isinstance(self.harmonics, int) or isinstance(self.harmonics, bool):
            raise ValueError(f"harmonics must be an int, got {self.harmonics!r}")
        if not 0 <= self.harmonics <= 10:
            raise ValueError(f"harmonics must be in [0, 10], got {self.harmonics!r}")
        _finite("forgetting", self.forgetting)
        if not 0.0 <= self.forgetting < 1.0:
            raise ValueError(f"forgetting must be in [0, 1), got {self.forgetting!r}")
        _positive("max_correction", self.max_correction)
        if not isinstance(self.skip_laps, int) or isinstance(self.skip_laps, bool):
            raise ValueError(f"skip_laps must be an int, got {self.skip_laps!r}")
        if self.skip_laps < 0:
            raise ValueError(f"skip_laps must be >= 0, got {self.skip_laps!r}")


@dataclass(frozen=True, slots=True)
class ThrustEstimatorTuning:
    """The hover-thrust estimator (option ``thrust_estimator``; beyond the paper, in the
    spirit of PX4's mc_hover_thrust_estimator): a scalar Kalman filter on the thrust
    gain k = actual specific thrust / commanded specific thrust.

    Its measurement is the observer's vertical-velocity correction per unit time (the
    vertical acceleration the model missed), ``H (k - k_est)`` with ``H`` the acting
    commanded thrust times ``cos(beta) cos(gamma)``.

    Attributes
    ----------
    gain_std : float
        Initial standard deviation of k [-], also after :meth:`set_hover_thrust`.
        Source: assumed (a --full-thrust guess within 0.7x..1.3x of the truth).
    gain_noise : float
        Random walk of k [1/sqrt(s)] (battery sag, air density): keeps the filter
        learning. Source: assumed.
    accel_noise : float
        Standard deviation of one measurement at the mocap rate [m/s^2]. Source: assumed
        (three times the observer's own innovation noise, 4.5 (1/s) x 1 mm / 5 ms, as
        successive measurements are correlated through the observer; with
        ``gain_noise`` it sets a steady time constant of about 0.7 s).
    gain_min, gain_max : float
        The estimate is clipped to [gain_min, gain_max] [-] (anti-windup). Source: assumed.
    gate : float
        Measurements beyond ``gate`` standard deviations of the predicted innovation
        are ignored [-]. Source: assumed (PX4 HTE_ACC_GATE is 3).
    """

    gain_std: float = 0.3
    gain_noise: float = 0.03
    accel_noise: float = 3.0
    gain_min: float = 0.5
    gain_max: float = 2.0
    gate: float = 3.0

    def __post_init__(self) -> None:
        _positive("gain_std", self.gain_std)
        _nonnegative("gain_noise", self.gain_noise)
        _positive("accel_noise", self.accel_noise)
        _positive("gain_min", self.gain_min)
        _positive("gain_max", self.gain_max)
        _positive("gate", self.gate)
        if not self.gain_min < 1.0 < self.gain_max:
            raise ValueError(
                f"gain_min < 1 < gain_max required, got {self.gain_min}, {self.gain_max}"
            )


@dataclass(frozen=True, slots=True)
class LiftoffTuning:
    """Lift-off detection for a vehicle that starts on the ground
    (``ControllerConfig.start_on_ground``; beyond the paper).

    On the ground the observer's translation is pinned to the measurement (velocity 0)
    and the thrust estimator is frozen. Lift-off: a command above hover thrust has been
    sent on the ground and the measured height rose ``climb`` above the lowest height
    measured there (or fell ``climb`` below it: only a flying vehicle can).

    Attributes
    ----------
    climb : float
        Height change that proves flight [m]. Source: assumed.
    settle_time : float
        The thrust estimator waits this long after lift-off or a re-initialisation of
        the estimate before it learns [s]. Source: assumed.
    """

    climb: float = 0.03
    settle_time: float = 0.3

    def __post_init__(self) -> None:
        _positive("climb", self.climb)
        _nonnegative("settle_time", self.settle_time)


@dataclass(frozen=True, slots=True)
class GateTuning:
    """Plausibility gate on motion-capture samples (beyond the paper).

    A sample is refused when its stamp is not newer than the estimate or older than
    the latest step time minus ``ModeTuning.mocap_timeout`` (``stamp_back``), more than
    ``max_lead`` after the controller's clock (``stamp_ahead``), its position is beyond
    ``max_position`` (``implausible``), or it jumps from the predicted estimate by more
    than ``position_jump + max_speed * gap`` (``position``) or ``attitude_jump +
    max_rate * gap`` in an Euler angle (``attitude``), with ``gap`` the time since the
    last accepted sample. ``recover_samples`` refused samples in a row that agree with
    each other by the same bounds (a feed that really jumped) re-initialise the estimate
    from them, shifting later stamps onto the controller's clock if theirs left it.

    Attributes
    ----------
    max_lead : float
        Largest stamp ahead of the controller's clock (latest step or sample) [s].
        Source: assumed (five command periods).
    max_position : float
        Largest plausible |x|, |y|, |z| in O [m]. Source: assumed.
    position_jump : float
        Position innovation allowed at zero gap [m]. Source: assumed.
    max_speed : float
        Growth of the position bound with the gap [m/s]. Source: assumed.
    attitude_jump : float
        Euler-angle innovation allowed at zero gap [rad]. Source: assumed.
    max_rate : float
        Growth of the attitude bound with the gap [rad/s]. Source: assumed.
    recover_samples : int
        Consistent refused samples in a row that re-initialise the estimate [-].
        Source: assumed (50 ms at 200 Hz, below the 0.1 s mocap timeout).
    report_after : int
        Refusals in a row that make an event [-]. Source: assumed.
    """

    max_lead: float = 0.1
    max_position: float = 1.0e4
    position_jump: float = 0.3
    max_speed: float = 10.0
    attitude_jump: float = 0.5
    max_rate: float = 20.0
    recover_samples: int = 10
    report_after: int = 3

    def __post_init__(self) -> None:
        for name in (
            "max_lead",
            "max_position",
            "position_jump",
            "max_speed",
            "attitude_jump",
            "max_rate",
        ):
            _positive(name, getattr(self, name))
        for name in ("recover_samples", "report_after"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
