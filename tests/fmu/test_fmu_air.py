"""The air in the plant FMU (parameter ``air``, wind inputs, drag, pushes) against known
answers: the steady lean of a pole in wind, the angular impulse of a push, terminal
velocities, the energy a pole loses to drag, and an independent Newton model with the
drag integrated by scipy's adaptive quadrature. Through FmuPlant (Co-Simulation, RK4)
and, for Model Exchange, fmpy with CVode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import simulate_fmu
from scipy import integrate, optimize

from flypend.fmu import spec
from flypend.harness.core.plant import FmuPlant

G = spec.default("g")
L = spec.default("L")
LT = spec.default("pendulum_length")
M_P = spec.default("pendulum_mass")
MASS = spec.default("mass")
RHO = spec.default("air_density")
CDA = spec.default("body_drag_area")
C_M = spec.default("momentum_drag_coef")
DISC = spec.default("disc_area")
# drag per unit length and unit |u|^2 on the tube [kg/m^2]
K_TUBE = 0.5 * RHO * spec.default("pendulum_drag_coef") * spec.default("pendulum_diameter")
#: no drag on the vehicle: its base stays where it is while the pole feels the wind
POLE_ONLY = {"air": True, "body_drag_area": 0.0, "momentum_drag_coef": 0.0}


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


def run(plant, t_end, h=0.005):
    n = int(round(t_end / h))
    rows, times = [plant.read().copy()], [plant.time]
    for k in range(1, n + 1):
        assert plant.step_to(k * h)
        rows.append(plant.read().copy())
        times.append(plant.time)
    return np.array(times), np.array(rows)


def col(plant, rows, name):
    return rows[:, plant.index(name)]


# --- independent reference models (numpy, scipy) ---------------------------------------


def rot(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def vehicle_air_accel(v, wind, R, thrust, mass=MASS, drag=0.0, cda=CDA, cm=C_M):
    """Acceleration [m/s^2] of the air's forces on the vehicle: linear, body and rotor
    momentum drag (in the rotor plane), against the air velocity u = wind - v."""
    u = np.asarray(wind, float) - np.asarray(v, float)
    b3 = R[:, 2]
    up = u - (u @ b3) * b3
    body = 0.5 * RHO * cda * np.linalg.norm(u) * u
    momentum = cm * math.sqrt(max(thrust, 0.0) * RHO * DISC) * up
    return drag * u + (body + momentum) / mass


def tube_first_moment(e, v_base, pdot, wind, length=LT):
    """The integral of l f(l) dl [N m] over the tube, f the drag per unit length of the
    air velocity normal to it, by adaptive quadrature (each component)."""
    e = np.asarray(e, float)

    def f(ell):
        u = np.asarray(wind, float) - (np.asarray(v_base, float) + ell / L * np.asarray(pdot))
        un = u - (u @ e) * e
        return ell * K_TUBE * np.linalg.norm(un) * un

    return np.array(
        [
            integrate.quad(lambda ell, i=i: f(ell)[i], 0.0, length, epsabs=1e-15, epsrel=1e-13,
                           limit=200)[0]
            for i in range(3)
        ]
    )  # fmt: skip


def pendulum_accel(p, pdot, base_acc, force_at_com):
    """Newton for a point mass on a rod of length |p|: the acceleration of p (centre of
    mass minus base) under gravity, the base's acceleration and a force per unit mass."""
    p, pdot = np.asarray(p, float), np.asarray(pdot, float)
    f = -np.array([0.0, 0.0, G]) - np.asarray(base_acc, float) + np.asarray(force_at_com, float)
    return f - (pdot @ pdot + p @ f) / (p @ p) * p


def lean_closed_form(U, mass=M_P, length=LT, com=L):
    """Equilibrium angle [rad] of the pole from the vertical, leaning upwind in a wind U
    [m/s] on a fixed base: drag moment K U^2 cos^2(th) l^2 / 2 = gravity moment m g L
    sin(th), i.e. s^2 + s / k - 1 = 0 for s = sin(th), k = K U^2 l^2 / (2 m g L)."""
    k = K_TUBE * U**2 * length**2 / (2.0 * mass * G * com)
    return math.asin((-1.0 / k + math.sqrt(1.0 / k**2 + 4.0)) / 2.0)


