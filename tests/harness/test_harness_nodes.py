"""Vehicle node, ground node and the mocap sampler, without the FMU."""

import math

import numpy as np
import pytest

from flypend.controllers.interface import Command, MocapSample
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.nodes.sensors import MocapSampler, rotvec_to_quat
from flypend.harness.nodes.vehicle import VehicleMode, VehicleNode
from flypend.link import codec
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.frames import quat_multiply
from flypend.link.messages import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    CommandAck,
    Heartbeat,
)
from flypend.link.signing import SigningConfig
from flypend.link.vehicle_status import px4_custom_mode

SCALE = ThrustScale(20.0)


def _pair():
    vehicle = VehicleNode(
        LinkEnd.vehicle(thrust_scale=SCALE),
        hover_thrust=9.81,
        failsafe_timeout_s=0.5,
        level_gain_per_s=4.0,
        land_after_s=2.0,
    )
    ground = LinkEnd.ground(thrust_scale=SCALE)
    return vehicle, ground


LEVEL = (1.0, 0.0, 0.0, 0.0)


def test_offboard_needs_the_setpoint_stream_first():
    vehicle, ground = _pair()
    assert vehicle.mode is VehicleMode.HOLD
    vehicle.receive(0.0, ground.pack_set_offboard())
    (ack,) = ground.feed(vehicle.outbox.pop(), 0.0)
    assert isinstance(ack, CommandAck) and ack.result == MAV_RESULT_TEMPORARILY_REJECTED
    for k in range(5):
        vehicle.receive(0.02 * k, ground.pack_command(20 * k, (0.1, 0.0, 0.0), 9.81))
    # still in HOLD: commands are not applied, the vehicle levels at hover thrust
    assert vehicle.control(0.1, LEVEL) == pytest.approx((0.0, 0.0, 0.0, 9.81))
    vehicle.receive(0.1, ground.pack_set_offboard())
    (ack,) = ground.feed(vehicle.outbox.pop(), 0.1)
    assert ack.result == MAV_RESULT_ACCEPTED and vehicle.mode is VehicleMode.OFFBOARD
    assert vehicle.receive(0.12, ground.pack_command(120, (0.1, -0.2, 0.3), 12.0))
    wx, wy, wz, a = vehicle.control(0.13, LEVEL)
    assert (wx, wy, wz) == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    assert a == pytest.approx(12.0, abs=1e-5)
    # zero-order hold until the failsafe timeout, then level at hover thrust
    assert vehicle.control(0.6, LEVEL)[3] == pytest.approx(12.0, abs=1e-5)
    tilted = rotvec_to_quat(0.1, 0.0, 0.0)
    wx, wy, wz, a = vehicle.control(0.63, tilted)
    assert vehicle.mode is VehicleMode.FAILSAFE
    assert wx == pytest.approx(-0.4) and a == pytest.approx(9.81 / math.cos(0.1))
    assert any("FAILSAFE" in m for _, m in vehicle.events)
    vehicle.control(2.7, LEVEL)
    assert vehicle.mode is VehicleMode.LAND
    assert vehicle.control(2.71, LEVEL)[3] < 9.81


def test_heartbeat_reports_px4_modes_and_arming():
    vehicle, ground = _pair()
    (hb,) = ground.feed(vehicle.heartbeat(), 0.0)
    assert isinstance(hb, Heartbeat) and hb.armed and hb.mav_type == 2
    vehicle.receive(0.0, ground.pack_arm(False))
    assert vehicle.mode is VehicleMode.DISARMED
    assert vehicle.control(0.0, LEVEL) == (0.0, 0.0, 0.0, 0.0)
    (hb,) = ground.feed(vehicle.heartbeat(), 0.0)
    assert not hb.armed
    assert px4_custom_mode(6) == 6 << 16


def test_garbage_never_commands_the_vehicle():
    vehicle, _ = _pair()
    vehicle.mode = VehicleMode.OFFBOARD
    rng = np.random.default_rng(0)
    for _ in range(200):
        assert not vehicle.receive(0.0, rng.bytes(int(rng.integers(1, 80))))
    assert vehicle.command is None
    assert vehicle.link.stats.delivered == 0


