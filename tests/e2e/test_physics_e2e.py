"""The FMU (motors actuation) as the physics of the real ArduCopter SITL, flown by
``flypend control`` (see tests/support/autopilots.py for the binaries and the namespace).

``arducopter --model JSON:127.0.0.1`` + ``flypend physics ardupilot`` (its radio on
UDP 14550, carried to ArduCopter's SERIAL0 through the seeded radio model on simulated
time) + ``flypend control --autopilot ardupilot --connect udpout:127.0.0.1:14550
--mocap udpout:127.0.0.1:N --tick-clock stamps``, all in
one private network namespace: it arms, enters GUIDED_NOGPS and takes off, the hand
places the pendulum after a steady hover, balancing engages and holds for 20 s or more
under 10 degrees, then the paper's R = 0.1 m circle for two laps or more without a
drop; at ArduPilot --speedup 1 and at a higher speed-up. PX4 SITL
(``PX4_SYS_AUTOSTART=10016``, ``flypend physics px4``, PX4 advancing on HIL_SENSOR time,
rate gains from docs/autopilots/px4-iris.params) arms, enters OFFBOARD, takes off,
balances for 20 s or more and flies the same circle (its offboard link through the
physics' radio as well). With 5 % loss and 40 ms latency on the command link the
counters show both on simulated time, and the flight ends as the controller and
ArduCopter decide; the same radio in wall time (``flypend radio``) between a pymavlink
ground and ArduCopter's SERIAL0 shows the same loss.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from autopilots import (
    CIRCLE_START,
    FLIGHT_S,
    PX4_IRIS_PARAMS,
    arducopter_on_fmu,
    flight_results,
    flight_script,
    flypend_argv,
    px4,
    px4_on_fmu,
    px4_param_env,
    px4_params,
    run_in_netns,
)

GUIDED_NOGPS = 20


SC = ["--scenario", "circle", "--set", f"controller.circle_start={CIRCLE_START}"]
# the circle flights keep the command link they were designed on, a perfect one (the
# autopilot's own ~25 ms of dead time is the controller's command latency); every
# frame still crosses the physics' radio. With the paper's 20 ms more the circle shrinks
# (README, "The command link through the radio").
PERFECT_LINK = ("--latency", "0", "--loss", "0")


def _fly(
    tmp_path: Path,
    speedup: int,
    sc: list[str] = SC,
    radio: tuple[str, ...] = (),
    flight_s: float = FLIGHT_S,
    control_extra: tuple[str, ...] = (),
) -> tuple[int, dict, dict, object]:
    """ArduCopter on the FMU, ``flypend control`` through the physics' radio (``radio``:
    its options on ``flypend physics``)."""
    physics = flypend_argv(
        "physics", "ardupilot", *sc, *radio, "--mocap-port", "14660", "--out", "run",
        "--no-figures",
    )  # fmt: skip
    autopilot = arducopter_on_fmu(speedup)
    control = flypend_argv(
        "control", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:14550",
        "--mocap", "udpout:127.0.0.1:14660", "--tick-clock", "stamps", *sc,
        "--duration", str(flight_s), "--wait", "90", *control_extra,
    )  # fmt: skip
    script = flight_script(physics, autopilot, control)
    return flight_results(tmp_path, run_in_netns(script, tmp_path, timeout=150 + 120 / speedup))


def _check_flight(name: str, control: dict, physics: dict, ts) -> None:
    """Balancing engaged, 20 s of it at the scenario's height under 10 degrees, then two
    laps or more of the R = 0.1 m circle, no drop while the controller flew."""
    assert ["WAITING", "SETTLING", "BALANCING", "CIRCLING"] == [
        m for m in control["modes"] if m in ("WAITING", "SETTLING", "BALANCING", "CIRCLING")
    ]
    assert "DROPPED" not in control["modes"]
    # the flight on the physics side, up to where the controller stopped (simulated time
    # = ground time + the first mocap stamp)
    base = control["clock_base_s"]
    t_end, t_circle = control["ground_time_s"] + base, CIRCLE_START + base
    released = physics["released_at_s"]
    assert released is not None and released <= t_circle - 20.0, (released, t_circle)
    assert physics["dropped_at_s"] is None or physics["dropped_at_s"] > t_end
    t = ts["t"]
    flight = (t >= released) & (t <= t_end)
    angle = np.degrees(np.arctan2(np.hypot(ts["r"], ts["s"]), ts["zeta"]))[flight]
    assert angle.max() < 10.0
    z = ts["z"][(t >= released) & (t <= t_circle)]
    assert np.abs(z - 1.0).max() < 0.1  # the scenario's height
    circ = (t >= t_circle + 1.0) & (t <= t_end)
    x, y = ts["x"][circ], ts["y"][circ]
    cx, cy = x.mean(), y.mean()
    ang = np.unwrap(np.arctan2(y - cy, x - cx))
    laps = abs(ang[-1] - ang[0]) / (2 * math.pi)
    radius = np.hypot(x - cx, y - cy).mean()
    print(
        f"{name}: balanced {t_circle - released:.1f} s, max angle {angle.max():.2f} deg, "
        f"{laps:.1f} laps of R = {radius:.3f} m, real-time factor "
        f"{physics['real_time_factor']:.2f}"
    )
    assert laps >= 2.0
    assert radius == pytest.approx(0.1, abs=0.02)


@pytest.mark.parametrize("speedup", [1, 4])
def test_arducopter_flies_the_fmu_balances_and_circles(tmp_path, speedup):
    rc, control, physics, ts = _fly(tmp_path, speedup, radio=PERFECT_LINK)
    assert rc == 0 and control["result"] == "flight complete", control
    # ArduCopter armed and entered GUIDED_NOGPS (its heartbeats)
    modes = control["vehicle_modes"]
    assert any(m["armed"] and m["custom_mode"] == GUIDED_NOGPS for m in modes), modes
    # ... and the physics' results record ArduCopter's modes from the frames it relayed
    seen = physics["autopilot_modes"]
    assert any(m["armed"] and m["mode"] == "GUIDED_NOGPS" for m in seen), seen
    _check_flight(f"ArduCopter --speedup {speedup}", control, physics, ts)
    assert physics["json"]["refused_by"] == {} and physics["json"]["lost"] == 0
    up = physics["link"]["uplink"]
    assert up["by_kind"]["SET_ATTITUDE_TARGET"]["sent"] > 40 * FLIGHT_S
    assert up["lost"] == 0 and up["mean_latency_s"] == 0.0


def _binomial_99(n: int, p: float) -> tuple[float, float]:
    """The central 99 % interval of a Binomial(n, p) count (exact)."""
    from scipy.stats import binom

    lo, hi = binom.interval(0.99, n, p)
    return float(lo), float(hi)


def test_arducopter_with_a_lossy_late_command_link_on_simulated_time(tmp_path):
    """5 % loss and 40 ms latency each way between flypend control and ArduCopter,
    through the physics' radio at --speedup 4: the uplink lost its share of the frames
    (binomial 99 %), each frame reached ArduCopter 40 ms of simulated time after it
    left the ground, within 1 ms (the wait for ArduCopter's next 1200 Hz step), and
    summary.json says how the flight ended as the controller and ArduCopter made it."""
    sc = ["--scenario", "hover"]
    radio = ("--loss", "0.05", "--latency", "0.04", "--seed", "3")
    # the heartbeat time-out is the client's wall clock, and a loaded machine runs the
    # simulation slower than real time: a lost 1 Hz heartbeat must not end the flight
    rc, control, physics, ts = _fly(
        tmp_path, 4, sc, radio, flight_s=24.0, control_extra=("--heartbeat-timeout", "10")
    )
    up, down = physics["link"]["uplink"], physics["link"]["downlink"]
    print(control["result"], physics["real_time_factor"])
    print("uplink", {k: up[k] for k in ("sent", "lost", "mean_latency_s", "handover")})
    print("downlink", {k: down[k] for k in ("sent", "lost", "mean_latency_s", "handover")})
    assert up["sent"] > 1000
    for d in (up, down):
        assert d["sent"] > 100
        lo, hi = _binomial_99(d["sent"], 0.05)
        assert lo <= d["lost_random"] <= hi, d
        assert d["lost"] == d["lost_random"]  # no outage, no queue
        assert d["mean_latency_s"] == pytest.approx(0.040, abs=1e-9)
        assert d["max_latency_s"] == pytest.approx(0.040, abs=1e-9)
        assert 0.0 <= d["handover"]["max_wait_s"] < 1e-3  # ArduCopter's 1200 Hz steps
    cmd = up["by_kind"]["SET_ATTITUDE_TARGET"]
    lo, hi = _binomial_99(cmd["sent"], 0.05)
    assert lo <= cmd["lost"] <= hi and cmd["sent"] > 40 * 20
    assert up["delivered"] == up["sent"] - up["lost"] - up["in_flight"]
    # how it ended, in both records
    seen = physics["autopilot_modes"]
    assert any(m["armed"] and m["mode"] == "GUIDED_NOGPS" for m in seen), seen
    assert physics["end"]["reason"] == "stopped"  # the test stops it when control is done
    dropped = physics["dropped_at_s"] is not None
    t_end = control["ground_time_s"] + (control["clock_base_s"] or 0.0)
    if control["result"] == "flight complete":
        assert rc == 0 and control["balanced"]
        assert physics["released_at_s"] is not None
        assert not dropped or physics["dropped_at_s"] > t_end
    else:  # the controller or ArduCopter gave up: the physics saw the same end
        assert rc != 0, control
        assert control["result"] in ("dropped", "left_offboard", "grounded", "vehicle_lost")
        if control["result"] == "dropped":
            assert dropped and physics["dropped_at_s"] <= t_end + 0.5
        if control["result"] == "left_offboard":
            assert seen[-1]["mode"] != "GUIDED_NOGPS"


_GROUND = """
import json, os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpout:127.0.0.1:14550", source_system=255)
t0 = time.monotonic(); beats = 0; cmds = 0; last_hb = -1.0
while time.monotonic() - t0 < {seconds}:
    now = time.monotonic() - t0
    if now - last_hb >= 1.0:
        m.mav.heartbeat_send(6, 8, 0, 0, 4); last_hb = now
    m.mav.set_attitude_target_send(int(now * 1e3), 1, 1, 0x80, [1, 0, 0, 0], 0, 0, 0, 0.0)
    cmds += 1
    while m.recv_match(blocking=False) is not None:
        beats += 1
    time.sleep(0.02)
print(json.dumps({{"commands": cmds, "received": beats}}))
"""


def _through_flypend_radio(tmp_path: Path, ground: str, seed: int) -> dict:
    """ArduCopter on the FMU (``flypend physics --autopilot-port none``) and ``flypend
    radio`` (5 %, 40 ms each way, wall clock) from UDP 14550 to its SERIAL0; the shell
    command ``ground`` runs against 14550; the radio's counters (radio.json) after it."""
    physics = flypend_argv(
        "physics", "ardupilot", "--autopilot-port", "none", "--mocap-port", "14660",
        "--out", "run", "--no-figures",
    )  # fmt: skip
    radio = flypend_argv(
        "radio", "udpin:127.0.0.1:14550", "tcp:127.0.0.1:5760", "--loss", "0.05",
        "--latency", "0.04", "--seed", str(seed), "--json", "radio.json",
    )  # fmt: skip
    autopilot = arducopter_on_fmu(1)
    script = (
        f"{physics} > physics.out 2>&1 &\nPH=$!\n{radio} > radio.out 2>&1 &\nRA=$!\nsleep 2\n"
        f"{autopilot} &\nAP=$!\nsleep 3\n{ground}\n"
        "kill -INT $RA; wait $RA\nkill -INT $PH; wait $PH\n"
        "kill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\nexit 0\n"
    )
    r = run_in_netns(script, tmp_path, timeout=120)
    assert (tmp_path / "radio.json").exists(), (
        r.stdout[-2000:] + (tmp_path / "radio.out").read_text()
    )
    return json.loads((tmp_path / "radio.json").read_text())


def test_arducopter_through_flypend_radio_in_wall_time_with_a_pymavlink_ground(tmp_path):
    """The same 5 % and 40 ms with ``flypend radio`` between a plain pymavlink ground
    (a 50 Hz SET_ATTITUDE_TARGET stream and heartbeats) and ArduCopter's SERIAL0,
    ArduCopter on the FMU (``flypend physics --autopilot-port none``): the radio's
    counters show the loss, and the latency on the wall clock."""
    ground = tmp_path / "ground.py"
    ground.write_text(_GROUND.format(seconds=15))
    stats = _through_flypend_radio(tmp_path, f"{sys.executable} {ground} > ground.out 2>&1", 3)
    got = json.loads((tmp_path / "ground.out").read_text().strip().splitlines()[-1])
    up, down = stats["uplink"], stats["downlink"]
    print("radio", {k: up[k] for k in ("sent", "lost", "mean_latency_s", "latency_max_s")})
    cmd = up["by_kind"]["SET_ATTITUDE_TARGET"]
    assert cmd["sent"] == got["commands"] > 400
    lo, hi = _binomial_99(cmd["sent"], 0.05)
    assert lo <= cmd["lost"] <= hi
    assert down["sent"] > 20 and got["received"] > 0  # ArduCopter answered through it
    lo, hi = _binomial_99(down["sent"], 0.05)
    assert lo <= down["lost"] <= hi
    # wall clock: 40 ms plus the delivery thread's wake-up (a loaded machine's scheduler)
    assert 0.040 <= up["mean_latency_s"] < 0.050
    assert 0.040 <= down["mean_latency_s"] < 0.050


def test_px4_iris_params_are_px4_parameters():
    """Every line of the shipped file names a parameter of this PX4 build (its metadata,
    share/parameters.json.xz) with a value in the parameter's range."""
    import lzma

    meta = px4().parent / "share" / "parameters.json.xz"
    if not meta.is_file():
        pytest.skip(f"no PX4 parameter metadata at {meta}")
    known = {p["name"]: p for p in json.loads(lzma.open(meta).read())["parameters"]}
    params = px4_params(PX4_IRIS_PARAMS)
    assert params
    for name, value in params.items():
        assert name in known, name
        lo, hi = known[name].get("min", -math.inf), known[name].get("max", math.inf)
        assert lo <= value <= hi, (name, value, lo, hi)


def test_px4_params_refuses_a_bad_line(tmp_path):
    f = tmp_path / "bad.params"
    f.write_text("# fine\nMC_ROLLRATE_P 0.4\nMC_ROLLRATE_I\n")
    with pytest.raises(ValueError, match=r"bad.params:3"):
        px4_params(f)


def test_px4_flies_the_fmu_balances_and_circles(tmp_path):
    px = px4_on_fmu(tmp_path)
    n = px.instance
    physics = flypend_argv(
        "physics", "px4", *SC, *PERFECT_LINK, "--port", str(4560 + n), "--mocap-port", "14660",
        "--out", "run", "--no-figures", "--max-speed", "1",  # real time: see the README
        # PX4's offboard link (it sends from 14580 + n to 14540 + n) through the radio
        "--autopilot-port", f"udpin:127.0.0.1:{14540 + n}", "--system", str(n + 1),
    )  # fmt: skip
    autopilot = px.start(px4_param_env(PX4_IRIS_PARAMS))
    keep_full = f"sleep 2\n{px.keep_battery_full()}"
    control = flypend_argv(
        "control", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:14550",
        "--vehicle-system", str(n + 1), "--mocap", "udpout:127.0.0.1:14660",
        "--tick-clock", "stamps", *SC, "--duration", str(FLIGHT_S), "--wait", "90",
    )  # fmt: skip
    script = flight_script(physics, autopilot, control, keep_full + " > param.log 2>&1\n")
    r = run_in_netns(script, tmp_path, timeout=240)
    rc, control, physics, ts = flight_results(tmp_path, r)
    assert rc == 0 and control["result"] == "flight complete", control
    modes = control["vehicle_modes"]
    assert any(m["armed"] and (m["custom_mode"] >> 16) & 0xFF == 6 for m in modes), modes
    _check_flight("PX4", control, physics, ts)
    assert physics["steps"]["answered"] > 0.99 * sum(physics["steps"].values())
    seen = physics["autopilot_modes"]
    assert any(m["armed"] and m["mode"] == "OFFBOARD" for m in seen), seen
    up = physics["link"]["uplink"]
    assert up["by_kind"]["SET_ATTITUDE_TARGET"]["sent"] > 40 * FLIGHT_S
    # delivered at PX4's next 250 Hz sensor step
    assert 0.0 <= up["handover"]["max_wait_s"] < 0.004 + 1e-9
    # PX4's own ground-station link (from 18570 + n to 14550) never took the radio port
    assert physics["udp"]["radio"]["peer_changes"] == 1


def _mavproxy() -> str | None:
    import os
    import shutil

    return os.environ.get("MAVPROXY") or shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed (pip install '.[gcs]')")
def test_mavproxy_flies_arducopter_through_flypend_radio(tmp_path):
    """MAVProxy as the ground, ``flypend radio`` (5 %, 40 ms, wall clock) to ArduCopter's
    SERIAL0, ArduCopter on the FMU: MAVProxy finds the vehicle through the radio, and
    ArduCopter's heartbeats and telemetry lose their share."""
    gcs = (
        f"MAVLINK20=1 PYTHONUNBUFFERED=1 timeout -s INT 20 {_mavproxy()} "
        "--master=udpout:127.0.0.1:14550 --non-interactive --daemon --default-modules= "
        f"--state-basedir {tmp_path} > mavproxy.out 2>&1"
    )
    stats = _through_flypend_radio(tmp_path, gcs, seed=5)
    out = (tmp_path / "mavproxy.out").read_text()
    assert "Detected vehicle 1:1" in out, out[-2000:]
    up, down = stats["uplink"], stats["downlink"]
    print("mavproxy radio", {k: (up[k], down[k]) for k in ("sent", "lost", "mean_latency_s")})
    assert up["by_kind"]["HEARTBEAT"]["sent"] >= 10  # MAVProxy's, 1 Hz
    # ArduCopter's 1 Hz heartbeats, and what it streams (MAVProxy asks once, lossily)
    assert down["by_kind"]["HEARTBEAT"]["sent"] >= 10
    for d in (up, down):
        lo, hi = _binomial_99(d["sent"], 0.05)
        assert lo <= d["lost"] <= hi
        assert 0.040 <= d["mean_latency_s"] < 0.050
