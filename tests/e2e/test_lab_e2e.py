"""The motion-capture room with the real autopilots on the FMU, no GPS (skipped without
the binaries; each in a private network namespace, tests/support/autopilots.py).

Each test is one flight of ``flypend physics`` (the FMU, no GPS, no pendulum placed:
``--steady`` longer than the flight), the autopilot with its docs/autopilots/ mocap
parameters, ``flypend forward-pose`` as a process of its own (the physics' motion
capture into the autopilot's estimator), ``tests/support/lpos_recorder.py`` on a link of its own
(LOCAL_POSITION_NED, modes, texts, estimator flags), and ``flypend control
--pose-source vehicle`` (the autopilot's own estimate of the fused pose); the truth is
the physics' time series:

- PX4 (twice): it has no global position, so the client requests OFFBOARD first and
  arms in it (PX4 arms in its current mode, on the ground LOITER, which needs one);
  EKF2 fuses the external position, height, velocity and yaw; LOCAL_POSITION_NED
  follows the truth within 2 cm; the hover holds within 2 cm of the set point. Once
  ``--land-on-exit`` lands it within 0.3 m horizontally of where LAND began; once the
  setpoint stream stops mid-hover and PX4's offboard-loss failsafe (px4-mocap.params)
  lands it within 0.3 m of where it was.
- ArduCopter: it uses external navigation (its STATUSTEXT); the hover holds within 2
  cm; the stream stops mid-hover and its failsafe (arducopter-mocap.parm: GUID_TIMEOUT,
  then FS_GCS_ENABLE 5, LAND) lands it within 0.3 m of where it was.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from autopilots import (
    DOCS,
    PX4_IRIS_PARAMS,
    arducopter_on_fmu,
    flypend_argv,
    px4_on_fmu,
    px4_param_env,
    run_in_netns,
)
from locations import SUPPORT

from flypend.harness.results import read_timeseries
from flypend.link.vehicle_status import ESTIMATOR_FLAG_NAMES

_FLAG = {name: bit for bit, name in ESTIMATOR_FLAG_NAMES.items()}
POS_HORIZ_ABS, POS_HORIZ_REL, CONST_POS = (
    _FLAG[n] for n in ("pos_horiz_abs", "pos_horiz_rel", "const_pos_mode")
)

RECORDER = SUPPORT / "lpos_recorder.py"
SETPOINT = np.array([0.0, 0.0, 1.0])  # the hover scenario's [m, O]
TOL_M = 0.02  # the issue's: estimate against truth, and the hover hold
LAND_TOL_M = 0.3  # the issue's: touchdown from where the landing began, horizontally
LANDED_TOL_M = 0.10  # the estimate on the ground after the touchdown (0.6-5.2 cm seen)
SETTLE_S = 10.0  # after offboard: lift-off and settling, as tests/e2e/test_autopilot_e2e.py
HOLD_S = 8.0
NO_PENDULUM = ("--steady", "1000")  # the hand never places it: the quad alone hovers
# real time: --pose-source vehicle ticks on the wall clock (--tick-clock stamps needs
# the motion capture), so at a speed-up the ground's 1 Hz heartbeat would come more
# than FS_GCS_TIMEOUT (2 s) of ArduCopter's time apart, and its failsafe would fly
AP_SPEEDUP = 1
PX4_AUTO_LAND = (4 << 16) | (6 << 24)  # HEARTBEAT custom_mode
#: flypend control's options in both flights: the vehicle's estimate, and the margin
#: tests/e2e/test_autopilot_e2e.py gives PX4 SIH for its late stamps (ArduCopter on the FMU
#: too runs behind real time in spells on a loaded machine: 0.8x seen, and without it
#: one flight of three ended as pose_jumps)
CONTROL = (
    "--pose-source", "vehicle", "--set", "controller.modes.mocap_timeout=0.3",
    "--duration", str(SETTLE_S + HOLD_S + 2.0), "--wait", "90", "--log", "control.csv",
)  # fmt: skip
PX4_SETTLE_S = 5.0  # [s, wall] from the pose's first forwarding to the flight
LANDING_WAIT_S = 40.0  # [s, wall] for the autopilot's own landing after the flight


_WAIT_DISARMED = """
import json, sys, time
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    with open("rec.jsonl") as f:
        armed = [json.loads(ln)["armed"] for ln in f if '"HEARTBEAT"' in ln and ln.endswith("\\n")]
    if True in armed and not armed[-1]:
        sys.exit(0)
    time.sleep(0.5)
