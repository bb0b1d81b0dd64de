"""ArduCopter on the FMU without GPS, its position from the motion capture (skipped
without the binary; in a private network namespace, tests/support/autopilots.py).

``flypend physics ardupilot`` (the FMU, its 200 Hz motion capture on UDP 14660),
``arducopter --model JSON`` with docs/autopilots/arducopter-mocap.parm (ExternalNav,
GPS1_TYPE 0), ``flypend forward-pose`` from the physics' mocap port to ArduCopter's
serial 1, and a small ground station (tests/support/ap_mocap_pilot.py) on serial 0 that takes
off to 1 m in GUIDED, a mode that needs a position. ArduCopter reports that its EKF
uses external navigation, and its LOCAL_POSITION_NED follows the FMU's truth within
2 cm at rest and in hover. The two clocks are aligned by the motor ramp after arming
(the same command seen on both sides), independently of the estimate.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from autopilots import REPO, arducopter, copter_parm, flypend_argv, run_in_netns
from locations import SUPPORT

from flypend.harness.results import read_timeseries

DOCS = REPO / "docs" / "autopilots"
PARMS = ("arducopter-flypend.parm", "arducopter-json.parm", "arducopter-mocap.parm")
PILOT = SUPPORT / "ap_mocap_pilot.py"
TOL_M = 0.02
RECORD_S = 10.0


def _clock_offset(servo: list[dict], t: np.ndarray, motor1: np.ndarray) -> float:
    """Physics time minus ArduPilot time [s]: where each side has motor 1 at the same
    command on the idle ramp after arming (ArduPilot's PWM 1005-1100, the FMU's input)."""
    pwm = np.array([r["pwm"] for r in servo], float)
    t_ap = np.array([r["servo_us"] for r in servo]) * 1e-6
    ramp = (pwm > 1005) & (pwm < 1100)
    first = np.argmax(motor1 > 0)
    window = (motor1 > 0) & (t < t[first] + 1.0)
    t_phys = np.interp((pwm[ramp] - 1000.0) / 1000.0, motor1[window], t[window])
    return float(np.median(t_phys - t_ap[ramp]))


def test_arducopter_fuses_the_forwarded_pose_and_follows_the_truth(tmp_path):
    binary = arducopter()
    parm = copter_parm(binary)
    physics = flypend_argv(
        "physics", "ardupilot", "--scenario", "hover", "--mocap-port", "14660",
        "--out", "run", "--no-figures", "--autopilot-port", "none",  # the pilot has SERIAL0
    )  # fmt: skip
    forward = flypend_argv(
        "forward-pose", "--connect", "tcp:127.0.0.1:5762", "--autopilot", "ardupilot",
        "--mocap", "udpout:127.0.0.1:14660",
    )  # fmt: skip
    defaults = ",".join([str(parm), *(str(DOCS / p) for p in PARMS)])
    script = (
        f"{physics} > physics.out 2>&1 &\nPH=$!\nsleep 2\n"
        f"{binary} --model JSON:127.0.0.1 --speedup 1 -I0 --defaults {defaults} "
        "> arducopter.log 2>&1 &\nAP=$!\nsleep 1\n"
        f"{sys.executable} {PILOT} {RECORD_S} > pilot.out 2>&1 &\nPI=$!\nsleep 2\n"
        f"{forward} > forward.out 2>&1 &\nFW=$!\n"
        "wait $PI\necho $? > pilot.rc\n"
        "kill -INT $FW; wait $FW\necho $? > forward.rc\n"
        "kill -INT $PH; wait $PH\nkill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\nexit 0\n"
    )
    r = run_in_netns(script, tmp_path, timeout=240)
    pilot = (tmp_path / "pilot.out").read_text()
    forward_out = (tmp_path / "forward.out").read_text()
    assert (tmp_path / "pilot.rc").read_text().strip() == "0", pilot[-3000:] + r.stdout[-2000:]
    assert "EKF3 IMU0 is using external nav data" in pilot
    assert (tmp_path / "forward.rc").read_text().strip() == "0", forward_out[-2000:]
    stats = json.loads(forward_out.rsplit("forward-pose stats ", 1)[1].splitlines()[0])
    assert stats["origin_confirmed"] and stats["poses_sent"] > 200

    ts = read_timeseries(tmp_path / "run" / "timeseries.csv")
    t = np.asarray(ts["t"])
    truth = np.c_[ts["x"], ts["y"], ts["z"]]
    rows = [json.loads(line) for line in (tmp_path / "lpos.jsonl").read_text().splitlines()]
    offset = _clock_offset([r for r in rows if "servo_us" in r], t, np.asarray(ts["in_omega_x"]))
    assert abs(offset) < 0.02, offset  # the JSON back-end keeps the clocks together
    lpos = [r for r in rows if "t_ms" in r]
    tl = np.array([r["t_ms"] * 1e-3 for r in lpos]) + offset
    ned = np.array([r["ned"] for r in lpos])
    est = np.c_[ned[:, 1], ned[:, 0], -ned[:, 2]]  # NED -> O
    ref = np.c_[[np.interp(tl, t, truth[:, i]) for i in range(3)]].T
    err = np.linalg.norm(est - ref, axis=1)
    z = ref[:, 2]
    at_rest = np.array([r["state"] != "record" for r in lpos]) & (z < 0.005)
    reached = tl[np.argmax(z > 0.95)] if (z > 0.95).any() else np.inf
    hover = tl > reached + 1.0
    climb = ~at_rest & ~hover & (tl > tl[at_rest].max() if at_rest.any() else True)
    print(
        f"clock offset {offset * 1e3:.1f} ms; max error at rest {err[at_rest].max() * 100:.2f} "
        f"cm ({at_rest.sum()} samples), climbing {err[climb].max() * 100:.2f} cm, hovering "
        f"{err[hover].max() * 100:.2f} cm ({hover.sum()} samples)"
    )
    assert at_rest.sum() >= 10 and hover.sum() >= 50
    assert err[at_rest].max() < TOL_M
    assert err[hover].max() < TOL_M
    # in the 0.7 m/s climb the estimate leads the truth by 25-40 ms (measured here, for
    # VISO_DELAY_MS 0 to 60): 2.4-3.8 cm
    assert err[climb].max() < 0.05
