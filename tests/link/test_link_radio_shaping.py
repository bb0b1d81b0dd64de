"""The radio model's shaping: serial lines, shared air packets, the TDM slot schedule,
the radio's buffer and the per-kind counters, each against its closed form."""

from __future__ import annotations

import math

import pytest

from flypend.link.radio import RadioConfig, VirtualChannel

BW = 8000.0  # bit/s: 1 ms per byte on the air


def arrivals(cfg, sends, name="up"):
    """Send ``(t, n_bytes)`` in order; return the arrival of each frame (by index)."""
    ch = VirtualChannel(cfg, 1, name)
    for i, (t, n) in enumerate(sends):
        ch.send(t, i.to_bytes(2, "little") + bytes(n - 2))
    out = {int.from_bytes(f[:2], "little"): a for a, f in ch.pop_due(math.inf)}
    return ch, [out.get(i) for i in range(len(sends))]


def test_serial_lines_at_both_ends_are_fifo_at_ten_bits_a_byte():
    baud, lat, n = 9600.0, 0.005, 48  # 48 bytes at 960 byte/s: 50 ms a frame
    cfg = RadioConfig(latency_s=lat, loss_rate=0.0, serial_bps=baud)
    _, arr = arrivals(cfg, [(0.0, n)])
    assert arr[0] == pytest.approx(2 * n * 10 / baud + lat)  # in, (no air), out
    # two frames at once: the second waits for the first on the line in
    _, arr = arrivals(cfg, [(0.0, n), (0.0, n)])
    assert arr == pytest.approx([0.1 + lat, 0.15 + lat])


def test_frames_waiting_together_share_one_air_packet():
    ovh, size = 10, 40
    cfg = RadioConfig(
        latency_s=0.0, loss_rate=0.0, bandwidth_bps=BW, overhead_bytes=ovh, packet_bytes=100
    )
    # frame 0 starts a packet at once; 1-3 arrive while it is on the air: 1 and 2 share the
    # next packet (80 bytes), 3 does not fit (120 > 100) and starts the one after
    _, arr = arrivals(cfg, [(0.0, size), (0.01, size), (0.02, size), (0.03, size)])
    first = (ovh + size) * 1e-3
    assert arr[0] == pytest.approx(first)
    assert arr[1] == pytest.approx(first + (ovh + size) * 1e-3)  # its own last byte
    assert arr[2] == pytest.approx(first + (ovh + 2 * size) * 1e-3)
    assert arr[3] == pytest.approx(first + (ovh + 2 * size) * 1e-3 + (ovh + size) * 1e-3)
    # without packing every frame pays the overhead
    plain = RadioConfig(latency_s=0.0, loss_rate=0.0, bandwidth_bps=BW, overhead_bytes=ovh)
    _, arr = arrivals(plain, [(0.0, size)] * 3)
    assert arr == pytest.approx([k * (ovh + size) * 1e-3 for k in (1, 2, 3)])


def test_packet_gap_idles_the_air_after_each_packet():
    cfg = RadioConfig(latency_s=0.0, loss_rate=0.0, bandwidth_bps=BW, packet_gap_s=0.004)
    _, arr = arrivals(cfg, [(0.0, 20), (0.0, 20)])
    assert arr == pytest.approx([0.020, 0.020 + 0.004 + 0.020])


def tdm(**kw):
    base = dict(
        latency_s=0.0,
        loss_rate=0.0,
        bandwidth_bps=BW,
        tdm_round_s=0.4,
        tdm_window_s=0.15,
        tdm_offset_s=0.0,
    )
    return RadioConfig(**(base | kw))


def test_tdm_a_frame_waits_for_the_next_window_start():
    # own window [0, 0.15) each 0.4 s round; no yield from the other side
    sends = [(0.0, 10), (0.05, 10), (0.3, 10), (0.41, 10), (0.435, 10)]
    _, arr = arrivals(tdm(), sends)
    assert arr[0] == pytest.approx(0.010)  # at the window start: sent at once
    # 0.05: the side's queue emptied at 0.01, it yielded the rest of its window
    assert arr[1] == pytest.approx(0.4 + 0.010)
    assert arr[2] == pytest.approx(0.4 + 0.020)  # waited with it: the same busy period
    assert arr[3] == pytest.approx(0.4 + 0.030)  # arrives while it goes on: joins
    assert arr[4] == pytest.approx(0.8 + 0.010)  # after it ended (0.43): the next round