sys.exit(1)
"""


def _wait_disarmed(seconds: float) -> str:
    """A shell line: wait until the recorder saw the vehicle armed and then disarmed, up
    to ``seconds`` of wall time."""
    import shlex

    return shlex.join([sys.executable, "-c", _WAIT_DISARMED, str(seconds)]) + "\n"


def _after_the_flight() -> str:
    """The script's end once control.rc is written: wait for the autopilot to disarm
    itself or be disarmed, then stop the recorder ($RE), forward-pose ($FW, its exit
    code in forward.rc), the physics ($PH, results written) and the autopilot ($AP)."""
    return (
        _wait_disarmed(LANDING_WAIT_S)
        + "sleep 1\nkill -TERM $RE; kill -INT $FW; wait $FW\necho $? > forward.rc\n"
        + "kill -INT $PH; wait $PH\nkill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\nexit 0\n"
    )


def _out(tmp_path: Path, name: str) -> str:
    p = tmp_path / name
    return p.read_text() if p.exists() else ""


def _stats(text: str, prefix: str) -> dict:
    lines = [ln for ln in text.splitlines() if ln.startswith(prefix)]
    assert lines, text[-3000:]
    return json.loads(lines[-1][len(prefix) :])


def _recorded(tmp_path: Path) -> list[dict]:
    rows = []
    for line in _out(tmp_path, "rec.jsonl").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # the last line, cut by the recorder's kill
            pass
    return rows


def _truth(tmp_path: Path):
    """The FMU's time [s], position [m, O] and the time its motors first turned (armed)."""
    ts = read_timeseries(tmp_path / "run" / "timeseries.csv")
    t = np.asarray(ts["t"])
    return (
        t,
        np.c_[ts["x"], ts["y"], ts["z"]],
        float(t[np.argmax(np.asarray(ts["in_omega_x"]) > 0)]),
    )


def _at(t: np.ndarray, truth: np.ndarray, when) -> np.ndarray:
    return np.c_[[np.interp(when, t, truth[:, i]) for i in range(3)]].T


def _hold_window(control: dict) -> tuple[float, float]:
    """HOLD_S after SETTLE_S in offboard [s, physics time = ground time + clock base]."""
    t0 = control["offboard_at_s"] + SETTLE_S + control["clock_base_s"]
    t_end = control["ground_time_s"] + control["clock_base_s"]
    assert t_end >= t0 + HOLD_S, (t0, t_end)
    return t0, t0 + HOLD_S


def _hold(t, truth, control: dict) -> float:
    """Largest distance [m] of the true position from the set point in the hold window."""
    t0, t1 = _hold_window(control)
    w = (t >= t0) & (t <= t1)
    return float(np.linalg.norm(truth[w] - SETPOINT, axis=1).max())


def _flight(t, truth) -> tuple[float, float]:
    """Lift-off and first touchdown [s] (the centre of mass 5 mm above the ground)."""
    up = truth[:, 2] > 0.005
    k0 = int(np.argmax(up))
    k1 = k0 + int(np.argmax(~up[k0:]))
    assert up[k0] and not up[k1], "no flight, or no touchdown"
    return float(t[k0]), float(t[k1])


def _landing(t, truth, t_from: float) -> tuple[float, float, float, float]:
    """Horizontal distances [m] of the first touchdown after ``t_from`` and of the final
    rest from the position at ``t_from``; the final height [m]; the highest point [m]
    after the first touchdown (a hop: the autopilot took off again)."""
    start = _at(t, truth, [t_from])[0]
    down = int(np.argmax((t > t_from) & (truth[:, 2] <= 0.005)))
    end = truth[-1]
    return (
        float(np.hypot(*(truth[down, :2] - start[:2]))),
        float(np.hypot(*(end[:2] - start[:2]))),
        float(end[2]),
        float(truth[down:, 2].max()),
    )


