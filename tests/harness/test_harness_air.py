"""The air in the closed loop: the scenario's [wind] and [push], the vehicle side that
drives the FMU's wind inputs for every driver (co-simulation, SITL, physics), the CLI
flags, the sweep's air axes and the disturbances experiment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.fmu import spec
from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import ScenarioError, load_scenario

L = spec.default("L")
K_TUBE = (
    0.5
    * spec.default("air_density")
    * spec.default("pendulum_drag_coef")
    * spec.default("pendulum_diameter")
)


def lean(U: float) -> float:
    """The closed-form upwind lean [rad] of the tube in a steady wind U on a base at rest
    (drag moment = gravity moment, as tests/fmu/test_fmu_air.py)."""
    lt, m, g = spec.default("pendulum_length"), spec.default("pendulum_mass"), spec.default("g")
    k = K_TUBE * U**2 * lt**2 / (2.0 * m * g * L)
    return math.asin((-1.0 / k + math.sqrt(1.0 / k**2 + 4.0)) / 2.0)


@pytest.fixture(scope="module")
def runner():
    r = Runner()
    yield r
    r.close()


def test_hover_in_a_3_mps_wind_balances_leaning_upwind_by_the_closed_form(runner):
    """The FMU's drag on vehicle and tube, the controller unaware of it: it balances, the
    vehicle tilts into the wind and settles downwind, and the pendulum, at rest on a base
    at rest, leans upwind by exactly the angle at which gravity holds the drag."""
    sc = load_scenario("hover", [("wind.velocity_mps", [3.0, 0.0, 0.0]), ("duration_s", 25.0)])
    res = runner.run(sc, figures=False)
    assert res.summary["balanced"]
    ts = res.timeseries
    end = ts["t"] > 20.0
    r, s = ts["r"][end], ts["s"][end]
    assert r.mean() < 0  # upwind (the wind blows along +x)
    assert math.asin(-r.mean() / L) == pytest.approx(lean(3.0), rel=0.03)
    assert abs(s.mean()) < 0.1 * abs(r.mean())
    assert ts["x"][end].mean() > 0.5  # blown downwind: the paper's LQR has no integral
    assert ts["beta"][end].mean() < math.radians(-3)  # thrust tilted into the wind


def test_still_air_with_drag_is_not_the_papers_plant_but_balances_alike(runner):
    calm = runner.run(load_scenario("hover", []), figures=False).summary
    still = runner.run(load_scenario("hover", [("wind.velocity_mps", [0, 0, 0])]), figures=False)
    assert tuple(still.summary["config"]["wind"]["velocity_mps"]) == (0.0, 0.0, 0.0)
    assert still.summary["balanced"] and calm["balanced"]
    assert still.summary["rms_position_error_m"] != calm["rms_position_error_m"]
    assert still.summary["rms_position_error_m"] == pytest.approx(
        calm["rms_position_error_m"], rel=0.5
    )


def test_a_push_on_the_pendulum_tilts_it_and_the_controller_recovers(runner):
    sc = load_scenario("hover", [("push.time_s", 8.0), ("push.impulse_Ns", [0.008, 0.0, 0.0])])
    res = runner.run(sc, figures=False)
    ts = res.timeseries
    assert res.summary["balanced"]
    i = np.searchsorted(ts["t"], 8.0)
    # the push's angular velocity J h / (m L^2) shows in the next tick (20 ms)
    want = 0.008 * spec.default("pendulum_length") / (spec.default("pendulum_mass") * L)
    assert ts["r_dot"][i + 1] - ts["r_dot"][i - 1] == pytest.approx(want, rel=0.25)


def test_the_vehicle_side_holds_the_fmu_wind_on_the_schedules_samples():
    """Turbulence at 100 Hz and a gust, through the co-simulation's vehicle side: at every
    event time the FMU's wind inputs are the schedule's (zero-order hold); without air
    the vehicle side has no air events at all."""
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide

    gust = {"time_s": 0.3, "amplitude_mps": [2, 0, 0]}
    sc = load_scenario("hover", [("wind.turbulence", "light"), ("wind.gusts", [gust])])

    class Peer:
        tick_rate = 50.0

        def radio(self, t, data):
            pass

        def mocap(self, t, data):
            pass

        def tick(self, t):
            pass

        def heartbeat(self, t):
            pass

    with FmuPlant() as plant:
        side = VehicleSide(plant, sc, NodeDriver(), Peer())
        assert plant.get("air") is True
        times, winds = [], []
        while True:
            t = side.next_time()
            if t > 1.0:
                break
            side.step_plant(t)
            side.events_at(t, Peer())
            times.append(t)
            winds.append([plant.get(f"wind_{a}") for a in "xyz"])
        winds = np.array(winds)
        assert winds.std(axis=0).min() > 0.01  # it moves
        on_grid = np.isclose(np.array(times) * 100, np.round(np.array(times) * 100))
        changes = np.flatnonzero(np.any(np.diff(winds, axis=0) != 0, axis=1)) + 1
        assert np.all(on_grid[changes])  # the wind changes only on its 100 Hz grid
        assert tuple(winds[-1]) == side.air.wind
        calm = VehicleSide(plant, load_scenario("hover", []), NodeDriver(), Peer())
        assert calm.air is None and type(calm) is VehicleSide
        windy = load_scenario("hover", [("wind.velocity_mps", [1, 0, 0])])
        steady = VehicleSide(plant, windy, NodeDriver(), Peer())
        assert steady.air is not None and type(steady) is VehicleSide  # no events either


def test_a_run_in_turbulence_leaves_no_cyclic_garbage():
    from garbage import cyclic_garbage_of_a_run

    push = [("push.time_s", 0.5), ("push.impulse_Ns", [0.001, 0, 0])]
    res = cyclic_garbage_of_a_run(
        "hover", [("duration_s", 1.0), ("wind.turbulence", "light"), *push]
    )
    assert res["garbage"] == 0, res["kinds"]


def test_physics_the_autopilots_accelerometer_feels_the_drag():
    """flypend physics: the IMU sent to ArduPilot or PX4 is the FMU's, drag included."""
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.physics import PhysicsOptions, PhysicsVehicle

    u = 1.02 * spec.motors_hover_command()  # climbs off the ground plane
    accel = {}
    with FmuPlant() as plant:
        for wind in (None, [4.0, 0.0, 0.0]):
            over = [("controller.setpoint", [0.0, 0.0, 5.0])]
            if wind is not None:
                over.append(("wind.velocity_mps", wind))
            v = PhysicsVehicle(plant, load_scenario("hover", over), PhysicsOptions())
            for k in range(1, 601):
                v.step(k / 1200, (u, u, u, u))
            gyro, acc, pos, vel, quat = v.imu_and_pose()
            accel[wind is None] = acc
            if wind is not None:
                assert pos[2] > 0.0 and vel[0] > 0.1  # off the ground, blown downwind
                i = v.idx
                # the FMU's specific force: R^T (v' + g e_z), with the drag in v'
                assert plant.get("der(vx)") > 0.1
                assert acc == tuple(v.side.out[i[f"accel_{c}"]] for c in "xyz")
    assert accel[False][0] > 0.2 and abs(accel[True][0]) < 1e-9


