"""SITL across processes: ``flypend sitl`` and ``flypend control`` on loopback UDP.

Each test starts its children as separate processes (``python -m flypend.harness``)
on ports chosen by the OS (``--port 0``; the SITL prints the port it bound) and
kills them in a fixture whatever happens. The user-side clients are plain
pymavlink scripts run with ``MAVLINK20=1``, as a user would write them.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import time

import pytest
from processes import Child, run_script, start_flypend, stats_of

#: The SITL's hand places the pendulum at 1 s (the vehicle side's setting: flypend control
#: refuses it).
HAND = ("--set", "hand.place_at_s=1.0")


def _event_time(child: Child, text: str) -> float:
    """Vehicle time [s] of the SITL's first event line containing ``text``."""
    for line in child.lines:
        m = re.match(r"\[sitl +([\d.]+)\] (.*)", line)
        if m and text in m.group(2):
            return float(m.group(1))
    raise AssertionError(f"no SITL event {text!r}")


def _flight_ok(
    flight: dict, control_stats: dict, result: str = "flight complete", wall_clock: bool = False
) -> None:
    """Check a balanced flight: ``flight`` is the SITL's flight record (in lockstep
    ``stats["at_last_step"]``, the flight when the controller stopped). On the wall
    clock a client starved of CPU may miss the mocap timeout and pass NO_MOCAP on
    its way back to BALANCING (the designed reaction to a gap), so those spells are
    left out of the modes compared."""
    assert control_stats["result"] == result
    assert control_stats["balanced"], control_stats["modes"]
    modes = control_stats["modes"]
    if wall_clock:
        kept = [m for m in modes if m != "NO_MOCAP"]
        modes = [m for i, m in enumerate(kept) if i == 0 or kept[i - 1] != m]
        assert control_stats["modes"][-1] == "BALANCING", control_stats["modes"]
    assert modes[-3:] == ["WAITING", "SETTLING", "BALANCING"], control_stats["modes"]
    assert flight["pendulum_released"] and not flight["pendulum_dropped"]
    # held at 0.0255 rad; balanced, it never leans further than twice that
    assert flight["max_angle_after_release_rad"] < 0.05


# --- the hover scenario across the process boundary -------------------------------------


