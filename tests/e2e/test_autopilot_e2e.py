"""flypend control against the real ArduCopter and PX4 SITL binaries (see
tests/support/autopilots.py).

Each test starts the autopilot and ``flypend control`` in one private network namespace,
connected straight to each other, and reads back the client's exit code, its output and
its per-tick CSV log. A stranger (``tests/support/strangers.py``) attacks each flight as
hostile testing did: a HEARTBEAT of another component into ArduCopter's open TCP
port, and spoofed frames, a flood and false poses into the client's port for PX4; the
flights must go on. ArduCopter then takes a signing key (``--setup-signing``) and flies signed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from autopilots import (
    ARDUCOPTER_PARM,
    arducopter,
    control_log,
    copter_parm,
    flypend_argv,
    px4,
    px4_command_links,
    px4_free_instance,
    run_in_netns,
)
from locations import SUPPORT

SETPOINT = (0.0, 0.0, 1.0)  # the hover scenario's
KEY = bytes(range(100, 132))  # the signing key the ArduCopter test installs
HOLD_S = 20.0
TOL_M = 0.02
PX4_TOL_M = 0.30


def _stats(out: str) -> dict:
    lines = [ln for ln in out.splitlines() if ln.startswith("control stats ")]
    assert lines, out[-3000:]
    return json.loads(lines[-1][len("control stats ") :])


def _hold_error(rows: list[dict[str, float]], t_from: float, t_to: float) -> float:
    """Largest distance [m] of the estimated position from the set point in [t_from, t_to]."""
    errs = [
        math.dist((r["est_x"], r["est_y"], r["est_z"]), SETPOINT)
        for r in rows
        if t_from <= r["t"] <= t_to
    ]
    assert len(errs) > 0.9 * (t_to - t_from) * 50, len(errs)
    return max(errs)


STRANGERS = SUPPORT / "strangers.py"


def _stranger(*args: str) -> str:
    """A shell line that starts tests/support/strangers.py in the background."""
    import shlex
    import sys

    argv = (sys.executable, str(STRANGERS), *args)
    return " ".join(shlex.quote(a) for a in argv) + " > stranger.log 2>&1 &\n"


def _stabilize() -> str:
    """A shell line that puts ArduCopter (serial 0, unsigned) in STABILIZE (mode 0)."""
    import shlex
    import sys

    code = (
        "import os; os.environ['MAVLINK20'] = '1'\n"
        "from pymavlink import mavutil\n"
        "m = mavutil.mavlink_connection('tcp:127.0.0.1:5760', source_system=255,"
        " source_component=190)\n"
        "m.wait_heartbeat(timeout=30)\n"
        "m.mav.command_long_send(1, 1, 176, 0, 1, 0, 0, 0, 0, 0, 0)\n"
        "print(m.recv_match(type='COMMAND_ACK', blocking=True, timeout=10))\n"
        "m.close()\n"
    )
    return shlex.join([sys.executable, "-c", code]) + " > stabilize.log 2>&1\n"


def _control(args: list[str], name: str) -> str:
    return (
        flypend_argv("control", *args, "--log", f"{name}.csv")
        + f" > {name}.out 2>&1\necho $? > {name}.rc\n"
    )


def _result(tmp_path: Path, name: str, r):
    out = (tmp_path / f"{name}.out").read_text() if (tmp_path / f"{name}.out").exists() else ""
    assert (tmp_path / f"{name}.rc").exists(), r.stdout[-3000:] + out[-3000:]
    rc = int((tmp_path / f"{name}.rc").read_text())
    return rc, out, _stats(out), control_log(tmp_path / f"{name}.csv")


def _fly(script_head: str, control_args: list[str], tmp_path: Path, timeout: float, *,
         stranger: str = "", after: str = ""):  # fmt: skip
    """Run ``script_head`` (starts the autopilot as $AP), the stranger, ``flypend
    control`` (its output in control.out), then ``after``; stop the autopilot."""
    script = (
        script_head
        + stranger
        + _control(control_args, "control")
        + after
        + "kill -INT $AP 2>/dev/null; sleep 1; kill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\n"
        + "exit 0\n"
    )
    r = run_in_netns(script, tmp_path, timeout)
    return r, _result(tmp_path, "control", r)


def test_arducopter_sitl_takes_off_holds_lands_and_disarms(tmp_path):
    binary = arducopter()
    parm = copter_parm(binary)
    head = (
        f"{binary} --model quad --speedup 1 --defaults {parm},{ARDUCOPTER_PARM} -I0 "
        "> arducopter.log 2>&1 &\nAP=$!\nsleep 1\n"
    )
    args = [
        "--autopilot", "ardupilot",
        "--connect", "tcp:127.0.0.1:5760",
        "--pose-source", "vehicle",
        "--duration", str(HOLD_S + 12.0),
        "--land-on-exit",
        "--wait", "90",
    ]  # fmt: skip
    (tmp_path / "key").write_bytes(KEY)
    signed = [
        "--autopilot", "ardupilot", "--connect", "tcp:127.0.0.1:5760", "--pose-source",
        "vehicle", "--duration", "6", "--land-on-exit", "--wait", "60",
        "--signing-key", "key", "--setup-signing",
    ]  # fmt: skip
    # then the same vehicle, back in STABILIZE (LAND, where the first flight left it,
    # is not armable), takes a key over its serial 0 and flies signed, with the same
    # stranger (unsigned) on serial 1
    after = _stabilize() + _stranger("arducopter", "127.0.0.1:5762", "signed.out", "stranger2.json")
    after += _control(signed, "signed")
    stranger = _stranger("arducopter", "127.0.0.1:5762", "control.out", "stranger.json")
    r, (rc, out, stats, rows) = _fly(
        head, args, tmp_path, timeout=300, stranger=stranger, after=after
    )
    assert rc == 0, out[-4000:]
    assert stats["result"] == "flight complete"
    # the stranger's HEARTBEAT and text of 1/2 reached the client through ArduCopter,
    # were logged as not the autopilot's, and ended nothing
    assert json.loads((tmp_path / "stranger.json").read_text())["sent"] == 2
    assert stats["other_components"] == {"1/2 HEARTBEAT": 1, "1/2 STATUSTEXT": 1}, out[-3000:]
    assert "STATUSTEXT from 1/2, not the autopilot: CRITICAL: PreArm: injected" in out
    assert stats["exit_steps"][-1] == "disarmed" and "landed" in stats["exit_steps"]
    assert "STATUSTEXT" in out  # ArduCopter's texts are shown
    t_end = stats["ground_time_s"]
    t0 = stats["offboard_at_s"] + 10.0  # lift-off and settling
    err = _hold_error(rows, t0, t0 + HOLD_S)
    print(f"ArduCopter hold: max error {err * 100:.2f} cm over {HOLD_S:g} s")
    assert t_end >= t0 + HOLD_S
    assert err < TOL_M
    # the signed flight: the key installed, every frame of ArduCopter's signed and
    # verified, and the unsigned stranger kept out by ArduCopter itself (serial 1 takes
    # only signed frames once keyed): nothing unsigned reached the client
    rc2, out2, stats2, _ = _result(tmp_path, "signed", r)
    assert rc2 == 0, out2[-4000:]
    assert "the vehicle signs with the key: installed" in out2
    assert stats2["result"] == "flight complete" and stats2["exit_steps"][-1] == "disarmed"
    assert json.loads((tmp_path / "stranger2.json").read_text())["sent"] == 2
    assert stats2["other_components"] == {}, out2[-3000:]
    rx = stats2["radio_rx"]
    assert rx["delivered"] > 1000 and rx["rejected_reasons"] == {}, rx


def test_px4_sih_offboard_holds_lands_and_disarms(tmp_path):
    script = px4()
    links = px4_command_links(script, tmp_path / "px4bin")
    # PX4 makes /tmp/px4-sock-N outside the namespace: take an instance nobody uses,
    # and remove its socket when PX4 is gone
    n = px4_free_instance()
    if n is None:
        pytest.skip("every PX4 instance socket /tmp/px4-sock-1..9 is in use")
    head = (
        f"export PATH={links}:$PATH\ntrap 'rm -f /tmp/px4-sock-{n}' EXIT\n"
        f"PX4_WD={tmp_path / 'px4wd'} {script} -i {n} > px4.log 2>&1 &\nAP=$!\nsleep 1\n"
    )
    events = script.parent / "share" / "all_events.json.xz"
    args = [
        "--autopilot", "px4",
        "--connect", f"udpin:127.0.0.1:{14540 + n}",
        "--vehicle-system", str(n + 1),  # PX4's MAV_SYS_ID is its instance + 1
        # PX4 SIH delivers its estimate with up to 0.15 s of jitter on a loaded machine
        "--set", "controller.modes.mocap_timeout=0.3",
        "--pose-source", "vehicle",
        "--duration", str(HOLD_S + 12.0),
        "--land-on-exit",
        "--wait", "90",
    ]  # fmt: skip
    if events.exists():
        args += ["--px4-events", str(events)]
    stranger = _stranger("px4", str(14540 + n), str(n + 1), "control.out", "stranger.json")
    _, (rc, out, stats, rows) = _fly(head, args, tmp_path, timeout=240, stranger=stranger)
    assert rc == 0, out[-4000:]
    assert stats["result"] == "flight complete"
    assert stats["exit_steps"][-1] == "disarmed" and "landed" in stats["exit_steps"]
    # the stranger's frames (refusals, a heartbeat, a flood, texts, false poses) from
    # another port never reached the client, nor took its reply address
    sent = json.loads((tmp_path / "stranger.json").read_text())
    assert sent["heartbeat"] == 1 and sent["flood"] == 2000 and sent["statustext"] == 5000
    assert sent["ack"] > 0 and sent["pose"] > 50, sent
    udp = stats["transports"][0]
    assert udp["peer_changes"] == 1 and udp["not_from_peer"] > 0, udp
    assert "DENIED" not in out and "injected" not in out
    t0 = stats["offboard_at_s"] + 10.0
    err = _hold_error(rows, t0, t0 + HOLD_S)
    print(f"PX4 SIH hold: max error {err * 100:.2f} cm over {HOLD_S:g} s")
    # PX4's pose stamps kept up with ground time however slow PX4's clock ran: the
    # estimate was never re-initialised, and NO_MOCAP only if a process stalled for
    # longer than the timeout (seen once, 0.1 s in all)
    hold = [r for r in rows if t0 <= r["t"] <= t0 + HOLD_S]
    assert hold[0]["gate_reinits"] == hold[-1]["gate_reinits"]
    assert sum(r["mode"] == 5.0 for r in hold) < 0.02 * len(hold)  # NO_MOCAP ticks
    # PX4 SIH's own estimate (GPS and baro, no motion capture) is off the simulated
    # truth by up to 40 cm and 2.5 deg of roll, and that error moves at up to 0.6 m/s;
    # holding it, the estimate strayed 11-24 cm: it can't be as tight as ArduCopter's
    assert err < PX4_TOL_M


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-s"])
