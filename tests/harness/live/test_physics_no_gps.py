"""The room without GPS: ``flypend physics px4 --no-gps`` sends no HIL_GPS (the
position then comes from the pose forwarded); ArduPilot's is a parameter (GPS1_TYPE 0),
so the flag is refused for it."""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import threading

import pytest
from test_physics_px4 import px4_hello

from flypend.fmu import spec
from flypend.harness.core.plant import FmuPlant
from flypend.harness.live.physics import PhysicsOptions, PhysicsVehicle, Px4Server
from flypend.harness.scenario import load_scenario
from flypend.link import dialect
from flypend.link.px4_sim import Px4SimEnd


@pytest.mark.parametrize("gps_rate_hz,expected", [(0.0, 0), (10.0, 5)])
def test_px4_server_sends_hil_gps_only_with_a_rate(gps_rate_hz, expected):
    plant = FmuPlant()
    v = PhysicsVehicle(
        plant, load_scenario("hover", []), PhysicsOptions(), spec.AIRFRAMES["px4_iris"]
    )
    server = Px4Server(
        v, "127.0.0.1", 0, 0, gps_rate_hz=gps_rate_hz, answer_timeout_s=30.0,
        boot_wait_s=30.0, out=io.StringIO(),
    )  # fmt: skip
    stop = threading.Event()
    th = threading.Thread(target=server.serve, args=(stop.is_set,))
    th.start()
    c = socket.create_connection(server.address, timeout=10)
    mav = dialect.mavlink().MAVLink(None)
    me = Px4SimEnd(1, 1)
    c.sendall(px4_hello(me))  # as PX4's simulator_mavlink does on connecting: it is served
    counts = {"HIL_SENSOR": 0, "HIL_GPS": 0}
    try:
        for k in range(1, 102):
            got = []
            while not any(m.get_type() == "HIL_SENSOR" for m in got):
                got += mav.parse_buffer(c.recv(65536)) or []
            for m in got:
                if m.get_type() in counts:
                    counts[m.get_type()] += 1
            if k <= 100:
                c.sendall(me.pack_actuator_controls(k * 4000, [0.0] * 4))
    finally:
        stop.set()
        c.close()
        th.join(timeout=10)
        server.close()
        plant.close()
    assert counts["HIL_SENSOR"] == 101
    assert counts["HIL_GPS"] == expected  # 10 Hz: steps 0, 25, 50, 75, 100


def test_px4_server_refuses_a_negative_gps_rate():
    plant = FmuPlant()
    try:
        v = PhysicsVehicle(
            plant, load_scenario("hover", []), PhysicsOptions(), spec.AIRFRAMES["px4_iris"]
        )
        with pytest.raises(ValueError, match="gps_rate_hz"):
            Px4Server(v, "127.0.0.1", 0, 0, gps_rate_hz=-1.0, out=io.StringIO())
    finally:
        plant.close()


def test_no_gps_is_refused_for_ardupilot_with_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "flypend.harness.cli.main", "physics", "ardupilot", "--no-gps"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "GPS1_TYPE 0" in r.stderr and len(r.stderr.strip().splitlines()) == 1
