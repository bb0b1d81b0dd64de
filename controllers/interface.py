"""The controller's interface: what every controller takes and returns.

The harness (co-simulation), the SITL client and a real-vehicle link all drive a
controller through :class:`Controller` only, with :class:`MocapSample` in and
:class:`Command` out. All quantities are in the paper's frame O (z up) and the
paper's body frame (x forward, y left, z up, thrust along +z); conversion to
MAVLink's NED/FRD happens only in ``flypend.link``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = ["MocapSample", "Command", "Controller"]


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One motion-capture sample, as the ground station receives it.

    Attributes
    ----------
    t : float
        Capture time [s] on the ground clock (the clock ``Controller.step`` gets).
    position : tuple of 3 float
        Vehicle centre of mass in O [m].
    quaternion : tuple of 4 float
        Vehicle attitude, body to O, scalar first ``(w, x, y, z)``.
    marker : tuple of 3 float
        Pendulum top marker in O [m].
    """

    t: float
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    marker: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Command:
    """What the vehicle accepts: body rates and collective thrust.

    Attributes
    ----------
    omega_x, omega_y, omega_z : float
        Commanded body rates [rad/s] about the paper's body axes (x forward,
        y left, z up).
    a : float
        Mass-normalised collective thrust [m/s^2] along body +z.
    """

    omega_x: float
    omega_y: float
    omega_z: float
    a: float


@runtime_checkable
class Controller(Protocol):
    """A ground-side controller: measurements and time in, commands out.

    A controller never opens a socket or reads the plant. Calls come in time
    order: any number of :meth:`observe` calls, then :meth:`step` at the command
    rate (50 Hz in the paper).
    """

    def reset(self) -> None:
        """Return to the initial mode and forget all estimates."""

    def observe(self, sample: MocapSample) -> None:
        """Take one motion-capture sample (200 Hz in the paper)."""

    def step(self, t: float) -> Command:
        """Return the command to send at ground time ``t`` [s]."""

    def diagnostics(self) -> Mapping[str, float]:
        """Named signals for logs: mode, estimates and errors, as floats."""