class _Recorder:
    def __init__(self):
        self.samples = []

    def reset(self):
        self.samples.clear()

    def observe(self, sample: MocapSample) -> None:
        self.samples.append(sample)

    def step(self, t: float) -> Command:
        return Command(0.0, 0.0, 0.0, 9.81)

    def diagnostics(self):
        return {}


def test_ground_pairs_pose_and_marker_and_handles_a_missing_marker():
    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    rec = _Recorder()
    node = GroundNode(rec, LinkEnd.ground(thrust_scale=SCALE), rx)
    node.receive_mocap(0.01, sender.pack_mocap(0, (1.0, 2.0, 3.0), LEVEL))
    node.receive_mocap(0.01, sender.pack_marker(0, (1.0, 2.0, 4.15)))
    node.receive_mocap(0.015, sender.pack_mocap(5000, (1.0, 2.0, 3.0), LEVEL))
    node.receive_mocap(0.015, sender.pack_marker(5000, (0.0, 0.0, 0.0), quality=0))
    node.receive_mocap(0.02, sender.pack_mocap(10000, (1.0, 2.0, 3.0), LEVEL))
    frames = node.tick(0.02)  # flushes the pose whose marker never came
    assert len(frames) == 1
    t, pos, marker = zip(*((s.t, s.position, s.marker) for s in rec.samples), strict=True)
    assert t == pytest.approx((0.0, 0.005, 0.01))
    assert pos[0] == pytest.approx((1.0, 2.0, 3.0))
    assert marker[0] == pytest.approx((1.0, 2.0, 4.15))
    assert all(math.isnan(v) for v in marker[1]) and all(math.isnan(v) for v in marker[2])


@pytest.mark.parametrize("compiled", [True, False])
def test_ground_takes_a_capture_in_one_datagram_as_the_message_loop_does(compiled):
    """One datagram of pose and marker (LinkEnd.feed_capture's plain values) gives the
    samples, times and recordings the message loop gives (which a pose listener takes),
    around unpaired poses, mismatched stamps, lost markers and bad frames."""
    if compiled and codec._cwire is None:
        pytest.skip("the link's C kernel is not built")
    rng = np.random.default_rng(5)
    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    taken = []

    class Watched(GroundNode):  # an override of _take: the plain path honours it
        def _take(self, *args):
            taken.append(args)
            super()._take(*args)

    nodes, recs = [], []
    for listen in (False, True, "override"):
        rec = _Recorder()
        rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1, compiled=compiled)
        cls = Watched if listen == "override" else GroundNode
        node = cls(rec, LinkEnd.ground(thrust_scale=SCALE), rx)
        rows = []

        class _Rec:
            next_mocap_t = 0.0

            def mocap(self, t, values, rows=rows):
                rows.append((t, values))

        node.recorder = _Rec()
        if listen is True:
            node.pose_listener = lambda pose, t: None
        nodes.append(node)
        recs.append((rec, rows))
    for k in range(300):
        usec = 5000 * k
        pose = sender.pack_mocap(usec, tuple(rng.normal(size=3)), LEVEL)
        stamp = usec if rng.random() < 0.8 else usec + 1
        quality = 0 if rng.random() < 0.1 else 255
        marker = sender.pack_marker(stamp, tuple(rng.normal(size=3)), quality=quality)
        how = rng.random()
        if how < 0.6:
            data = [pose + marker]
        elif how < 0.7:
            data = [pose, marker]
        elif how < 0.8:
            data = [pose]
        elif how < 0.9:
            data = [marker + pose]
        else:
            data = [pose + marker[:-3] + b"xyz"]
        t = 0.005 * k + 0.01
        for node in nodes:
            for d in data:
                node.receive_mocap(t, d)
            if k % 4 == 0:
                node.tick(t)
    (fast, fast_rows), (loop, loop_rows), (over, over_rows) = recs
    assert len(fast.samples) > 200 and len(fast_rows) == len(fast.samples)
    assert len(taken) == len(over.samples) == len(fast.samples)
    assert repr(over_rows) == repr(fast_rows)

    def key(s):
        return (s.t, s.position, s.quaternion, tuple(map(repr, s.marker)))

    assert list(map(key, fast.samples)) == list(map(key, loop.samples))
    assert repr(fast_rows) == repr(loop_rows)
    assert nodes[0].mocap.stats.as_dict() == nodes[1].mocap.stats.as_dict()