def test_scenario_tables_and_their_errors():
    sc = load_scenario(
        "hover",
        [("wind.velocity_mps", [1, 2, 0]), ("wind.turbulence", "severe"),
         ("push.time_s", 6.0), ("push.impulse_Ns", [0.01, 0, 0]), ("push.height_m", 0.5)],
    )  # fmt: skip
    assert sc.wind.turbulence == "severe" and sc.push.height_m == 0.5
    assert sc.plant_values()["air"] is True
    assert load_scenario("hover", []).plant_values().get("air") is None
    for over, match in [
        ([("wind.turbulence", "gale")], r"wind.turbulence must be one of 'off'"),
        ([("wind.speed", 3)], r"\[wind\] unknown key\(s\) speed"),
        ([("wind.rate_hz", "fast")], r"wind.rate_hz must be a number"),
        ([("push.time_s", 1.0)], r"\[push\] .*impulse_Ns"),
        ([("push.time_s", 1.0), ("push.impulse_Ns", [1, 0, 0]), ("push.height_m", 2.0)],
         r"push.height_m = 2 m is above the top of the tube"),
        ([("wind.velocity_mps", [1, 0, 0]), ("plant.air", False)], r"plant.air = false"),
    ]:  # fmt: skip
        with pytest.raises(ScenarioError, match=match):
            load_scenario("hover", over)