# --- the air off is the paper's plant ---------------------------------------------------


def test_with_the_air_off_both_actuations_are_bit_for_bit_the_fmu_before_it(fmu_path):
    """The trajectories recorded with the FMU from before the air (tests/support/air_off_golden.py),
    rates and motors (up to its landing), every output: the same floats. Bits can only be
    asked of a machine whose libm rounds as the recording host's did, which this one shows
    by reproducing the older rates golden exactly; elsewhere test_fmu_motors.py's
    tolerance check holds."""
    import air_off_golden
    import rates_golden

    if rates_golden.trajectory(fmu_path)[0] != rates_golden.read_golden()[0]:
        pytest.skip("this host's libm rounds differently from the recording host's")
    golden = air_off_golden.read_golden()
    cols = ["time", *air_off_golden.OUTPUTS]
    accel = [cols.index(f"accel_{c}") for c in "xyz"]
    for name in air_off_golden.cases():
        got, want = air_off_golden.trajectory(fmu_path, name), golden[name]
        assert got.shape == want.shape
        if name == "motors":
            # since then the ground is a damper and a step on it reads its mean specific
            # force (test_fmu_motors.py): the same floats up to the landing (at 1.15 s),
            # but the accelerometer of the lift-off
            on = want[:, cols.index("z")] <= 0.0  # ground_z = 0
            landing = int(np.argmax(on & (np.cumsum(~on) > 0)))
            assert want[landing, 0] == pytest.approx(1.15)
            got, want, on = got[:landing], want[:landing], on[:landing]
            lift = on | np.concatenate([[True], on[:-1]])
            assert np.array_equal(got[~lift], want[~lift]), name
            got, want = np.delete(got, accel, axis=1), np.delete(want, accel, axis=1)
        assert np.array_equal(got, want), name


def test_without_air_the_wind_inputs_change_nothing(plant):
    params = {"mount_offset": 0.05, "drag": 0.1}
    starts = {"r": 0.02, "s_dot": 0.1, "vx": 0.3}
    out = []
    for wind in ((0.0, 0.0, 0.0), (5.0, -3.0, 1.0)):
        plant.reset(params, starts)
        plant.set_command(0.1, -0.1, 0.2, 10.0)
        plant.set_wind(*wind)
        out.append(run(plant, 0.5)[1])
    np.testing.assert_array_equal(out[0], out[1])


def test_still_air_at_rest_is_hover_but_wind_is_not(plant):
    plant.reset({"air": True})
    plant.set_held(True)
    _, y = run(plant, 0.5)
    assert np.all(col(plant, y, "vx") == 0.0) and np.all(col(plant, y, "x") == 0.0)
    plant.reset({"air": True})
    plant.set_held(True)
    plant.set_wind(3.0, 0.0, 0.0)
    _, y = run(plant, 0.5)
    assert col(plant, y, "vx")[-1] > 0.05  # blown downwind
    assert np.all(col(plant, y, "vy") == 0.0)


# --- known answers -----------------------------------------------------------------------


@pytest.mark.parametrize("U", [1.0, 3.0, 6.0, 10.0])
def test_steady_lean_on_a_fixed_base_is_drag_moment_equals_gravity_moment(plant, U):
    """The pole's equilibrium in a steady wind along +x, the vehicle hovering still (no
    drag on it): the FMU's pendulum acceleration vanishes at the closed-form angle,
    leaning upwind; found by bisection on r."""

    def accel(r):
        plant.reset(POLE_ONLY, {"r": r})
        plant.set_wind(U, 0.0, 0.0)
        return plant.get("der(r_dot)")

    lo, hi = -0.95 * L, 0.0  # upwind: the drag pushes it downwind (+x) at r = 0
    assert accel(hi) > 0 and accel(lo) < 0
    r_eq = optimize.brentq(accel, lo, hi, xtol=1e-14, rtol=1e-14)
    theta = math.asin(-r_eq / L)
    want = lean_closed_form(U)
    assert theta == pytest.approx(want, rel=1e-2)  # the bound
    assert theta == pytest.approx(want, rel=1e-9)  # what it is
    assert spec.steady_lean(U) == pytest.approx(want, rel=1e-12)
    assert plant.get("der(s_dot)") == pytest.approx(0.0, abs=1e-12)


