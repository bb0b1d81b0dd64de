"""PX4's physics holds its clock for the ground's commands (:class:`GroundTicks`): the
grid learned from the captures' and the commands' stamps, the hold, its time-out."""

from __future__ import annotations

import math

import pytest

from flypend.harness.live.physics import GroundTicks

CAPTURE = 0.005  # 200 Hz motion capture
P = 0.02  # 50 Hz commands


def _ms(g: float) -> float:
    """A ground time as SET_ATTITUDE_TARGET carries it (whole ms, truncated)."""
    return int(g * 1000.0) * 1e-3


def test_the_capture_that_brings_the_next_tick_holds_until_its_command():
    base = 3.0  # the ground's first stamp
    t = GroundTicks()
    for n in range(3):
        t.sent(base + n * CAPTURE)
    t.command(_ms(0.0))  # the ground ticked at its first capture (ground time 0)
    assert not t.pending and t.next_stamp == math.inf  # no period yet
    for n in range(3, 5):
        t.sent(base + n * CAPTURE)
    t.command(_ms(P))  # the tick of capture 4, late: capture 4 already out
    assert t.period == pytest.approx(P, abs=1e-3) and t.base == pytest.approx(base)
    holds = 0
    for k in range(2, 50):
        for n in range(4 * (k - 1) + 1, 4 * k + 1):
            t.sent(base + n * CAPTURE)
            assert t.pending == (n == 4 * k), (k, n)  # only the tick's capture holds
        holds += 1
        t.command(_ms(k * P))
        assert not t.pending
    assert t.holds == holds and t.timeouts == 0
    assert t.base == pytest.approx(base, abs=1e-9)


def test_a_late_first_estimate_only_holds_later_and_a_lost_capture_holds_at_the_next():
    base = 1.0
    t = GroundTicks()
    t.sent(base + 2 * CAPTURE)  # the ground's answer came two captures late
    t.command(0.0)
    t.sent(base + 6 * CAPTURE)
    t.command(P)  # two captures late again: base and grid 10 ms too late
    t.sent(base + 8 * CAPTURE)  # the true tick's capture (k = 2): no hold yet
    assert not t.pending
    t.command(2 * P)  # it came in time: the base is right from now on
    assert t.base == pytest.approx(base)
    for n in (9, 10, 11):
        t.sent(base + n * CAPTURE)
        assert not t.pending
    # capture 12 (k = 3) lost: the ground ticks at capture 13, and so does the hold
    t.sent(base + 13 * CAPTURE)
    assert t.pending
    t.command(3 * P)
    assert not t.pending


def test_a_time_out_holds_no_more_until_a_command_and_a_new_ground_starts_again():
    t = GroundTicks()
    for k in range(3):
        t.sent(k * P)
        t.command(k * P)
    t.sent(3 * P)
    assert t.pending
    t.timed_out()
    assert not t.pending and t.timeouts == 1
    for n in range(1, 20):  # the ground stopped ticking: nothing held
        t.sent(3 * P + n * CAPTURE)
        assert not t.pending
    t.command(4 * P)  # it ticks again, behind: the next capture holds for its next tick
    t.sent(3 * P + 20 * CAPTURE)
    assert t.pending
    t.command(0.0)  # a new client: its grid is learned again
    assert t.restarts == 1 and not t.pending and t.period == math.inf
    t.command(math.nan)  # not a stamp: ignored
    assert t.last_g == 0.0
    assert t.stats() == {
        "holds": 3,
        "timeouts": 1,
        "restarts": 1,
        "period_s": None,
        "base_s": pytest.approx(3 * P + 20 * CAPTURE),  # the new client's first, from above
    }