def test_cli_wind_and_turbulence_flags(capsys):
    from flypend.harness.cli.main import build_parser, main
    from flypend.harness.cli.options import scenario_overrides

    p = build_parser()
    for cmd in (["run", "hover"], ["sitl"], ["physics", "ardupilot"]):
        args = p.parse_args([*cmd, "--wind", "3,0,-0.5", "--turbulence", "light"])
        over = dict(scenario_overrides(args))
        assert over["wind.velocity_mps"] == [3.0, 0.0, -0.5]
        assert over["wind.turbulence"] == "light"
        assert "wind.velocity_mps" not in dict(scenario_overrides(p.parse_args(cmd)))
    for bad in (["--wind", "3,0"], ["--wind", "nan,0,0"], ["--turbulence", "gale"]):
        with pytest.raises(SystemExit) as exc:
            main(["run", "hover", *bad])
        assert exc.value.code == 2
    assert "--wind: expected VX,VY,VZ [m/s in O, each within +-100], got '3,0'" in (
        capsys.readouterr().err
    )
    # the control client has no plant: the flags would do nothing there
    with pytest.raises(SystemExit):
        main(["control", "--connect", "udpout:127.0.0.1:9", "--wind", "1,0,0"])
    assert "unrecognized arguments: --wind" in capsys.readouterr().err


def test_sweep_over_wind_and_turbulence_gives_rates_with_intervals(tmp_path):
    from flypend.harness.sweeps.config import build_config, run_seed
    from flypend.harness.sweeps.store import AXES, read_runs
    from flypend.harness.sweeps.sweep import run_sweep

    over = [("hand.place_at_s", 0.5)]
    cfg = build_config("hover", loss=(0.001,), wind=(0.0, 8.0), turbulence=("off", "light"),
                       seeds=2, duration_s=4.0, overrides=over)  # fmt: skip
    assert cfg.air_axes == ("wind", "turbulence") and cfg.grid.n_cells == 4
    sc = cfg.scenario_for((0.001, 1.0, 0.02, 0.0, 8.0, 1.0, 0.0), 0)
    assert sc.wind.velocity_mps == (8.0, 0.0, 0.0) and sc.wind.turbulence == "light"
    still = cfg.scenario_for((0.001, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0), 0)
    assert still.plant_values()["air"] is True and still.wind.velocity_mps == (0.0, 0.0, 0.0)
    res = run_sweep(cfg, tmp_path, workers=1, progress=False)
    rows = read_runs(tmp_path / "runs.csv")
    assert len(rows) == 8 and {(r["wind"], r["turbulence"]) for r in rows} == {
        (0.0, 0.0), (0.0, 1.0), (8.0, 0.0), (8.0, 1.0)
    }  # fmt: skip
    for r in rows:
        assert r["seed"] == run_seed(0, tuple(r[a] for a in AXES), r["replicate"])
    cells = {(c["wind"], c["turbulence"]): c for c in res.cells}
    assert cells[(0.0, 0.0)]["success_rate"] == 1.0
    assert cells[(8.0, 0.0)]["success_rate"] == 0.0  # the tube leans beyond 40 deg at 8 m/s
    for c in res.cells:
        assert 0.0 <= c["success_lo"] <= c["success_rate"] <= c["success_hi"] <= 1.0
    assert (tmp_path / "figures" / "heatmap.png").is_file()
    # a radio-only sweep's seeds are what they were before the air axes
    radio = build_config("hover", loss=(0.001,), seeds=1)
    assert radio.air_axes == () and radio.scenario_for(radio.grid.cells()[0], 0).wind is None
    assert run_seed(0, radio.grid.cells()[0], 0) == run_seed(0, radio.grid.cells()[0][:4], 0)


