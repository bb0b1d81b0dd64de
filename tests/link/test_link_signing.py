"""MAVLink 2 signing on the command path: accepts what it must, rejects what it must."""

from __future__ import annotations

import base64
import hashlib

import pytest
from pymavlink.dialects.v20 import common as stock

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import (
    SigningConfig,
    key_from_passphrase,
    load_key,
    timestamp_from_unix,
)

SCALE = ThrustScale(20.0)
KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
T0 = timestamp_from_unix(1_800_000_000.0)


def pair(vehicle_allow=frozenset(), ground_key=KEY, ground_ts=T0):
    g = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(ground_key, 7, ground_ts))
    v = LinkEnd.vehicle(
        thrust_scale=SCALE, signing=SigningConfig(KEY, 1, T0, allow_unsigned=vehicle_allow)
    )
    return g, v


def test_signed_command_is_accepted_and_marked():
    g, v = pair()
    buf = g.pack_command(1, (0.1, 0.2, 0.3), 10.0)
    assert buf[2] & 1 and len(buf) == 51 + 13
    (c,) = v.feed(buf, 0.0)
    assert c.signed and c.a_mps2 == pytest.approx(10.0)
    (arm,) = v.feed(g.pack_arm(True), 0.0)
    assert arm.signed
    # the stock common decoder still reads the signed frame
    assert stock.MAVLink(None).parse_buffer(buf)[0].thrust == pytest.approx(0.5)


def test_unsigned_wrong_key_and_replayed_commands_are_rejected():
    g, v = pair()
    plain = LinkEnd.ground(thrust_scale=SCALE)
    assert v.feed(plain.pack_command(1, (0, 0, 0), 5.0), 0.0) == []
    assert v.feed(plain.pack_arm(True), 0.0) == []
    assert v.stats.rejected_reasons == {"unsigned": 2}
    forger, _ = pair(ground_key=OTHER)
    assert v.feed(forger.pack_command(2, (0, 0, 0), 5.0), 0.0) == []
    assert v.stats.rejected_reasons["bad_signature"] == 1
    good = g.pack_command(3, (0, 0, 0), 5.0)
    assert len(v.feed(good, 0.0)) == 1
    assert v.feed(good, 0.0) == []  # the same bytes again: a replay
    older = SigningConfig(KEY, 7, T0 - 10)  # same stream, older time stamps
    g_old = LinkEnd.ground(thrust_scale=SCALE, signing=older)
    assert v.feed(g_old.pack_command(4, (0, 0, 0), 5.0), 0.0) == []
    assert v.stats.rejected_reasons["replay"] == 2
    # a new stream more than a minute behind the receiver's clock is a replay too
    stale = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(KEY, 9, T0 - 7_000_000))
    assert v.feed(stale.pack_command(5, (0, 0, 0), 5.0), 0.0) == []
    assert v.stats.rejected_reasons["replay"] == 3
    assert v.stats.delivered == 1
    assert v.stats.rejected == 6
    # the genuine stream carries on
    assert len(v.feed(g.pack_command(6, (0, 0, 0), 5.0), 0.0)) == 1


def test_a_forged_future_time_stamp_does_not_lock_out_the_real_sender():
    g, v = pair()
    forger = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(OTHER, 7, (1 << 48) - 1000))
    assert v.feed(forger.pack_command(1, (0, 0, 0), 5.0), 0.0) == []
    assert len(v.feed(g.pack_command(2, (0, 0, 0), 5.0), 0.0)) == 1