def test_ground_node_takes_a_pendulum_controller_sample_by_sample():
    # PendulumController's observe_values (no MocapSample built) unless a subclass
    # changed observe, and again after the controller is replaced
    from flypend.controllers.controller import PendulumController

    class Recording(PendulumController):
        def __init__(self) -> None:
            super().__init__()
            self.samples: list[MocapSample] = []

        def observe(self, sample: MocapSample) -> None:
            self.samples.append(sample)
            super().observe(sample)

    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    plain, recording = PendulumController(), Recording()
    node = GroundNode(plain, LinkEnd.ground(thrust_scale=SCALE), rx)
    node.receive_mocap(0.01, sender.pack_mocap(10000, (1.0, 2.0, 3.0), LEVEL))
    node.receive_mocap(0.01, sender.pack_marker(10000, (1.0, 2.0, 4.15)))
    assert plain.observer.t == pytest.approx(0.01)
    node.controller = recording
    node.receive_mocap(0.015, sender.pack_mocap(15000, (1.0, 2.0, 3.0), LEVEL))
    node.receive_mocap(0.015, sender.pack_marker(15000, (1.0, 2.0, 4.15)))
    assert [s.t for s in recording.samples] == pytest.approx([0.015])
    assert recording.observer.t == pytest.approx(0.015) and plain.observer.t == pytest.approx(0.01)


def test_ground_node_gives_a_pendulum_controller_its_kernel_then_its_python(monkeypatch):
    # the compiled kernel straight from the ground node, its Python for what the kernel
    # leaves (the first sample, a refusal), the same estimate as a pure-Python controller;
    # a subclass that changed observe_values gets each sample through it
    from flypend.controllers import observer as observer_mod
    from flypend.controllers.controller import PendulumController

    class Values(PendulumController):
        def observe_values(self, t, p, q, marker):
            self.n = getattr(self, "n", 0) + 1
            super().observe_values(t, p, q, marker)

    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    compiled = PendulumController()
    with monkeypatch.context() as m:
        m.setattr(observer_mod, "COMPILED", False)
        python = PendulumController()
    ctls = [compiled, python, Values()]
    nodes, rows = [], []
    for ctl in ctls:
        rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
        nodes.append(GroundNode(ctl, LinkEnd.ground(thrust_scale=SCALE), rx))
        rows.append([])

        class _Rec:  # every capture recorded, from 0.3 s on
            next_mocap_t = 0.3

            def mocap(self, t, values, rows=rows[-1]):
                rows.append((t, values))

        nodes[-1].recorder = _Rec()
    kernel, capture = nodes[0]._observe_c, nodes[0]._capture_c
    if compiled.observer.compiled:
        assert kernel is not None and capture is not None
    assert all(n._observe_c is None and n._capture_c is None for n in nodes[1:])
    # the whole capture's kernel first, the sample's kernel and the Python for what it
    # leaves: taken[kernel][left]
    taken = [[0, 0], [0, 0]]

    def counting(which, f):
        def counted(*args):
            r = f(*args)
            taken[which][r is None] += 1
            return r

        return counted

    if kernel is not None:
        nodes[0]._observe_c = counting(0, kernel)
        nodes[0]._capture_c = counting(1, capture)
    rng = np.random.default_rng(11)
    for k in range(200):
        usec = 5000 * (k + 1)
        p = (float(rng.normal(0.0, 0.01)), 0.0, 1.0)
        if k == 150:
            p = (5.0, 0.0, 1.0)  # a jump the gate refuses
        quality = 0 if k % 7 == 3 else 255  # (a lost marker: NaN)
        data = sender.pack_mocap(usec, p, LEVEL)
        data += sender.pack_marker(usec, (p[0], 0.0, 1.9), quality=quality)
        for node in nodes:
            node.receive_mocap(usec * 1e-6 + 0.002, data)
    est = [list(c.observer.estimate) for c in ctls]
    assert repr(est[0]) == repr(est[1]) == repr(est[2])
    assert repr(compiled.diagnostic_values()) == repr(python.diagnostic_values())
    assert compiled.refusals() == python.refusals() and sum(python.refusals().values()) == 1
    assert ctls[2].n == 200
    assert len(rows[0]) == 141 and repr(rows[0]) == repr(rows[1]) == repr(rows[2])
    if kernel is not None:
        assert taken[1][0] > 190 and taken[1][1] >= 3 and taken[0] == [0, taken[1][1]]


