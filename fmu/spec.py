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
with the section), ``"ArduPilot ..."`` (its SITL multicopter, libraries/SITL/SIM_Frame.*,
SIM_Motor.cpp) or ``"assumed"`` where neither gives a number.

Actuation
---------
The String parameter ``actuation`` selects what the inputs are:

- ``"rates"`` (default): the paper's model, body-rate and collective-thrust commands
  (``omega_*_cmd``, ``a_cmd``) through first-order on-board loops.
- ``"motors"``: four motor commands ``motor_1`` .. ``motor_4`` in [0, 1] drive four
  rotors (first-order speed lags, thrust and drag torque quadratic in rotor speed) on a
  rigid body with the inertia tensor ``inertia_*``, quad X. Motor order and spin
  (ArduPilot's and PX4's quad X, the same): 1 front-right CCW, 2 back-left CCW,
  3 front-left CW, 4 back-right CW (spin seen from above). A ground plane at
  ``ground_z`` holds the vehicle.

The ``motors`` defaults are ArduPilot's SITL quad (so ArduCopter's default gains fly
it); :data:`AIRFRAMES` holds the named parameter sets (``arducopter``, ``px4_iris``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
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
    "ACTUATIONS",
    "MOTOR_LAYOUT",
    "AIRFRAMES",
    "airframe",
    "default",
    "motors_hover_command",
    "motors_hover_speed",
    "steady_lean",
]

MODEL_NAME = "FlyingPendulum"
MODEL_IDENTIFIER = "FlyingPendulum"

