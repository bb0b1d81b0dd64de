"""The physics' radio between the ground and a real autopilot's MAVLink port, on the
autopilot's simulated clock (``flypend physics --autopilot-port``).

A scripted ArduPilot steps ``flypend physics ardupilot``'s JSON port one servo frame at
a time (1200 Hz of simulated time) and plays its SERIAL0 as a TCP server the physics
connects to; a UDP socket is the ground. Real MAVLink 2 frames either way: they keep
their order, arrive at the first servo frame at or after their emulated arrival (the
channel's latency in simulated time, however fast the frames come), are lost as the
seeded channel says, are lost in an outage, and pass byte for byte (signatures and
frames of another dialect); a stranger on the radio port reaches nobody.
"""

from __future__ import annotations

import io
import math
import socket
import threading
import time

import pytest
from test_physics_ardupilot import IDLE

from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.wiring import signing_config
from flypend.harness.live.physics import (
    ArduPilotServer,
    AutopilotRelay,
    PhysicsOptions,
    PhysicsVehicle,
)
from flypend.harness.scenario import load_scenario
from flypend.link import ardupilot_json as aj
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.framing import FrameSplitter, frame_msgid
from flypend.link.transport import TcpServerTransport

RATE = 1200  # ArduPilot's servo frames [Hz]
KEY = bytes(range(32))


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


def _ground(key: bytes | None = None, system: int = 255) -> LinkEnd:
    return LinkEnd.ground(
        thrust_scale=ThrustScale(20.0), signing=signing_config(key, 0), system_id=system
    )


def _autopilot(key: bytes | None = None) -> LinkEnd:
    return LinkEnd.vehicle(thrust_scale=ThrustScale(20.0), signing=signing_config(key, 1))


class Rig:
    """``flypend physics ardupilot`` with its radio, on a thread, and its three peers."""

    def __init__(self, plant, overrides=(), key=None):
        base = [("uplink.loss_rate", 0.0), ("downlink.loss_rate", 0.0)]
        sc = load_scenario("hover", [*base, *overrides])
        self.vehicle = PhysicsVehicle(plant, sc, PhysicsOptions(signing_key=key))
        self.serial0 = TcpServerTransport.open("127.0.0.1", 0)  # ArduPilot's SERIAL0
        url = f"tcp:127.0.0.1:{self.serial0.address[1]}"
        self.relay = AutopilotRelay.open(self.vehicle, url, "127.0.0.1", 0, 1)
        self.log = io.StringIO()
        self.server = ArduPilotServer(
            self.vehicle, "127.0.0.1", 0, 0, out=self.log, relay=self.relay
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.serve, args=(self.stop.is_set,))
        self.thread.start()
        self.servo = self._udp()
        self.gnd = self._udp()
        self.radio = ("127.0.0.1", self.relay.radio.address[1])
        self.k = 0
        deadline = time.monotonic() + 10
        while not self.serial0.connected and time.monotonic() < deadline:
            self.serial0.recv(0.05)  # the physics dials ArduPilot's SERIAL0
        assert self.serial0.connected, self.log.getvalue()
        self.splitter = FrameSplitter()

    @staticmethod
    def _udp() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
        return s

    @property
    def t(self) -> float:
        return self.k / RATE

    def step(self) -> bytes:
        """One servo frame and its reply; then what ArduPilot's SERIAL0 got by then."""
        self.servo.sendto(aj.pack_servo(RATE, self.k, IDLE), self.server.address)
        self.servo.recv(4096)
        self.k += 1
        got = b""
        while True:  # written before the reply: in the socket by now (loopback)
            data = self.serial0.recv(0.002)
            if not data:
                return got
            got += data

    def ground_send(self, data: bytes, sock: socket.socket | None = None) -> None:
        """Send one datagram to the radio port and wait until the physics has read it."""
        st = self.vehicle.side.uplink.stats
        port = self.relay.radio
        before = (st.sent, port.udp.received)
        (sock or self.gnd).sendto(data, self.radio)
        deadline = time.monotonic() + 5
        while (st.sent, port.udp.received) == before and time.monotonic() < deadline:
            time.sleep(0.001)
        assert port.udp.received > before[1]

    def autopilot_send(self, data: bytes) -> None:
        st = self.vehicle.side.downlink.stats
        before = st.sent
        self.serial0.send(data)
        deadline = time.monotonic() + 5
        while st.sent == before and time.monotonic() < deadline:
            time.sleep(0.001)
        assert st.sent > before

    def ground_recv(self, timeout: float = 0.05) -> list[bytes]:
        self.gnd.settimeout(timeout)
        out = []
        try:
            while True:
                out.append(self.gnd.recv(4096))
        except TimeoutError:
            return out

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.server.close()
        self.serial0.close()
        self.servo.close()
        self.gnd.close()