def test_ground_node_steps_a_pendulum_controller_without_the_command():
    # PendulumController's step_values unless a subclass changed step: the same frame
    # either way, and a subclass's step is the one called
    from flypend.controllers.controller import PendulumController

    class Counting(PendulumController):
        def __init__(self) -> None:
            super().__init__()
            self.steps = 0

        def step(self, t: float) -> Command:
            self.steps += 1
            return super().step(t)

    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    frames = []
    for ctl in (PendulumController(), Counting()):
        rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
        node = GroundNode(ctl, LinkEnd.ground(thrust_scale=SCALE), rx)
        node.receive_mocap(0.01, sender.pack_mocap(10000, (0.01, -0.02, 1.0), LEVEL))
        node.receive_mocap(0.01, sender.pack_marker(10000, (0.02, 0.0, 1.9)))
        frames.append(node.tick(0.02)[0])
        d = ctl.diagnostics()
        cmd = tuple(d[k] for k in ("cmd_omega_x", "cmd_omega_y", "cmd_omega_z", "cmd_a"))
        assert node.last_command == cmd and all(math.isfinite(v) for v in cmd)
    assert frames[0] == frames[1] and ctl.steps == 1


def test_ground_requests_offboard_until_accepted():
    rec = _Recorder()
    radio = LinkEnd.ground(thrust_scale=SCALE)
    node = GroundNode(rec, radio, LinkEnd.mocap(system_id=255, component_id=190, peer_system=1))
    vehicle_end = LinkEnd.vehicle(thrust_scale=SCALE)
    counts = [len(node.tick(0.02 * k)) for k in range(60)]
    assert counts[0] == 1 and counts[5] == 2  # stream first, then a request ...
    assert sum(c == 2 for c in counts) == 3  # ... repeated every 0.5 s
    node.receive_radio(1.19, vehicle_end.pack_heartbeat(2, 12, 0, 0x03040000, 3))  # AUTO.LOITER
    node.receive_radio(1.2, vehicle_end.pack_command_ack(176, MAV_RESULT_ACCEPTED, 255, 190))
    assert node.vehicle_offboard
    assert len(node.tick(1.22)) == 1


