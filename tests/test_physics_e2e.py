"""The FMU (motors actuation) as the physics of the real ArduCopter SITL, flown by
``flypend control`` (see tests/autopilots.py for the binaries and the namespace).

``arducopter --model JSON:127.0.0.1`` + ``flypend physics ardupilot`` + ``flypend
control --autopilot ardupilot --mocap udpout:127.0.0.1:N --tick-clock stamps``, all in
one private network namespace: it arms, enters GUIDED_NOGPS and takes off, the hand
places the pendulum after a steady hover, balancing engages and holds for 20 s or more
under 10 degrees, then the paper's R = 0.1 m circle for two laps or more without a
drop; at ArduPilot --speedup 1 and at a higher speed-up.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from autopilots import ARDUCOPTER_PARM, REPO, arducopter, copter_parm, flypend_argv, run_in_netns

from flypend.harness.results import read_timeseries

JSON_PARM = REPO / "docs" / "autopilots" / "arducopter-json.parm"
CIRCLE_START = 34.0  # ground time [s]: take-off and 20 s of balancing come first
FLIGHT_S = 40.0  # in GUIDED_NOGPS: the circle runs for the last ~7 s (4 laps)
GUIDED_NOGPS = 20


def _fly(tmp_path: Path, speedup: int) -> tuple[int, dict, dict, object]:
    binary = arducopter()
    parm = copter_parm(binary)
    sc = ["--scenario", "circle", "--set", f"controller.circle_start={CIRCLE_START}"]
    physics = flypend_argv(
        "physics", "ardupilot", *sc, "--mocap-port", "14660", "--out", "run", "--no-figures"
    )
    control = flypend_argv(
        "control", "--autopilot", "ardupilot", "--connect", "tcp:127.0.0.1:5760",
        "--mocap", "udpout:127.0.0.1:14660", "--tick-clock", "stamps", *sc,
        "--duration", str(FLIGHT_S), "--wait", "90",
    )  # fmt: skip
    script = (
        f"{physics} > physics.out 2>&1 &\nPH=$!\nsleep 2\n"
        f"{binary} --model JSON:127.0.0.1 --speedup {speedup} "
        f"--defaults {parm},{ARDUCOPTER_PARM},{JSON_PARM} -I0 > arducopter.log 2>&1 &\n"
        "AP=$!\nsleep 1\n"
        f"{control} > control.out 2>&1\necho $? > control.rc\n"
        "kill -INT $PH; wait $PH\n"
        "kill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\nexit 0\n"
    )
    r = run_in_netns(script, tmp_path, timeout=150 + 120 / speedup)
    out = (tmp_path / "control.out").read_text() if (tmp_path / "control.out").exists() else ""
    assert (tmp_path / "control.rc").exists(), r.stdout[-3000:] + out[-3000:]
    lines = [ln for ln in out.splitlines() if ln.startswith("control stats ")]
    assert lines, out[-3000:]
    phys = tmp_path / "run" / "summary.json"
    assert phys.exists(), (tmp_path / "physics.out").read_text()[-3000:]
    return (
        int((tmp_path / "control.rc").read_text()),
        json.loads(lines[-1][len("control stats ") :]),
        json.loads(phys.read_text()),
        read_timeseries(tmp_path / "run" / "timeseries.csv"),
    )


@pytest.mark.parametrize("speedup", [1, 4])
def test_arducopter_flies_the_fmu_balances_and_circles(tmp_path, speedup):
    rc, control, physics, ts = _fly(tmp_path, speedup)
    assert rc == 0 and control["result"] == "flight complete", control
    # ArduCopter armed and entered GUIDED_NOGPS (its heartbeats)
    modes = control["vehicle_modes"]
    assert any(m["armed"] and m["custom_mode"] == GUIDED_NOGPS for m in modes), modes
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
        f"ArduCopter --speedup {speedup}: balanced {t_circle - released:.1f} s, max angle "
        f"{angle.max():.2f} deg, {laps:.1f} laps of R = {radius:.3f} m, real-time factor "
        f"{physics['real_time_factor']:.2f}"
    )
    assert laps >= 2.0
    assert radius == pytest.approx(0.1, abs=0.02)
    assert physics["json"]["refused_by"] == {} and physics["json"]["lost"] == 0