@pytest.fixture
def rig(plant):
    made = []

    def make(*overrides, key=None):
        r = Rig(plant, overrides, key)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def test_uplink_frames_arrive_in_order_at_the_first_step_after_their_latency(rig):
    r = rig(("uplink.latency_s", 0.040))
    for _ in range(12):
        r.step()
    g = _ground()
    sent = [g.pack_heartbeat(6, 8, 0, 0, 4), g.pack_arm(True), g.pack_set_offboard()]
    t_in = r.vehicle.t
    for frame in sent:
        r.ground_send(frame)
    assert r.vehicle.t == t_in  # no step since: they all entered at t_in
    got = b""
    while not got:
        got = r.step()
    # the first servo frame at or after t_in + 40 ms of simulated time, however late in
    # wall time the scripted autopilot runs
    assert r.t == pytest.approx(math.ceil((t_in + 0.040) * RATE - 1e-9) / RATE, abs=1e-12)
    assert r.t - t_in - 0.040 < 1 / RATE
    assert got == b"".join(sent)  # byte for byte, in order
    up = r.vehicle.summary(1.0, {})["link"]["uplink"]
    assert up["sent"] == up["delivered"] == 3 and up["lost"] == 0
    assert up["mean_latency_s"] == pytest.approx(0.040, abs=1e-12)
    assert 0 <= up["handover"]["max_wait_s"] < 1 / RATE
    assert set(up["by_kind"]) == {"HEARTBEAT", "COMMAND_LONG"}
    assert up["by_kind"]["COMMAND_LONG"]["sent"] == 2


def test_downlink_frames_reach_the_ground_after_their_latency_and_modes_are_recorded(rig):
    r = rig(("downlink.latency_s", 0.025))
    g = _ground()
    r.ground_send(g.pack_heartbeat(6, 8, 0, 0, 4))  # the ground locks the radio port
    r.step()
    ap = _autopilot()
    beats = [ap.pack_heartbeat(2, 3, 0, 0, 3), ap.pack_heartbeat(2, 3, 128 | 1, 20, 4)]
    t0 = r.vehicle.t
    r.autopilot_send(beats[0])
    steps_in = 0
    got = []
    while not got:
        r.step()
        steps_in += 1
        got = r.ground_recv(0.02)
    assert r.t >= t0 + 0.025 and r.t - t0 - 0.025 < 1 / RATE
    assert got == [beats[0]]
    t1 = r.vehicle.t
    r.autopilot_send(beats[1])
    for _ in range(40):
        r.step()
    assert r.ground_recv() == [beats[1]]
    modes = r.server.stats()["autopilot_modes"]
    assert modes == [
        {"t": t0, "mode": "STABILIZE", "armed": False},
        {"t": t1, "mode": "GUIDED_NOGPS", "armed": True},
    ]