def test_px4_steps_wait_for_the_command_of_the_capture_that_brings_a_tick():
    """Against a scripted PX4 that answers at once and a ground that ticks on the
    capture stamps but answers late (0.2 s of wall time): the physics holds at the
    capture of each tick (or a later one: the grid's base is learned from above, and
    this ground is never quicker than a physics step) until its command arrives, so the
    ground's wall time costs PX4's clock nothing."""
    import io
    import socket
    import threading
    import time

    from flypend.fmu import spec
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.physics import (
        AutopilotRelay,
        PhysicsOptions,
        PhysicsVehicle,
        Px4Server,
    )
    from flypend.harness.scenario import load_scenario
    from flypend.link import dialect
    from flypend.link.codec import LinkEnd, ThrustScale
    from flypend.link.framing import frame_stamp_s
    from flypend.link.px4_sim import Px4SimEnd

    plant = FmuPlant()
    sc = load_scenario("hover", [("uplink.loss_rate", 0.0), ("mocap.link.loss_rate", 0.0)])
    v = PhysicsVehicle(plant, sc, PhysicsOptions(), spec.AIRFRAMES["px4_iris"])
    relay = AutopilotRelay.open(v, "udpin:127.0.0.1:0", "127.0.0.1", 0, 1)
    server = Px4Server(
        v, "127.0.0.1", 0, 0, answer_timeout_s=30.0, boot_wait_s=30.0, out=io.StringIO(),
        relay=relay, hold_for_ground=True, ground_wait_s=5.0,
    )  # fmt: skip
    stop = threading.Event()
    th = threading.Thread(target=server.serve, args=(stop.is_set,))
    th.start()
    me = Px4SimEnd(1, 1)
    mav = dialect.mavlink().MAVLink(None)
    mav.robust_parsing = True
    px4 = socket.create_connection(server.address, timeout=10)
    px4.sendall(dialect.mavlink().MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(me.mav))
    sensor_t: list[float] = []

    def play_px4():  # answers every HIL_SENSOR at once
        try:
            while not stop.is_set():
                for m in mav.parse_buffer(px4.recv(65536)) or []:
                    if m.get_type() == "HIL_SENSOR":
                        sensor_t.append(m.time_usec * 1e-6)
                        px4.sendall(me.pack_actuator_controls(m.time_usec, [0.0] * 4))
        except OSError:
            pass

    pth = threading.Thread(target=play_px4)
    pth.start()
    mocap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mocap.bind(("127.0.0.1", 0))
    mocap.settimeout(10)
    radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    radio.bind(("127.0.0.1", 0))
    ground = LinkEnd.ground(thrust_scale=ThrustScale(20.0))
    gcs = dialect.mavlink().MAVLink(None, srcSystem=255, srcComponent=190)
    hb = dialect.mavlink().MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs)
    try:
        mocap.sendto(hb, ("127.0.0.1", server.mocap.address[1]))  # the ground attaches
        base = None
        k = 0
        held = []
        while k < 10:
            s = frame_stamp_s(mocap.recv(4096))
            base = s if base is None else base
            if s < base + k * P - 1e-9:
                continue
            if k >= 6:  # the grid is known: the physics waits for this command
                time.sleep(0.1)
                t1 = sensor_t[-1]
                time.sleep(0.1)
                held.append((s, t1, sensor_t[-1]))
            cmd = ground.pack_command(int(k * P * 1000.0 + 1e-6), (0.0, 0.0, 0.0), 9.8)
            radio.sendto(cmd, ("127.0.0.1", relay.radio.address[1]))
            k += 1
        # while the ground took 0.2 s, PX4's clock stood still, a few captures on at most
        for s, t1, t2 in held:  # (the difference of two stamps [s] rounds: 1e-9)
            assert t1 == t2 and t1 - s <= 4 * CAPTURE + 1e-9, held
        assert server.ground_ticks.holds >= 4 and server.ground_ticks.timeouts == 0
        assert server.ground_ticks.period == pytest.approx(P)
    finally:
        stop.set()
        px4.close()
        th.join(timeout=10)
        pth.join(timeout=10)
        server.close()
        plant.close()
        mocap.close()
        radio.close()


def test_the_hold_without_the_relay_is_refused():
    """The ground's commands reach the physics only through the relay: asking for the
    hold without one is an error, not a hold that never happens."""
    import io

    from flypend.fmu import spec
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.physics import PhysicsOptions, PhysicsVehicle, Px4Server
    from flypend.harness.scenario import load_scenario

    plant = FmuPlant()
    try:
        v = PhysicsVehicle(
            plant, load_scenario("hover", {}), PhysicsOptions(), spec.AIRFRAMES["px4_iris"]
        )
        with pytest.raises(ValueError, match="hold_for_ground needs the relay"):
            Px4Server(v, "127.0.0.1", 0, 0, out=io.StringIO(), hold_for_ground=True)
    finally:
        plant.close()


def test_the_pose_stamps_read_as_frame_stamp_s_reads_them():
    """Px4Server's shortcut to the captures' stamps (``_pose_stamp_s``) is
    ``frame_stamp_s`` of every ATT_POS_MOCAP and None for any other frame: MAVLink 1
    and 2, stamps cut by MAVLink 2's trailing zeros, other messages, short frames."""
    from flypend.harness.live.physics import _pose_stamp_s
    from flypend.link import dialect
    from flypend.link.framing import MSGID_ATT_POS_MOCAP, frame_msgid, frame_stamp_s

    mod = dialect.mavlink()
    frames = []
    for v2 in (True, False):
        mav = mod.MAVLink(None, 1, 1)
        if not v2:
            mav.WIRE_PROTOCOL_VERSION = "1.0"
        for usec in (0, 1, 255, 2**16 + 3, 2**40 + 5, 2**63 + 7, 1_234_567_890):
            for q in ([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]):
                frames.append(mod.MAVLink_att_pos_mocap_message(usec, q, 0, 0, 0).pack(mav))
        frames.append(mod.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
        frames.append(
            mod.MAVLink_set_attitude_target_message(123, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0).pack(
                mav
            )
        )
    frames.append(frames[0][:12])  # cut short
    frames.append(bytes([0xFD, 0, 0, 0, 0, 1, 1, MSGID_ATT_POS_MOCAP, 0, 0, 0, 0]))  # empty payload
    frames.append(b"\x00junk")
    seen = 0
    for d in frames:
        want = frame_stamp_s(d) if frame_msgid(d) == MSGID_ATT_POS_MOCAP else None
        got = _pose_stamp_s(d)
        assert got == want and type(got) is type(want)
        seen += want is not None
    assert seen > 20