def test_steady_lean_follows_the_wind_direction(plant):
    U, az = 4.0, math.radians(30.0)
    want = L * math.sin(lean_closed_form(U))
    r, s = -want * math.cos(az), -want * math.sin(az)
    plant.reset(POLE_ONLY, {"r": r, "s": s})
    plant.set_wind(U * math.cos(az), U * math.sin(az), 0.0)
    assert abs(plant.get("der(r_dot)")) < 1e-9 and abs(plant.get("der(s_dot)")) < 1e-9


@pytest.mark.parametrize("h", [0.3, L, LT])
@pytest.mark.parametrize("drag", [False, True])
def test_a_short_push_changes_the_angular_velocity_by_J_h_over_I(plant, h, drag):
    """An impulse J at height h on the upright pendulum (a point mass m at L: I = m L^2
    about the base) gives it the angular velocity J h / I. The pendulum's reaction on
    the vehicle is neglected (paper II-B), so a free and a fixed base answer alike: the
    vehicle does not move."""
    J, dt = 0.004, 1e-3  # N s over 1 ms
    plant.reset(POLE_ONLY if drag else {"air": True, "pendulum_drag_coef": 0.0})
    plant.step_to(0.1)
    plant.set_push((J / dt, 0.0, 0.0), h)
    plant.step_to(0.1 + dt)
    plant.set_push()
    y = plant.read()
    omega = math.hypot(y[plant.index("r_dot")], y[plant.index("s_dot")]) / L
    assert omega == pytest.approx(J * h / (M_P * L**2), rel=1e-2)
    assert omega == pytest.approx(J * h / (M_P * L**2), rel=5e-4)  # gravity and drag in 1 ms
    assert y[plant.index("vx")] == 0.0 and y[plant.index("x")] == 0.0


def test_a_push_along_the_tube_does_nothing_and_the_height_is_clipped(plant):
    plant.reset(POLE_ONLY)
    plant.set_push((0.0, 0.0, 5.0), LT)  # along the upright tube
    plant.step_to(0.01)
    assert plant.read()[plant.index("r_dot")] == 0.0
    plant.reset()  # without air the push inputs are ignored
    plant.set_push((1.0, 0.0, 0.0), LT, (1.0, 1.0, 1.0))
    plant.step_to(0.01)
    assert plant.read()[plant.index("r_dot")] == 0.0 and plant.read()[plant.index("vx")] == 0
    for h in (LT, 10.0):
        plant.reset(POLE_ONLY)
        plant.set_push((1.0, 0.0, 0.0), h)
        plant.step_to(0.001)
        if h == LT:
            at_top = plant.read()[plant.index("r_dot")]
    assert plant.read()[plant.index("r_dot")] == at_top  # beyond the top: at the top


@pytest.mark.parametrize("actuation", ["rates", "motors"])
def test_a_push_on_the_vehicle_changes_its_velocity_by_J_over_mass(plant, actuation):
    J, dt = 0.3, 0.002
    params = {"actuation": "motors"} if actuation == "motors" else {}
    params |= POLE_ONLY  # no drag on the vehicle: the push alone
    starts = {"z": 5.0}
    plant.reset(params, starts)
    if actuation == "motors":
        u = spec.motors_hover_command()
        plant.set_motors(u, u, u, u)
    plant.set_held(True)
    plant.step_to(0.05)
    v0 = plant.read()[plant.index("vy")]
    plant.set_push(vehicle=(0.0, J / dt, 0.0))
    plant.step_to(0.05 + dt)
    plant.set_push()
    assert plant.read()[plant.index("vy")] - v0 == pytest.approx(J / MASS, rel=1e-9)


def _terminal(a, R, wind, thrust, drag=0.0):
    """The air velocity at which thrust, gravity and the drag law balance: solve
    R e_z a - g e_z + drag(u) = 0 for the ground velocity v."""

    def f(v):
        return R[:, 2] * a - np.array([0, 0, G]) + vehicle_air_accel(v, wind, R, thrust,
                                                                     drag=drag)  # fmt: skip

    sol = optimize.root(f, np.array(wind, float) + np.array([1.0, 0.0, -0.1]), tol=1e-13)
    assert np.max(np.abs(f(sol.x))) < 1e-12, sol
    return sol.x