def test_loss_is_the_seeded_channels_and_an_outage_loses_what_is_sent_in_it(rig):
    n = 400
    lost_by_seed = []
    for _ in range(2):
        r = rig(("uplink.loss_rate", 0.2), ("uplink.latency_s", 0.0), ("seed", 7),
                ("uplink.outages", [[0.1, 0.15]]))  # fmt: skip
        g = _ground()
        frames, arrived = [], b""
        for i in range(n):
            frames.append(g.pack_command_long(31000 + i, ()))
            r.ground_send(frames[-1])
            arrived += r.step()
        for _ in range(3):
            arrived += r.step()
        got = FrameSplitter().feed(arrived)
        assert all(f in frames for f in got)
        assert [frames.index(f) for f in got] == sorted(frames.index(f) for f in got)
        lost = [i for i, f in enumerate(frames) if f not in got]
        st = r.vehicle.side.uplink.stats
        # frame i entered at i / 1200 s: those in [0.1, 0.15) hit the outage
        in_outage = [i for i in range(n) if 0.1 <= i / RATE < 0.15]
        assert st.lost_outage == len(in_outage) and set(in_outage) <= set(lost)
        random = n - len(in_outage)
        # binomial 99 % interval of the random losses (p = 0.2)
        sd = math.sqrt(random * 0.2 * 0.8)
        assert abs(st.lost_random - 0.2 * random) < 2.576 * sd
        assert st.lost == len(lost)
        lost_by_seed.append(lost)
        r.close()
    assert lost_by_seed[0] == lost_by_seed[1]  # the same seed, the same frames lost


def test_signed_frames_pass_unchanged_and_unsigned_ones_are_not_forwarded(rig):
    r = rig(("uplink.latency_s", 0.0), ("downlink.latency_s", 0.0), key=KEY)
    g = _ground(KEY)
    signed = g.pack_arm(True)
    assert signed[2] & 1  # incompat flags: signed
    r.ground_send(signed)
    assert r.step() == signed  # the signature untouched
    r.ground_send(_ground().pack_arm(True))  # the peer's address, unsigned: not forwarded
    assert r.step() == b""
    assert r.relay.stats()["unverified"] == 1
    ap = _autopilot(KEY)
    beat = ap.pack_heartbeat(2, 3, 0, 0, 3)
    r.autopilot_send(beat)
    r.step()
    assert r.ground_recv() == [beat]


def test_frames_of_another_dialect_pass_from_the_ground_and_the_autopilot(rig):
    from pymavlink.dialects.v20 import ardupilotmega as apm

    r = rig(("uplink.latency_s", 0.0), ("downlink.latency_s", 0.0))
    g = _ground()
    r.ground_send(g.pack_heartbeat(6, 8, 0, 0, 4))
    assert r.step()
    mav = apm.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    rangefinder = apm.MAVLink_rangefinder_message(1.5, 2.0).pack(mav)  # ArduPilot's 173
    assert frame_msgid(rangefinder) == 173
    r.ground_send(rangefinder)
    assert r.step() == rangefinder
    mav.srcSystem, mav.srcComponent = 1, 1
    from_ap = apm.MAVLink_rangefinder_message(0.7, 1.0).pack(mav)
    r.serial0.send(from_ap[:5])  # a TCP stream may cut a frame anywhere
    time.sleep(0.05)
    r.autopilot_send(from_ap[5:])
    r.step()
    assert r.ground_recv() == [from_ap]
    assert r.vehicle.side.downlink.stats.by_kind["RANGEFINDER"].delivered == 1


