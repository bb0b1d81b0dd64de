"""How ``flypend physics`` ends: every end says its true reason
and has its exit code, results are written in every case, bad values are refused
before anything starts (radio options without a radio too), and a failing autopilot
port ends the run with its own reason."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import pytest
from test_physics_ardupilot import IDLE
from test_physics_px4 import px4_hello
from test_physics_security import _reader

from flypend.harness.cli.main import main
from flypend.harness.core.plant import PlantError
from flypend.harness.live.physics import (
    EXIT_CODES,
    PhysicsOptions,
    PhysicsVehicle,
    Px4Server,
)
from flypend.link import ardupilot_json as aj
from flypend.link.px4_sim import Px4SimEnd
from flypend.link.transport import MavutilTransport, UdpTransport


def _physics(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "physics", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _port(line: str, proto: str) -> int:
    assert f"on {proto} 127.0.0.1:" in line, line
    return int(line.split(f"on {proto} 127.0.0.1:")[1].split(";")[0])


def test_px4_closing_its_connection_ends_with_that_reason_and_exit_code_3(tmp_path):
    out = tmp_path / "run"
    p = _physics(
        "px4", "--port", "0", "--mocap-port", "0", "--out", str(out), "--no-figures",
        "--autopilot-port", "none",
    )  # fmt: skip
    try:
        port = _port(p.stdout.readline(), "tcp")
        c = socket.create_connection(("127.0.0.1", port), timeout=30)
        me = Px4SimEnd(1, 1)
        c.sendall(px4_hello(me))
        read_step = _reader(c)
        for k in range(1, 51):
            read_step()
            c.sendall(me.pack_actuator_controls(k * 4000, [0.0] * 4))
        read_step()
        c.close()
        rest, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == EXIT_CODES["autopilot_left"] == 3, rest
    assert "stopping (PX4 closed the connection)" in rest
    assert "duration reached" not in rest
    s = json.loads((out / "summary.json").read_text())
    assert s["end"] == {
        "reason": "autopilot_left", "text": "PX4 closed the connection", "exit_code": 3,
    }  # fmt: skip
    assert s["plant_steps"] >= 49


def _autopilot(port: int, replies: list, until: int) -> threading.Thread:
    """A scripted ArduPilot on a thread: frames 0, 1, ... to ``port``, each after the
    reply to the last, until ``until`` replies or none comes for 1 s."""

    def run():
        ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ap.settimeout(1.0)
        k, deadline = 0, time.monotonic() + 60
        while time.monotonic() < deadline and len(replies) < until:
            ap.sendto(aj.pack_servo(1200, k, IDLE), ("127.0.0.1", port))
            try:
                replies.append(ap.recv(4096))
                k += 1
            except (TimeoutError, ConnectionRefusedError):
                if replies:
                    break  # no answer any more: the physics ended
        ap.close()

    th = threading.Thread(target=run)
    th.start()
    return th


def _free_udp_port() -> int:
    with UdpTransport.open() as probe:
        return probe.local_address[1]


def test_a_plant_failure_ends_with_that_reason_and_exit_code_4(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    port = _free_udp_port()
    real_step = PhysicsVehicle.step

    def failing_step(self, t_next, motors):
        if self.steps >= 100:
            raise PlantError("fmi2DoStep", 3, ("state x is not finite",))
        real_step(self, t_next, motors)

    monkeypatch.setattr(PhysicsVehicle, "step", failing_step)
    replies = []
    th = _autopilot(port, replies, 200)
    args = ["physics", "ardupilot", "--port", str(port), "--mocap-port", "0"]
    args += ["--autopilot-port", "none"]
    code = main([*args, "--out", str(out), "--no-figures"])
    th.join(timeout=60)
    text = capsys.readouterr().out
    assert code == EXIT_CODES["plant_failed"] == 4
    assert "stopping (the plant failed: " in text and "duration reached" not in text
    assert len(replies) == 100  # the failed step is never answered
    s = json.loads((out / "summary.json").read_text())
    assert s["end"]["reason"] == "plant_failed" and s["plant_steps"] == 100


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["px4", "--max-speed", "1e-300"], "--max-speed: must be in [0.01, 1e+06]"),
        (["px4", "--max-speed", "nan"], "--max-speed: must be in [0.01, 1e+06]"),
        (
            ["ardupilot", "--autopilot-port", "tcp:127.0.0.1:99999"],
            "give tcp:HOST:PORT with a port 1..65535",
        ),
        (
            ["ardupilot", "--autopilot-port", "udpout:127.0.0.1"],
            "give udpout:HOST:PORT with a port 1..65535",
        ),
        (
            ["px4", "--autopilot-port", "/dev/ttyUSB0"],
            "give tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT or none",
        ),
    ],
)
def test_implausible_values_are_refused_by_the_parser(args, says, capsys):
    with pytest.raises(SystemExit) as e:
        main(["physics", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert says in err[-1], err


@pytest.mark.parametrize(
    "args",
    [
        ["ardupilot", "--out", "/proc/flypend-x"],
        ["ardupilot", "--max-speed", "2"],  # no effect on ArduPilot: refused
        ["px4", "--signing-key", "/nonexistent/key"],
        # no radio without an autopilot port: its options would do nothing
        ["ardupilot", "--autopilot-port", "none", "--radio-port", "14550"],
        ["ardupilot", "--autopilot-port", "none", "--loss", "0.05"],
        ["px4", "--autopilot-port", "none", "--latency", "0.04"],
        ["ardupilot", "--autopilot-port", "none", "--burst", "3"],
        ["ardupilot", "--autopilot-port", "none", "--outage", "1:2"],
        ["ardupilot", "--autopilot-port", "none", "--radio", "sik-64"],
        ["ardupilot", "--autopilot-port", "none", "--system", "2"],
        ["ardupilot", "--autopilot-port", "none", "--set", "uplink.jitter_s=0.01"],
        ["ardupilot", "--autopilot-port", "none", "--set", "downlink.loss_rate=0.1"],
    ],
)
def test_bad_values_end_in_one_line_before_anything_starts(args, capsys):
    try:
        code = main(["physics", *args, "--port", "0", "--mocap-port", "0"])
    except SystemExit as e:  # refused while parsing
        code = e.code
    io = capsys.readouterr()
    assert code == 2
    err = io.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flypend physics: error: "), err
    assert "listening" not in io.out and "on udp" not in io.out and "on tcp" not in io.out


def test_the_out_directory_is_checked_before_the_flight(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as e:  # refused while parsing
        main(["physics", "ardupilot", "--out", str(blocker / "run"), "--port", "0"])
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and f"cannot create {blocker / 'run'}" in err, err
    assert f"{blocker} is not a folder" in err, err


def test_implausible_speeds_and_ports_are_refused_by_the_library(plant):  # noqa: F811
    from flypend.harness.scenario import load_scenario

    v = PhysicsVehicle(plant, load_scenario("hover", []), PhysicsOptions())
    for bad in (1e-300, 0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="max_speed must be >= 0.01"):
            Px4Server(v, "127.0.0.1", 0, 0, max_speed=bad)
    for bad in ("tcp:127.0.0.1:99999", "tcp:127.0.0.1:0", "udpout:127.0.0.1:70000", "tcp:"):
        with pytest.raises(ValueError):
            MavutilTransport.open(bad)


def test_radio_options_without_a_radio_say_where_the_radio_is(capsys):
    code = main(["physics", "ardupilot", "--autopilot-port", "none", "--loss", "0.05"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err == (
        "flypend physics: error: --loss: no radio with --autopilot-port none (the ground "
        "talks to the autopilot directly); the motion capture's link is --set "
        "mocap.link.KEY=VALUE"
    )


@pytest.mark.parametrize(
    "key, why",
    [
        ("vehicle.failsafe_timeout_s=2", "the autopilot's own loops and failsafes"),
        ("hand.place_at_s=3", "after the steady hover of --steady"),
    ],
)
def test_keys_a_real_autopilot_cannot_honour_are_refused(key, why, capsys, tmp_path):
    """flypend's vehicle node and the hand's placement time have no effect under a real
    autopilot: refused before anything starts (a firmware sweep likewise:
    tests/harness/sweeps/test_sweep_firmware.py)."""
    code = main(["physics", "ardupilot", "--set", key, "--out", str(tmp_path / "r")])
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "no effect with a real autopilot" in err and why in err, err
    assert not (tmp_path / "r").exists()


def test_a_failing_autopilot_port_ends_the_run_with_exit_code_5(tmp_path, monkeypatch, capsys):
    """An OSError on the autopilot's MAVLink port (here its send raises, as a UDP
    socket does for an address it cannot reach) ends the run with that reason and
    writes the results."""
    from flypend.link.transport import TcpClientTransport

    out = tmp_path / "run"
    port = _free_udp_port()
    serial0 = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    serial0.bind(("127.0.0.1", 0))
    serial0.listen(1)

    def broken(self, data):
        raise OSError(101, "Network is unreachable")

    monkeypatch.setattr(TcpClientTransport, "send", broken)
    replies = []
    th = _autopilot(port, replies, 10_000)
    ground = UdpTransport.open(("127.0.0.1", 0), ("127.0.0.1", _free_udp_port()))
    radio = ground.remote[1]

    done = threading.Event()

    def speak():  # the ground's heartbeat, once the physics listens
        from flypend.link.codec import LinkEnd, ThrustScale

        g = LinkEnd.ground(thrust_scale=ThrustScale(20.0))
        while not done.wait(0.05):
            ground.send(g.pack_heartbeat(6, 8, 0, 0, 4))

    talker = threading.Thread(target=speak, daemon=True)
    talker.start()
    code = main(
        ["physics", "ardupilot", "--port", str(port), "--mocap-port", "0", "--out", str(out),
         "--no-figures", "--duration", "30", "--radio-port", str(radio),
         "--autopilot-port", f"tcp:127.0.0.1:{serial0.getsockname()[1]}"]
    )  # fmt: skip
    th.join(timeout=60)
    done.set()
    talker.join(timeout=5)
    serial0.close()
    ground.close()
    text = capsys.readouterr().out
    assert code == EXIT_CODES["autopilot_port_failed"] == 5, text
    assert (
        "stopping (the autopilot port tcp:127.0.0.1:" in text and "Network is unreachable" in text
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["end"]["reason"] == "autopilot_port_failed" and s["end"]["exit_code"] == 5
    assert s["link"]["uplink"]["sent"] >= 1 and s["sim_time_s"] < 30


@pytest.fixture(scope="module")
def plant():
    from flypend.harness.core.plant import FmuPlant

    p = FmuPlant()
    yield p
    p.close()
