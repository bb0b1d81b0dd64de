"""The plant's variables: the one home of their names, units, defaults and sources.

Everything that names an FMU variable (the generated ``modelDescription.xml``, the
generated C value-reference header, the harness and the tests) reads this table.

Frames and units
----------------
All positions, velocities and accelerations are in the paper's inertial frame O
(z up, gravity along -z) in SI units. The body frame V has x forward, y left and
z up; collective thrust acts along body +z. The quaternion ``(qw, qx, qy, qz)``
rotates body-frame vectors into O (scalar first). Euler angles are ZYX,
``R = Rz(alpha) Ry(beta) Rx(gamma)``, eq. (1) of the paper.

Each default carries its source: ``"paper"`` (Hehn & D'Andrea, ICRA 2011,
with the section), or ``"assumed"`` where the paper gives no number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "Variable",
    "VARIABLES",
    "PARAMETERS",
    "INPUTS",
    "OUTPUTS",
    "STATES",
    "DERIVATIVES",
    "BY_NAME",
    "MODEL_NAME",
    "MODEL_IDENTIFIER",
    "MAX_SUBSTEPS",
    "default",
]

MODEL_NAME = "FlyingPendulum"
MODEL_IDENTIFIER = "FlyingPendulum"

Causality = Literal["parameter", "input", "output", "local"]
VarType = Literal["Real", "Boolean"]


@dataclass(frozen=True, slots=True)
class Variable:
    """One FMU variable.

    Parameters
    ----------
    name : str
        FMI name; part of the interface, never rename.
    vr : int
        Value reference; unique per type.
    causality : {"parameter", "input", "output", "local"}
        FMI causality.
    type : {"Real", "Boolean"}
        FMI type.
    start : float or bool
        Start (default) value.
    unit : str
        SI unit, "" for dimensionless or Boolean.
    description : str
        One line, with the frame where it matters.
    source : str
        Where the default comes from: "paper, <section>" or "assumed".
    state : bool
        True if the variable is a continuous state of the model (it then has a
        derivative in Model Exchange and a settable start value).
    derivative_of : str or None
        For the Model Exchange derivative variables ``der(<state>)``: the state's name.
    min, max : float or None
        For Real parameters: the physical range, inclusive, in ``unit``. The FMU
        refuses a value outside it (``fmi2ExitInitializationMode``); it is the
        variable's ``min``/``max`` in ``modelDescription.xml`` and the C checks'.
    """

    name: str
    vr: int
    causality: Causality
    type: VarType
    start: float | bool
    unit: str
    description: str
    source: str
    state: bool = False
    derivative_of: str | None = None
    min: float | None = None
    max: float | None = None

    def range_error(self, value: float) -> str | None:
        """Return why ``value`` is outside this variable's range, or None if it is inside.

        The text names the variable, its unit and the range, as the FMU's own log line:
        ``"L = 0 m is outside [0.01, 10] m"``.
        """
        if self.min is None or self.max is None or self.min <= value <= self.max:
            return None
        u = f" {self.unit}" if self.unit else ""
        return f"{self.name} = {value:g}{u} is outside [{self.min:g}, {self.max:g}]{u}"


_G = 9.81

#: At most this many RK4 substeps in one Co-Simulation doStep: a longer step, or one
#: needing finer substeps, is refused with fmi2Error (about 0.2 s of CPU in the worst case).
MAX_SUBSTEPS = 1_000_000

# The ranges (min, max) of the parameters are physical, not the paper's: wide enough for
# any quadrotor of this kind (g from weightless to 3 g, time constants from 1 ms, a rate
# loop below 1e4 rad/s2, gyro biases below 1 rad/s, a drop angle below the horizontal),
# narrow enough that RK4 with max_solver_step <= 0.01 s stays meaningful. Assumed.

# fmt: off
VARIABLES: tuple[Variable, ...] = (
    # --- parameters: geometry and gravity
    Variable("g", 0, "parameter", "Real", _G, "m/s2",
             "gravitational acceleration, along -z of O", "assumed (standard gravity)",
             min=0.0, max=30.0),
    Variable("L", 1, "parameter", "Real", 0.565, "m",
             "pendulum base to centre of mass", "paper, VI-A", min=0.01, max=10.0),
    Variable("pendulum_length", 2, "parameter", "Real", 1.15, "m",
             "pendulum tube length, base to top marker (>= L)", "paper, VI-A",
             min=0.01, max=20.0),
    Variable("mount_offset", 3, "parameter", "Real", 0.0, "m",
             "pendulum base above the vehicle centre of mass along body +z "
             "(the rig had about 0.05)", "paper, II-B (model neglects it)", min=-1.0, max=1.0),
    # --- parameters: on-board loops
    Variable("tau_rate", 4, "parameter", "Real", 0.02, "s",
             "time constant of the on-board body-rate loop", "paper, II-A", min=1e-3, max=10.0),
    Variable("max_angular_accel", 5, "parameter", "Real", 200.0, "rad/s2",
             "saturation of the body angular acceleration", "paper, II-A", min=0.1, max=1e4),
    Variable("tau_thrust_up", 6, "parameter", "Real", 0.015, "s",
             "thrust time constant while spinning up", "assumed (paper II-A: faster than down)",
             min=1e-3, max=10.0),
    Variable("tau_thrust_down", 7, "parameter", "Real", 0.03, "s",
             "thrust time constant while spinning down", "assumed (paper II-A: about as fast "
             "as the rate loop)", min=1e-3, max=10.0),
    Variable("a_min", 8, "parameter", "Real", 1.0, "m/s2",
             "lowest mass-normalised collective thrust", "assumed", min=0.0, max=100.0),
    Variable("a_max", 9, "parameter", "Real", 20.0, "m/s2",
             "highest mass-normalised collective thrust (about 2 g; > a_min)", "assumed",
             min=0.1, max=200.0),
    # --- parameters: disturbances
    Variable("gyro_bias_x", 10, "parameter", "Real", 0.0, "rad/s",
             "gyro bias about body x: the rate loop tracks omega_x_cmd - bias",
             "assumed (paper VI-B names gyro bias, no value)", min=-1.0, max=1.0),
    Variable("gyro_bias_y", 11, "parameter", "Real", 0.0, "rad/s",
             "gyro bias about body y", "assumed", min=-1.0, max=1.0),
    Variable("gyro_bias_z", 12, "parameter", "Real", 0.0, "rad/s",
             "gyro bias about body z", "assumed", min=-1.0, max=1.0),
    Variable("drag", 13, "parameter", "Real", 0.0, "1/s",
             "linear drag per unit mass on the vehicle velocity in O", "assumed (paper VII)",
             min=0.0, max=100.0),
    # --- parameters: drop and solver
    Variable("max_pendulum_angle", 14, "parameter", "Real", math.radians(50.0), "rad",
             "pendulum angle from the body z axis beyond which it falls off", "paper, VI-A",
             min=0.01, max=1.55),
    Variable("max_solver_step", 15, "parameter", "Real", 1e-3, "s",
             "largest RK4 substep inside one Co-Simulation doStep (<= every tau)", "assumed",
             min=1e-6, max=0.01),
    Variable("terminate_on_drop", 0, "parameter", "Boolean", True, "",
             "doStep returns fmi2Discard and sets fmi2Terminated at a drop", "assumed"),
    # --- inputs: what the vehicle's on-board loops are told
    Variable("omega_x_cmd", 16, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body x (forward)", "paper, II-A"),
    Variable("omega_y_cmd", 17, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body y (left)", "paper, II-A"),
    Variable("omega_z_cmd", 18, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body z (up)", "paper, II-A"),
    Variable("a_cmd", 19, "input", "Real", _G, "m/s2",
             "commanded mass-normalised collective thrust along body +z", "paper, II-A"),
    Variable("pendulum_held", 1, "input", "Boolean", False, "",
             "a hand holds r and s fixed relative to the base", "paper, VI-B"),
    # --- outputs: vehicle
    Variable("x", 20, "output", "Real", 0.0, "m", "vehicle position in O", "assumed", True),
    Variable("y", 21, "output", "Real", 0.0, "m", "vehicle position in O", "assumed", True),
    Variable("z", 22, "output", "Real", 1.0, "m", "vehicle position in O", "assumed", True),
    Variable("vx", 23, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("vy", 24, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("vz", 25, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("qw", 26, "output", "Real", 1.0, "", "attitude quaternion body to O, scalar",
             "assumed", True),
    Variable("qx", 27, "output", "Real", 0.0, "", "attitude quaternion body to O, x",
             "assumed", True),
    Variable("qy", 28, "output", "Real", 0.0, "", "attitude quaternion body to O, y",
             "assumed", True),
    Variable("qz", 29, "output", "Real", 0.0, "", "attitude quaternion body to O, z",
             "assumed", True),
    Variable("omega_x", 30, "output", "Real", 0.0, "rad/s", "actual body rate about body x",
             "assumed", True),
    Variable("omega_y", 31, "output", "Real", 0.0, "rad/s", "actual body rate about body y",
             "assumed", True),
    Variable("omega_z", 32, "output", "Real", 0.0, "rad/s", "actual body rate about body z",
             "assumed", True),
    Variable("a", 33, "output", "Real", _G, "m/s2", "actual mass-normalised collective thrust",
             "assumed (hover)", True),
    # --- outputs: pendulum, centre of mass relative to its base, in O
    Variable("r", 34, "output", "Real", 0.0, "m", "pendulum centre of mass minus base, x in O",
             "paper, II-B", True),
    Variable("s", 35, "output", "Real", 0.0, "m", "pendulum centre of mass minus base, y in O",
             "paper, II-B", True),
    Variable("r_dot", 36, "output", "Real", 0.0, "m/s", "rate of r", "paper, II-B", True),
    Variable("s_dot", 37, "output", "Real", 0.0, "m/s", "rate of s", "paper, II-B", True),
    # --- outputs: calculated
    Variable("alpha", 38, "output", "Real", 0.0, "rad", "yaw, ZYX Euler angle (1)", "paper, II-A"),
    Variable("beta", 39, "output", "Real", 0.0, "rad", "pitch, ZYX Euler angle (1)",
             "paper, II-A"),
    Variable("gamma", 40, "output", "Real", 0.0, "rad", "roll, ZYX Euler angle (1)",
             "paper, II-A"),
    Variable("tip_x", 41, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("tip_y", 42, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("tip_z", 43, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("pendulum_dropped", 2, "output", "Boolean", False, "",
             "the pendulum has fallen off (latched)", "paper, VI-A"),
)
# fmt: on

_DER_UNIT = {"m": "m/s", "m/s": "m/s2", "": "1/s", "rad/s": "rad/s2", "m/s2": "m/s3"}


def _derivatives(variables: tuple[Variable, ...]) -> tuple[Variable, ...]:
    first = 1 + max(v.vr for v in variables if v.type == "Real")
    states = [v for v in variables if v.state]
    return tuple(
        Variable(
            f"der({v.name})",
            first + i,
            "local",
            "Real",
            0.0,
            _DER_UNIT[v.unit],
            f"time derivative of {v.name} (Model Exchange)",
            "model",
            False,
            v.name,
        )
        for i, v in enumerate(states)
    )


# The Model Exchange derivative variables der(x), ..., der(s_dot): locals, after the others.
VARIABLES = VARIABLES + _derivatives(VARIABLES)

BY_NAME: dict[str, Variable] = {v.name: v for v in VARIABLES}
PARAMETERS: tuple[Variable, ...] = tuple(v for v in VARIABLES if v.causality == "parameter")
INPUTS: tuple[Variable, ...] = tuple(v for v in VARIABLES if v.causality == "input")
OUTPUTS: tuple[Variable, ...] = tuple(v for v in VARIABLES if v.causality == "output")
STATES: tuple[Variable, ...] = tuple(v for v in VARIABLES if v.state)
DERIVATIVES: tuple[Variable, ...] = tuple(v for v in VARIABLES if v.derivative_of is not None)


def default(name: str) -> float | bool:
    """Return the default (start) value of the FMU variable ``name``.

    Raises
    ------
    KeyError
        If no variable has that name; the message lists the known names.
    """
    try:
        return BY_NAME[name].start
    except KeyError:
        raise KeyError(f"no FMU variable {name!r}; known: {', '.join(BY_NAME)}") from None
