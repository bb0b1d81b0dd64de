"""``flypend physics px4`` against a scripted PX4 over TCP: lockstep on HIL_SENSOR time
(one step per HIL_ACTUATOR_CONTROLS), the sensor rates, HIL_STATE_QUATERNION once asked
for, a vehicle at rest in PX4's frames, motors that climb."""

from __future__ import annotations

import io
import socket
import threading

import pytest

from flypend.fmu import spec
from flypend.harness.core.plant import FmuPlant
from flypend.harness.live.physics import PhysicsOptions, PhysicsVehicle, Px4Server
from flypend.harness.scenario import load_scenario
from flypend.link import dialect
from flypend.link.px4_sim import Px4SimEnd

G = spec.default("g")


def px4_hello(end: Px4SimEnd) -> bytes:
    """PX4's first frame on the simulator link: a HEARTBEAT of autopilot 12 (PX4)."""
    return dialect.mavlink().MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(end.mav)


@pytest.fixture
def px4_link(request):
    plant = FmuPlant()
    v = PhysicsVehicle(
        plant, load_scenario("hover", []), PhysicsOptions(), spec.AIRFRAMES["px4_iris"]
    )
    # strict lockstep from the first step unless a test asks for the boot's wait
    boot = getattr(request, "param", 30.0)
    server = Px4Server(
        v, "127.0.0.1", 0, 0, answer_timeout_s=30.0, boot_wait_s=boot, out=io.StringIO()
    )
    stop = threading.Event()
    th = threading.Thread(target=server.serve, args=(stop.is_set,))
    th.start()
    c = socket.create_connection(server.address, timeout=10)
    mav = dialect.mavlink().MAVLink(None)
    mav.robust_parsing = True
    me = Px4SimEnd(1, 1)  # plays PX4
    c.sendall(px4_hello(me))  # as PX4's simulator_mavlink does on connecting

    def read_step():
        """Messages up to and including the next HIL_SENSOR."""
        got = []
        while True:
            for m in mav.parse_buffer(c.recv(65536)) or []:
                got.append(m)
            if any(m.get_type() == "HIL_SENSOR" for m in got):
                return got

    read_step.mav = mav  # its parser, for a test that reads by itself
    yield server, v, c, me, read_step
    stop.set()
    c.close()
    th.join(timeout=10)
    server.close()
    plant.close()


def test_lockstep_rates_and_the_state_on_request(px4_link):
    server, v, c, me, read_step = px4_link
    msgs = read_step()
    sensor = [m for m in msgs if m.get_type() == "HIL_SENSOR"][0]
    assert sensor.time_usec == 4000 and sensor.fields_updated >> 31 == 1  # first: reset
    # no second HIL_SENSOR until PX4 answers: the plant waits at t = 0
    c.settimeout(0.3)
    with pytest.raises(TimeoutError):
        c.recv(65536)
    c.settimeout(10)
    assert v.t == 0.0
    kinds = {"HIL_SENSOR": 0, "HIL_GPS": 0, "HIL_STATE_QUATERNION": 0}
    baro = 0
    for k in range(1, 101):
        if k == 50:
            c.sendall(me.pack_command_long(511, [115, 20_000]))  # the state at 50 Hz
        c.sendall(me.pack_actuator_controls(k * 4000, [0.0] * 4))
        for m in read_step():
            if m.get_type() in kinds:
                kinds[m.get_type()] += 1
            if m.get_type() == "HIL_SENSOR":
                assert m.time_usec == (k + 1) * 4000
                baro += bool(m.fields_updated & (1 << 9))
    assert v.t == pytest.approx(100 * 0.004)
    assert kinds["HIL_SENSOR"] == 100 and baro == 20  # 250 Hz, baro 50 Hz
    assert kinds["HIL_GPS"] == 4  # 10 Hz (k = 25, 50, 75, 100)
    assert 9 <= kinds["HIL_STATE_QUATERNION"] <= 11  # from k = 50 on, every 5th step
    # at rest on the ground, nose east: specific force up is -z in FRD, the field's
    # north component along body -y
    m = sensor
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0, 0, -G), abs=0.1)
    assert m.ymag == pytest.approx(-0.2149, abs=0.01) and m.zmag == pytest.approx(0.4296, abs=0.01)
    assert server.answered == 100 and server.unanswered == 0


def test_full_motors_climb(px4_link):
    server, v, c, me, read_step = px4_link
    read_step()
    for k in range(1, 251):
        c.sendall(me.pack_actuator_controls(k * 4000, [0.9] * 4))
        msgs = read_step()
    z = v.imu_and_pose()[2][2]
    assert z > 0.5  # 1 s at 90 % thrust on a 1.5 kg iris
    gps = None
    for k in range(251, 276):
        c.sendall(me.pack_actuator_controls(k * 4000, [0.9] * 4))
        msgs = read_step()
        gps = next((m for m in msgs if m.get_type() == "HIL_GPS"), gps)
    assert gps is not None and gps.vd < 0  # climbing: NED down speed negative
    assert gps.alt > 488_000 + 500  # mm AMSL above PX4's home altitude


