"""Physics of the plant FMU against known answers, through FmuPlant (Co-Simulation, RK4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flypend.fmu import spec
from flypend.harness.core.plant import FmuPlant, PlantError

G = spec.default("g")
L = spec.default("L")
H = 0.005  # communication step [s], as the master uses


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


def run(plant, t_end, h=H):
    """Step to t_end on the grid n*h; return times and a copy of every output row."""
    n = int(round(t_end / h))
    rows = [plant.read().copy()]
    times = [plant.time]
    for k in range(1, n + 1):
        if not plant.step_to(k * h):
            break
        rows.append(plant.read().copy())
        times.append(plant.time)
    return np.array(times), np.array(rows)


def col(plant, rows, name):
    return rows[:, plant.index(name)]


def paper_15_16(r, s, rd, sd, g=G, length=L):
    zeta = math.sqrt(length**2 - r**2 - s**2)
    common = (g * zeta**3 - length**2 * (rd**2 + sd**2) + (s * rd - r * sd) ** 2) / (
        length**2 * zeta**2
    )
    return r * common, s * common


def test_hover_at_rest_stays_put(plant):
    plant.reset()
    t, y = run(plant, 3.0)
    start = np.array(
        [spec.default(n) if spec.BY_NAME[n].state else 0.0 for n in plant.output_names]
    )
    assert t[-1] == pytest.approx(3.0)
    for name in ("x", "y", "z", "vx", "vy", "vz", "r", "s", "r_dot", "s_dot", "omega_x"):
        np.testing.assert_array_equal(col(plant, y, name), start[plant.index(name)], err_msg=name)
    assert np.all(col(plant, y, "tip_z") == pytest.approx(1.0 + spec.default("pendulum_length")))
    assert not plant.dropped


def test_small_tilt_grows_at_sqrt_g_over_L(plant):
    r0 = 1e-5
    plant.reset(start_values={"r": r0})
    t, y = run(plant, 1.5)
    r = col(plant, y, "r")
    # linearised (15): r = r0 cosh(lambda t); fit lambda on acosh(r / r0) = lambda t
    m = t > 0.2
    lam = np.polyfit(t[m], np.arccosh(r[m] / r0), 1)[0]
    assert lam == pytest.approx(math.sqrt(G / L), rel=1e-4)
    np.testing.assert_allclose(col(plant, y, "s"), 0.0, atol=0.0)


@pytest.mark.parametrize("seed", range(5))
def test_base_at_rest_obeys_paper_15_16(plant, seed):
    rng = np.random.default_rng(seed)
    r, s = rng.uniform(-0.25, 0.25, 2)
    rd, sd = rng.uniform(-1.0, 1.0, 2)
    plant.reset(start_values={"r": r, "s": s, "r_dot": rd, "s_dot": sd})
    want = paper_15_16(r, s, rd, sd)
    got = (plant.get("der(r_dot)"), plant.get("der(s_dot)"))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    assert plant.get("der(r)") == rd and plant.get("der(s)") == sd


def pendulum_energy(plant, y, g):
    r, s = col(plant, y, "r"), col(plant, y, "s")
    rd, sd = col(plant, y, "r_dot"), col(plant, y, "s_dot")
    zeta = np.sqrt(L**2 - r**2 - s**2)
    zd = -(r * rd + s * sd) / zeta
    return 0.5 * (rd**2 + sd**2 + zd**2) + g * zeta


@pytest.mark.parametrize("g", [G, 0.0])
def test_free_pendulum_conserves_energy_to_rk4_accuracy(plant, g):
    # base at rest (hover at a = g exactly, or weightless with a = 0); no inputs
    params = {"g": g, "max_pendulum_angle": 1.45}
    if g == 0.0:
        params["a_min"] = 0.0
        starts = {"a": 0.0, "r": 0.05, "s_dot": 0.4, "r_dot": -0.1}
    else:
        starts = {"r": 0.05, "s_dot": 0.3}
    drift = []
    for h in (1e-3, 2e-4):
        plant.reset({**params, "max_solver_step": h}, starts)
        if g == 0.0:
            plant.set_command(0.0, 0.0, 0.0, 0.0)
        t, y = run(plant, 1.5)
        e = pendulum_energy(plant, y, g)
        assert np.ptp(col(plant, y, "r")) > 0.1  # it really moved
        drift.append(np.max(np.abs(e / e[0] - 1.0)))
    assert drift[0] < 2e-7
    assert drift[1] < 1e-9
    # fourth order: a 5x smaller substep shrinks the error about 625x
    assert drift[1] < drift[0] / 100 or drift[0] < 1e-12


def scipy_drop_time(r0, max_angle):
    def f(_, x):
        rdd, sdd = paper_15_16(*x)
        return [x[2], x[3], rdd, sdd]

    def ev(_, x):
        return (
            math.atan2(math.hypot(x[0], x[1]), math.sqrt(L**2 - x[0] ** 2 - x[1] ** 2)) - max_angle
        )

    ev.terminal = True
    sol = solve_ivp(f, (0, 5), [r0, 0, 0, 0], events=ev, rtol=1e-12, atol=1e-14, method="DOP853")
    return sol.t_events[0][0]


def test_drop_fires_at_the_set_angle_and_time_then_terminates(plant):
    max_angle = 0.3
    plant.reset({"max_pendulum_angle": max_angle}, {"r": 0.01})
    t, y = run(plant, 3.0)
    assert plant.terminated and plant.dropped
    t_drop = plant.time
    assert t_drop == pytest.approx(scipy_drop_time(0.01, max_angle), abs=1e-7)
    assert not (t_drop / H).is_integer()  # found inside a step, not on the grid
    r, s = plant.get("r"), plant.get("s")
    angle = math.atan2(math.hypot(r, s), math.sqrt(L**2 - r**2 - s**2))
    assert angle == pytest.approx(max_angle, abs=1e-9)
    assert plant.step_to(t_drop + 1.0) is False  # stays terminated
    assert plant.time == t_drop


def test_drop_angle_is_measured_from_the_body_axis(plant):
    # vehicle rolled by 0.4 rad, pendulum upright in O: 0.4 rad from body z > 0.3
    q = (math.cos(0.2), math.sin(0.2), 0.0, 0.0)
    plant.reset({"max_pendulum_angle": 0.3}, dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)))
    assert plant.step_to(H) is False
    assert plant.dropped and plant.time == 0.0
    plant.reset({"max_pendulum_angle": 0.5}, dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)))
    assert plant.step_to(H) is True and not plant.dropped


def test_without_terminate_the_vehicle_flies_on_and_the_pendulum_freezes(plant):
    plant.reset({"max_pendulum_angle": 0.3, "terminate_on_drop": False}, {"r": 0.01})
    plant.set_command(0.0, 0.0, 0.0, G + 1.0)
    t, y = run(plant, 3.0)
    assert t[-1] == pytest.approx(3.0) and plant.dropped and not plant.terminated
    after = t > 2.0
    r = col(plant, y, "r")
    assert np.ptp(r[after]) == 0.0 and np.all(col(plant, y, "r_dot")[after] == 0.0)
    assert col(plant, y, "vz")[-1] > 2.0  # still accelerating upwards


def test_held_pendulum_stays_put_until_released(plant):
    plant.reset(start_values={"r": 0.05, "r_dot": 0.3})
    plant.set_held(True)
    plant.set_command(0.0, 0.0, 0.0, G + 2.0)
    t, y = run(plant, 1.0)
    np.testing.assert_array_equal(col(plant, y, "r"), 0.05)
    np.testing.assert_array_equal(col(plant, y, "r_dot"), 0.0)
    assert col(plant, y, "vz")[-1] == pytest.approx(2.0 * (1.0 - 0.0), rel=0.05)
    plant.set_held(False)
    plant.set_command(0.0, 0.0, 0.0, G)
    plant.step_to(1.5)
    assert plant.get("r") > 0.06 and plant.get("r_dot") > 0.0


def test_held_beyond_the_limit_drops_on_release(plant):
    plant.reset({"max_pendulum_angle": 0.3}, {"r": 0.3})
    plant.set_held(True)
    assert plant.step_to(0.5) and not plant.dropped
    plant.set_held(False)
    assert plant.step_to(0.505) is False and plant.time == pytest.approx(0.5)


def test_rotation_moves_the_base_as_omega_cross_d(plant):
    d, w = 0.05, 2.0
    # weightless, no thrust: the centre of mass stays put while the body spins about x
    plant.reset({"g": 0.0, "a_min": 0.0, "mount_offset": d}, {"a": 0.0, "omega_x": w})
    plant.set_command(w, 0.0, 0.0, 0.0)
    plant.set_held(True)
    t, y = run(plant, 1.0)
    k = spec.default("pendulum_length") / L
    base_y = col(plant, y, "tip_y") - k * col(plant, y, "s")
    base_z = col(plant, y, "tip_z") - k * np.sqrt(
        L**2 - col(plant, y, "r") ** 2 - col(plant, y, "s") ** 2
    )
    np.testing.assert_allclose(base_y, -d * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(base_z - 1.0, d * np.cos(w * t), atol=1e-12)
    np.testing.assert_allclose(col(plant, y, "gamma"), np.angle(np.exp(1j * w * t)), atol=1e-9)


def test_angular_acceleration_of_an_offset_base_pushes_the_pendulum(plant):
    d, wc = 0.05, 1.0
    tau = spec.default("tau_rate")
    plant.reset({"mount_offset": d})
    plant.set_command(wc, 0.0, 0.0, G)
    # base acceleration omega_dot x d = (0, -wc/tau d, 0): at r = s = 0, s_dd = +wc/tau d
    assert plant.get("der(s_dot)") == pytest.approx(wc / tau * d, rel=1e-12)
    assert plant.get("der(r_dot)") == 0.0
    plant.reset({"mount_offset": 0.0})
    plant.set_command(wc, 0.0, 0.0, G)
    assert plant.get("der(s_dot)") == 0.0


def test_centripetal_base_acceleration_acts_as_reduced_gravity(plant):
    d, w, r0 = 0.05, 3.0, 0.1
    plant.reset({"mount_offset": d}, {"omega_z": 0.0, "omega_x": w, "r": r0})
    plant.set_command(w, 0.0, 0.0, G)
    zeta = math.sqrt(L**2 - r0**2)
    # base acceleration omega x (omega x d) = (0, 0, -w^2 d): r_dd = r zeta (g - w^2 d) / L^2
    assert plant.get("der(r_dot)") == pytest.approx(r0 * zeta * (G - w**2 * d) / L**2, rel=1e-12)


def test_drag_decays_velocity_exponentially(plant):
    c = 0.5
    plant.reset({"drag": c}, {"vx": 1.0, "vy": -2.0})
    t, y = run(plant, 2.0)
    np.testing.assert_allclose(col(plant, y, "vx"), np.exp(-c * t), rtol=1e-10)
    np.testing.assert_allclose(col(plant, y, "vy"), -2.0 * np.exp(-c * t), rtol=1e-10)
    np.testing.assert_allclose(col(plant, y, "x"), (1 - np.exp(-c * t)) / c, rtol=1e-10)


def test_thrust_follows_first_order_up_and_down_within_limits(plant):
    up, down = spec.default("tau_thrust_up"), spec.default("tau_thrust_down")
    a_max = spec.default("a_max")
    plant.reset(start_values={"r": 0.0})
    plant.set_held(True)
    plant.set_command(0.0, 0.0, 0.0, 12.0)
    t, y = run(plant, 0.1)
    np.testing.assert_allclose(col(plant, y, "a"), 12.0 - (12.0 - G) * np.exp(-t / up), rtol=5e-8)
    plant.reset()
    plant.set_command(0.0, 0.0, 0.0, 5.0)
    t, y = run(plant, 0.1)
    np.testing.assert_allclose(col(plant, y, "a"), 5.0 + (G - 5.0) * np.exp(-t / down), rtol=5e-8)
    plant.reset()
    plant.set_command(0.0, 0.0, 0.0, 100.0)  # clipped to a_max
    run(plant, 1.0)
    assert plant.get("a") == pytest.approx(a_max, rel=1e-9)


def test_rate_loop_first_order_saturated_and_biased(plant):
    tau, amax = spec.default("tau_rate"), spec.default("max_angular_accel")
    plant.reset({"gyro_bias_z": 0.1})
    plant.set_command(0.0, 0.0, 1.0, G)
    t, y = run(plant, 0.2)
    np.testing.assert_allclose(col(plant, y, "omega_z"), 0.9 * (1 - np.exp(-t / tau)), atol=1e-10)
    # yaw = integral of omega_z
    yaw = 0.9 * (t - tau * (1 - np.exp(-t / tau)))
    np.testing.assert_allclose(col(plant, y, "alpha"), yaw, rtol=1e-6, atol=1e-9)
    plant.reset()
    plant.set_command(20.0, 0.0, 0.0, G)  # 20 / 0.02 = 1000 rad/s^2 > 200: saturated
    plant.step_to(0.01)
    assert plant.get("omega_x") == pytest.approx(amax * 0.01, rel=1e-12)


def test_tilted_thrust_follows_eq_5(plant):
    roll = 0.3
    q = {"qw": math.cos(roll / 2), "qx": math.sin(roll / 2)}
    plant.reset(start_values={**q, "a": 12.0})
    plant.set_held(True)
    plant.set_command(0.0, 0.0, 0.0, 12.0)
    t, y = run(plant, 1.0)
    # R(roll about x) e_z = (0, -sin, cos)
    np.testing.assert_allclose(col(plant, y, "vy"), -12.0 * math.sin(roll) * t, rtol=1e-10)
    np.testing.assert_allclose(col(plant, y, "vz"), (12.0 * math.cos(roll) - G) * t, atol=1e-10)
    np.testing.assert_allclose(col(plant, y, "gamma"), roll, atol=1e-12)
    norm = np.linalg.norm(y[:, [plant.index(n) for n in ("qw", "qx", "qy", "qz")]], axis=1)
    np.testing.assert_allclose(norm, 1.0, atol=1e-14)


def test_euler_outputs_are_zyx(plant):
    a, b, c = 0.7, -0.4, 0.25  # yaw, pitch, roll
    ca, sa, cb, sb, cc, sc = (f(x / 2) for x in (a, b, c) for f in (math.cos, math.sin))
    q = {
        "qw": ca * cb * cc + sa * sb * sc,
        "qx": ca * cb * sc - sa * sb * cc,
        "qy": ca * sb * cc + sa * cb * sc,
        "qz": sa * cb * cc - ca * sb * sc,
    }
    plant.reset(start_values=q)
    assert (plant.get("alpha"), plant.get("beta"), plant.get("gamma")) == pytest.approx((a, b, c))


def test_marker_is_at_the_top_of_the_tube(plant):
    r, s, d = 0.1, -0.05, 0.05
    plant.reset({"mount_offset": d}, {"x": 1.0, "y": 2.0, "z": 3.0, "r": r, "s": s})
    k = spec.default("pendulum_length") / L
    zeta = math.sqrt(L**2 - r**2 - s**2)
    tip = (plant.get("tip_x"), plant.get("tip_y"), plant.get("tip_z"))
    assert tip == pytest.approx((1.0 + k * r, 2.0 + k * s, 3.0 + d + k * zeta), abs=1e-15)


@pytest.mark.parametrize(
    ("params", "starts", "match"),
    [
        ({"L": 0.0}, {}, r"L = 0 m is outside \[0\.01, 10\] m"),
        ({"L": -1.0}, {}, r"L = -1 m is outside \[0\.01, 10\] m"),
        ({"pendulum_length": 0.5}, {}, r"pendulum_length = 0\.5 m must be >= L"),
        ({"a_max": 0.5}, {}, r"a_max = 0\.5 m/s2 must be > a_min"),
        ({"tau_rate": 0.0}, {}, r"tau_rate = 0 s is outside \[0\.001, 10\] s"),
        ({"tau_thrust_up": -1.0}, {}, r"tau_thrust_up = -1 s is outside"),
        ({"tau_thrust_down": 0.0}, {}, r"tau_thrust_down = 0 s is outside"),
        ({"max_angular_accel": 0.0}, {}, r"max_angular_accel = 0 rad/s2 is outside"),
        ({"max_solver_step": 0.0}, {}, r"max_solver_step = 0 s is outside \[1e-06, 0\.01\] s"),
        ({"max_solver_step": 1e-300}, {}, r"max_solver_step = 1e-300 s is outside"),
        ({"max_solver_step": 1e-10}, {}, r"max_solver_step = 1e-10 s is outside"),
        ({"max_solver_step": 0.01, "tau_thrust_up": 0.005}, {}, r"must be <= tau_thrust_up"),
        ({"max_pendulum_angle": 2.0}, {}, r"max_pendulum_angle = 2 rad is outside \[0\.01, "),
        ({"drag": -0.1}, {}, r"drag = -0\.1 1/s is outside \[0, 100\] 1/s"),
        ({"g": 1e308}, {}, r"g = 1e\+308 m/s2 is outside \[0, 30\] m/s2"),
        ({"gyro_bias_x": 5.0}, {}, r"gyro_bias_x = 5 rad/s is outside \[-1, 1\] rad/s"),
        ({"g": math.nan}, {}, r"g = nan is not a finite number"),
        ({"mount_offset": math.inf}, {}, r"mount_offset = inf is not a finite number"),
        ({}, {"r": math.nan}, r"r = nan is not a finite number"),
        ({}, {"r": 0.6}, r"r = 0\.6, s = 0"),
        ({}, {"qw": 0.0}, r"qw = 0 .*zero or overflowing norm"),
    ],
)
def test_bad_values_are_refused_naming_the_variable(plant, params, starts, match):
    with pytest.raises(PlantError, match=match):
        plant.reset(params, starts)
    plant.reset()  # the instance recovers
    assert plant.step_to(H)


def test_nan_input_is_refused(plant):
    plant.reset()
    with pytest.raises(PlantError, match=r"a_cmd = nan is not a finite number"):
        plant.set_command(0.0, 0.0, 0.0, math.nan)
    with pytest.raises(PlantError, match=r"omega_y_cmd = inf"):
        plant.set_command(0.0, math.inf, 0.0, G)


def test_unknown_names_are_value_errors_listing_the_known_ones(plant):
    with pytest.raises(ValueError, match=r"unknown plant parameter 'lenght'.*pendulum_length"):
        plant.reset({"lenght": 1.0})
    with pytest.raises(ValueError, match=r"unknown plant state 'alpha'.*qw"):
        plant.reset(start_values={"alpha": 1.0})
    with pytest.raises(ValueError, match=r"terminate_on_drop is Boolean"):
        plant.reset({"terminate_on_drop": 1.0})
    with pytest.raises(KeyError, match=r"tip_z"):
        plant.index("tip")
    with pytest.raises(ValueError, match=r"after the current time"):
        plant.step_to(plant.time)


def test_snapshot_round_trip_replays_identically(plant):
    plant.reset(start_values={"r": 0.01})
    plant.set_command(0.1, -0.2, 0.3, 10.0)
    plant.step_to(0.3)
    blob = plant.snapshot()
    _, y1 = run_from(plant, 0.3, 0.6)
    plant.restore(blob)
    assert plant.time == 0.3
    _, y2 = run_from(plant, 0.3, 0.6)
    np.testing.assert_array_equal(y1, y2)


def run_from(plant, t0, t1):
    n = int(round((t1 - t0) / H))
    rows = []
    for k in range(1, n + 1):
        plant.step_to(t0 + k * H)
        rows.append(plant.read().copy())
    return None, np.array(rows)


def test_read_reuses_one_array(plant):
    plant.reset()
    a = plant.read()
    plant.step_to(H)
    assert plant.read() is a


def test_variable_step_sizes_agree_with_fixed(plant):
    plant.reset(start_values={"r": 0.01})
    plant.set_command(0.2, 0.1, 0.0, 10.0)
    run(plant, 0.6, h=0.001)
    y1 = plant.read().copy()
    plant.reset(start_values={"r": 0.01})
    plant.set_command(0.2, 0.1, 0.0, 10.0)
    for t in (0.0007, 0.05, 0.1234, 0.3, 0.5999, 0.6):
        plant.step_to(t)
    np.testing.assert_allclose(plant.read(), y1, rtol=1e-8, atol=1e-10)


def _rot(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("seed", range(6))
def test_all_derivatives_match_an_independent_newton_model(plant, seed):
    """Random state, inputs and parameters: every der() against numpy + Newton's law."""
    rng = np.random.default_rng(100 + seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w = rng.uniform(-3, 3, 3)
    wc = rng.uniform(-3, 3, 3)
    bias = rng.uniform(-0.1, 0.1, 3)
    v = rng.uniform(-2, 2, 3)
    r, s = rng.uniform(-0.3, 0.3, 2)
    rd, sd = rng.uniform(-1, 1, 2)
    a, a_cmd = rng.uniform(2, 18, 2)
    d, drag, tau = 0.05, 0.2, 0.02
    amax = 30.0  # low enough that some axes saturate
    params = {
        "mount_offset": d,
        "drag": drag,
        "max_angular_accel": amax,
        "max_pendulum_angle": 1.5,
        **{f"gyro_bias_{k}": b for k, b in zip("xyz", bias, strict=True)},
    }
    starts = {
        **dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)),
        **{f"omega_{k}": x for k, x in zip("xyz", w, strict=True)},
        **dict(zip(("vx", "vy", "vz"), v, strict=True)),
        "a": a,
        "r": r,
        "s": s,
        "r_dot": rd,
        "s_dot": sd,
    }
    plant.reset(params, starts)
    plant.set_command(*wc, a_cmd)
    R = _rot(q)
    wdot = np.clip((wc - bias - w) / tau, -amax, amax)
    tau_a = spec.default("tau_thrust_up") if a_cmd > a else spec.default("tau_thrust_down")
    vdot = R[:, 2] * a - np.array([0, 0, G]) - drag * v
    dvec = np.array([0.0, 0.0, d])
    base_acc = vdot + R @ (np.cross(wdot, dvec) + np.cross(w, np.cross(w, dvec)))
    zeta = math.sqrt(L**2 - r**2 - s**2)
    p = np.array([r, s, zeta])
    pv = np.array([rd, sd, -(r * rd + s * sd) / zeta])
    force = -np.array([0.0, 0.0, G]) - base_acc
    pdd = force - (pv @ pv + p @ force) / (p @ p) * p
    qw, qx, qy, qz = q
    qdot = 0.5 * np.array(
        [
            -qx * w[0] - qy * w[1] - qz * w[2],
            qw * w[0] + qy * w[2] - qz * w[1],
            qw * w[1] - qx * w[2] + qz * w[0],
            qw * w[2] + qx * w[1] - qy * w[0],
        ]
    )
    want = {
        "der(vx)": vdot[0],
        "der(vy)": vdot[1],
        "der(vz)": vdot[2],
        "der(x)": v[0],
        "der(qw)": qdot[0],
        "der(qx)": qdot[1],
        "der(qy)": qdot[2],
        "der(qz)": qdot[3],
        "der(omega_x)": wdot[0],
        "der(omega_y)": wdot[1],
        "der(omega_z)": wdot[2],
        "der(a)": (min(max(a_cmd, 1.0), 20.0) - a) / tau_a,
        "der(r)": rd,
        "der(s_dot)": pdd[1],
        "der(r_dot)": pdd[0],
    }
    for name, value in want.items():
        assert plant.get(name) == pytest.approx(value, rel=1e-9, abs=1e-11), name