def _lpos_error(rows: list[dict], t, truth, offset_s: float, since: float, hold):
    """LOCAL_POSITION_NED (NED -> O) against the truth at its time (autopilot time +
    ``offset_s`` [s]) from ``since`` [s, physics time]: errors [m] on the ground before
    the lift-off, in the ``hold`` window (t0, t1) [s], otherwise in the air until the
    first touchdown (the climb, settling, the landing), and on the ground after it
    (within the truth's time)."""
    lpos = [r for r in rows if r["kind"] == "LOCAL_POSITION_NED"]
    tl = np.array([r["t_ms"] * 1e-3 for r in lpos]) + offset_s
    ned = np.array([r["ned"] for r in lpos])
    est = np.c_[ned[:, 1], ned[:, 0], -ned[:, 2]]
    lift, down = _flight(t, truth)
    keep = (tl >= since) & (tl <= t[-1])
    tl, est = tl[keep], est[keep]
    err = np.linalg.norm(est - _at(t, truth, tl), axis=1)
    at_rest = tl < lift
    hover = (tl >= hold[0]) & (tl <= hold[1])
    landed = tl >= down
    return err[at_rest], err[hover], err[~at_rest & ~hover & ~landed], err[landed]


@pytest.mark.parametrize("ending", ["land_on_exit", "stream_stops"])
def test_px4_arms_in_offboard_without_gps_fuses_the_pose_holds_and_lands(tmp_path, ending):
    """``flypend forward-pose`` forwards the pose, started before the flight (EKF2's
    height settles first). ``land_on_exit``: the client commands LAND at the end;
    ``stream_stops``: the flight ends with no exit step: the setpoints stop mid-hover
    and PX4's offboard loss (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 4: land, px4-mocap.params)
    lands it, the pose still flowing.

    The client's own ``--forward-pose`` starts forwarding only when its flight starts,
    with EKF2's height still settling at the arming: one such flight here held 25 cm
    off, so it is not flown here (unit tests: tests/harness/live/test_control_lab.py)."""
    land_on_exit = ending == "land_on_exit"
    px = px4_on_fmu(tmp_path)
    n, wd = px.instance, px.wd
    sysid = n + 1
    physics = flypend_argv(
        "physics", "px4", "--no-gps", "--scenario", "hover", *NO_PENDULUM,
        "--port", str(4560 + n), "--mocap-port", "14660", "--autopilot-port", "none",
        "--max-speed", "1", "--out", "run", "--no-figures",
    )  # fmt: skip
    env = px4_param_env(PX4_IRIS_PARAMS) + " " + px4_param_env(DOCS / "px4-mocap.params")
    autopilot = px.start(env)
    forward = flypend_argv(
        "forward-pose", "--autopilot", "px4", "--system", str(sysid),
        # PX4's onboard payload link (it sends to 14030 + instance; 4 kB/s out)
        "--connect", f"udpin:127.0.0.1:{14030 + n}", "--mocap", "udpout:127.0.0.1:14660",
        # O's y axis is the simulation's north; in LOCAL_FRD EKF2 (no magnetometer)
        # fuses the yaw but never aligns its heading, and refuses arming
        "--frame", "ned",
    )  # fmt: skip
    # PX4's ground-station link (from 18570 + instance to 14550)
    recorder = f"{sys.executable} {RECORDER} udpin:127.0.0.1:14550 rec.jsonl 300 {sysid}"
    events = px.script.parent / "share" / "all_events.json.xz"
    control = flypend_argv(
        "control", "--autopilot", "px4", "--connect", f"udpin:127.0.0.1:{14540 + n}",
        "--vehicle-system", str(sysid), *CONTROL,
        *(("--px4-events", str(events)) if events.exists() else ()),
        *(("--land-on-exit",) if land_on_exit else ()),
    )  # fmt: skip
    run = (
        f"{physics} > physics.out 2>&1 &\nPH=$!\nsleep 2\n{autopilot} &\nAP=$!\nsleep 2\n"
        f"{px.keep_battery_full()} > param.log 2>&1\n"
        f"{recorder} > rec.out 2>&1 &\nRE=$!\n{forward} > forward.out 2>&1 &\nFW=$!\n"
        # EKF2's height settles after boot (2-4 cm off at 1 s, then about 0.6 cm/s
        # closer; the arming check passes at once): the flight starts with it settled
        f"sleep {PX4_SETTLE_S:g}\n"
        f"{control} > control.out 2>&1 &\nCO=$!\nsleep 15\n"
        f"(cd {wd} && px4-listener --instance {n} estimator_status_flags) > ekf.txt 2>&1\n"
        "wait $CO\necho $? > control.rc\n" + _after_the_flight()
    )
    r = run_in_netns(run, tmp_path, timeout=240)
    out = _out(tmp_path, "control.out")
    assert _out(tmp_path, "control.rc").strip() == "0", out[-4000:] + r.stdout[-2000:]
    control = _stats(out, "control stats ")
    assert control["result"] == "flight complete"
    assert "PX4 has no global position: requesting OFFBOARD first, then arming in it" in out
    if land_on_exit:
        assert control["exit_steps"][-1] == "disarmed" and "landed" in control["exit_steps"]
    else:
        assert control["exit_steps"] == []
    fw = _stats(_out(tmp_path, "forward.out"), "forward-pose stats ")
    assert fw["poses_sent"] > 500, fw
    rows = _recorded(tmp_path)
    # PX4 1.17 sends no text or event when EKF2 starts fusing external vision (its
    # event metadata has them for GNSS only): it says so in its estimator's flags, on
    # its console (cs_ev_*, read mid-flight) and in ESTIMATOR_STATUS: a relative
    # horizontal position, no absolute one, with GPS, magnetometer and barometer off
    ekf = _out(tmp_path, "ekf.txt")
    for flag in ("cs_ev_pos", "cs_ev_hgt", "cs_ev_vel", "cs_ev_yaw", "cs_yaw_align"):
        assert f"{flag}: True" in ekf, ekf[-3000:]
    for flag in ("cs_gnss_pos", "cs_baro_hgt", "cs_mag_hdg", "cs_constant_pos"):
        assert f"{flag}: False" in ekf, ekf[-3000:]
    est = [r for r in rows if r["kind"] == "ESTIMATOR_STATUS"]
    assert est and not any(r["flags"] & POS_HORIZ_ABS for r in est), est[:5]
    assert any(r["flags"] & POS_HORIZ_REL and not r["flags"] & CONST_POS for r in est), est

    # the clocks: PX4's is HIL_SENSOR's time, one physics step (4 ms) after the state
    # it describes (flypend.harness.live.physics.Px4Server)
    # on the ground from the arming (the motors turn) on
    t, truth, armed = _truth(tmp_path)
    rest, hover, moving, landed = _lpos_error(rows, t, truth, -0.004, armed, _hold_window(control))
    hold = _hold(t, truth, control)
    land_at = control["ground_time_s"] + control["clock_base_s"]
    dist, rest_dist, z_end, hop = _landing(t, truth, land_at)
    print(
        f"PX4 LOCAL_POSITION_NED - truth: at rest max {rest.max() * 100:.2f} cm "
        f"({rest.size}), in hover max {hover.max() * 100:.2f} cm ({hover.size}), climbing "
        f"and landing max {moving.max() * 100:.2f} cm; hold {hold * 100:.2f} cm; "
        f"touchdown {dist * 100:.1f} cm from where the stream stopped ({ending}), at rest "
        f"{rest_dist * 100:.1f} cm; highest after the touchdown {hop * 100:.1f} cm; "
        f"on the ground after it max {landed.max() * 100:.2f} cm ({landed.size})"
    )
    assert rest.size >= 3 and hover.size >= 50  # arming to lift-off: 0.1-0.2 s
    assert hover.max() < TOL_M
    assert rest.max() < TOL_M and moving.max() < TOL_M
    assert hold < TOL_M
    # after the touchdown the estimate stays on the ground and PX4 there: before the
    # FMU's ground was a damper (README) its estimate sank by 0.6-2.4 m, and PX4 at
    # times took off again (to 0.8-2.6 m)
    assert landed.size >= 50 and landed.max() < LANDED_TOL_M
    assert hop < 0.01
    assert z_end < 0.01 and dist < LAND_TOL_M and rest_dist < LAND_TOL_M
    # PX4 landed (AUTO.LAND: main mode 4, sub mode 6), then was disarmed (by the
    # client's exit step, or by itself: COM_DISARM_LAND)
    modes = [(r["mode"], r["armed"]) for r in rows if r["kind"] == "HEARTBEAT"]
    assert (PX4_AUTO_LAND, True) in modes and not modes[-1][1], modes[-20:]