def test_tdm_bonus_after_the_other_side_yields_and_busy_periods_go_on():
    # the other window starts at 0.2, yields 5 ms later: a second opportunity at 0.205
    cfg = tdm(tdm_yield_s=0.005)
    _, arr = arrivals(cfg, [(0.05, 10), (0.21, 10)])
    assert arr[0] == pytest.approx(0.205 + 0.010)
    # 0.21 is inside that busy period (free at 0.215): it goes on at once
    assert arr[1] == pytest.approx(0.215 + 0.010)
    # a backlog longer than the window: what does not fit waits for the next opportunity
    _, arr = arrivals(cfg, [(0.0, 60)] * 3)  # 60 ms each; window 150 ms holds two
    assert arr == pytest.approx([0.06, 0.12, 0.205 + 0.06])


def test_tdm_windows_of_the_two_directions_alternate():
    up, down = tdm(tdm_offset_s=0.0), tdm(tdm_offset_s=0.2)
    _, a = arrivals(up, [(0.01, 10)], "uplink")
    _, b = arrivals(down, [(0.01, 10)], "downlink")
    assert a[0] == pytest.approx(0.4 + 0.010) and b[0] == pytest.approx(0.2 + 0.010)


def test_the_radios_buffer_drops_what_waits_beyond_it():
    cfg = tdm(queue_limit_bytes=100)
    ch, arr = arrivals(cfg, [(0.05 + 0.001 * k, 30) for k in range(5)])
    assert ch.stats.lost_queue == 2 and arr[3] is None and arr[4] is None
    assert arr[:3] == pytest.approx([0.43, 0.46, 0.49])  # the next window, back to back


def test_per_kind_counters_add_up_to_the_channels():
    cfg = RadioConfig(latency_s=0.01, loss_rate=0.3, duplicate_prob=0.2, corrupt_prob=0.1)
    ch = VirtualChannel(cfg, 7, "up")
    for k in range(3000):
        ch.send(0.001 * k, bytes(20), kind="A" if k % 3 else "B")
    ch.pop_due(math.inf)
    st = ch.stats
    kinds = st.by_kind
    assert set(kinds) == {"A", "B"} and kinds["A"].sent == 2000 and kinds["B"].sent == 1000
    for field in ("lost", "duplicated", "corrupted", "delivered"):
        assert sum(getattr(k, field) for k in kinds.values()) == getattr(st, field), field
    assert kinds["A"].latency_max_s == pytest.approx(0.01)
    assert st.as_dict()["by_kind"]["B"]["mean_latency_s"] == pytest.approx(0.01)
    # a sender that names no kinds keeps the plain record
    plain = VirtualChannel(cfg, 7, "up")
    plain.send(0.0, b"x")
    assert "by_kind" not in plain.stats.as_dict()


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"tdm_window_s": 0.1}, "need tdm_round_s"),
        ({"tdm_round_s": 0.2}, "tdm_window_s must be given"),
        ({"tdm_round_s": 0.2, "tdm_window_s": 0.15}, "at most half"),
        ({"tdm_round_s": 0.2, "tdm_window_s": 0.1, "tdm_yield_s": 0.1}, "tdm_yield_s"),
        ({"tdm_round_s": 0.2, "tdm_window_s": 0.1, "tdm_offset_s": 0.3}, "tdm_offset_s"),
        ({"serial_bps": 0.0}, "serial_bps"),
        ({"packet_bytes": 0}, "packet_bytes"),
        ({"packet_gap_s": -1.0}, "packet_gap_s"),
        (
            {"tdm_round_s": 0.2, "tdm_window_s": 0.01, "bandwidth_bps": 8000.0, "packet_bytes": 50},
            "must hold the longest packet",
        ),
    ],
)
def test_shaping_knobs_are_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        RadioConfig(**kw)