def test_hover_balances_in_lockstep_across_processes_signed(procs, tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text(os.urandom(32).hex())
    # a long lockstep timeout: the clock never runs free between the flight and SIGTERM
    sitl, port = procs.sitl("--lockstep", "--lockstep-timeout", "30", "--signing-key", str(keyfile))
    log = tmp_path / "control.csv"
    ctl = procs.control(port, "--duration", "6", "--signing-key", str(keyfile), "--log", str(log))
    assert ctl.finish(timeout=60, sig=None) == 0
    cstats = stats_of(ctl, "control stats ")
    import csv

    from flypend.harness.live.control_client import LOG_COLUMNS

    with open(log) as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == LOG_COLUMNS and len(rows) - 1 == cstats["ticks"]
    col = {c: i for i, c in enumerate(LOG_COLUMNS)}
    t = [float(r[col["t"]]) for r in rows[1:]]
    assert t == pytest.approx([0.02 * k for k in range(len(t))], abs=1e-9)  # lockstep grid
    last = rows[-1]
    assert float(last[col["est_z"]]) == pytest.approx(1.0, abs=0.02)  # hover at the setpoint
    assert float(last[col["cmd_a"]]) == pytest.approx(9.81, abs=0.3)
    assert last[col["vehicle_offboard"]] == "1"
    sitl.wait_for(r"hand: released the pendulum", timeout=5)
    assert sitl.finish(timeout=10) == 0
    sstats = stats_of(sitl)
    _flight_ok(sstats["at_last_step"], cstats)
    assert cstats["lockstep"] is True
    # one plant step of one command period per command received, nothing else
    assert sstats["lockstep_steps"] == cstats["ticks"]
    # every signed frame verified, both ways
    assert sstats["vehicle_rx"]["rejected"] == 0 and sstats["vehicle_rx"]["corrupted"] == 0
    # (barriers and discovery heartbeats bypass the emulated downlink on their own signing
    # link id, so no frame delayed in it is ever taken for a replay)
    for end in ("radio_rx", "mocap_rx"):
        assert cstats[end]["rejected"] == 0 and cstats[end]["corrupted"] == 0, cstats[end]
    assert cstats["barriers_refused"] == 0
    # the pendulum was placed place_at_s = 4.25 s after OFFBOARD and held 0.6 s
    times = {
        name: _event_time(sitl, name)
        for name in ("OFFBOARD: requested", "hand: placed", "hand: released")
    }
    assert times["hand: placed"] - times["OFFBOARD: requested"] == pytest.approx(4.25, abs=0.006)
    assert times["hand: released"] - times["hand: placed"] == pytest.approx(0.6, abs=0.006)


def test_circle_balances_in_lockstep(procs):
    sitl, port = procs.sitl("--lockstep", "--scenario", "circle")
    ctl = procs.control(port, "--scenario", "circle", "--duration", "5")
    assert ctl.finish(timeout=60, sig=None) == 0
    cstats = stats_of(ctl, "control stats ")
    # without commands the clock runs free, the failsafe levels the vehicle and the
    # pendulum falls: the flight is judged as it was when the controller stopped
    sitl.wait_for(r"plant: pendulum dropped", timeout=30)
    assert sitl.finish(timeout=10) == 0
    sstats = stats_of(sitl)
    assert sstats["pendulum_dropped"] and sstats["mode"] != "OFFBOARD"
    flight = sstats["at_last_step"]
    assert flight["mode"] == "OFFBOARD"
    assert flight["vehicle_time_s"] == pytest.approx(sstats["lockstep_steps"] * 0.02, abs=1e-9)
    assert cstats["modes"][-2:] == ["BALANCING", "CIRCLING"] and cstats["balanced"]
    assert flight["pendulum_released"] and not flight["pendulum_dropped"]
    # on the R = 0.1 m circle the pendulum leans inwards, but stays far from falling
    assert 0.02 < flight["state"]["pendulum_angle_rad"] < 0.2


def test_figure8_balances_in_lockstep_across_processes(procs):
    sitl, port = procs.sitl("--lockstep", "--scenario", "figure8")
    ctl = procs.control(port, "--scenario", "figure8", "--duration", "7")
    assert ctl.finish(timeout=90, sig=None) == 0
    cstats = stats_of(ctl, "control stats ")
    assert sitl.finish(timeout=10) == 0
    flight = stats_of(sitl)["at_last_step"]  # however late the SIGTERM came
    assert cstats["modes"][-2:] == ["BALANCING", "CIRCLING"] and cstats["balanced"]
    assert flight["pendulum_released"] and not flight["pendulum_dropped"]
    st = flight["state"]  # 5 s on the figure-eight: away from the setpoint, still upright
    assert (st["x"] ** 2 + st["y"] ** 2) ** 0.5 > 0.2 and st["pendulum_angle_rad"] < 0.3


def test_lockstep_sitl_serves_a_second_flight_after_a_pause(procs):
    sitl, port = procs.sitl("--lockstep", *HAND)
    first = procs.control(port, "--duration", "2.5", "--disarm-on-exit", "--force-disarm")
    assert first.finish(timeout=60, sig=None) == 0
    # the controller went quiet: the clock ran free, so the disarm was handled
    sitl.wait_for(r"the clock runs free", timeout=5)
    sitl.wait_for(r"OFFBOARD -> DISARMED: disarmed", timeout=5)
    assert any(line.endswith("] disarmed") for line in first.lines)
    second = procs.control(port, "--duration", "2.5")
    assert second.finish(timeout=60, sig=None) == 0
    assert sitl.finish(timeout=10) == 0  # all its output is in now: no timed wait
    assert any("lockstep: commands again, stepping" in line for line in sitl.lines)
    assert any("flight 2: released from the stand" in line for line in sitl.lines)
    cstats = stats_of(second, "control stats ")
    _flight_ok(stats_of(sitl)["at_last_step"], cstats)
    assert cstats["lockstep"] and cstats["first_tick_s"] == 0.0


def test_lockstep_runs_are_deterministic(procs):
    results = []
    for _ in range(2):
        sitl, port = procs.sitl("--lockstep", *HAND)
        ctl = procs.control(port, "--duration", "2.5")
        assert ctl.finish(timeout=60, sig=None) == 0
        sitl.finish(timeout=10)
        results.append(stats_of(ctl, "control stats "))
    a, b = results
    assert a["balanced"] and b["balanced"]
    for key in ("ticks", "ground_time_s", "offboard_at_s", "last_command", "estimate"):
        assert a[key] == b[key], key


def test_hover_balances_on_the_wall_clock_and_ctrl_c_disarms(procs):
    sitl, port = procs.sitl("--mocap-port", "0", *HAND)
    mport = int(re.search(r"mocap: udp (\d+)", sitl.lines[0]).group(1))
    ctl = procs.control(
        port,
        "--mocap",
        f"udpout:127.0.0.1:{mport}",
        "--duration",
        "60",
        "--disarm-on-exit",
        "--force-disarm",  # in the air: disarming there needs the force
    )
    ctl.wait_for(r"controller: BALANCING", timeout=30)
    sitl.wait_for(r"hand: released the pendulum", timeout=5)
    time.sleep(1.5)  # balancing on its own
    assert ctl.finish(timeout=20, sig=signal.SIGINT) == 0
    cstats = stats_of(ctl, "control stats ")
    assert any("setpoint stream (interrupted)" in line for line in ctl.lines)
    assert any(line.endswith("] disarmed") for line in ctl.lines)
    sitl.wait_for(r"OFFBOARD -> DISARMED: disarmed", timeout=5)
    assert sitl.finish(timeout=10) == 0
    sstats = stats_of(sitl)
    _flight_ok(sstats, cstats, "interrupted", wall_clock=True)  # the flight at SIGTERM
    assert not any("FAILSAFE" in line for line in sitl.lines)  # disarmed before the timeout
    assert cstats["lockstep"] is False
    assert sstats["mode"] == "DISARMED" and sstats["flights"] == 1
    assert sstats["udp"]["mocap"]["datagrams_out"] > 0 and cstats["mocap_rx"]["delivered"] > 0
    # ticks on the 50 Hz grid of the mocap clock for the whole flight: each grid point
    # ticked, or skipped by design after a stall (however slow the machine is)
    span = cstats["ground_time_s"] - cstats["first_tick_s"]
    assert cstats["ticks"] + cstats["ticks_skipped"] == round(span * 50) + 1


# --- a plain pymavlink client -------------------------------------------------------------

USER_CLIENT = r"""
import json, math, os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

port, mode = int(sys.argv[1]), sys.argv[2]
m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                               source_component=190)
if mode == "signed":
    m.setup_signing(bytes.fromhex(sys.argv[3]), sign_outgoing=True)
out = {}
if mode == "wrong-key":  # with this key nothing it sends verifies
    m.setup_signing(bytes(range(32)), sign_outgoing=True)
m.mav.heartbeat_send(6, 8, 0, 0, 4)           # udpout: say hello first
# a signed vehicle answers no unverified sender: expect nothing there
hb = m.wait_heartbeat(timeout=2 if mode in ("stranger", "wrong-key") else 10)
out["heartbeat"] = None if hb is None else [hb.type, hb.autopilot, hb.base_mode, hb.custom_mode]

def ack(command, timeout=2.0):
    end = time.time() + timeout
    while time.time() < end:
        a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if a is not None and a.command == command:
            return a.result
    return None

m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)       # arm
out["arm_ack"] = ack(400)
if mode != "fly":
    print(json.dumps(out)); sys.exit(0)
m.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)       # OFFBOARD, no stream yet
out["early_offboard_ack"] = ack(176)

HOVER = 9.80665 / 20.0     # thrust fraction of the SITL's a_max = 20 m/s^2
def stream(seconds, p=0.0, q=0.0, r=0.0):
    # body rates FRD [rad/s] at 50 Hz; returns the last ATTITUDE seen meanwhile
    end = time.time() + seconds
    last = None
    while time.time() < end:
        m.mav.set_attitude_target_send(int(time.time() * 1e3) & 0xFFFFFFFF, 1, 1, 0x80,
                                       [1, 0, 0, 0], p, q, r, HOVER)
        t_next = time.time() + 0.02
        while time.time() < t_next:
            a = m.recv_match(type="ATTITUDE", blocking=True, timeout=t_next - time.time())
            if a is not None:
                last = (a.roll, a.pitch, a.yaw)
    return last

stream(0.3)
m.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
out["offboard_ack"] = ack(176, 0.2)
stream(0.3)
hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
out["custom_mode_main"] = (hb.custom_mode >> 16) & 0xFF

out["before"] = stream(0.3)
out["after_pitch"] = stream(0.5, q=0.4)          # FRD pitch rate > 0: nose up
out["after_roll"] = stream(0.5, p=0.4, q=-0.4)   # roll right, pitch back to level
print(json.dumps(out))
"""


def test_plain_pymavlink_client_arms_flies_offboard_and_sees_frd_attitude(procs):
    sitl, port = procs.sitl("--loss", "0", "--set", "vehicle.telemetry_rate_hz=50")
    out = run_script(USER_CLIENT, str(port), "fly", timeout=30)
    mav_type, autopilot, base_mode, custom = out["heartbeat"]
    assert (mav_type, autopilot) == (2, 12)  # quadrotor, PX4
    assert not base_mode & 128 and base_mode & 1  # disarmed, custom mode
    assert out["arm_ack"] == 0  # MAV_RESULT_ACCEPTED
    assert out["early_offboard_ack"] == 1  # TEMPORARILY_REJECTED: no stream yet
    assert out["offboard_ack"] == 0
    assert out["custom_mode_main"] == 6  # PX4 OFFBOARD
    roll0, pitch0, _ = out["before"]
    roll1, pitch1, _ = out["after_pitch"]
    roll2, pitch2, _ = out["after_roll"]
    # 0.4 rad/s for 0.5 s is 0.2 rad; the 20 ms uplink, the rate loop lag and the
    # 50 Hz telemetry sampling take a little of it
    assert 0.14 < pitch1 - pitch0 < 0.22
    assert abs(roll1 - roll0) < 0.01
    assert 0.14 < roll2 - roll1 < 0.22
    assert abs(pitch2 - pitch0) < 0.04
    sitl.finish(timeout=10)
    assert stats_of(sitl)["vehicle_rx"]["rejected"] == 0


# --- signing ------------------------------------------------------------------------------


def test_signing_refuses_unsigned_and_wrongly_signed_commands(procs, tmp_path):
    key = os.urandom(32)
    keyfile = tmp_path / "key"
    keyfile.write_text(key.hex())
    sitl, port = procs.sitl("--signing-key", str(keyfile), "--loss", "0")
    unsigned = run_script(USER_CLIENT, str(port), "stranger", timeout=30)
    # an unverified sender gets no reply address: the vehicle does not answer it
    assert unsigned["heartbeat"] is None
    assert unsigned["arm_ack"] is None  # and the command went nowhere
    sitl.wait_for(r"refused so far: .*unsigned", timeout=5)
    wrong = run_script(USER_CLIENT, str(port), "wrong-key", timeout=30)
    assert wrong["heartbeat"] is None and wrong["arm_ack"] is None
    sitl.wait_for(r"refused so far: .*bad_signature", timeout=5)
    assert not any("armed" in line for line in sitl.lines)
    signed = run_script(USER_CLIENT, str(port), "signed", key.hex(), timeout=30)
    assert signed["arm_ack"] == 0
    sitl.wait_for(r"DISARMED -> HOLD: armed", timeout=5)
    sitl.finish(timeout=10)
    reasons = stats_of(sitl)["vehicle_rx"]["rejected_reasons"]
    assert reasons.get("unsigned", 0) + reasons.get("unsigned_command", 0) >= 1
    assert reasons.get("bad_signature", 0) >= 1


def test_replayed_signed_command_is_refused(procs, tmp_path):
    key = os.urandom(32)
    keyfile = tmp_path / "key"
    keyfile.write_bytes(key)
    sitl, port = procs.sitl("--signing-key", str(keyfile), "--loss", "0")
    script = r"""
import json, os, sys, time
from pymavlink import mavutil
m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sys.argv[1]}", source_system=255,
                               source_component=190)
m.setup_signing(bytes.fromhex(sys.argv[2]), sign_outgoing=True)
m.mav.heartbeat_send(6, 8, 0, 0, 4)
m.wait_heartbeat(timeout=10)
frame = m.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m.mav)
m.write(frame)
time.sleep(0.3)
m.write(frame)      # the same signed bytes again
time.sleep(0.3)
print(json.dumps({"sent": 2}))
"""
    run_script(script, str(port), key.hex(), timeout=30)
    sitl.wait_for(r"DISARMED -> HOLD: armed", timeout=5)
    sitl.finish(timeout=10)
    st = stats_of(sitl)["vehicle_rx"]
    assert st["rejected_reasons"].get("replay") == 1


# --- robustness ---------------------------------------------------------------------------


def test_garbage_and_truncated_frames_are_counted_and_do_not_stop_it(procs):
    sitl, port = procs.sitl("--loss", "0")
    from flypend.link.codec import LinkEnd, ThrustScale

    ground = LinkEnd.ground(thrust_scale=ThrustScale(20.0))
    good = ground.pack_command(0, (0.0, 0.0, 0.0), 9.8)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    rng = __import__("random").Random(7)
    junk = [bytes(rng.choice([b for b in range(256) if b not in (0xFD, 0xFE)]) for _ in range(n))
            for n in (1, 5, 40, 300)]  # fmt: skip
    bad = junk + [good[:10], good[:-3], bytes(bad_crc), b"\xfd", b"\xfe\x09"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in bad:
            s.sendto(data, ("127.0.0.1", port))
    sitl.wait_for(r"refused so far: .*9 corrupted", timeout=5)
    # still alive, still answering (garbage did not steal the reply address)
    out = run_script(USER_CLIENT, str(port), "unsigned", timeout=30)
    assert out["arm_ack"] == 0
    sitl.finish(timeout=10)
    st = stats_of(sitl)
    assert st["vehicle_rx"]["corrupted"] == len(bad)
    assert sum(st["udp"]["radio"]["refused"].values()) == len(bad)
    assert st["udp"]["radio"]["refused"]["bad_crc"] == 1


# --- failsafe -----------------------------------------------------------------------------


@pytest.mark.parametrize("lockstep", [False, True], ids=["wall-clock", "lockstep"])
def test_killed_controller_triggers_failsafe_then_land(procs, lockstep):
    extra = ("--lockstep",) if lockstep else ()
    sitl, port = procs.sitl(*extra, "--land-after", "0.5", *HAND)
    ctl = procs.control(port, "--duration", "60")
    sitl.wait_for(r"HOLD -> OFFBOARD", timeout=30)
    ctl.finish(timeout=10, sig=signal.SIGKILL)  # no goodbye: the stream just stops
    # the vehicle's failsafe timeout is 0.5 s (scenario [vehicle]); in lockstep the
    # clock first runs free after 1 s of wall time without commands
    m = sitl.wait_for(r"\[sitl +([\d.]+)\] vehicle: OFFBOARD -> FAILSAFE", timeout=10)
    t_fs = float(m.group(1))
    m = sitl.wait_for(r"\[sitl +([\d.]+)\] vehicle: FAILSAFE -> LAND", timeout=10)
    assert float(m.group(1)) - t_fs == pytest.approx(0.5, abs=0.02)
    if lockstep:
        assert any("the clock runs free" in line for line in sitl.lines)
    sitl.finish(timeout=10)


# --- the control client's own errors ---------------------------------------------------------


def test_control_reports_a_silent_vehicle():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound and silent
        child = start_flypend("control", "--connect", f"udpout:127.0.0.1:{port}", "--wait", "1")
        try:
            assert child.finish(timeout=30, sig=None) == 1
        finally:
            child.kill()
    assert any("no HEARTBEAT from the vehicle within 1 s" in line for line in child.lines)


# --- MAVProxy (optional: MAVPROXY=/path/to/mavproxy.py or mavproxy.py on PATH) ---------------


def _mavproxy() -> str | None:
    return os.environ.get("MAVPROXY") or shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed (pip install MAVProxy)")
def test_mavproxy_connects_and_sees_the_vehicle(procs, tmp_path):
    sitl, port = procs.sitl()
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
    gcs = Child(
        [_mavproxy(), f"--master=udpout:127.0.0.1:{port}", "--non-interactive", "--daemon",
         "--default-modules=", "--state-basedir", str(tmp_path)],
        env=env, cwd=tmp_path,
    )  # fmt: skip
    procs.children.append(gcs)
    gcs.wait_for(r"Detected vehicle 1:1 on link 0", timeout=30)
    gcs.wait_for(r"Mode LOITER", timeout=10)  # PX4 AUTO.LOITER, the SITL's disarmed mode
    sitl.wait_for(r"radio peer 127\.0\.0\.1:\d+", timeout=1)


def test_land_on_exit_lands_the_sitl_and_a_disarm_in_the_air_is_refused(procs):
    sitl, port = procs.sitl("--lockstep", *HAND)
    first = procs.control(port, "--duration", "2", "--disarm-on-exit")
    assert first.finish(timeout=60, sig=None) == 0
    assert any("not disarming: the vehicle does not report landed" in ln for ln in first.lines)
    assert not any(ln.endswith("] disarmed") for ln in first.lines)
    second = procs.control(port, "--duration", "2", "--land-on-exit")
    assert second.finish(timeout=60, sig=None) == 0
    cstats = stats_of(second, "control stats ")
    assert cstats["exit_steps"][:2] == ["land", "landed"]
    sitl.wait_for(r"-> LAND: land requested by the ground", timeout=5)
    sitl.wait_for(r"LAND -> DISARMED: touched the ground", timeout=5)
    assert sitl.finish(timeout=10) == 0


def test_pose_source_vehicle_flies_the_sitl_from_its_own_telemetry(procs):
    rate = ("--set", "vehicle.telemetry_rate_hz=50")
    sitl, port = procs.sitl("--lockstep", *rate)
    ctl = procs.control(port, "--duration", "3", "--pose-source", "vehicle", "--land-on-exit")
    assert ctl.finish(timeout=60, sig=None) == 0
    cstats = stats_of(ctl, "control stats ")
    assert cstats["result"] == "flight complete" and cstats["pose_source"] == "vehicle"
    assert "NO_MOCAP" not in cstats["modes"]
    assert cstats["estimate"]["est_z"] == pytest.approx(1.0, abs=0.05)
    assert cstats["exit_steps"][:2] == ["land", "landed"]
    assert sitl.finish(timeout=10) == 0


# --- one vehicle side for both clocks ---------------------------------------------------

_NOISE_FREE = (
    ("mocap.position_noise_m", 0.0),
    ("mocap.attitude_noise_rad", 0.0),
    ("mocap.marker_noise_m", 0.0),
    ("uplink.loss_rate", 0.0),
    ("downlink.loss_rate", 0.0),
)


def test_cosimulation_and_lockstep_sitl_fly_the_same_flight(procs):
    """The same scenario and seed, co-simulated in this process and flown in lockstep
    SITL across two processes (both drive :class:`VehicleSide`): both balance, the
    controller passes the same modes in the same order, and after 20 s the pendulum
    tip is at the same place within 1 mm.

    Where the two must differ: the SITL vehicle starts disarmed on a stand and the
    client arms it and asks for OFFBOARD over the radio, so its clock origin and the
    hand's placing are shifted by that handshake; its hand holds for a fixed time
    (it cannot see the controller); and on UDP a lockstep step is one datagram that
    waits for the barrier, whereas co-simulation delivers every frame at its own
    arrival time. So the tip is compared where both have settled, not sample by
    sample, and noise and loss are off so that the different draws of the two time
    lines cannot separate them (with the default noise they end about 1.3 mm apart).
    """
    import math

    from flypend.fmu import spec
    from flypend.harness.cosim.master import Runner
    from flypend.harness.scenario import load_scenario

    overrides = [("duration_s", 20.0), *_NOISE_FREE]
    sets = [a for k, v in _NOISE_FREE for a in ("--set", f"{k}={v}")]
    runner = Runner()
    try:
        res = runner.run(load_scenario("hover", overrides), figures=False)
    finally:
        runner.close()
    ts = res.timeseries
    cosim_modes = ["WAITING"] + [
        m.split(" -> ")[1] for _, m in res.events if m.startswith("controller: ") and "->" in m
    ]
    assert res.summary["balanced"] and ts["balancing"][-1]

    sitl, port = procs.sitl("--lockstep", "--lockstep-timeout", "30", *sets)
    ctl = procs.control(port, "--duration", "20")  # noise and loss are the SITL's
    assert ctl.finish(timeout=120, sig=None) == 0
    assert sitl.finish(timeout=10) == 0
    cstats, sstats = stats_of(ctl, "control stats "), stats_of(sitl)
    _flight_ok(sstats["at_last_step"], cstats)
    assert cstats["modes"] == cosim_modes == ["WAITING", "SETTLING", "BALANCING"]

    L = spec.default("L")  # the scenario leaves the FMU default

    def tip(x, y, z, r, s):
        return (x + r, y + s, z + math.sqrt(L * L - r * r - s * s))

    a = tip(*(float(ts[c][-1]) for c in ("x", "y", "z", "r", "s")))
    st = sstats["at_last_step"]["state"]
    b = tip(st["x"], st["y"], st["z"], st["r"], st["s"])
    assert math.dist(a, b) < 1e-3, (a, b)
