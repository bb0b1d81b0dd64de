"""The link budget against the radio model it describes: the flight's streams are
simulated through the channels of each preset and the measured delay and throughput
compared with the budget's prediction."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from flypend.link.budget import budget, flight_streams
from flypend.link.presets import PRESETS
from flypend.link.radio import VirtualChannel

PAPER = dict(
    command_rate_hz=50.0, telemetry_rate_hz=10.0, heartbeat_rate_hz=1.0, mocap_rate_hz=200.0
)


def simulate(streams, cfg, direction, duration_s=60.0, seed=1):
    """Every stream of ``direction`` at its rate (a random phase each) through a lossless
    channel of ``cfg``: (mean delay [s], delivered bytes/s, frames lost)."""
    ch = VirtualChannel(replace(cfg, loss_rate=0.0), seed, direction)
    rng = np.random.default_rng(seed)
    events = []
    for s in streams:
        if s.direction == direction:
            phase = rng.random() / s.rate_hz
            events += [
                (phase + k / s.rate_hz, s.frame_bytes) for k in range(int(duration_s * s.rate_hz))
            ]
    events.sort()
    got = []
    for t, n in events:
        got += ch.pop_due(t)
        ch.send(t, bytes(n))
    got += ch.pop_due(math.inf)
    return ch.stats.mean_latency_s, sum(len(f) for _, f in got) / duration_s, ch.stats.lost


def test_streams_are_the_real_frames_and_signing_adds_13_bytes():
    plain = flight_streams(**PAPER)
    signed = flight_streams(**PAPER, signing=True)
    sizes = {(s.direction, s.name): s.frame_bytes for s in plain}
    # MAVLink 2: 10 header + payload + 2 CRC (payloads: SET_ATTITUDE_TARGET 39,
    # HEARTBEAT 9, ATTITUDE 28, LOCAL_POSITION_NED 28)
    assert sizes["uplink", "commands (SET_ATTITUDE_TARGET)"] == 12 + 39
    assert sizes["uplink", "heartbeats (HEARTBEAT)"] == 12 + 9
    assert sizes["downlink", "telemetry (ATTITUDE)"] == 12 + 28
    assert sizes["downlink", "telemetry (LOCAL_POSITION_NED)"] == 12 + 28
    assert [s.frame_bytes - 13 for s in signed] == [s.frame_bytes for s in plain]
    # the paper's 50 Hz signed command stream is about 3.2 kB/s
    assert signed[0].bytes_per_s == 50 * 64
    routed = flight_streams(**PAPER, mocap="downlink")
    assert {s.name for s in routed if s.direction == "downlink"} >= {
        "motion capture (ATT_POS_MOCAP)",
        "motion capture (PENDULUM_MARKER)",
    }
    with pytest.raises(ValueError, match="mocap must be"):
        flight_streams(**PAPER, mocap="air")


CASES = [
    (name, signing, rate) for name in PRESETS for signing in (False, True) for rate in (25.0, 50.0)
]


@pytest.mark.parametrize("name, signing, rate", CASES)
def test_simulated_delay_and_throughput_agree_with_the_budget(name, signing, rate):
    """Below 70 % of capacity the budget's mean delay is within 12 % (or one frame's
    serial time, the granularity the fluid model smooths over) of the model's; the
    throughput is the offered load. Nearer capacity the fluid busy periods are not
    checked (the budget marks the load there, and the test below checks saturation)."""
    p = PRESETS[name]
    up, down = p.config("uplink"), p.config("downlink")
    streams = flight_streams(**(PAPER | {"command_rate_hz": rate}), signing=signing)
    res = budget(streams, up, down)
    for d, cfg in (("uplink", up), ("downlink", down)):
        b = res[d]
        if b.utilisation >= 0.7:
            continue
        delay, thr, lost = simulate(streams, cfg, d)
        assert lost == 0
        assert thr == pytest.approx(b.load_bytes_per_s, rel=0.01)
        grain = b.mean_frame_bytes * 10 / cfg.serial_bps if cfg.serial_bps else 0.0
        assert abs(b.mean_delay_s - delay) <= max(0.12 * delay, grain, 1e-4), (d, b, delay)


def test_a_saturated_direction_carries_its_capacity_and_the_budget_says_it_does_not_fit():
    p = PRESETS["sik-64-ecc"]  # signed 50 Hz commands: one 64-byte frame per 118-byte packet
    up, down = p.config("uplink"), p.config("downlink")
    streams = flight_streams(**PAPER, signing=True)
    b = budget(streams, up, down)["uplink"]
    assert b.utilisation > 1 and not b.fits and b.mean_delay_s == math.inf
    delay, thr, lost = simulate(streams, up, "uplink", duration_s=120.0)
    assert lost > 0  # the radio's buffer overflows
    assert thr == pytest.approx(b.capacity_bytes_per_s, rel=0.06)


def test_the_paper_stream_on_each_sik_preset():
    """The README's table: what fits at 50 Hz signed (57600 serial bounds every rate)."""
    streams = flight_streams(**PAPER, signing=True)
    fits = {}
    for name in ("sik-64", "sik-64-ecc", "sik-128", "sik-128-ecc", "sik-250", "sik-250-ecc"):
        p = PRESETS[name]
        res = budget(streams, p.config("uplink"), p.config("downlink"))
        fits[name] = res["uplink"].fits and res["downlink"].fits
        assert res["uplink"].serial_bytes_per_s == 5760.0
    assert fits == {
        "sik-64": True,
        "sik-64-ecc": False,
        "sik-128": True,
        "sik-128-ecc": True,
        "sik-250": True,
        "sik-250-ecc": True,
    }