def test_arducopter_holds_on_the_fused_pose_and_its_failsafe_lands_where_it_was(tmp_path):
    physics = flypend_argv(
        "physics", "ardupilot", "--scenario", "hover", *NO_PENDULUM, "--mocap-port", "14660",
        "--out", "run", "--no-figures",
    )  # fmt: skip
    # arducopter-sweep.parm: physics at 800 Hz, no dataflash log; at SITL's 1200 Hz a
    # machine at load 10-13 ran the flight at 0.5x real time in spells, and the pose
    # stamps' stalls ended two flights as pose_jumps
    autopilot = arducopter_on_fmu(
        AP_SPEEDUP, DOCS / "arducopter-sweep.parm", DOCS / "arducopter-mocap.parm"
    )
    forward = flypend_argv(
        "forward-pose", "--connect", "tcp:127.0.0.1:5762", "--autopilot", "ardupilot",
        "--mocap", "udpout:127.0.0.1:14660",
    )  # fmt: skip
    recorder = f"{sys.executable} {RECORDER} tcp:127.0.0.1:5763 rec.jsonl 300"  # SERIAL2
    control = flypend_argv(
        "control", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:14550",
        *CONTROL,
    )  # fmt: skip
    run = (
        f"{physics} > physics.out 2>&1 &\nPH=$!\nsleep 2\n{autopilot} &\nAP=$!\nsleep 1\n"
        f"{recorder} > rec.out 2>&1 &\nRE=$!\n{forward} > forward.out 2>&1 &\nFW=$!\n"
        # the flight ends with no exit step: the stream stops mid-hover
        f"{control} > control.out 2>&1\necho $? > control.rc\n" + _after_the_flight()
        # GUID_TIMEOUT 1 s, FS_GCS_TIMEOUT 2 s, LAND from 1 m at 0.5 m/s, the disarm
    )
    r = run_in_netns(run, tmp_path, timeout=180)
    out = _out(tmp_path, "control.out")
    assert _out(tmp_path, "control.rc").strip() == "0", out[-4000:] + r.stdout[-2000:]
    control = _stats(out, "control stats ")
    assert control["result"] == "flight complete" and control["exit_steps"] == []
    rows = _recorded(tmp_path)
    texts = [r["text"] for r in rows if r["kind"] == "STATUSTEXT"]
    assert "EKF3 IMU0 is using external nav data" in texts, texts
    fw = _stats(_out(tmp_path, "forward.out"), "forward-pose stats ")
    assert _out(tmp_path, "forward.rc").strip() == "0" and fw["origin_confirmed"], fw
    t, truth, _ = _truth(tmp_path)
    hold = _hold(t, truth, control)
    # after the stream: LAND (ArduCopter mode 9), then disarmed, on the ground
    stop = control["ground_time_s"] + control["clock_base_s"]
    beats = [r for r in rows if r["kind"] == "HEARTBEAT"]
    modes = [(r["mode"], r["armed"]) for r in beats]
    assert (9, True) in modes and modes[-1] == (9, False), modes[-20:]
    dist, rest_dist, z_end, hop = _landing(t, truth, stop)
    print(
        f"ArduCopter hold {hold * 100:.2f} cm; the stream stopped at {stop:.2f} s, touchdown "
        f"{dist * 100:.1f} cm from there, at rest {rest_dist * 100:.1f} cm, highest after "
        f"the touchdown {hop * 100:.1f} cm; texts after: "
        f"{[x for x in texts if 'ailsafe' in x or 'Land' in x or 'isarm' in x]}"
    )
    assert hold < TOL_M
    assert z_end < 0.01 and dist < LAND_TOL_M and rest_dist < LAND_TOL_M