def test_whitelist_hole_lets_no_command_through():
    # pymavlink's allow_unsigned_callback accepts whitelisted ids even when wrongly signed:
    g, v = pair(vehicle_allow=frozenset({"HEARTBEAT"}))
    forger, _ = pair(ground_key=OTHER)
    (hb,) = v.feed(forger.pack_heartbeat(6, 8, 0, 0, 4), 0.0)  # the documented hole
    assert hb.system_id == 255
    assert v.feed(forger.pack_command(1, (0, 0, 0), 5.0), 0.0) == []
    assert v.feed(forger.pack_arm(True), 0.0) == []
    assert v.stats.rejected_reasons == {"bad_signature": 2}
    # commands can't be whitelisted at all...
    for name in ("SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
        with pytest.raises(ValueError, match="allow_unsigned may not contain"):
            SigningConfig(KEY, 1, T0, allow_unsigned=frozenset({name}))
    # ...and even a callback that lets everything through delivers no unsigned command
    v.mavlink.signing.allow_unsigned_callback = lambda mav, msg_id: True
    plain = LinkEnd.ground(thrust_scale=SCALE)
    assert v.feed(forger.pack_command(2, (0, 0, 0), 5.0), 0.0) == []
    assert v.feed(plain.pack_command(3, (0, 0, 0), 5.0), 0.0) == []
    assert v.feed(plain.pack_arm(True), 0.0) == []
    assert v.stats.rejected_reasons["unsigned_command"] == 3
    assert v.stats.delivered == 1  # the heartbeat only


def test_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    b64 = tmp_path / "b64.key"
    b64.write_text(base64.b64encode(KEY).decode() + "\n")
    assert load_key(raw) == load_key(hexf) == load_key(b64) == KEY
    for i, bad in enumerate((b"short", b"zz" * 32, base64.b64encode(KEY[:16]), b"")):
        p = tmp_path / f"bad{i}.key"
        p.write_bytes(bad)
        with pytest.raises(ValueError, match="expected 32 raw bytes"):
            load_key(p)
    cfg = SigningConfig.from_file(hexf, link_id=3, initial_timestamp=T0)
    assert cfg.key == KEY and str(KEY) not in repr(cfg) and KEY.hex() not in repr(cfg)
    assert key_from_passphrase("secret") == hashlib.sha256(b"secret").digest()
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"x" * 31, 1, T0)
    with pytest.raises(ValueError, match="link_id"):
        SigningConfig(KEY, 256, T0)
    assert timestamp_from_unix(1420070400.0) == 0
    assert timestamp_from_unix(1420070401.0) == 100_000


def test_mavlink1_frames_on_a_signed_link_are_unsigned_whatever_their_sequence():
    from pymavlink.dialects.v10 import common as v1

    _, v = pair()
    mav = v1.MAVLink(None, 255, 190)
    for _ in range(4):  # sequence numbers 0..3: byte 2 of a MAVLink 1 frame
        assert v.feed(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav), 0.0) == []
    assert v.stats.rejected_reasons == {"unsigned": 4}


# --- time stamps: bounded future, start-up floor, per-stream state ------


class WallClock:
    """A settable wall clock [Unix s]."""

    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


UNIX0 = 1_800_000_000.0


def _clocked_ground(wall, link_id, ts=None, **ids):
    cfg = SigningConfig(KEY, link_id, timestamp_from_unix(wall()) if ts is None else ts, clock=wall)
    return LinkEnd.ground(thrust_scale=SCALE, signing=cfg, **ids)


def _clocked_vehicle(wall):
    cfg = SigningConfig(KEY, 1, timestamp_from_unix(wall()), clock=wall)
    return LinkEnd.vehicle(thrust_scale=SCALE, signing=cfg)


def test_a_signed_frame_stamped_a_year_ahead_locks_nobody_out():
    wall = WallClock(UNIX0)
    v = _clocked_vehicle(wall)
    year = timestamp_from_unix(UNIX0 + 365 * 86400)
    ahead = _clocked_ground(wall, 7, ts=year)
    assert v.feed(ahead.pack_arm(True), 0.0) == []  # correctly signed, but from the future
    assert v.stats.rejected_reasons == {"future_timestamp": 1}
    # within the bound it is taken, and still moves only its own stream
    near = _clocked_ground(wall, 8, ts=timestamp_from_unix(UNIX0 + 50.0))
    assert len(v.feed(near.pack_arm(True), 0.0)) == 1
    wall.t += 1.0
    # every later legitimate stream: a new link id, a new component, the old one
    for end in (
        _clocked_ground(wall, 9),
        _clocked_ground(wall, 7, component_id=191),
        _clocked_ground(wall, 2),
    ):
        (arm,) = v.feed(end.pack_arm(False), 0.0)
        assert arm.signed and arm.params[0] == 0.0
    assert v.mavlink.signing.timestamp < timestamp_from_unix(wall() + 1.0)  # clock not moved
    assert v.stats.rejected_reasons == {"future_timestamp": 1}


def test_a_frame_captured_before_a_restart_is_refused_after_it():
    wall = WallClock(UNIX0)
    before = _clocked_vehicle(wall)
    g = _clocked_ground(wall, 2)
    wall.t += 0.5
    captured = g.pack_arm(True)
    assert len(before.feed(captured, 0.0)) == 1
    wall.t += 5.0  # the vehicle restarts 5 s later: well inside pymavlink's one minute
    after = _clocked_vehicle(wall)
    assert after.feed(captured, 0.0) == []
    assert after.stats.rejected_reasons == {"replay": 1}
    # pymavlink's own rule would have taken it
    from pymavlink.dialects.v20 import common as stock

    mav = stock.MAVLink(None, 1, 1)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = timestamp_from_unix(wall())
    assert mav.check_signature(bytearray(captured), 255, 190)
    # the genuine ground carries on after the restart: its clock is past start-up
    wall.t += 0.1
    assert len(after.feed(g.pack_arm(True), 0.0)) == 1
    # LinkEnd.reset() is a restart too
    after.reset()
    assert after.feed(captured, 0.0) == []


