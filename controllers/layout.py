"""The one home of the state and input layouts.

The full model has the paper's 13 states (II-C) in the order of :data:`STATE_NAMES`,
named as the FMU outputs in :mod:`flypend.fmu.spec`, and 4 inputs. Linear models name
their states and inputs with the tuples below; code indexes with the ``I_*`` constants
or :func:`index`, never with bare numbers.
"""

from __future__ import annotations

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "N_STATES",
    "N_INPUTS",
    "I_X",
    "I_Y",
    "I_Z",
    "I_VX",
    "I_VY",
    "I_VZ",
    "I_ALPHA",
    "I_BETA",
    "I_GAMMA",
    "I_R",
    "I_S",
    "I_RD",
    "I_SD",
    "U_WX",
    "U_WY",
    "U_WZ",
    "U_A",
    "HOVER_X_STATES",
    "HOVER_X_INPUTS",
    "HOVER_Y_STATES",
    "HOVER_Y_INPUTS",
    "HOVER_Z_STATES",
    "HOVER_Z_INPUTS",
    "HOLD_X_STATES",
    "HOLD_Y_STATES",
    "CIRCLE_STATES",
    "CIRCLE_INPUTS",
    "MEASURED_NAMES",
    "index",
]

STATE_NAMES: tuple[str, ...] = (
    "x", "y", "z", "vx", "vy", "vz", "alpha", "beta", "gamma", "r", "s", "r_dot", "s_dot",
)  # fmt: skip
INPUT_NAMES: tuple[str, ...] = ("omega_x", "omega_y", "omega_z", "a")
N_STATES = len(STATE_NAMES)
N_INPUTS = len(INPUT_NAMES)

(I_X, I_Y, I_Z, I_VX, I_VY, I_VZ, I_ALPHA, I_BETA, I_GAMMA, I_R, I_S, I_RD, I_SD) = range(N_STATES)
U_WX, U_WY, U_WZ, U_A = range(N_INPUTS)

# Hover, paper (34)-(40): two lateral 5-state systems and one vertical 2-state system.
HOVER_X_STATES: tuple[str, ...] = ("x", "vx", "r", "r_dot", "beta")
HOVER_X_INPUTS: tuple[str, ...] = ("omega_y",)
HOVER_Y_STATES: tuple[str, ...] = ("y", "vy", "s", "s_dot", "gamma")
HOVER_Y_INPUTS: tuple[str, ...] = ("omega_x",)
HOVER_Z_STATES: tuple[str, ...] = ("z", "vz")
HOVER_Z_INPUTS: tuple[str, ...] = ("a",)
# Vehicle-only position hold (no pendulum): the triple integrator of (36)-(39).
HOLD_X_STATES: tuple[str, ...] = ("x", "vx", "beta")
HOLD_Y_STATES: tuple[str, ...] = ("y", "vy", "gamma")

# Circle, paper (41)-(45): rotating frame C (u, v, w), pendulum (p, q), virtual body
# frame W angles (mu, nu); inputs mu', nu' and a.
CIRCLE_STATES: tuple[str, ...] = (
    "u", "v", "w", "p", "q", "u_dot", "v_dot", "w_dot", "p_dot", "q_dot", "mu", "nu",
)  # fmt: skip
CIRCLE_INPUTS: tuple[str, ...] = ("mu_dot", "nu_dot", "a")

# What motion capture yields once the quaternion and marker are converted.
MEASURED_NAMES: tuple[str, ...] = ("x", "y", "z", "alpha", "beta", "gamma", "r", "s")

_INDEX = {n: i for i, n in enumerate(STATE_NAMES)}


def index(names: tuple[str, ...]) -> tuple[int, ...]:
    """Return the positions of ``names`` in :data:`STATE_NAMES`.

    Raises
    ------
    ValueError
        If a name is not a state of the full model.
    """
    try:
        return tuple(_INDEX[n] for n in names)
    except KeyError as exc:
        raise ValueError(f"{exc.args[0]!r} is not one of {STATE_NAMES}") from None
