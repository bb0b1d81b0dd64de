"""flypend.controllers: the paper's control design (Hehn & D'Andrea, ICRA 2011, III-VI).

Measurements and time in, body-rate and thrust commands out; no I/O, no plant access.
See README.md in this folder for the module map.

:data:`FACTORIES` names a ready-made controller per scenario, and the plain position hold
(:mod:`~flypend.controllers.hold`, a baseline); the contract test runs over all of them.
"""

from __future__ import annotations

from collections.abc import Callable

from .controller import DIAGNOSTIC_KEYS, ControllerConfig, PendulumController
from .hold import HoldConfig, PositionHold
from .interface import Command, Controller, MocapSample
from .modes import Mode

__all__ = [
    "Command",
    "Controller",
    "MocapSample",
    "ControllerConfig",
    "PendulumController",
    "HoldConfig",
    "PositionHold",
    "Mode",
    "DIAGNOSTIC_KEYS",
    "FACTORIES",
]


def _hover() -> Controller:
    return PendulumController(ControllerConfig(scenario="hover"))


def _circle() -> Controller:
    return PendulumController(ControllerConfig(scenario="circle", radius=0.1))


FACTORIES: dict[str, Callable[[], Controller]] = {
    "hover": _hover,
    "circle": _circle,
    "hold": PositionHold,
}
"""Every Controller implementation in this package: the paper's, in its two scenario
configurations, and the plain position hold."""