def test_a_stranger_on_the_radio_port_reaches_nobody(rig):
    r = rig(("uplink.latency_s", 0.0), ("downlink.latency_s", 0.0))
    g = _ground()
    r.ground_send(g.pack_heartbeat(6, 8, 0, 0, 4))
    assert r.step()
    stranger = Rig._udp()
    try:
        other = _ground(system=254)
        copycat = _ground()  # the ground's own system id, from another address
        pretender = _ground(system=1)  # the autopilot's system id
        for end in (other, copycat, pretender):
            r.ground_send(end.pack_arm(False), stranger)
        assert r.step() == b""
        refused = r.relay.radio.gate.refused
        assert refused == {"other_system": 1, "other_address": 1, "excluded_system": 1}
        ap = _autopilot()
        r.autopilot_send(ap.pack_heartbeat(2, 3, 0, 0, 3))
        r.step()
        stranger.settimeout(0.1)
        with pytest.raises(TimeoutError):
            stranger.recv(4096)  # the autopilot's frames go to the ground only
        assert len(r.ground_recv()) == 1
    finally:
        stranger.close()


def test_the_autopilots_system_never_takes_the_radio_port(rig):
    """PX4 sends its ground-station link to UDP 14550 by itself: before any ground
    speaks, the autopilot's own frames must not lock the radio port."""
    r = rig()
    px4_gcs = Rig._udp()
    try:
        r.ground_send(_autopilot().pack_heartbeat(2, 12, 0, 0, 3), px4_gcs)
        assert r.relay.radio.peer is None
        r.ground_send(_ground().pack_heartbeat(6, 8, 0, 0, 4))
        assert r.relay.radio.peer == r.gnd.getsockname()
    finally:
        px4_gcs.close()


@pytest.mark.parametrize("command", ["physics", "sitl"])
def test_the_radio_options_of_physics_and_sitl_go_to_the_uplink_and_downlink(command):
    """The same options as flypend sitl: both directions, --set for one, --radio's
    hardware under them; the motion capture's link untouched."""
    from flypend.harness.cli.main import build_parser
    from flypend.harness.cli.options import scenario_overrides

    argv = [command] + (["ardupilot"] if command == "physics" else [])
    argv += ["--loss", "0.05", "--latency", "0.04", "--burst", "3", "--outage", "1:2"]
    argv += ["--outage", "5:5.5", "--radio", "sik-64", "--set", "uplink.jitter_s=0.002"]
    args = build_parser().parse_args(argv)
    sc = load_scenario("hover", scenario_overrides(args))
    for d in (sc.uplink, sc.downlink):
        assert (d.loss_rate, d.latency_s, d.burst_length) == (0.05, 0.04, 3.0)
        assert d.outages == ((1.0, 2.0), (5.0, 5.5))
        assert d.tdm_round_s is not None  # the SiK preset's schedule
    assert sc.uplink.jitter_s == 0.002 and sc.downlink.jitter_s == 0.0
    default = load_scenario("hover", [])
    assert sc.mocap.link == default.mocap.link


def test_the_relay_dials_a_restarted_serial0_again_and_starts_a_new_stream(rig):
    """ArduPilot's SERIAL0 closes (a restart) with half a frame sent: the physics dials
    again, and the new connection's frames are not glued to the old half."""
    r = rig(("uplink.latency_s", 0.0), ("downlink.latency_s", 0.0))
    r.ground_send(_ground().pack_heartbeat(6, 8, 0, 0, 4))
    assert r.step()
    ap = _autopilot()
    beat = ap.pack_heartbeat(2, 3, 0, 0, 3)
    port = r.serial0.address[1]
    r.serial0.send(beat[:7])
    time.sleep(0.05)
    r.serial0.close()
    r.serial0 = TcpServerTransport.open("127.0.0.1", port)
    deadline = time.monotonic() + 10
    while not r.serial0.connected and time.monotonic() < deadline:
        r.step()  # the physics redials while it serves
        r.serial0.recv(0.05)
    assert r.serial0.connected
    again = ap.pack_heartbeat(2, 3, 0, 0, 3)
    r.autopilot_send(again)
    r.step()
    assert r.ground_recv() == [again]
    st = r.relay.stats()
    assert st["connects"] == 2 and st["disconnects"] == 1
    assert st["garbage_bytes"]["autopilot"] == 7  # the half frame, dropped
    assert "closed; dialling again" in r.log.getvalue()