def test_mocap_sampler_noise_free_and_biased():
    names = ["x", "y", "z", "qw", "qx", "qy", "qz", "tip_x", "tip_y", "tip_z"]
    idx = {n: i for i, n in enumerate(names)}
    q_true = rotvec_to_quat(0.0, 0.2, 0.0)
    out = np.array([1.0, 2.0, 3.0, *q_true, 0.1, 0.2, 4.0])
    clean = MocapSampler(idx, position_noise_m=0.0, attitude_noise_rad=0.0, marker_noise_m=0.0,
                         attitude_bias_rad=(0.0, 0.0, 0.0), seed=1, capacity=2)  # fmt: skip
    pos, q, marker = clean.sample(out)
    assert pos == (1.0, 2.0, 3.0) and marker == (0.1, 0.2, 4.0)
    assert q == pytest.approx(q_true)
    biased = MocapSampler(idx, position_noise_m=0.0, attitude_noise_rad=0.0, marker_noise_m=0.0,
                          attitude_bias_rad=(0.0, 0.01, 0.0), seed=1, capacity=1)  # fmt: skip
    _, q, _ = biased.sample(out)
    assert q == pytest.approx(rotvec_to_quat(0.0, 0.21, 0.0))  # body-fixed pitch bias
    with pytest.raises(ValueError, match="exhausted"):
        biased.sample(out)
    noisy = MocapSampler(idx, position_noise_m=0.01, attitude_noise_rad=0.0, marker_noise_m=0.0,
                         attitude_bias_rad=(0.0, 0.0, 0.0), seed=3, capacity=4000)  # fmt: skip
    xs = np.array([noisy.sample(out)[0][0] for _ in range(4000)])
    assert np.std(xs) == pytest.approx(0.01, rel=0.05)
    assert np.mean(xs) == pytest.approx(1.0, abs=4 * 0.01 / math.sqrt(4000))


@pytest.mark.skipif(not codec.COMPILED, reason="the link's C kernel is not built or is off")
def test_mocap_capture_in_c_is_its_python_twin_bit_for_bit():
    """MocapSampler.capture through the link's C kernel (LinkEnd.pack_capture) gives
    the bytes, the end's counters and sequence numbers, and the sampler's position in
    its noise block of the Python path (sample, pack_mocap, pack_marker) on random and
    extreme outputs: NaN, a float32 overflow (the same error), seq wrapping at 255 (also
    between a capture's two frames); the outputs as an array or a memoryview of one."""
    names = ["vx", "x", "y", "z", "qw", "qx", "qy", "qz", "r", "tip_x", "tip_y", "tip_z"]
    idx = {n: i for i, n in enumerate(names)}
    kw = dict(position_noise_m=0.003, attitude_noise_rad=0.02, marker_noise_m=0.004,
              attitude_bias_rad=(0.01, -0.02, 0.03), seed=11, capacity=700)  # fmt: skip
    ends = [LinkEnd.mocap(system_id=100, component_id=0, peer_system=255, compiled=c)
            for c in (True, False)]  # fmt: skip
    samplers = [MocapSampler(idx, **kw) for _ in ends]
    rng = np.random.default_rng(4)
    c_path = 0
    for k in range(700):
        out = rng.normal(size=len(names)) * float(rng.choice((0.1, 1.0, 100.0)))
        if k % 97 == 5:
            out[int(rng.integers(0, len(names)))] = math.nan
        if k % 131 == 7:
            out[1] = 4e38  # x beyond float32: both paths refuse it
        usec, quality = int(rng.integers(0, 2**63)), int(rng.choice((0, 255, 17)))
        got = []
        for end, sampler in zip(ends, samplers, strict=True):
            try:
                got.append(sampler.capture(memoryview(out) if k % 2 else out, end, usec, quality))
            except (ValueError, OverflowError) as e:  # the same error from either path
                got.append((type(e), str(e)))
            got.append((end.stats.sent, end._mav.seq, sampler._k))
        assert got[:2] == got[2:], k
        c_path += isinstance(got[0], bytes)
    assert c_path > 690 and ends[1].stats.sent == ends[0].stats.sent > 1300
    ends[0]._mav.seq = 255
    samplers[0].reset(12)
    pair = samplers[0].capture(out * 0.0, ends[0], 1, 255)
    assert (pair[4], pair[12 + pair[1] + 4], ends[0]._mav.seq) == (255, 0, 1)
    block = np.zeros((3, 10))
    pack = codec._cwire.pack_capture
    assert isinstance(pack(ends[0]._mav, 1, out, 1, 4, 9, block, 2, 0), bytes)
    assert pack(ends[0]._mav, 1, out, 1, 4, 9, block, 3, 0) is None  # past the block
    assert pack(ends[0]._mav, 1, out, 1, 4, 9, np.zeros(29), 2, 0) is None  # a short row
    assert pack(ends[0]._mav, 1, out, 1, 4, 9, block.astype(np.float32), 0, 0) is None
    assert pack(ends[0]._mav, 1, out, 1, 4, 9, np.zeros((10, 3)).T, 0, 0) is None  # strided
    assert pack(ends[0]._mav, 1, out, 1, 4, 9, [0.0] * 10, 0, 0) is None  # not a buffer
    assert pack(ends[0]._mav, 1, out, 1, 4, 10, block, 0, 0) is None
    assert pack(ends[0]._mav, 1, out.astype(np.float32), 1, 4, 9, block, 0, 0) is None


