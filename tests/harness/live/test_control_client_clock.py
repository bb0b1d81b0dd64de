"""The ground clock against a simulator's clock that runs slow in spells (PX4 SIH).

PX4 SIH advances its clock by its own physics steps, so on a loaded machine its pose
stamps (``time_boot_ms``) fall behind the local clock: here it lost 5 % on average and
ran at 0.6-0.7x for a second at a time. The sequences below are synthetic and seeded
(virtual time, no sockets): such a sender clock, 2 % slow between the spells, with
order-preserving delivery jitter of up to 0.15 s (late samples come in bursts) and
held-back bursts. The ground clock must keep ground time close enough to the stamps
that the controller never loses its pose.
"""

from __future__ import annotations

import io
import math
import random

import pytest
from fakes import NullTransport
from pymavlink.dialects.v20 import ardupilotmega as apm

from flypend.controllers.modes import Mode
from flypend.harness.live.control_client import ClientOptions, ControlClient, GroundClock
from flypend.harness.scenario import load_scenario

MOCAP_TIMEOUT_S = 0.3  # what the PX4 e2e test gives the controller
RATE_HZ = 50.0  # PX4's pose stream, as requested
LATENCY_S = 0.010


def _slow_sender(seconds: float, seed: int, *, bursts: bool = False) -> list[tuple[float, float]]:
    """(stamp, arrival) pairs [s]: sender clock vs local clock, in arrival order.

    One sample per 20 ms of the sender's clock, which runs at 0.98x, and at 0.6x for
    0.6 s every 3 to 6 s; delivery takes 2 ms plus up to 0.15 s of jitter, in order.
    With ``bursts``, every 2 s the delivery is also held back 0.15 s and released at once.
    """
    rng = random.Random(seed)
    step = 1.0 / RATE_HZ
    out: list[tuple[float, float]] = []
    local, stamp, prev = 5.0, 1000.0, -math.inf
    next_spell, spell_end, next_burst = rng.uniform(3.0, 6.0), -1.0, 2.0
    while local < seconds:
        if local >= next_spell:
            spell_end = local + 0.6
            next_spell += 0.6 + rng.uniform(3.0, 6.0)
        local += step / (0.6 if local < spell_end else 0.98)
        stamp += step
        arrival = local + 0.002 + rng.uniform(0.0, 0.15)
        if bursts and next_burst <= local < next_burst + 0.15:
            arrival = max(arrival, next_burst + 0.15)
        elif bursts and local >= next_burst + 0.15:
            next_burst += 2.0
        prev = max(prev + 1e-4, arrival)
        out.append((stamp, prev))
    return out


def _tick_ages(clock: GroundClock, seq, period: float = 0.02) -> list[float]:
    """Run the client's real-time tick grid (ground time k * period, at local time
    ``clock.local(k * period)``) over ``seq`` on virtual time; return, per tick after
    the first 5 s, the age on ground time of the newest accepted sample [s]."""
    ages: list[float] = []
    k = None
    newest = -math.inf
    i = 0
    while i < len(seq):
        stamp, arrival = seq[i]
        if k is not None and clock.local(k * period) < arrival:
            if k * period > 5.0:
                ages.append(k * period - newest)
            k += 1
            continue
        if clock.observe(stamp, arrival):
            newest = stamp - clock.base
        if k is None:
            k = math.ceil(clock.ground(arrival) / period)
        i += 1
    return ages


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("bursts", [False, True])
def test_ground_time_keeps_up_with_a_sender_clock_that_runs_slow_in_spells(seed, bursts):
    clock = GroundClock(LATENCY_S)
    ages = _tick_ages(clock, _slow_sender(45.0, seed, bursts=bursts))
    assert len(ages) > 1500
    # the newest pose is never older than the jitter, a period and some margin; with
    # the former clock (2 s window, 5 %/s slew) it was up to 1.1 s old
    assert max(ages) < 0.25, max(ages)
    assert clock.refused == {} and clock.resyncs == 0


def test_ground_clock_rejoins_a_sender_clock_that_lost_time():
    c = GroundClock(0.0)
    for k in range(200):  # in step at 50 Hz
        assert c.observe(0.02 * k, 0.02 * k)
    # the sender stalls 0.3 s (its clock stops), then runs on at full speed
    for k in range(200, 300):
        assert c.observe(0.02 * k, 0.3 + 0.02 * k)
    t = 0.3 + 0.02 * 299
    assert c.ground(t) - 0.02 * 299 == pytest.approx(0.0, abs=1e-9)  # caught up
    # and ground time never ran back on the way (it slowed down to half speed)
    grid = [c.ground(0.3 + 0.02 * k) for k in range(200, 300)]
    assert all(b >= a for a, b in zip(grid, grid[1:], strict=False))


