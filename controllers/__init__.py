"""flypend.controllers: the paper's control design (Hehn & D'Andrea, ICRA 2011, III-VI).

Measurements and time in, body-rate and thrust commands out; no I/O, no plant access.
See README.md in this folder for the module map.

:data:`FACTORIES` names a ready-made controller per scenario; the contract test runs over
all of them.
"""

from __future__ import annotations

from collections.abc import Callable

from .controller import DIAGNOSTIC_KEYS, ControllerConfig, PendulumController
from .interface import Command, Controller, MocapSample
from .modes import Mode

__all__ = [
    "Command",
    "Controller",
    "MocapSample",
    "ControllerConfig",
    "PendulumController",
    "Mode",
    "DIAGNOSTIC_KEYS",
    "FACTORIES",
]


def _hover() -> Controller:
    return PendulumController(ControllerConfig(scenario="hover"))


def _circle() -> Controller:
    return PendulumController(ControllerConfig(scenario="circle", radius=0.1))


FACTORIES: dict[str, Callable[[], Controller]] = {"hover": _hover, "circle": _circle}
"""Every Controller implementation in this package, with its paper configuration."""