@pytest.mark.skipif(not codec.COMPILED, reason="the link's C kernel is not built or is off")
def test_mocap_capture_kernel_is_the_samplers_capture_bit_for_bit():
    """The vehicle side's one C call per capture (LinkEnd.capture_kernel: sampler and
    pack together) gives what MocapSampler.capture gives on the pure-Python path: the
    bytes, the end's counters and sequence numbers, the sampler's position in its noise
    block, the same errors (a NaN or float32 overflow: None, then the sampler's own
    capture says), and None with nothing changed at an exhausted block; its time_usec
    Python's round(t * 1e6) of the capture time t [s] (halves to even), and None where
    round refuses t or the payload cannot hold it."""
    names = ["vx", "x", "y", "z", "qw", "qx", "qy", "qz", "r", "tip_x", "tip_y", "tip_z"]
    idx = {n: i for i, n in enumerate(names)}
    kw = dict(position_noise_m=0.003, attitude_noise_rad=0.02, marker_noise_m=0.004,
              attitude_bias_rad=(0.01, -0.02, 0.03), seed=5, capacity=400)  # fmt: skip
    ends = [LinkEnd.mocap(system_id=100, component_id=0, peer_system=255, compiled=c)
            for c in (True, False)]  # fmt: skip
    kern = ends[0].capture_kernel
    assert kern is not None and ends[1].capture_kernel is None
    samplers = [MocapSampler(idx, **kw) for _ in ends]
    rng = np.random.default_rng(9)
    c_path = 0
    for k in range(402):
        out = rng.normal(size=len(names)) * float(rng.choice((0.1, 1.0, 100.0)))
        if k % 53 == 5:
            out[int(rng.integers(0, len(names)))] = math.nan
        if k % 71 == 7:
            out[1] = -4e38
        # a capture time [s]: any, or a half microsecond (round's halves go to even)
        t = float(rng.choice((rng.uniform(0.0, 1e4), 1e-6 * (rng.integers(0, 2**40) + 0.5))))
        quality = int(rng.choice((0, 255, 17)))
        got = []
        for end, sampler in zip(ends, samplers, strict=True):
            try:
                b = kern(end, sampler, t, memoryview(out), quality) if end.compiled else None
                c_path += b is not None
                if b is None:
                    b = sampler.capture(memoryview(out), end, round(t * 1e6), quality)
                got.append(b)
            except (ValueError, OverflowError) as e:
                got.append((type(e), str(e)))
            got.append((end.stats.sent, end._mav.seq, sampler._k))
        assert got[:2] == got[2:], k
    assert got[0][0] is ValueError and "exhausted" in got[0][1]  # past the block: both
    assert c_path > 390
    sent, seq = ends[0].stats.sent, ends[0]._mav.seq
    assert kern(ends[0], samplers[0], 1.0, out, 255) is None  # exhausted: nothing changed
    assert (ends[0].stats.sent, ends[0]._mav.seq, samplers[0]._k) == (sent, seq, 400)
    with pytest.raises(TypeError, match="5 arguments"):
        kern(ends[0], samplers[0], 1, out)
    with pytest.raises(AttributeError):
        kern(ends[0], object(), 1, out, 255)
    # times round refuses or the payload cannot hold, and one that is not a float: the
    # kernel gives None with nothing changed, and the sampler's capture says
    out = np.ones(len(names))
    for t in (2.0**64 * 1e-6, math.inf, math.nan, -1.5e-6, 2.5e-6, 1):
        got = []
        for end, sampler in zip(ends, samplers, strict=True):
            sampler._k = 0
            b = kern(end, sampler, t, memoryview(out), 255) if end.compiled else None
            if end.compiled and t == 2.5e-6:
                assert b is not None  # (2.5 us: 2, round's half to even)
            try:
                if b is None:
                    b = sampler.capture(memoryview(out), end, round(t * 1e6), 255)
                got.append(b)
            except (ValueError, OverflowError) as e:
                got.append((type(e), str(e)))
            got.append((end.stats.sent, end._mav.seq, sampler._k))
        assert got[:2] == got[2:], t

    # a sampler whose _k is a property: the kernel reads and sets it through it
    class Counted(MocapSampler):
        @property
        def _k(self) -> int:
            return self.__dict__["k_store"]

        @_k.setter
        def _k(self, v: int) -> None:
            self.__dict__["k_store"] = v

    got = []
    for sampler in (Counted(idx, **kw), MocapSampler(idx, **kw)):
        end = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
        got.append([kern(end, sampler, 0.001 * j, memoryview(out), 255) for j in range(3)])
        assert sampler._k == 3 and end.stats.sent == 6
        assert ("_k" in vars(sampler)) == (type(sampler) is MocapSampler)  # (the property's)
    assert got[0] == got[1] and None not in got[0]
    signing = SigningConfig(key=bytes(range(32)), link_id=1, initial_timestamp=1)
    signed = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255, signing=signing)
    assert signed.capture_kernel is None  # a signing end: the sampler's capture