@pytest.mark.parametrize("seed", [1, 2])
def test_vehicle_pose_from_a_slow_sender_never_leaves_the_controller_without_pose(seed):
    """The client's whole receive path (framing, pose pairing, ground clock, heading,
    the controller's gate) on virtual time: no NO_MOCAP tick, no refused sample, no
    re-initialised estimate."""
    sc = load_scenario("hover", [("controller.modes.mocap_timeout", MOCAP_TIMEOUT_S)])
    c = ControlClient(
        sc, NullTransport(), options=ClientOptions(pose_source="vehicle"), out=io.StringIO()
    )
    mav = apm.MAVLink(None, 1, 1)
    modes: list[Mode] = []

    def frames(stamp):
        ms = int(round(stamp * 1000))
        return bytes(mav.local_position_ned_encode(ms, 0, 0, -1.0, 0, 0, 0).pack(mav)) + bytes(
            mav.attitude_quaternion_encode(ms, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        )

    # the autopilot first (its state is taken only from it), then its poses
    c._route(0.0, 0, bytes(mav.heartbeat_encode(2, 12, 0, 0, 3, 3).pack(mav)))
    # the tick grid of the real-time loop, on the clock that _route's samples move
    k = None
    P = c.period
    for stamp, arrival in _slow_sender(30.0, seed, bursts=True):
        while k is not None and c.clock.local(k * P) < arrival:
            c._tick(k * P, False)
            if k * P > 5.0:
                modes.append(c.controller.mode)
            k += 1
        c._route(arrival, 0, frames(stamp))
        if k is None and c.clock.ready:
            k = math.ceil(c.clock.ground(arrival) / P)
    d = c.controller.diagnostics()
    assert len(modes) > 800
    assert Mode.NO_MOCAP not in modes
    assert d["gate_reinits"] == 0 and d["mocap_refused"] == 0
    assert c.clock.refused == {}


def test_after_a_stall_of_the_client_the_backlog_comes_before_the_tick():
    """The client's process stalls 0.5 s (a loaded machine) while the vehicle streams on:
    the late tick must see the newest pose, which waits in the backlog, not the one from
    before the stall (0.5 s old: NO_MOCAP, and the backlog then refused as stale)."""
    import queue
    import time

    sc = load_scenario("hover", [("controller.modes.mocap_timeout", MOCAP_TIMEOUT_S)])
    c = ControlClient(
        sc, NullTransport(), options=ClientOptions(pose_source="vehicle"), out=io.StringIO()
    )
    mav = apm.MAVLink(None, 1, 1)
    q: queue.Queue = queue.Queue()
    t0 = time.monotonic()

    def frames(stamp):
        ms = int(round(stamp * 1000))
        return bytes(mav.local_position_ned_encode(ms, 0, 0, -1.0, 0, 0, 0).pack(mav)) + bytes(
            mav.attitude_quaternion_encode(ms, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        )

    sent = 0  # samples due every 20 ms of local time, stamped 100 s + that

    def stream(arrival=None):
        nonlocal sent
        now = time.monotonic()
        while t0 + 0.02 * sent <= now:
            due = t0 + 0.02 * sent
            q.put((due if arrival is None else arrival, 0, frames(100.0 + 0.02 * sent)))
            sent += 1

    c._route(t0, 0, bytes(mav.heartbeat_encode(2, 12, 0, 0, 3, 3).pack(mav)))  # the autopilot
    stream()
    c._route(*q.get())  # the clock runs
    stalled = False

    def should_stop():
        nonlocal stalled
        now = time.monotonic()
        if not stalled and now - t0 > 0.5:
            stalled = True
            time.sleep(0.5)  # the whole process, reader thread included, stalls
            stream(arrival=time.monotonic())  # the reader then gets the backlog at once
        else:
            stream()
        return now - t0 > 1.5

    modes = []
    tick = c._tick

    def recording_tick(g, with_heartbeat):
        tick(g, with_heartbeat)
        modes.append(c.controller.mode)

    c._tick = recording_tick
    c._last_hb_local = t0 + 10.0  # (heartbeats are not the point here)
    c._fly_realtime(q, should_stop)
    assert stalled and len(modes) > 20
    assert Mode.NO_MOCAP not in modes
    assert c.controller.diagnostics()["mocap_refused"] == 0