Causality = Literal["parameter", "input", "output", "local"]
VarType = Literal["Real", "Boolean", "String"]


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
    type : {"Real", "Boolean", "String"}
        FMI type.
    start : float or bool or str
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
    choices : tuple of str or None
        For String parameters: the values it may take (the FMU refuses others at
        ``fmi2SetString``).
    """

    name: str
    vr: int
    causality: Causality
    type: VarType
    start: float | bool | str
    unit: str
    description: str
    source: str
    state: bool = False
    derivative_of: str | None = None
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None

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

# ArduPilot's SITL multicopter (libraries/SITL/SIM_Frame.h default model, SIM_Frame.cpp,
# SIM_Motor.cpp), whose flight ArduCopter's default gains (copter.parm) are tuned on.
_AP_MASS = 3.0  # kg, SIM_Frame.h "mass"
_AP_DIAGONAL = 0.35  # m, SIM_Frame.h "diagonal_size"
_AP_HOVER = 0.39  # SIM_Frame.h "hoverThrOut": hover thrust / full thrust
# SIM_Motor.cpp applies each rotor's thrust at diagonal_size from the centre, on the 45 deg
# arms of the X (so the torque arm is diagonal_size, not half of it)
_AP_ROTOR_XY = _AP_DIAGONAL * math.cos(math.radians(45.0))
# SIM_Frame.cpp without moment_inertia: half the mass on a ring of radius diagonal_size / 2
_AP_IXX = _AP_MASS * 0.25 * (_AP_DIAGONAL / 2) ** 2
_AP_IZZ = _AP_MASS * 0.5 * (_AP_DIAGONAL / 2) ** 2

# The air (parameter ``air``). Sea-level ISA density (ISO 2533). ArduPilot's SITL quad has
# a rotor momentum drag and a body drag area calibrated on a reference flight
# (SIM_Frame.h refSpd 15.08 m/s at refAngle 45 deg, refAlt 593 m; SIM_Frame.cpp
# Frame::init): the horizontal drag there, m g tan(refAngle), is the momentum drag's
# horizontal part, cos(tilt) mdrag_coef (refSpd cos(tilt)) sqrt(T rho disc_area) with
# T = m g / cos(tilt), plus the body's 0.5 rho CdA refSpd^2, at the ISA density of refAlt.
_RHO_SEA_LEVEL = 1.225  # kg/m3, ISA sea level (ISO 2533)
_AP_DISC_AREA = 0.385  # m2, SIM_Frame.h disc_area (4 rotors of 0.35 m)
_AP_MDRAG = 0.2  # SIM_Frame.h mdrag_coef
_AP_REF_SPEED, _AP_REF_TILT, _AP_REF_ALT = 15.08, math.radians(45.0), 593.0


def _isa_density(alt_m: float) -> float:
    """ISA troposphere density [kg/m3] at ``alt_m`` [m] (ISO 2533)."""
    t = 288.15 - 0.0065 * alt_m
    p = 101_325.0 * (t / 288.15) ** (9.80665 * 0.0289644 / (8.314462618 * 0.0065))
    return p * 0.0289644 / (8.314462618 * t)


def _ap_body_drag_area() -> float:
    rho = _isa_density(_AP_REF_ALT)
    g, c = 9.80665, math.cos(_AP_REF_TILT)
    drag = _AP_MASS * g * math.tan(_AP_REF_TILT)
    thrust = _AP_MASS * g / c
    momentum = c * _AP_MDRAG * _AP_REF_SPEED * c * math.sqrt(thrust * rho * _AP_DISC_AREA)
    return (drag - momentum) / (0.5 * rho * _AP_REF_SPEED**2)


_AP_BODY_DRAG_AREA = _ap_body_drag_area()  # m2, about 0.174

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
             "linear drag per unit mass on the vehicle velocity in O (with air: relative to "
             "the wind), on top of the air's drag", "assumed (paper VII)",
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
    # --- parameters: actuation and the rotor-level plant (used with actuation "motors")
    Variable("actuation", 0, "parameter", "String", "rates", "",
             "what the inputs command: rates (omega_*_cmd, a_cmd through the on-board loops, "
             "the paper's model) or motors (motor_1..motor_4 on a rigid body)", "assumed",
             choices=("rates", "motors")),
    Variable("mass", 16, "parameter", "Real", _AP_MASS, "kg",
             "vehicle mass (motors: the rigid body; both actuations: the air's forces and "
             "vehicle pushes divide by it)", "ArduPilot SIM_Frame.h mass", min=0.01,
             max=1000.0),
    Variable("inertia_xx", 17, "parameter", "Real", _AP_IXX, "kg.m2",
             "inertia tensor about the centre of mass, body FLU, xx (motors)",
             "ArduPilot SIM_Frame.cpp estimate m/4 (diagonal/2)^2", min=1e-6, max=1e4),
    Variable("inertia_yy", 18, "parameter", "Real", _AP_IXX, "kg.m2",
             "inertia tensor, yy (motors)", "ArduPilot SIM_Frame.cpp estimate m/4 (diagonal/2)^2",
             min=1e-6, max=1e4),
    Variable("inertia_zz", 19, "parameter", "Real", _AP_IZZ, "kg.m2",
             "inertia tensor, zz (motors)", "ArduPilot SIM_Frame.cpp estimate m/2 (diagonal/2)^2",
             min=1e-6, max=1e4),
    Variable("inertia_xy", 20, "parameter", "Real", 0.0, "kg.m2",
             "inertia tensor element xy, -integral(x y dm), as URDF's ixy (motors; the "
             "tensor must be positive definite)",
             "ArduPilot SIM_Frame.cpp (none)", min=-100.0, max=100.0),
    Variable("inertia_xz", 21, "parameter", "Real", 0.0, "kg.m2",
             "inertia tensor element xz (motors)", "ArduPilot SIM_Frame.cpp (none)",
             min=-100.0, max=100.0),
    Variable("inertia_yz", 22, "parameter", "Real", 0.0, "kg.m2",
             "inertia tensor element yz (motors)", "ArduPilot SIM_Frame.cpp (none)",
             min=-100.0, max=100.0),
    Variable("rotor_x", 23, "parameter", "Real", _AP_ROTOR_XY, "m",
             "rotor distance ahead of (front) or behind (back) the centre of mass (motors)",
             "ArduPilot SIM_Motor.cpp: diagonal_size 0.35 m on 45 deg arms", min=0.01, max=10.0),
    Variable("rotor_y", 24, "parameter", "Real", _AP_ROTOR_XY, "m",
             "rotor distance left or right of the centre of mass (motors)",
             "ArduPilot SIM_Motor.cpp: diagonal_size 0.35 m on 45 deg arms", min=0.01, max=10.0),
    Variable("motor_thrust_max", 25, "parameter", "Real", _AP_MASS * _G / (4 * _AP_HOVER), "N",
             "thrust of one rotor at motor_speed_max (motors)",
             "ArduPilot SIM_Frame.cpp: hover at hoverThrOut 0.39 of full thrust, m g / (4 0.39)",
             min=0.01, max=1e5),
    Variable("motor_speed_max", 26, "parameter", "Real", 1100.0, "rad/s",
             "rotor speed at full command (motors); thrust k w^2 with k = "
             "motor_thrust_max / motor_speed_max^2", "assumed (PX4 iris value; only the "
             "ratio w / motor_speed_max enters the dynamics)", min=1.0, max=1e5),
    Variable("moment_constant", 27, "parameter", "Real", 0.03, "m",
             "rotor drag torque / thrust (motors); a CCW rotor twists the body CW",
             "assumed (ArduPilot SIM_Motor.cpp's yaw torque, 0.7 N m at full command, is "
             "about 0.035 m of hover thrust; propellers 0.016-0.06)", min=0.0, max=1.0),
    Variable("spin_min", 28, "parameter", "Real", 0.15, "",
             "motor command at which the rotor starts to give thrust (motors)",
             "ArduPilot SIM_Frame.h spin_min (MOT_SPIN_MIN)", min=0.0, max=0.9),
    Variable("spin_max", 29, "parameter", "Real", 0.95, "",
             "motor command at which thrust saturates at motor_thrust_max (motors; > spin_min)",
             "ArduPilot SIM_Frame.h spin_max (MOT_SPIN_MAX)", min=0.1, max=1.0),
    Variable("thrust_expo", 30, "parameter", "Real", 0.65, "",
             "thrust curve: thrust / max = (1 - e) c + e c^2 of the scaled command c (motors)",
             "ArduPilot SIM_Frame.h propExpo (MOT_THST_EXPO)", min=0.0, max=1.0),
    Variable("angular_drag", 31, "parameter", "Real", math.radians(400.0) / 120.0, "1/s",
             "rotational air resistance, angular deceleration per body rate (motors)",
             "ArduPilot SIM_Frame.cpp: radians(400) / refRotRate 120", min=0.0, max=100.0),
    Variable("ground_z", 32, "parameter", "Real", 0.0, "m",
             "height of the ground plane in O; it holds the vehicle's centre of mass at or "
             "above it (motors)", "assumed", min=-100.0, max=100.0),
    # --- parameters: the air (wind inputs, drag on vehicle and pole); off: the paper's plant
    Variable("air", 3, "parameter", "Boolean", False, "",
             "the outside world on: the wind inputs, rotor momentum drag and body drag on "
             "the vehicle and distributed drag on the pole, all against the air, and the "
             "push inputs; off: still air, no drag but drag, no pushes (the paper's plant)",
             "assumed (paper VI: indoors)"),
    Variable("air_density", 75, "parameter", "Real", _RHO_SEA_LEVEL, "kg/m3",
             "density of the air (air)", "ISA sea level (ISO 2533)", min=0.0, max=2.0),
    Variable("body_drag_area", 76, "parameter", "Real", _AP_BODY_DRAG_AREA, "m2",
             "drag coefficient times area of the vehicle's body: force 0.5 rho CdA |u| u "
             "against the air velocity u relative to the vehicle (air)",
             "ArduPilot SIM_Frame.cpp areaCd from its reference flight (SIM_Frame.h refSpd "
             "15.08 m/s at refAngle 45 deg, refAlt 593 m, less the momentum drag)",
             min=0.0, max=10.0),
    Variable("momentum_drag_coef", 77, "parameter", "Real", _AP_MDRAG, "",
             "rotor momentum (induced) drag: force momentum_drag_coef sqrt(T rho disc_area) "
             "u_p, linear in the air velocity u_p in the rotor plane, with the total thrust "
             "T (air)", "ArduPilot SIM_Frame.h mdrag_coef (SIM_Motor.cpp's momentum drag)",
             min=0.0, max=10.0),
    Variable("disc_area", 78, "parameter", "Real", _AP_DISC_AREA, "m2",
             "total rotor disc area (air)", "ArduPilot SIM_Frame.h disc_area (4 x 0.35 m)",
             min=1e-4, max=100.0),
    Variable("pendulum_mass", 79, "parameter", "Real", 0.04, "kg",
             "pendulum mass (air and pushes; the dynamics without them do not depend on "
             "it); a point mass at L from the base, as the paper's model",
             "assumed (a 1.15 m carbon tube of 10 mm and its marker; paper VI: under 5 % of "
             "the vehicle's mass)", min=1e-4, max=10.0),
    Variable("pendulum_diameter", 80, "parameter", "Real", 0.01, "m",
             "outer diameter of the pendulum tube, a uniform cylinder over pendulum_length "
             "(air)", "assumed (1 cm)", min=1e-4, max=0.5),
    Variable("pendulum_drag_coef", 81, "parameter", "Real", 1.1, "",
             "drag coefficient of the tube in cross-flow, on the air velocity normal to it "
             "(air)", "Hoerner, Fluid-Dynamic Drag (1965): circular cylinder, 1.0-1.2 at "
             "Reynolds numbers 1e3-2e5 (a 1 cm tube at 0.3-30 m/s)", min=0.0, max=5.0),
    # --- inputs: what the vehicle's on-board loops are told
    Variable("omega_x_cmd", 33, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body x (forward)", "paper, II-A"),
    Variable("omega_y_cmd", 34, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body y (left)", "paper, II-A"),
    Variable("omega_z_cmd", 35, "input", "Real", 0.0, "rad/s",
             "commanded body rate about body z (up)", "paper, II-A"),
    Variable("a_cmd", 36, "input", "Real", _G, "m/s2",
             "commanded mass-normalised collective thrust along body +z", "paper, II-A"),
    Variable("motor_1", 37, "input", "Real", 0.0, "",
             "command of motor 1 (front-right, CCW) in [0, 1], clipped; ArduPilot "
             "(pwm - 1000) / 1000 (motors)", "ArduPilot AP_Motors quad X"),
    Variable("motor_2", 38, "input", "Real", 0.0, "",
             "command of motor 2 (back-left, CCW) in [0, 1], clipped; ArduPilot "
             "(pwm - 1000) / 1000 (motors)", "ArduPilot AP_Motors quad X"),
    Variable("motor_3", 39, "input", "Real", 0.0, "",
             "command of motor 3 (front-left, CW) in [0, 1], clipped; ArduPilot "
             "(pwm - 1000) / 1000 (motors)", "ArduPilot AP_Motors quad X"),
    Variable("motor_4", 40, "input", "Real", 0.0, "",
             "command of motor 4 (back-right, CW) in [0, 1], clipped; ArduPilot "
             "(pwm - 1000) / 1000 (motors)", "ArduPilot AP_Motors quad X"),
    Variable("pendulum_held", 1, "input", "Boolean", False, "",
             "a hand holds r and s fixed relative to the base", "paper, VI-B"),
    # --- inputs: the air and pushes
    Variable("wind_x", 82, "input", "Real", 0.0, "m/s",
             "wind velocity in O, x (air; ignored without it)", "assumed (still air)"),
    Variable("wind_y", 83, "input", "Real", 0.0, "m/s", "wind velocity in O, y (air)",
             "assumed (still air)"),
    Variable("wind_z", 84, "input", "Real", 0.0, "m/s", "wind velocity in O, z (air)",
             "assumed (still air)"),
    Variable("pole_push_x", 85, "input", "Real", 0.0, "N",
             "force on the pendulum at pole_push_height, in O, x (air; ignored without it)",
             "assumed (none)"),
    Variable("pole_push_y", 86, "input", "Real", 0.0, "N", "force on the pendulum, in O, y",
             "assumed (none)"),
    Variable("pole_push_z", 87, "input", "Real", 0.0, "N", "force on the pendulum, in O, z",
             "assumed (none)"),
    Variable("pole_push_height", 88, "input", "Real", 0.0, "m",
             "where pole_push_* acts: distance along the tube from the base, clipped to "
             "[0, pendulum_length]", "assumed"),
    Variable("vehicle_push_x", 89, "input", "Real", 0.0, "N",
             "force on the vehicle at its centre of mass, in O, x (divided by mass; air)",
             "assumed (none)"),
    Variable("vehicle_push_y", 90, "input", "Real", 0.0, "N", "force on the vehicle, in O, y",
             "assumed (none)"),
    Variable("vehicle_push_z", 91, "input", "Real", 0.0, "N", "force on the vehicle, in O, z",
             "assumed (none)"),
    # --- outputs: vehicle
    Variable("x", 41, "output", "Real", 0.0, "m", "vehicle position in O", "assumed", True),
    Variable("y", 42, "output", "Real", 0.0, "m", "vehicle position in O", "assumed", True),
    Variable("z", 43, "output", "Real", 1.0, "m", "vehicle position in O", "assumed", True),
    Variable("vx", 44, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("vy", 45, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("vz", 46, "output", "Real", 0.0, "m/s", "vehicle velocity in O", "assumed", True),
    Variable("qw", 47, "output", "Real", 1.0, "", "attitude quaternion body to O, scalar",
             "assumed", True),
    Variable("qx", 48, "output", "Real", 0.0, "", "attitude quaternion body to O, x",
             "assumed", True),
    Variable("qy", 49, "output", "Real", 0.0, "", "attitude quaternion body to O, y",
             "assumed", True),
    Variable("qz", 50, "output", "Real", 0.0, "", "attitude quaternion body to O, z",
             "assumed", True),
    Variable("omega_x", 51, "output", "Real", 0.0, "rad/s", "actual body rate about body x",
             "assumed", True),
    Variable("omega_y", 52, "output", "Real", 0.0, "rad/s", "actual body rate about body y",
             "assumed", True),
    Variable("omega_z", 53, "output", "Real", 0.0, "rad/s", "actual body rate about body z",
             "assumed", True),
    Variable("a", 54, "output", "Real", _G, "m/s2", "actual mass-normalised collective thrust",
             "assumed (hover)", True),
    # --- outputs: pendulum, centre of mass relative to its base, in O
    Variable("r", 55, "output", "Real", 0.0, "m", "pendulum centre of mass minus base, x in O",
             "paper, II-B", True),
    Variable("s", 56, "output", "Real", 0.0, "m", "pendulum centre of mass minus base, y in O",
             "paper, II-B", True),
    Variable("r_dot", 57, "output", "Real", 0.0, "m/s", "rate of r", "paper, II-B", True),
    Variable("s_dot", 58, "output", "Real", 0.0, "m/s", "rate of s", "paper, II-B", True),
    Variable("rotor_speed_1", 59, "output", "Real", 0.0, "rad/s",
             "speed of rotor 1 (motors; 0 with rates)", "assumed (at rest)", True),
    Variable("rotor_speed_2", 60, "output", "Real", 0.0, "rad/s",
             "speed of rotor 2 (motors; 0 with rates)", "assumed (at rest)", True),
    Variable("rotor_speed_3", 61, "output", "Real", 0.0, "rad/s",
             "speed of rotor 3 (motors; 0 with rates)", "assumed (at rest)", True),
    Variable("rotor_speed_4", 62, "output", "Real", 0.0, "rad/s",
             "speed of rotor 4 (motors; 0 with rates)", "assumed (at rest)", True),
    # --- outputs: calculated
    Variable("alpha", 63, "output", "Real", 0.0, "rad", "yaw, ZYX Euler angle (1)", "paper, II-A"),
    Variable("beta", 64, "output", "Real", 0.0, "rad", "pitch, ZYX Euler angle (1)",
             "paper, II-A"),
    Variable("gamma", 65, "output", "Real", 0.0, "rad", "roll, ZYX Euler angle (1)",
             "paper, II-A"),
    Variable("tip_x", 66, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("tip_y", 67, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("tip_z", 68, "output", "Real", 0.0, "m", "pendulum top marker position in O",
             "paper, VI-A"),
    Variable("accel_x", 69, "output", "Real", 0.0, "m/s2",
             "accelerometer: specific force (acceleration minus gravity) at the centre of "
             "mass, body x (FLU)", "assumed (ideal sensor)"),
    Variable("accel_y", 70, "output", "Real", 0.0, "m/s2", "accelerometer, body y (FLU)",
             "assumed (ideal sensor)"),
    Variable("accel_z", 71, "output", "Real", 0.0, "m/s2",
             "accelerometer, body z (FLU): +g at rest on the ground; after a Co-Simulation "
             "step on the ground (motors), that step's mean", "assumed (ideal sensor)"),
    Variable("gyro_x", 72, "output", "Real", 0.0, "rad/s",
             "gyro: body rate about body x plus gyro_bias_x", "assumed (ideal sensor plus bias)"),
    Variable("gyro_y", 73, "output", "Real", 0.0, "rad/s", "gyro about body y plus gyro_bias_y",
             "assumed (ideal sensor plus bias)"),
    Variable("gyro_z", 74, "output", "Real", 0.0, "rad/s", "gyro about body z plus gyro_bias_z",
             "assumed (ideal sensor plus bias)"),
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


#: The values of the String parameter ``actuation``.
ACTUATIONS: tuple[str, ...] = BY_NAME["actuation"].choices or ()

#: The quad X of ``actuation = "motors"``, as ArduPilot (AP_Motors, SIM_Frame.cpp
#: ``quad_x_motors``) and PX4 (quadrotor x, CA_ROTOR0..3) number it: (motor, sign of its
#: body x, sign of its body y, spin seen from above). Body FLU: +x forward, +y left. The
#: rotor sits at (x_sign rotor_x, y_sign rotor_y). A CCW rotor's drag twists the body CW
#: (negative about body +z). The C model has the same table.
MOTOR_LAYOUT: tuple[tuple[int, int, int, str], ...] = (
    (1, +1, -1, "CCW"),  # front-right
    (2, -1, +1, "CCW"),  # back-left
    (3, +1, +1, "CW"),  # front-left
    (4, -1, -1, "CW"),  # back-right
)

# PX4's Gazebo-classic iris (PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja), whose
# flight PX4's default multicopter gains are tuned on: mass 1.5 kg, inertia 0.029125,
# 0.029125, 0.055225 kg m2, rotors at x +-0.13 m and y +-0.22 m (front) / +-0.20 m (back),
# motorConstant 5.84e-06 N/(rad/s)^2, momentConstant 0.06 m, timeConstantUp 0.0125 s,
# timeConstantDown 0.025 s, maxRotVelocity 1100 rad/s. Its rotor speed is 1000 u + 100
# rad/s of the actuator output u; here it is 1100 u (spin_min 0, spin_max 1, expo 1: thrust
# quadratic in the command), which moves the hover command from 0.69 to 0.72.
_IRIS_SPEED_MAX = 1100.0
_IRIS_THRUST_MAX = 5.84e-06 * _IRIS_SPEED_MAX**2  # N
# Its rotor drag (the gazebo motor model): -|w| rotorDragCoefficient v_p per rotor, with
# rotorDragCoefficient 8.06428e-05 N s/m; no body drag. |w| = w_max sqrt(T_i / T_max),
# so four equal rotors give 2 k w_max sqrt(T / T_max) v_p: the momentum drag
# c sqrt(T rho A) v_p with c = 2 k w_max / sqrt(rho A T_max), for 10-inch rotors.
_IRIS_DISC_AREA = 4.0 * math.pi * 0.127**2  # m2
_IRIS_MDRAG = (
    2.0
    * 8.06428e-05
    * _IRIS_SPEED_MAX
    / math.sqrt(_RHO_SEA_LEVEL * _IRIS_DISC_AREA * _IRIS_THRUST_MAX)
)

#: Named parameter sets for ``actuation = "motors"``: the changes from the spec's defaults
#: (which are ArduPilot's SITL quad, hence ``arducopter`` is empty). Use :func:`airframe`.
AIRFRAMES: dict[str, dict[str, float]] = {
    "arducopter": {},
    "px4_iris": {
        "mass": 1.5,
        "inertia_xx": 0.029125,
        "inertia_yy": 0.029125,
        "inertia_zz": 0.055225,
        "rotor_x": 0.13,
        "rotor_y": 0.21,  # the mean of 0.22 (front) and 0.20 (back)
        "motor_thrust_max": _IRIS_THRUST_MAX,
        "motor_speed_max": _IRIS_SPEED_MAX,
        "moment_constant": 0.06,
        "spin_min": 0.0,
        "spin_max": 1.0,
        "thrust_expo": 1.0,
        "tau_thrust_up": 0.0125,
        "tau_thrust_down": 0.025,
        "angular_drag": 0.0,
        "disc_area": _IRIS_DISC_AREA,
        "momentum_drag_coef": _IRIS_MDRAG,
        "body_drag_area": 0.0,
    },
}


def airframe(name: str) -> dict[str, float | str]:
    """Return the FMU start values that select ``actuation = "motors"`` with airframe ``name``.

    The result can go straight to ``fmpy.simulate_fmu(start_values=...)`` or be merged
    with other start values (``z`` = ``ground_z`` to start on the ground, for example).

    Raises
    ------
    KeyError
        If there is no such airframe; the message lists the known ones.
    """
    try:
        changes = AIRFRAMES[name]
    except KeyError:
        raise KeyError(f"no airframe {name!r}; known: {', '.join(AIRFRAMES)}") from None
    return {"actuation": "motors", **changes}


def _value(values: Mapping[str, float | str], name: str) -> float:
    return float(values[name]) if name in values else float(BY_NAME[name].start)


def _hover_share(values: Mapping[str, float | str]) -> float:
    """The thrust fraction of one rotor at hover, m g / (4 T_max)."""
    return _value(values, "mass") * _value(values, "g") / (4.0 * _value(values, "motor_thrust_max"))


def motors_hover_speed(values: Mapping[str, float | str] | None = None) -> float:
    """Return the rotor speed [rad/s] at which the four rotors carry the weight.

    ``w = motor_speed_max sqrt(mass g / (4 motor_thrust_max))``, from ``values`` (start
    values by name) over the spec's defaults.
    """
    values = values or {}
    return _value(values, "motor_speed_max") * math.sqrt(_hover_share(values))


def motors_hover_command(values: Mapping[str, float | str] | None = None) -> float:
    """Return the motor command in [0, 1] that hovers (all four motors equal).

    Closed form of the thrust curve: the thrust fraction ``f = m g / (4 T_max)`` needs the
    scaled command ``c`` with ``(1 - e) c + e c^2 = f``, and the command is
    ``spin_min + c (spin_max - spin_min)``. Above 1 the vehicle cannot hover.
    """
    values = values or {}
    f = _hover_share(values)
    e = _value(values, "thrust_expo")
    c = f if e == 0.0 else (-(1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
    lo, hi = _value(values, "spin_min"), _value(values, "spin_max")
    return lo + c * (hi - lo)


def steady_lean(wind_mps: float, values: Mapping[str, float | str] | None = None) -> float:
    """Return the angle [rad] from the vertical at which the tube, at rest on a base at
    rest, balances a steady horizontal wind ``wind_mps`` [m/s] (``air``), leaning upwind.

    The drag of the normal air speed ``U cos(th)`` along the uniform tube has the moment
    ``0.5 rho Cd D U^2 cos^2(th) l^2 / 2`` about the base, gravity's is ``m g L sin(th)``;
    equal for ``s^2 + s / k - 1 = 0`` with ``s = sin(th)`` and
    ``k = 0.5 rho Cd D U^2 l^2 / (2 m g L)``. From ``values`` over the spec's defaults.
    """
    values = values or {}
    k_tube = 0.5 * _value(values, "air_density") * _value(values, "pendulum_drag_coef")
    k_tube *= _value(values, "pendulum_diameter")
    length, com = _value(values, "pendulum_length"), _value(values, "L")
    weight = _value(values, "pendulum_mass") * _value(values, "g")
    k = k_tube * wind_mps**2 * length**2 / (2.0 * weight * com)
    if k == 0.0:
        return 0.0
    return math.asin((-1.0 / k + math.sqrt(1.0 / k**2 + 4.0)) / 2.0)