def test_quaternion_helpers():
    a = rotvec_to_quat(0.3, 0.0, 0.0)
    assert quat_multiply(a, a) == pytest.approx(rotvec_to_quat(0.6, 0.0, 0.0))
    assert rotvec_to_quat(0.0, 0.0, 0.0) == (1.0, 0.0, 0.0, 0.0)


def test_mocap_noise_block_is_the_stacked_formula():
    """The noise block filled column by column holds the bytes of the formula it replaced
    (the noise drawn, the attitude error stacked, the three parts concatenated), with and
    without noise, bias or both: signed zeros included."""
    from flypend.link.frames import euler_zyx_to_quat

    names = ["x", "y", "z", "qw", "qx", "qy", "qz", "tip_x", "tip_y", "tip_z"]
    idx = {n: i for i, n in enumerate(names)}
    for sig, bias, cap in (
        ((0.003, 0.02, 0.004), (0.01, -0.02, 0.03), 700),
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 5),
        ((0.001, 0.0, 0.0), (0.0, 0.2, 0.0), 64),
        ((0.0, 1.5, 0.0), (0.0, 0.0, 0.0), 300),
    ):
        kw = dict(position_noise_m=sig[0], attitude_noise_rad=sig[1], marker_noise_m=sig[2])
        m = MocapSampler(idx, **kw, attitude_bias_rad=bias, seed=11, capacity=cap)
        noise = np.random.default_rng(11).standard_normal((cap, 9)) * np.repeat(sig, 3)
        rv = noise[:, 3:6]
        angle = np.linalg.norm(rv, axis=1)
        half = 0.5 * angle
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
        nw, nx, ny, nz = np.cos(half), k * rv[:, 0], k * rv[:, 1], k * rv[:, 2]
        bw, bx, by, bz = euler_zyx_to_quat(*bias)
        err = np.stack(
            [
                bw * nw - bx * nx - by * ny - bz * nz,
                bw * nx + bx * nw + by * nz - bz * ny,
                bw * ny - bx * nz + by * nw + bz * nx,
                bw * nz + bx * ny - by * nx + bz * nw,
            ],
            axis=1,
        )
        want = np.concatenate([noise[:, 0:3], err, noise[:, 6:9]], axis=1)
        assert m._noise.dtype == np.float64 and m._noise.flags.c_contiguous
        assert m._noise.tobytes() == want.tobytes()