@pytest.mark.parametrize("wind", [(0.0, 0.0, 0.0), (2.0, -1.0, 0.5)])
def test_fixed_tilt_and_thrust_reach_the_terminal_velocity_of_the_drag_law(plant, wind):
    tilt = math.radians(20.0)  # pitch nose down: thrust tilts towards +x
    q = (math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0)
    a = G / math.cos(tilt)
    starts = dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)) | {"a": a, "z": 100.0}
    plant.reset({"air": True, "drag": 0.05, "a_max": 25.0}, starts)
    plant.set_held(True)
    plant.set_command(0.0, 0.0, 0.0, a)
    plant.set_wind(*wind)
    for k in range(1, 61):
        plant.step_to(float(k))
    y = plant.read()
    v = np.array([y[plant.index(n)] for n in ("vx", "vy", "vz")])
    want = _terminal(a, rot(q), wind, MASS * a, drag=0.05)
    np.testing.assert_allclose(v, want, rtol=0, atol=1e-7)
    assert np.linalg.norm(want - wind) > 3.0  # really flying through the air
    # the accelerometer feels drag: at the terminal velocity the specific force is
    # gravity's opposite, g e_z in the body frame
    acc = np.array([y[plant.index(f"accel_{c}")] for c in "xyz"])
    np.testing.assert_allclose(acc, rot(q).T @ np.array([0, 0, G]), atol=1e-7)


def test_motors_at_fixed_tilt_reach_the_terminal_velocity_too(plant):
    tilt = math.radians(15.0)  # roll: thrust towards -y
    q = (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0)
    u = 0.62
    starts = dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)) | {"z": 500.0}
    plant.reset({"actuation": "motors", "air": True, "angular_drag": 0.0}, starts)
    plant.set_held(True)
    plant.set_motors(u, u, u, u)
    plant.set_wind(1.0, 0.0, 0.0)
    for k in range(1, 81):
        plant.step_to(float(k))
    y = plant.read()
    a = y[plant.index("a")]
    v = np.array([y[plant.index(n)] for n in ("vx", "vy", "vz")])
    np.testing.assert_allclose(v, _terminal(a, rot(q), (1.0, 0, 0), MASS * a), atol=1e-7)
    assert v[1] < -2.0


def test_the_accelerometer_feels_the_wind(plant):
    """At rest in a wind, the specific force is the drag over the mass (plus g on z)."""
    plant.reset({"air": True})
    plant.set_held(True)
    plant.set_wind(3.0, -1.0, 0.0)
    y = plant.read()
    acc = np.array([y[plant.index(f"accel_{c}")] for c in "xyz"])
    want = vehicle_air_accel((0, 0, 0), (3.0, -1.0, 0.0), np.eye(3), MASS * G)
    np.testing.assert_allclose(acc, want + np.array([0, 0, G]), rtol=1e-12)


@pytest.mark.parametrize("g", [G, 0.0])
def test_pole_drag_in_still_air_only_takes_energy_at_the_rate_of_the_drag_law(plant, g):
    """A swinging pendulum on a base at rest in still air: its energy decreases, at the
    closed-form drag power -K w^3 l^4 / (4 m) (w its angular speed) per unit mass."""
    params = {**POLE_ONLY, "g": g, "max_pendulum_angle": 1.45, "max_solver_step": 2e-4}
    starts, t_end = {"r": 0.02, "s_dot": 0.6, "r_dot": -0.2}, 0.45  # it falls at about 0.6 s
    if g == 0.0:
        params["a_min"] = 0.0
        starts, t_end = {"r": 0.05, "s_dot": 0.6, "r_dot": -0.2, "a": 0.0}, 1.0
    plant.reset(params, starts)
    if g == 0.0:
        plant.set_command(0.0, 0.0, 0.0, 0.0)
    t, y = run(plant, t_end, h=0.001)
    r, s = col(plant, y, "r"), col(plant, y, "s")
    rd, sd = col(plant, y, "r_dot"), col(plant, y, "s_dot")
    zeta = np.sqrt(L**2 - r**2 - s**2)
    zd = -(r * rd + s * sd) / zeta
    speed2 = rd**2 + sd**2 + zd**2
    energy = 0.5 * speed2 + g * zeta
    assert np.ptp(r) + np.ptp(s) > 0.1
    assert np.all(np.diff(energy) < 0)  # only decreases
    w = np.sqrt(speed2) / L
    power = -K_TUBE * w**3 * LT**4 / (4.0 * M_P)
    lost = integrate.cumulative_simpson(power, x=t, initial=0.0)
    assert energy[0] - energy[-1] > 1e-3
    np.testing.assert_allclose(energy - energy[0], lost, rtol=0, atol=2e-6 * abs(lost[-1]) + 1e-9)