def test_sweep_air_errors():
    from flypend.harness.sweeps.config import build_config
    from flypend.harness.sweeps.store import SweepError

    with pytest.raises(SweepError, match=r"`turbulence`: 'gale' is not one of"):
        build_config("hover", turbulence=("gale",))
    with pytest.raises(SweepError, match=r"`wind`: 60.0 is out of range"):
        build_config("hover", wind=(60.0,))
    with pytest.raises(SweepError, match=r"override wind.velocity_mps is set by the sweep"):
        build_config("hover", wind=(1.0,), overrides=[("wind.velocity_mps", [1, 0, 0])])
    with pytest.raises(SweepError, match=r"the push comes at 1 s, before balancing"):
        build_config("hover", push=(0.01,), push_at_s=1.0)


def test_disturbance_cases_and_the_figure(tmp_path):
    from flypend.harness.experiments.cases import run_case
    from flypend.harness.experiments.disturbances import AT_S, _case
    from flypend.harness.figures.disturbances import disturbance_figure

    gust = _case("circle", "integral", "gust", 4.0)
    sc = load_scenario(gust.scenario, gust.overrides)
    assert sc.controller.integral and sc.wind.gusts[0].amplitude_mps == (4.0, 0.0, 0.0)
    assert sc.wind.gusts[0].time_s == AT_S
    case = _case("hover", "discrete", "push", 0.0)
    push = load_scenario(case.scenario, case.overrides)
    assert push.push.impulse_Ns == (0.0, 0.0, 0.0) and push.plant_values()["air"] is True
    assert run_case(_case("hover", "baseline", "push", 0.005))["balanced"]
    trials = [(0.0, True), (1.0, False), (0.5, True)]
    bis = {
        f"{t}/{d}/{k}": {"good": 0.5, "bad": 1.0, "trials": trials}
        for t in ("hover", "circle")
        for d in ("baseline", "integral", "discrete")
        for k in ("wind", "gust", "push")
    }
    series = {"t": [0.0, 1.0], "r": [0.0, -0.1], "s": [0, 0], "x": [0, 1], "y": [0, 0],
              "beta": [0, -0.1]}  # fmt: skip
    out = disturbance_figure(
        {"bisections": bis, "lean_3mps": {"baseline": series}, "steps": 3}, tmp_path / "d.png"
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sitl_flies_in_the_same_air_and_keeps_it_across_a_reset():
    """flypend sitl: the vehicle side on the stand still runs the air's events, and the
    plant reset at a disarm keeps the wind the schedule says."""
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.sitl import SitlOptions, SitlVehicle

    sc = load_scenario("hover", [("wind.velocity_mps", [2.0, 0.0, 0.0]),
                                 ("wind.turbulence", "moderate")])  # fmt: skip
    with FmuPlant() as plant:
        v = SitlVehicle(plant, sc, SitlOptions())
        v.advance_to(0.5)
        wind = [plant.get(f"wind_{a}") for a in "xyz"]
        assert tuple(wind) == v.side.air.wind and wind != [2.0, 0.0, 0.0]
        assert plant.get("air") is True
        v.side._reset_plant(v.t)  # what a disarm does
        assert tuple(plant.get(f"wind_{a}") for a in "xyz") == v.side.air.wind
