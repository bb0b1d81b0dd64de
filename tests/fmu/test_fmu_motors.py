"""The FMU's actuation modes: ``rates`` unchanged bit for bit, ``motors`` against closed forms.

Motors mode: hover at the closed-form command, the motor lags (spin-up faster than
spin-down), the torque of each motor (roll, pitch, yaw signs from the documented quad X),
the rigid body against numpy, energy and momentum, the accelerometer and gyro, the ground,
thrust saturation, the airframe presets, bad values, and the standard importers.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
)
from fmucallbacks import CALLBACKS, LOG
from rates_golden import PARAMETERS, STARTS, read_golden, trajectory

from flypend.fmu import spec

G = spec.default("g")
VR = {v.name: v.vr for v in spec.VARIABLES}
MOTORS = [f"motor_{i}" for i in range(1, 5)]
ROTORS = [f"rotor_speed_{i}" for i in range(1, 5)]


class Sim:
    """A Co-Simulation instance set up by name (Real, Boolean or String start values)."""

    def __init__(self, unzipped, values: dict, name: str = "motors", model_exchange=False):
        md = read_model_description(str(unzipped))
        cls, ident = (
            (FMU2Model, md.modelExchange.modelIdentifier)
            if model_exchange
            else (FMU2Slave, md.coSimulation.modelIdentifier)
        )
        self.f = cls(
            guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=ident, instanceName=name
        )
        self.f.instantiate(callbacks=CALLBACKS)
        LOG.clear()
        self.t = 0.0
        self.set(values)
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()

    def set(self, values: dict) -> None:
        for k, v in values.items():
            if isinstance(v, str):
                self.f.setString([VR[k]], [v])
            elif isinstance(v, bool):
                self.f.setBoolean([VR[k]], [v])
            else:
                self.f.setReal([VR[k]], [float(v)])

    def get(self, *names: str) -> np.ndarray:
        return np.array(self.f.getReal([VR[n] for n in names]))

    def run(self, duration: float, h: float = 0.005) -> None:
        n = round(duration / h)
        t0 = self.t
        for k in range(n):
            self.f.doStep(t0 + k * h, h)
        self.t = t0 + n * h

    def close(self) -> None:
        self.f.terminate()
        self.f.freeInstance()


def _derivatives(m: FMU2Model) -> np.ndarray:
    n = len(spec.STATES)
    buf = (ctypes.c_double * n)()
    assert m.fmi2GetDerivatives(m.component, buf, n) == 0
    return np.array(buf)


def _hover(values=None) -> dict:
    """Start values: motors mode, hovering at the closed form, pendulum held."""
    base = {**spec.airframe("arducopter"), **(values or {})}
    u, w = spec.motors_hover_command(base), spec.motors_hover_speed(base)
    return {
        **base,
        "z": 5.0,
        "ground_z": -100.0,
        "pendulum_held": True,
        **dict.fromkeys(MOTORS, u),
        **dict.fromkeys(ROTORS, w),
    }


# ------------------------------------------------------------------ rates: unchanged


@pytest.fixture(scope="module")
def rounding_tolerance(fmu_path):
    """Per output, how far the golden floats may be from today's on another machine.

    The FMU calls libm (sin, cos, exp, sqrt, ...), whose last bits differ by C library
    version and CPU variant, so the same sources need not give the same bits elsewhere.
    Measured here: each of ``g``, ``L``, ``tau_rate`` and the start ``r`` one unit in the
    last place up (a rounding error in every step), the largest change per output, times
    1000. After the drop the pendulum freezes where the drop-time search stopped, within
    that search's tolerance, so r, s and the tip get a far looser bound than the vehicle.
    """
    base = np.array(trajectory(fmu_path)[0])
    spread = np.zeros(base.shape[1])
    for name, value in (
        ("g", spec.default("g")),
        ("L", spec.default("L")),
        ("tau_rate", PARAMETERS["tau_rate"]),
        ("r", STARTS["r"]),
    ):
        got = np.array(trajectory(fmu_path, {name: math.nextafter(value, math.inf)})[0])
        spread = np.maximum(spread, np.abs(got - base).max(axis=0))
    scale = np.maximum(1.0, np.abs(base).max(axis=0))
    return np.maximum(1000.0 * spread, 1e-14 * scale)


@pytest.mark.parametrize("extra", [None, {"actuation": "rates"}], ids=["default", "explicit"])
def test_rates_mode_is_the_model_before_the_motors_mode(fmu_path, extra, rounding_tolerance):
    rows, names = trajectory(fmu_path, extra)
    ref, ref_names = read_golden()
    assert names == ref_names
    assert len(rows) == len(ref) == 41
    err = np.abs(np.array(rows) - np.array(ref))
    bad = err > rounding_tolerance
    assert not bad.any(), [(names[j], err[:, j].max()) for j in np.flatnonzero(bad.any(axis=0))]
    assert abs(ref[-1][0]) > 0.1 and abs(ref[-1][14]) > 0.05  # the reference moves


def test_the_golden_check_sees_a_changed_model(fmu_path, rounding_tolerance):
    """A change of the rate loop's time constant by 1e-7 moves the vehicle's outputs a
    hundred times past the tolerance (the rounding tolerance hides no model change)."""
    rows = trajectory(fmu_path, {"tau_rate": PARAMETERS["tau_rate"] * (1 + 1e-7)})[0]
    moved = np.abs(np.array(rows) - np.array(read_golden()[0])) / rounding_tolerance
    assert moved.max() > 100.0


def test_actuation_is_a_string_parameter_with_rates_the_default(fmu_path, unzipped):
    md = read_model_description(str(fmu_path))
    v = {m.name: m for m in md.modelVariables}["actuation"]
    assert (v.type, v.causality, v.variability, v.start) == (
        "String",
        "parameter",
        "fixed",
        "rates",
    )
    assert spec.ACTUATIONS == ("rates", "motors") and spec.default("actuation") == "rates"
    s = Sim(unzipped, {})
    assert s.f.getString([VR["actuation"]]) == [b"rates"]
    s.close()
    s = Sim(unzipped, {"actuation": "motors"})
    assert s.f.getString([VR["actuation"]]) == [b"motors"]
    s.close()


# ------------------------------------------------------------------ hover and motor lags


@pytest.mark.parametrize("name", list(spec.AIRFRAMES))
def test_the_closed_form_hover_command_holds_the_vehicle_still(unzipped, name):
    values = spec.airframe(name)
    s = Sim(unzipped, _hover(values))
    s.run(2.0)
    z, vz, wx, wy, wz, qw = s.get("z", "vz", "omega_x", "omega_y", "omega_z", "qw")
    assert (z, vz) == pytest.approx((5.0, 0.0), abs=1e-9)
    assert max(abs(wx), abs(wy), abs(wz)) < 1e-12 and qw == pytest.approx(1.0, abs=1e-12)
    assert s.get("accel_z")[0] == pytest.approx(G, abs=1e-9)
    s.close()
    u = spec.motors_hover_command(values)
    for du, sign in ((+0.01, 1), (-0.01, -1)):  # a little more climbs, less sinks
        s = Sim(unzipped, {**_hover(values), **dict.fromkeys(MOTORS, u + du)})
        s.run(0.5)
        assert sign * s.get("vz")[0] > 0.01
        s.close()


def test_hover_command_of_the_arducopter_airframe_is_its_hover_throttle():
    # thrust / full thrust = hoverThrOut 0.39 at hover, through MOT_THST_EXPO 0.65 and the
    # spin range 0.15-0.95: c = 0.5508 of the range, command 0.5907 (pwm 1591)
    e, f = 0.65, 0.39
    c = (-(1 - e) + math.sqrt((1 - e) ** 2 + 4 * e * f)) / (2 * e)
    assert spec.motors_hover_command() == pytest.approx(0.15 + 0.8 * c, rel=1e-12)
    assert spec.motors_hover_command() == pytest.approx(0.5907, abs=1e-4)
    full = spec.default("motor_thrust_max") * 4 / spec.default("mass")
    assert G / full == pytest.approx(0.39, rel=1e-12)


def test_motor_lag_spins_up_with_tau_up_and_down_with_tau_down(unzipped):
    up, down = spec.default("tau_thrust_up"), spec.default("tau_thrust_down")
    assert up < down
    values = {**spec.airframe("arducopter"), "z": 100.0, "ground_z": -1e2, "pendulum_held": True}
    s = Sim(unzipped, {**values, "motor_1": 0.8, "max_solver_step": 1e-4})
    target = spec.default("motor_speed_max") * math.sqrt(
        (1 - 0.65) * (0.65 / 0.8) + 0.65 * (0.65 / 0.8) ** 2
    )
    s.run(up, h=up / 50)
    assert s.get("rotor_speed_1")[0] == pytest.approx(target * (1 - math.exp(-1)), rel=1e-8)
    s.run(20 * down, h=up / 10)
    assert s.get("rotor_speed_1")[0] == pytest.approx(target, rel=1e-8)
    s.set({"motor_1": 0.0})
    s.run(down, h=down / 50)
    assert s.get("rotor_speed_1")[0] == pytest.approx(target * math.exp(-1), rel=1e-8)
    assert s.get("rotor_speed_2", "rotor_speed_3", "rotor_speed_4").tolist() == [0, 0, 0]
    s.close()


def test_thrust_saturates_at_full_command_and_commands_are_clipped(unzipped):
    base = {**spec.airframe("arducopter"), "z": 5.0, "ground_z": -100.0, "pendulum_held": True}
    got = []
    for u in (spec.default("spin_max"), 1.0, 7.5):  # at and beyond spin_max: full thrust
        s = Sim(unzipped, {**base, **dict.fromkeys(MOTORS, u)})
        s.run(0.5)
        got.append(s.get("accel_z", *ROTORS))
        s.close()
    full = 4 * spec.default("motor_thrust_max") / spec.default("mass")
    assert got[0][0] == pytest.approx(full, rel=1e-9)
    assert got[0].tolist() == got[1].tolist() == got[2].tolist()
    assert got[0][1] == pytest.approx(spec.default("motor_speed_max"), rel=1e-9)
    s = Sim(unzipped, {**base, **dict.fromkeys(MOTORS, -3.0)})  # below 0: off
    s.run(0.1)
    assert s.get(*ROTORS).tolist() == [0, 0, 0, 0] and s.get("accel_z")[0] == 0.0
    s.close()


# ------------------------------------------------------------------ torques and rigid body


@pytest.mark.parametrize(("motor", "sx", "sy", "spin"), spec.MOTOR_LAYOUT)
def test_each_motor_rolls_pitches_and_yaws_the_documented_way(unzipped, motor, sx, sy, spin):
    values = _hover()
    values[f"rotor_speed_{motor}"] *= 1.05  # this rotor alone a little faster
    s = Sim(unzipped, {**values, f"motor_{motor}": 1.0})
    m = Sim(unzipped, values, "me", model_exchange=True)
    m.f.enterContinuousTimeMode()
    der = _derivatives(m.f)
    names = [v.name for v in spec.STATES]
    wd = der[[names.index(f"omega_{a}") for a in "xyz"]]
    # closed form: extra thrust dT of this rotor at (sx rotor_x, sy rotor_y)
    k = spec.default("motor_thrust_max") / spec.default("motor_speed_max") ** 2
    w = spec.motors_hover_speed()
    dT = k * (1.05 * w) ** 2 - k * w**2
    ccw = 1.0 if spin == "CCW" else -1.0
    tau = np.array(
        [
            sy * spec.default("rotor_y") * dT,
            -sx * spec.default("rotor_x") * dT,
            -ccw * spec.default("moment_constant") * dT,
        ]
    )
    inertia = np.array([spec.default(f"inertia_{a}{a}") for a in "xyz"])
    np.testing.assert_allclose(wd, tau / inertia, rtol=1e-12)
    # a body FLU reading: front-right up rolls right side up (negative x), pitches the
    # nose up (negative y); a CCW rotor's drag yaws the body CW (negative z)
    s.run(0.05)
    gx, gy, gz = s.get("gyro_x", "gyro_y", "gyro_z")
    assert np.sign(gx) == sy and np.sign(gy) == -sx and np.sign(gz) == -ccw
    m.f.terminate()
    m.f.freeInstance()
    s.close()


def test_rigid_body_derivatives_agree_with_numpy_at_random_states(unzipped):
    rng = np.random.default_rng(7)
    names = [v.name for v in spec.STATES]
    for _ in range(5):
        a = rng.uniform(0.01, 0.1, 3)
        p = rng.uniform(-0.002, 0.002, 3)
        inertia = np.array([[a[0], p[0], p[1]], [p[0], a[1], p[2]], [p[1], p[2], a[2]]])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w = rng.uniform(-3, 3, 3)
        speeds = rng.uniform(200, 1000, 4)
        values = {
            **_hover(),
            **dict(zip(("inertia_xx", "inertia_yy", "inertia_zz"), a, strict=True)),
            **dict(zip(("inertia_xy", "inertia_xz", "inertia_yz"), p, strict=True)),
            **dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)),
            **dict(zip(("omega_x", "omega_y", "omega_z"), w, strict=True)),
            **dict(zip(ROTORS, speeds, strict=True)),
            "angular_drag": 0.3,
        }
        m = Sim(unzipped, values, "me_rb", model_exchange=True)
        m.f.enterContinuousTimeMode()
        der = _derivatives(m.f)
        k = spec.default("motor_thrust_max") / spec.default("motor_speed_max") ** 2
        thrust = k * speeds**2
        rx, ry, km = (spec.default(n) for n in ("rotor_x", "rotor_y", "moment_constant"))
        tau = np.zeros(3)
        for (_, sx, sy, spin), t in zip(spec.MOTOR_LAYOUT, thrust, strict=True):
            tau += [sy * ry * t, -sx * rx * t, (-km if spin == "CCW" else km) * t]
        expect = np.linalg.solve(inertia, tau - np.cross(w, inertia @ w)) - 0.3 * w
        got = der[[names.index(f"omega_{c}") for c in "xyz"]]
        np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-10)
        # translation: R e_z sum(T) / m - g e_z
        qw, qx, qy, qz = q
        ez = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx**2 + qy**2)])
        acc = ez * thrust.sum() / spec.default("mass") - [0, 0, G]
        np.testing.assert_allclose(
            der[[names.index(f"v{c}") for c in "xyz"]], acc, rtol=1e-12, atol=1e-12
        )
        m.f.terminate()
        m.f.freeInstance()


def test_free_flight_conserves_momentum_and_rotational_energy(unzipped):
    inertia = np.diag([0.02, 0.035, 0.05])
    w0 = np.array([2.0, -1.0, 3.0])
    values = {
        **spec.airframe("arducopter"),
        "inertia_xx": 0.02,
        "inertia_yy": 0.035,
        "inertia_zz": 0.05,
        "angular_drag": 0.0,
        "z": 50.0,
        "ground_z": -100.0,
        "vx": 1.0,
        "pendulum_held": True,
        **dict(zip(("omega_x", "omega_y", "omega_z"), w0, strict=True)),
    }
    s = Sim(unzipped, values)
    s.run(2.0)
    x, vx, vz, z = s.get("x", "vx", "vz", "z")
    assert vx == 1.0 and x == pytest.approx(2.0, abs=1e-12)  # no force across
    assert vz == pytest.approx(-G * 2.0, abs=1e-12) and z == pytest.approx(50 - G * 2.0, abs=1e-9)
    w = s.get("omega_x", "omega_y", "omega_z")
    q = s.get("qw", "qx", "qy", "qz")
    qw, qx, qy, qz = q
    R = np.array(
        [
            [1 - 2 * (qy**2 + qz**2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)],
        ]
    )
    assert 0.5 * w @ inertia @ w == pytest.approx(0.5 * w0 @ inertia @ w0, rel=1e-9)
    np.testing.assert_allclose(R @ inertia @ w, inertia @ w0, rtol=0, atol=1e-9)  # L in O
    assert np.max(np.abs(w - w0)) > 0.1  # it really tumbles (not a principal axis)
    # free fall: the accelerometer reads nothing, the gyro the body rates
    assert np.max(np.abs(s.get("accel_x", "accel_y", "accel_z"))) < 1e-12
    np.testing.assert_array_equal(s.get("gyro_x", "gyro_y", "gyro_z"), w)
    s.close()


def test_gyro_reads_the_body_rates_plus_the_bias_in_both_modes(unzipped):
    bias = {"gyro_bias_x": 0.01, "gyro_bias_y": -0.02, "gyro_bias_z": 0.03}
    for values in (
        {**_hover(), "omega_x": 0.4, "omega_y": -0.1, "omega_z": 0.2, **bias},
        {"omega_x_cmd": 0.3, "omega_y_cmd": 0.2, "omega_z_cmd": -0.1, **bias},
    ):
        s = Sim(unzipped, values)
        s.run(0.1)
        w = s.get("omega_x", "omega_y", "omega_z")
        g = s.get("gyro_x", "gyro_y", "gyro_z")
        np.testing.assert_allclose(g, w + list(bias.values()), rtol=0, atol=1e-15)
        assert np.max(np.abs(w)) > 0.05
        s.close()


def test_accelerometer_is_the_specific_force_in_the_body(unzipped):
    # rates mode, tilted and thrusting: R^T (v' + g e_z) = (0, 0, a) without drag
    s = Sim(
        unzipped, {"omega_x_cmd": 0.5, "omega_y_cmd": -0.3, "a_cmd": 12.0, "pendulum_held": True}
    )
    s.run(0.6)
    f = s.get("accel_x", "accel_y", "accel_z")
    a = s.get("a")[0]
    np.testing.assert_allclose(f, [0.0, 0.0, a], rtol=0, atol=1e-12)
    assert s.get("gamma")[0] > 0.1  # tilted
    # finite differences of the velocity agree with the world-frame specific force
    v0 = s.get("vx", "vy", "vz")
    s.run(1e-4, h=1e-5)
    v1 = s.get("vx", "vy", "vz")
    q = s.get("qw", "qx", "qy", "qz")
    qw, qx, qy, qz = q
    ez = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx**2 + qy**2)])
    np.testing.assert_allclose((v1 - v0) / 1e-4 + [0, 0, G], ez * a, rtol=0, atol=2e-3)
    s.close()


# ------------------------------------------------------------------ the ground


def test_on_the_ground_with_motors_off_it_stays_put_and_reads_plus_g(unzipped):
    s = Sim(unzipped, {"actuation": "motors", "z": 0.0, "pendulum_held": True})
    s.run(5.0)
    y = s.get("x", "y", "z", "vx", "vy", "vz", "omega_x", "omega_y", "omega_z")
    assert y.tolist() == [0.0] * 9
    assert s.get("accel_x", "accel_y", "accel_z").tolist() == [0.0, 0.0, G]
    out = np.array(s.f.getReal([v.vr for v in spec.OUTPUTS if v.type == "Real"]))
    assert np.all(np.isfinite(out))
    # below the weight (and unequal: torques) it still sits, rotors spinning
    s.set({"motor_1": 0.5, "motor_2": 0.4, "motor_3": 0.55, "motor_4": 0.45})
    s.run(1.0)
    assert s.get("z", "vz", "omega_x", "omega_y", "omega_z").tolist() == [0.0] * 5
    assert s.get("rotor_speed_1")[0] > 100
    # above the weight it lifts off
    s.set(dict.fromkeys(MOTORS, 0.8))
    s.run(1.0)
    assert s.get("z")[0] > 0.5
    s.close()


def test_a_falling_vehicle_stops_on_the_ground(unzipped):
    s = Sim(unzipped, {"actuation": "motors", "z": 1.0, "ground_z": 0.2, "pendulum_held": True})
    s.run(1.0)
    assert s.get("z", "vz").tolist() == [0.2, 0.0]
    assert s.get("accel_z")[0] == G
    s.close()
    res = simulate_fmu(  # Model Exchange: the ground stops it within FP_GROUND_TAU
        str(unzipped),
        fmi_type="ModelExchange",
        start_values={"actuation": "motors", "z": 1.0, "pendulum_held": True},
        stop_time=1.5,
        output=["z", "vz"],
    )
    assert np.all(np.isfinite(res["z"])) and res["z"][-1] == pytest.approx(0.0, abs=0.1)
    assert abs(res["vz"][-1]) < 1e-3


@pytest.mark.parametrize("h", [0.004, 1.0 / 800, 0.01])
def test_a_landing_is_damped_and_the_accelerometer_integrates_to_it(unzipped, h):
    """The ground stops a falling vehicle with a damper's time constant (10 ms, as in
    Model Exchange), not at once, as a landing gear does; an inertial navigator
    integrating the accelerometer (rotated into O, gravity removed) gets the velocity
    change from the drop to rest: a step on or into the ground reads the step's mean
    specific force, the impact included."""
    s = Sim(unzipped, {"actuation": "motors", "z": 1.0, "ground_z": 0.2, "pendulum_held": True})
    dv, v_hit, peak, stopped = 0.0, None, 0.0, None
    for k in range(round(1.0 / h)):
        vz0 = s.get("vz")[0]
        s.f.doStep(k * h, h)
        az, vz, z = s.get("accel_z", "vz", "z")  # level: body z is O's z
        dv += (az - G) * h
        if z == 0.2 and v_hit is None:
            v_hit = vz0
        if v_hit is not None:
            assert az == pytest.approx((vz - vz0) / h + G, rel=1e-12, abs=1e-12)
            peak = max(peak, az)
            if vz == 0.0 and stopped is None:
                stopped = (k + 1) * h
    assert v_hit == pytest.approx(-math.sqrt(2.0 * G * 0.8), rel=0.02)  # the drag takes a little
    # the first step on the ground reads the damper's mean over it, (1 - e^(-h/tau)) tau/h
    # of its force at the impact speed (0.63-0.94 here), less the part still in the air
    damper = -v_hit / 0.01
    assert 0.4 * damper < peak - G < damper
    assert stopped is not None and stopped < 0.6  # at rest below 1e-6 m/s: e^-10 ... e^-13
    # the free fall reads the drag at step ends, a rectangle rule: off by well under 1 %
    assert abs(dv) < 0.002 * abs(v_hit)
    assert s.get("z", "vz").tolist() == [0.2, 0.0]
    assert s.get("accel_z")[0] == G  # at rest the steps read +g again
    s.close()


# ------------------------------------------------------------------ bad values


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"mass": -1.0}, "mass = -1 kg is outside [0.01, 1000] kg"),
        ({"tau_thrust_up": 0.0}, "tau_thrust_up = 0 s is outside [0.001, 10] s"),
        ({"tau_thrust_down": -0.1}, "tau_thrust_down = -0.1 s is outside"),
        ({"inertia_xx": 0.0}, "inertia_xx = 0 kg.m2 is outside"),
        ({"inertia_xy": 0.05}, "the inertia tensor is not positive definite"),
        ({"spin_min": 0.5, "spin_max": 0.4}, "spin_max = 0.4 must be > spin_min"),
        ({"z": -1.0}, "z = -1 m is below ground_z = 0 m"),
        ({"rotor_speed_3": -5.0}, "rotor_speed_3 = -5 rad/s is outside [0, motor_speed_max"),
    ],
)
def test_bad_motors_values_are_refused_at_initialisation(unzipped, values, match):
    md = read_model_description(str(unzipped))
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="bad",
    )
    s.instantiate(callbacks=CALLBACKS)
    s.setString([VR["actuation"]], ["motors"])
    s.setReal([VR[k] for k in values], list(values.values()))
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    LOG.clear()
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert match in " | ".join(LOG)
    s.freeInstance()


def test_an_unknown_actuation_is_refused_at_set_string(unzipped):
    md = read_model_description(str(unzipped))
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="bad_string",
    )
    s.instantiate(callbacks=CALLBACKS)
    LOG.clear()
    with pytest.raises(FMICallException):
        s.setString([VR["actuation"]], ["thrust"])
    assert 'fmi2SetString: actuation = "thrust" is not one of: rates, motors' in LOG[-1]
    with pytest.raises(FMICallException):
        s.setString([5], ["motors"])
    assert "no String variable with value reference 5" in LOG[-1]
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    with pytest.raises(FMICallException):
        s.setString([VR["actuation"]], ["motors"])  # structural: fixed after initialisation
    assert "actuation cannot be set in state StepComplete" in LOG[-1]
    assert s.getString([VR["actuation"]]) == [b"rates"]
    s.terminate()
    s.freeInstance()
    with pytest.raises(KeyError, match="no airframe 'x500'; known: arducopter, px4_iris"):
        spec.airframe("x500")


# ------------------------------------------------------------------ importers


def _flight_inputs():
    t = [0.0, 0.3, 0.3, 0.6, 0.6, 1.0]
    u = spec.motors_hover_command()
    cmd = [
        (u + 0.02, u, u + 0.01, u),
        (u + 0.02, u, u + 0.01, u),
        (u, u + 0.02, u, u + 0.015),
        (u, u + 0.02, u, u + 0.015),
        (u + 0.05,) * 4,
        (u + 0.05,) * 4,
    ]
    rows = [(ti, *c) for ti, c in zip(t, cmd, strict=True)]
    return np.array(rows, dtype=[("time", float)] + [(n, float) for n in MOTORS])


def test_motors_mode_co_simulation_agrees_with_model_exchange(fmu_path):
    starts = {k: v for k, v in _hover().items() if k not in MOTORS}
    starts.update({"pendulum_held": False, "r": 0.01, "mount_offset": 0.05})
    starts["terminate_on_drop"] = False
    out = ["x", "y", "z", "vz", "qx", "qy", "qz", "omega_x", "omega_z", "r", "s"] + ROTORS
    common = dict(stop_time=1.0, output_interval=0.01, input=_flight_inputs(), output=out)
    cs = simulate_fmu(fmu_path, fmi_type="CoSimulation", start_values=starts, **common)
    me = simulate_fmu(
        fmu_path,
        fmi_type="ModelExchange",
        solver="CVode",
        relative_tolerance=1e-10,
        start_values=starts,
        **common,
    )
    t = cs["time"]
    keep = np.min(np.abs(t[:, None] - np.array([0.3, 0.6])), axis=1) > 1e-9
    _, first = np.unique(me["time"], return_index=True)
    me_u = me[first]
    for name in out:
        ref = np.interp(t[keep], me_u["time"], me_u[name])
        scale = 1e-3 if name.startswith("rotor") else 1.0
        np.testing.assert_allclose(cs[name][keep] * scale, ref * scale, atol=2e-6, err_msg=name)
    assert np.ptp(cs["omega_x"]) > 0.1 and np.ptp(cs["z"]) > 0.005


def test_libcosimpy_runs_motors_mode_and_agrees_with_fmpy(fmu_path, unzipped):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    values = _hover({"mount_offset": 0.05})
    values.update({"motor_1": 0.62, "pendulum_held": False, "r": 0.01, "terminate_on_drop": False})
    ex = CosimExecution.from_step_size(5_000_000)
    i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name="plant"))
    for k, v in values.items():
        if isinstance(v, str):
            assert ex.string_initial_value(i, VR[k], v)
        elif isinstance(v, bool):
            assert ex.boolean_initial_value(i, VR[k], v)
        else:
            assert ex.real_initial_value(i, VR[k], float(v))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(500_000_000)
    names = [v.name for v in spec.OUTPUTS if v.type == "Real"]
    y_lc = np.array(obs.last_real_values(i, [VR[n] for n in names]))
    s = Sim(unzipped, values, "fmpy_motors")
    s.run(0.5)
    y = s.get(*names)
    s.close()
    assert abs(y[names.index("omega_x")]) > 0.1  # motor 1 up: it rolls
    np.testing.assert_allclose(y_lc, y, rtol=1e-12, atol=1e-14)


def test_fmpy_simulate_on_the_command_line_selects_motors(fmu_path, tmp_path):
    out = tmp_path / "m.csv"
    res = subprocess.run(
        [
            shutil.which("fmpy") or "fmpy",
            "simulate",
            str(fmu_path),
            "--start-values",
            "actuation",
            "motors",
            "z",
            "0.5",
            "--stop-time",
            "1",
            "--output-file",
            str(out),
            "--output-variables",
            "z",
            "accel_z",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data["z"][-1] == 0.0 and data["accel_z"][-1] == G  # fell, and rests


def test_motors_states_round_trip_on_the_ground_in_both_interfaces(unzipped):
    s = Sim(unzipped, {"actuation": "motors", "z": 0.3, "pendulum_held": True})
    s.run(0.5)  # fallen and stopped
    st = s.f.getFMUstate()
    s.set(dict.fromkeys(MOTORS, 0.75))
    s.run(0.5)
    ref = s.get("z", "vz", *ROTORS)
    s.f.setFMUstate(st)  # the inputs too: set them again
    s.set(dict.fromkeys(MOTORS, 0.75))
    s.t = 0.5
    s.run(0.5)
    np.testing.assert_array_equal(s.get("z", "vz", *ROTORS), ref)
    assert ref[0] > 0.0  # it took off
    s.f.freeFMUstate(st)
    s.close()
    # ME sinks into the ground by a little before it stops: its states still round-trip
    m = Sim(unzipped, {"actuation": "motors", "z": 0.0}, "me_ground", model_exchange=True)
    m.f.enterContinuousTimeMode()
    x = (ctypes.c_double * len(spec.STATES))()
    m.f.fmi2GetContinuousStates(m.f.component, x, len(spec.STATES))
    x[[v.name for v in spec.STATES].index("z")] = -0.004
    assert m.f.fmi2SetContinuousStates(m.f.component, x, len(spec.STATES)) == 0
    st = m.f.getFMUstate()
    m.f.setFMUstate(st)
    assert m.get("z")[0] == -0.004
    m.f.freeFMUstate(st)
    m.f.terminate()
    m.f.freeInstance()