def test_vehicle_drag_in_still_air_only_takes_energy(plant):
    """Thrust off in weightlessness: the vehicle coasts and the drag slows it, never
    speeding it up."""
    plant.reset({"air": True, "g": 0.0, "a_min": 0.0}, {"a": 0.0, "vx": 4.0, "vz": -2.0})
    plant.set_held(True)
    plant.set_command(0.0, 0.0, 0.0, 0.0)
    _, y = run(plant, 3.0)
    ke = 0.5 * (col(plant, y, "vx") ** 2 + col(plant, y, "vz") ** 2)
    assert np.all(np.diff(ke) < 0) and ke[-1] < 0.5 * ke[0]


@pytest.mark.parametrize("seed", range(8))
def test_derivatives_with_air_match_an_independent_newton_model(plant, seed):
    """Random state, wind, pushes and parameters; the tube's drag by adaptive quadrature.
    Odd seeds spin the pendulum fast against a light wind (the FMU's closed form), even
    ones slowly in a strong wind (its Gauss-Legendre rule)."""
    rng = np.random.default_rng(300 + seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w = rng.uniform(-2, 2, 3)
    v = rng.uniform(-2, 2, 3)
    r, s = rng.uniform(-0.3, 0.3, 2)
    fast = seed % 2 == 1
    rd, sd = rng.uniform(-3, 3, 2) if fast else rng.uniform(-0.1, 0.1, 2)
    wind = rng.uniform(-0.5, 0.5, 3) if fast else rng.uniform(-8, 8, 3)
    a = rng.uniform(5, 15)
    push_pole = rng.uniform(-2, 2, 3)
    height = rng.uniform(0, LT)
    push_vehicle = rng.uniform(-5, 5, 3)
    d, drag, tau = 0.05, 0.1, 0.02
    mass, m_p = rng.uniform(0.5, 4.0), rng.uniform(0.02, 0.2)
    params = {"air": True, "mount_offset": d, "drag": drag, "mass": mass, "pendulum_mass": m_p,
              "max_pendulum_angle": 1.5}  # fmt: skip
    starts = {
        **dict(zip(("qw", "qx", "qy", "qz"), q, strict=True)),
        **{f"omega_{k}": x for k, x in zip("xyz", w, strict=True)},
        **dict(zip(("vx", "vy", "vz"), v, strict=True)),
        "a": a, "r": r, "s": s, "r_dot": rd, "s_dot": sd,
    }  # fmt: skip
    plant.reset(params, starts)
    plant.set_command(0.0, 0.0, 0.0, a)
    plant.set_wind(*wind)
    plant.set_push(tuple(push_pole), height, tuple(push_vehicle))
    R = rot(q)
    wdot = np.clip(-w / tau, -200.0, 200.0)
    vdot = (
        R[:, 2] * a
        - np.array([0, 0, G])
        + vehicle_air_accel(v, wind, R, mass * a, mass=mass, drag=drag)
        + push_vehicle / mass
    )
    dvec = np.array([0.0, 0.0, d])
    base_acc = vdot + R @ (np.cross(wdot, dvec) + np.cross(w, np.cross(w, dvec)))
    v_base = v + R @ np.cross(w, dvec)
    zeta = math.sqrt(L**2 - r**2 - s**2)
    p = np.array([r, s, zeta])
    pv = np.array([rd, sd, -(r * rd + s * sd) / zeta])
    moment = tube_first_moment(p / L, v_base, pv, wind) + height * push_pole
    pdd = pendulum_accel(p, pv, base_acc, moment / (m_p * L))
    got_v = [plant.get(f"der({n})") for n in ("vx", "vy", "vz")]
    np.testing.assert_allclose(got_v, vdot, rtol=1e-12, atol=1e-12)
    got_p = [plant.get("der(r_dot)"), plant.get("der(s_dot)")]
    np.testing.assert_allclose(got_p, pdd[:2], rtol=1e-9, atol=1e-11)
    acc = np.array([plant.get(f"accel_{c}") for c in "xyz"])
    np.testing.assert_allclose(acc, R.T @ (vdot + np.array([0, 0, G])), rtol=1e-12, atol=1e-12)


def test_co_simulation_with_air_agrees_with_model_exchange_cvode(fmu_path):
    """Wind steps and a push as inputs, both interfaces: RK4 against CVode."""
    tk = [0.0, 0.4, 0.8, 1.2, 2.0]
    rows = []
    cols = ("wind_x", "wind_y", "wind_z", "pole_push_x", "pole_push_height", "a_cmd")
    vals = [(2.0, 0.0, 0.0, 0.0, 0.0, 9.9), (3.0, -1.0, 0.2, 0.02, 1.0, 9.81),
            (3.0, -1.0, 0.2, 0.0, 1.0, 9.7), (-1.0, 2.0, 0.0, 0.0, 1.0, 9.85)]  # fmt: skip
    for i in range(len(tk) - 1):
        if i > 0:
            rows.append((tk[i], *vals[i - 1]))
        rows.append((tk[i], *vals[i]))
    rows.append((tk[-1], *vals[-1]))
    inp = np.array(rows, dtype=[("time", float)] + [(c, float) for c in cols])
    start = {"air": True, "mount_offset": 0.05, "terminate_on_drop": False, "r": -0.01,
             "max_pendulum_angle": 1.5}  # fmt: skip
    out = ["x", "y", "vx", "vz", "r", "s", "r_dot", "s_dot", "accel_x"]
    common = dict(stop_time=2.0, output_interval=0.01, input=inp, output=out, start_values=start)
    cs = simulate_fmu(fmu_path, fmi_type="CoSimulation", **common)
    me = simulate_fmu(fmu_path, fmi_type="ModelExchange", solver="CVode",
                      relative_tolerance=1e-10, **common)  # fmt: skip
    t = cs["time"]
    keep = np.min(np.abs(t[:, None] - np.array(tk)), axis=1) > 1e-9
    _, first = np.unique(me["time"], return_index=True)
    me_u = me[first]
    for name in out:
        ref = np.interp(t[keep], me_u["time"], me_u[name])
        np.testing.assert_allclose(cs[name][keep], ref, rtol=0, atol=2e-6, err_msg=name)
    assert np.ptp(cs["x"]) > 0.05 and np.ptp(cs["r"]) > 0.05


@pytest.mark.parametrize(
    "params, match",
    [
        ({"air_density": -0.1}, r"air_density = -0\.1 kg/m3 is outside \[0, 2\] kg/m3"),
        ({"pendulum_mass": 0.0}, r"pendulum_mass = 0 kg is outside"),
        ({"pendulum_diameter": 1.0}, r"pendulum_diameter = 1 m is outside"),
        ({"disc_area": 0.0}, r"disc_area = 0 m2 is outside"),
    ],
)
def test_bad_air_parameters_are_refused_naming_them(plant, params, match):
    from flypend.harness.core.plant import PlantError

    with pytest.raises(PlantError, match=match):
        plant.reset({"air": True, **params})


def test_non_finite_wind_is_refused(plant):
    from flypend.harness.core.plant import PlantError

    plant.reset({"air": True})
    with pytest.raises(PlantError, match=r"wind_x = nan is not a finite number"):
        plant.set_wind(math.nan, 0.0, 0.0)


def test_px4_iris_rotor_drag_is_gazebos(plant):
    """The iris airframe's momentum drag is the gazebo motor model's rotor drag,
    -|w| 8.06428e-05 v_p per rotor: at hover in a 2 m/s wind, 4 k w_hover 2 / mass."""
    frame = spec.airframe("px4_iris")
    u = spec.motors_hover_command(frame)
    w = spec.motors_hover_speed(frame)
    speeds = {f"rotor_speed_{i}": w for i in range(1, 5)}
    plant.reset({**frame, "air": True}, {"z": 10.0, **speeds})
    plant.set_motors(u, u, u, u)
    plant.set_wind(2.0, 0.0, 0.0)
    want = 4 * 8.06428e-05 * w * 2.0 / frame["mass"]
    assert plant.get("der(vx)") == pytest.approx(want, rel=1e-12)