def test_replay_state_is_kept_per_link_system_and_component():
    wall = WallClock(UNIX0)
    v = _clocked_vehicle(wall)
    a = _clocked_ground(wall, 3)
    b = _clocked_ground(wall, 3, component_id=191)
    c = _clocked_ground(wall, 4)
    wall.t += 1.0
    late_b = b.pack_arm(True)  # stamped after a's and c's next frames
    wall.t -= 0.5
    for end in (a, c):
        assert len(v.feed(end.pack_arm(True), 0.0)) == 1
    assert len(v.feed(late_b, 0.0)) == 1
    assert v.feed(late_b, 0.0) == []  # the same stream again: a replay
    assert len(v.feed(a.pack_arm(True), 0.0)) == 1  # a's stream is its own
    assert set(v.mavlink.verifier.streams) == {(3, 255, 190), (3, 255, 191), (4, 255, 190)}


def test_outgoing_time_stamps_follow_the_clock():
    wall = WallClock(UNIX0)
    g = _clocked_ground(wall, 2)
    first = g.pack_arm(True)
    wall.t += 10.0
    second = g.pack_arm(True)
    ts = [int.from_bytes(f[-12:-6], "little") for f in (first, second)]
    assert ts[0] == timestamp_from_unix(UNIX0)
    assert ts[1] == timestamp_from_unix(UNIX0 + 10.0)
    third = g.pack_arm(True)  # the clock did not move: one tick later
    assert int.from_bytes(third[-12:-6], "little") == ts[1] + 1
    with pytest.raises(ValueError, match="max_future_s"):
        SigningConfig(KEY, 1, T0, max_future_s=-1.0)


def test_frames_sent_past_the_emulated_link_are_no_replays_of_delayed_ones():
    """Lockstep: telemetry signed first waits in the emulated downlink while a barrier
    and a discovery heartbeat, signed later, go out at once. On their own signing link
    id the delayed telemetry is still fresh when it arrives."""
    g, v = pair()
    delayed = [
        v.pack_attitude(1, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        v.pack_heartbeat(2, 12, 1, 0, 3),
    ]
    direct = [v.pack_barrier(0.02), v.pack_heartbeat(2, 12, 33, 0, 3, direct=True)]
    assert direct[0][-13] == direct[1][-13] == (1 + 128) and delayed[0][-13] == 1
    assert g.read_barrier(direct[0]) == pytest.approx(0.02)
    assert len(g.feed(direct[1], 0.0)) == 1
    for fr in delayed:
        assert len(g.feed(fr, 0.0)) == 1
    assert g.stats.rejected == 0
    # the direct stream has its own replay state: a barrier replayed is refused
    assert g.read_barrier(direct[0]) is None
    assert v.stats.sent == 2  # frames past the link are not counted as the link's


def test_read_barrier_refuses_what_is_not_a_fresh_barrier_from_the_peer():
    g, v = pair()
    stranger = LinkEnd.vehicle(thrust_scale=SCALE, signing=SigningConfig(OTHER, 1, T0))
    assert g.read_barrier(stranger.pack_barrier(1.0)) is None  # wrong key
    assert g.read_barrier(v.pack_heartbeat(2, 12, 1, 0, 3)) is None  # not a TIMESYNC
    other_sys = LinkEnd.vehicle(thrust_scale=SCALE, signing=SigningConfig(KEY, 1, T0), system_id=9)
    b = other_sys.pack_barrier(1.0)
    assert g.read_barrier(b) is None and g.read_barrier(b, system_id=9) == pytest.approx(1.0)
    bad = bytearray(v.pack_barrier(2.0))
    bad[12] ^= 0xFF
    assert g.read_barrier(bytes(bad)) is None and g.read_barrier(b"\xfd\x00") is None
    plain = LinkEnd.ground(thrust_scale=SCALE)
    assert plain.read_barrier(
        LinkEnd.vehicle(thrust_scale=SCALE).pack_barrier(3.5)
    ) == pytest.approx(3.5)
    assert g.stats.rejected == 0 and g.stats.corrupted == 0  # not the link's traffic
