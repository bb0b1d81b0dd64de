"""A plain position hold: the vehicle alone, no pendulum (a baseline controller).

Not from the paper. A PD law on the motion-capture position puts the desired specific
thrust vector at ``f = g e_z - kp (p - p_set) - kd v`` (frame O); the commanded body
rates turn the body z axis toward ``f`` (``omega = k_att R^T (z_b x f / |f|)``, and
``-k_yaw`` times the heading about body z), and the thrust is ``f`` along the body z
axis. The velocity is the difference of the last two accepted positions. It ignores
the marker: a pendulum on the vehicle falls. It is the second real implementation of
:class:`~flypend.controllers.interface.Controller`, so the contract test covers more
than one law, and a baseline to compare a balancing flight with.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from .interface import Command, MocapSample
from .params import Limits, PlantModel

__all__ = ["HoldConfig", "PositionHold", "HOLD_DIAGNOSTIC_KEYS"]

#: Keys of :meth:`PositionHold.diagnostics`: ``mode`` (0 before the first sample, 1
#: holding), ``rejected_samples``, the position [m] and velocity [m/s] estimates in O.
HOLD_DIAGNOSTIC_KEYS: tuple[str, ...] = (
    "mode",
    "rejected_samples",
    "est_x",
    "est_y",
    "est_z",
    "est_vx",
    "est_vy",
    "est_vz",
)


def _default_g() -> float:
    return PlantModel().g


@dataclass(frozen=True, slots=True)
class HoldConfig:
    """Gains and setpoint of :class:`PositionHold`.

    Attributes
    ----------
    setpoint : tuple of 3 float
        Position to hold in O [m]. Assumed.
    kp : float
        Position gain [1/s^2]. Assumed (natural frequency ~1.4 rad/s).
    kd : float
        Velocity gain [1/s]. Assumed (damping ~0.9).
    k_att : float
        Tilt gain [1/s]: body rate per radian between body z and the thrust vector.
        Assumed.
    k_yaw : float
        Heading gain [1/s]. Assumed.
    g : float
        Gravity [m/s^2] (``PlantModel.g``).
    limits : Limits
        Command limits.
    """

    setpoint: tuple[float, float, float] = (0.0, 0.0, 1.0)
    kp: float = 2.0
    kd: float = 2.5
    k_att: float = 6.0
    k_yaw: float = 1.0
    g: float = field(default_factory=_default_g)
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "k_att", "k_yaw", "g"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"HoldConfig.{name} must be finite and > 0, got {v}")
        if len(self.setpoint) != 3 or not all(map(math.isfinite, self.setpoint)):
            raise ValueError(f"HoldConfig.setpoint must be 3 finite floats, got {self.setpoint}")


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class PositionHold:
    """A position hold for the vehicle alone (module doc).

    Parameters
    ----------
    config : HoldConfig
        Setpoint, gains and limits.
    """

    def __init__(self, config: HoldConfig | None = None) -> None:
        self.config = config or HoldConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the pose and the rejected-sample count."""
        self._t: float | None = None
        self._p = (math.nan,) * 3
        self._v = (0.0, 0.0, 0.0)
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._rejected = 0

    def observe(self, sample: MocapSample) -> None:
        """Take a sample; a malformed one (non-finite time, position or quaternion, or
        a quaternion far from unit) is counted and dropped, an old one ignored."""
        t, p, q = sample.t, sample.position, sample.quaternion
        nq = sum(c * c for c in q)
        if not (
            math.isfinite(t)
            and all(map(math.isfinite, p))
            and all(map(math.isfinite, q))
            and abs(nq - 1.0) < 0.1
        ):
            self._rejected += 1
            return
        if self._t is not None:
            dt = t - self._t
            if dt <= 0.0:
                return
            self._v = tuple((a - b) / dt for a, b in zip(p, self._p, strict=True))
        s = 1.0 / math.sqrt(nq)
        self._t, self._p, self._q = t, tuple(p), tuple(c * s for c in q)

    def step(self, t: float) -> Command:
        """The command at ground time ``t`` [s]: hover thrust, level, before any sample."""
        if not math.isfinite(t):
            raise ValueError(f"step time must be finite, got {t}")
        c, lim = self.config, self.config.limits
        if self._t is None:
            return Command(0.0, 0.0, 0.0, _clip(c.g, lim.a_min, lim.a_max))
        f = [
            -c.kp * (p - s) - c.kd * v + (c.g if i == 2 else 0.0)
            for i, (p, s, v) in enumerate(zip(self._p, c.setpoint, self._v, strict=True))
        ]
        w, x, y, z = self._q
        # body axes in O: columns of R(q)
        bx = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
        by = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
        bz = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        nf = math.sqrt(sum(v * v for v in f)) or 1.0
        e = (
            (bz[1] * f[2] - bz[2] * f[1]) / nf,
            (bz[2] * f[0] - bz[0] * f[2]) / nf,
            (bz[0] * f[1] - bz[1] * f[0]) / nf,
        )  # z_b x f / |f| in O
        yaw = math.atan2(bx[1], bx[0])
        ox = c.k_att * sum(a * b for a, b in zip(bx, e, strict=True))
        oy = c.k_att * sum(a * b for a, b in zip(by, e, strict=True))
        oz = -c.k_yaw * yaw
        a = sum(a * b for a, b in zip(bz, f, strict=True))
        return Command(
            _clip(ox, -lim.max_rate_xy, lim.max_rate_xy),
            _clip(oy, -lim.max_rate_xy, lim.max_rate_xy),
            _clip(oz, -lim.max_rate_z, lim.max_rate_z),
            _clip(a, lim.a_min, lim.a_max),
        )

    def diagnostics(self) -> Mapping[str, float]:
        """:data:`HOLD_DIAGNOSTIC_KEYS` as floats (a new dict)."""
        return dict(
            zip(
                HOLD_DIAGNOSTIC_KEYS,
                (
                    0.0 if self._t is None else 1.0,
                    float(self._rejected),
                    *map(float, self._p),
                    *map(float, self._v),
                ),
                strict=True,
            )
        )