@pytest.mark.parametrize("px4_link", [0.01], indirect=True)
def test_boot_steps_go_on_once_the_ground_attached_until_the_first_answer(px4_link):
    """PX4's clock is held (answer_timeout_s a step) until the ground attaches to the
    mocap port; then, until PX4's first HIL_ACTUATOR_CONTROLS, a step waits only
    boot_wait_s (PX4 is still booting); from the first one on, each step waits for
    its answer."""
    server, v, c, me, read_step = px4_link
    times = [m.time_usec for m in read_step() if m.get_type() == "HIL_SENSOR"]
    c.settimeout(0.3)
    with pytest.raises(TimeoutError):  # no ground yet: the clock waits for it
        c.recv(65536)
    assert server.unanswered == 0 and v.t == 0.0
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    gcs = dialect.mavlink().MAVLink(None, srcSystem=255, srcComponent=190)
    hb = dialect.mavlink().MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs)
    ground.sendto(hb, ("127.0.0.1", server.mocap.address[1]))  # the ground attaches
    c.settimeout(10)
    while len(times) < 5:  # no answer: HIL_SENSOR time goes on, a step per boot wait
        times += [m.time_usec for m in read_step() if m.get_type() == "HIL_SENSOR"]
    assert times[:5] == [4000 * (k + 1) for k in range(5)]
    assert server.answered == 0 and server.unanswered >= 4
    c.sendall(me.pack_actuator_controls(0, [0.0] * 4))  # PX4's mixer is up
    c.settimeout(0.2)
    last = times[-1]
    mav = read_step.mav
    try:  # the sensors already on their way, up to the answered step
        while True:
            for m in mav.parse_buffer(c.recv(65536)) or []:
                if m.get_type() == "HIL_SENSOR":
                    last = m.time_usec
    except TimeoutError:
        pass
    # lockstep now: nothing more until PX4 answers this step
    assert server.answered == 1
    n = server.unanswered
    with pytest.raises(TimeoutError):
        c.recv(65536)
    assert server.unanswered == n
    c.settimeout(10)
    c.sendall(me.pack_actuator_controls(last, [0.0] * 4))
    nxt = [m.time_usec for m in read_step() if m.get_type() == "HIL_SENSOR"]
    assert nxt[-1] == last + 4000 and server.answered == 2
    assert server.mocap.peer == ground.getsockname()
    ground.close()


def test_the_tangent_plane_is_geodetics_floats():
    """GeoOrigin.plane (computed once per origin) gives GeoOrigin.geodetic's floats bit
    for bit."""
    import math
    import struct

    import numpy as np

    from flypend.harness.nodes.air_sensors import GeoOrigin

    def bits(t):
        return struct.pack(f"<{len(t)}d", *t)

    rng = np.random.default_rng(11)
    for o in (GeoOrigin(), GeoOrigin(-33.9, 151.2, 3.0)):
        assert o == GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m)  # (the cache is no field)
        lat0, lon0, r_n, r_e_cos, alt0 = o.plane()
        for p in rng.standard_normal((200, 3)) * 50.0:
            x, y, z = (float(c) for c in p)
            got = (lat0 + math.degrees(y / r_n), lon0 + math.degrees(x / r_e_cos), alt0 + z)
            assert bits(got) == bits(o.geodetic((x, y, z)))


def test_the_sensor_noise_drawn_in_blocks_is_its_draws_of_ten():
    """The sensor step takes its ten normal draws from blocks of ``_NOISE_BLOCK``: the
    same doubles, in the same order, as ``standard_normal(10)`` at every step (over
    block boundaries too); a block holds whole steps."""
    import struct

    import numpy as np

    from flypend.harness.live.physics import _NOISE_BLOCK

    assert _NOISE_BLOCK % 10 == 0
    seed = np.random.SeedSequence(1234).spawn(2)[1]
    per_step, blocks = np.random.default_rng(seed), np.random.default_rng(seed)
    steps = 3 * _NOISE_BLOCK // 10 + 7
    want = [x for _ in range(steps) for x in per_step.standard_normal(10).tolist()]
    got: list[float] = []
    while len(got) < len(want):
        got += blocks.standard_normal(_NOISE_BLOCK).tolist()
    n = len(want)
    assert struct.pack(f"<{n}d", *got[:n]) == struct.pack(f"<{n}d", *want)
