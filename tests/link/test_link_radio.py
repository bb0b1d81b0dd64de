"""The emulated radio: determinism, statistics against the configuration, corruption,
outages, bandwidth. Statistical checks use fixed seeds and 5-sigma bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.radio import Channel, RadioConfig, VirtualChannel, channel_record

SCALE = ThrustScale(20.0)


def run(cfg, n, seed=1, period=0.005, size=40, name="uplink"):
    """Send n numbered frames; return the channel and the [(arrival, index, frame)] received."""
    ch = VirtualChannel(cfg, seed, name)
    got = []
    for i in range(n):
        t = i * period
        ch.send(t, i.to_bytes(4, "little") + bytes(size - 4))
        for arr, fr in ch.pop_due(t):
            got.append((arr, int.from_bytes(fr[:4], "little"), fr))
    for arr, fr in ch.pop_due(math.inf):
        got.append((arr, int.from_bytes(fr[:4], "little"), fr))
    return ch, got


def test_virtual_channel_keeps_the_channel_contract():
    """What the master relies on: next_arrival is the earliest pending arrival (inf when
    empty), pop_due hands out exactly the arrivals up to t in arrival order, reset
    empties the channel and restarts its random streams."""
    ch = VirtualChannel(RadioConfig(latency_s=0.02, jitter_s=0.01, loss_rate=0.2), 3, "x")
    assert isinstance(ch, Channel)
    assert ch.next_arrival() == math.inf and ch.pop_due(1e9) == []

    def run():
        got = []
        for k in range(200):
            t = 0.005 * k
            ch.send(t, k.to_bytes(4, "little"))
            nxt = ch.next_arrival()
            due = ch.pop_due(t)
            assert all(a <= t for a, _ in due)
            if due:
                assert due[0][0] == nxt  # the earliest pending one came first
            assert ch.next_arrival() > t  # nothing due is left behind
            got += due
        got += ch.pop_due(math.inf)
        assert ch.next_arrival() == math.inf
        return got

    first = run()
    arrivals = [a for a, _ in first]
    assert arrivals == sorted(arrivals) and 0 < len(first) < 200  # some lost
    assert all(a >= 0.02 + 0.005 * int.from_bytes(f, "little") for a, f in first)
    ch.send(5.0, b"pending")
    ch.reset()
    assert ch.next_arrival() == math.inf  # emptied ...
    assert run() == first  # ... and the same random draws again


def test_seeded_determinism_and_reset():
    cfg = RadioConfig(
        loss_rate=0.05,
        burst_length=3,
        jitter_s=0.01,
        reorder=True,
        duplicate_prob=0.05,
        corrupt_prob=0.05,
    )
    ch1, a = run(cfg, 3000, seed=42)
    _, b = run(cfg, 3000, seed=42)
    _, c = run(cfg, 3000, seed=43)
    _, d = run(cfg, 3000, seed=42, name="downlink")
    assert a == b
    assert a != c and a != d
    ch1.reset()
    assert ch1.stats.sent == 0 and ch1.next_arrival() == math.inf
    got = []
    for i in range(3000):
        ch1.send(i * 0.005, i.to_bytes(4, "little") + bytes(36))
        got += [(arr, int.from_bytes(fr[:4], "little"), fr) for arr, fr in ch1.pop_due(i * 0.005)]
    got += [(arr, int.from_bytes(fr[:4], "little"), fr) for arr, fr in ch1.pop_due(math.inf)]
    assert got == a


def test_knobs_have_independent_streams():
    base = RadioConfig(loss_rate=0.02, burst_length=2)
    _, a = run(base, 5000)
    cfg_b = RadioConfig(loss_rate=0.02, burst_length=2, duplicate_prob=0.3, jitter_s=0.004)
    ch_b, b = run(cfg_b, 5000)
    assert sorted({i for _, i, _ in a}) == sorted({i for _, i, _ in b})  # same losses
    assert ch_b.stats.duplicated > 1000
    # and corruption hits the same copies whatever the jitter does
    c1, x = run(RadioConfig(loss_rate=0.0, corrupt_prob=0.2), 2000)
    c2, y = run(RadioConfig(loss_rate=0.0, corrupt_prob=0.2, jitter_s=0.001), 2000)
    assert [f for _, _, f in x] == [f for _, _, f in y]


@pytest.mark.parametrize("loss", [0.001, 0.01, 0.2])
def test_bernoulli_loss_rate(loss):
    n = 200_000
    ch, got = run(RadioConfig(latency_s=0.0, loss_rate=loss), n, period=1e-3, size=4)
    lost = ch.stats.lost
    assert lost == n - len(got) == ch.stats.lost_random
    sd = math.sqrt(n * loss * (1 - loss))
    assert abs(lost - n * loss) < 5 * sd
    # independent loss: mean burst 1/(1-p), P(loss | previous lost) = p
    assert (
        abs(ch.stats.mean_burst_length - 1 / (1 - loss))
        < 5 * math.sqrt(loss) / (1 - loss) / math.sqrt(ch.stats.loss_bursts) + 1e-9
    )


@pytest.mark.parametrize(("loss", "burst"), [(0.02, 5.0), (0.1, 2.0), (0.001, 10.0)])
def test_gilbert_loss_rate_and_burst_length(loss, burst):
    n = 400_000
    ch, got = run(
        RadioConfig(latency_s=0.0, loss_rate=loss, burst_length=burst), n, period=1e-3, size=4
    )
    st = ch.stats
    received = np.zeros(n, bool)
    received[[i for _, i, _ in got]] = True
    lost = ~received
    assert lost.sum() == st.lost
    # bursts (runs of losses) counted from the sequence agree with the stats
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]) + 1
    assert len(starts) + int(lost[0]) == st.loss_bursts
    # burst lengths are geometric with mean B: sd sqrt(B(B-1)); 5 standard errors
    se_b = math.sqrt(burst * (burst - 1)) / math.sqrt(st.loss_bursts)
    assert abs(st.mean_burst_length - burst) < 5 * se_b
    # loss count: a renewal process; var ~ N_bursts (var_B + B^2) in frames^2
    nb = n * loss / burst
    sd_lost = math.sqrt(nb * (burst * (burst - 1) + burst**2) * (1 - loss) ** 2 + nb * burst**2)
    assert abs(st.lost - n * loss) < 5 * sd_lost
    # P(loss | previous loss) = 1 - 1/B
    p_ll = (lost[1:] & lost[:-1]).sum() / lost[:-1].sum()
    assert abs(p_ll - (1 - 1 / burst)) < 5 * math.sqrt(p_ll * (1 - p_ll) / lost.sum())


def test_latency_and_jitter_measured_on_arrival():
    lat, jit, n = 0.02, 0.008, 20_000
    ch, got = run(RadioConfig(latency_s=lat, jitter_s=jit, loss_rate=0.0, reorder=True), n)
    st = ch.stats
    assert st.delivered == n
    assert abs(st.mean_latency_s - (lat + jit / 2)) < 5 * jit / math.sqrt(12 * n)
    assert lat <= min(a - i * 0.005 for a, i, _ in got) + 1e-12
    assert st.latency_max_s <= lat + jit
    # jitter bigger than the send period reorders frames when allowed...
    order = [i for _, i, _ in got]
    assert order != sorted(order)
    # ...and never when FIFO (the default)
    ch2, got2 = run(RadioConfig(latency_s=lat, jitter_s=jit, loss_rate=0.0), n)
    assert [i for _, i, _ in got2] == list(range(n))
    arr = [a for a, _, _ in got2]
    assert arr == sorted(arr)
    # pop_due returns arrivals in time order and only those due
    ch3 = VirtualChannel(
        RadioConfig(latency_s=lat, jitter_s=jit, loss_rate=0, reorder=True), 3, "x"
    )
    for i in range(100):
        ch3.send(i * 0.001, bytes([i]))
    due = ch3.pop_due(0.05)
    assert [a for a, _ in due] == sorted(a for a, _ in due) and all(a <= 0.05 for a, _ in due)
    assert ch3.next_arrival() > 0.05 and ch3.in_flight() == 100 - len(due)


def test_forced_reordering_and_duplication():
    n = 20_000
    ch, got = run(
        RadioConfig(latency_s=0.01, loss_rate=0.0, reorder_prob=0.05, reorder_delay_s=0.012), n
    )
    order = [i for _, i, _ in got]
    late = sum(1 for k in range(1, len(order)) if order[k] < order[k - 1])
    assert abs(late - 0.05 * n) < 5 * math.sqrt(n * 0.05 * 0.95)
    ch, got = run(RadioConfig(latency_s=0.01, loss_rate=0.0, duplicate_prob=0.1), n)
    assert ch.stats.duplicated == len(got) - n == ch.stats.delivered - n
    assert abs(ch.stats.duplicated - 0.1 * n) < 5 * math.sqrt(n * 0.1 * 0.9)
    idx = [i for _, i, _ in got]
    assert sorted(set(idx)) == list(range(n))


def test_corrupted_frames_are_counted_and_never_delivered():
    g = LinkEnd.ground(thrust_scale=SCALE)
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    for nbytes in (1, 3):
        v = LinkEnd.vehicle(thrust_scale=SCALE)
        rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=100)
        up = VirtualChannel(
            RadioConfig(latency_s=0.02, loss_rate=0.0, corrupt_prob=0.3, corrupt_bytes=nbytes),
            5,
            "uplink",
        )
        mc = VirtualChannel(
            RadioConfig(latency_s=0.01, loss_rate=0.0, corrupt_prob=0.3, corrupt_bytes=nbytes),
            5,
            "mocap",
        )
        sent_cmd, sent_pose = {}, {}
        got_cmd, got_pose = [], []
        for k in range(4000):
            t = k * 0.005
            pos = (0.001 * k, -0.002 * k, 1.0)
            mc.send(t, tx.pack_mocap(k, pos, (1.0, 0.0, 0.0, 0.0)))
            sent_pose[k] = pos
            if k % 4 == 0:
                w = (0.001 * k, 0.5, -0.25)
                frame = g.pack_command(k, w, 9.0)
                sent_cmd[k] = w
                up.send(t, frame)
            for arr, fr in up.pop_due(t):
                got_cmd += v.feed(fr, arr)
            for arr, fr in mc.pop_due(t):
                got_pose += rx.feed(fr, arr)
        for end, ch, got in ((v, up, got_cmd), (rx, mc, got_pose)):
            for arr, fr in ch.pop_due(math.inf):
                got += end.feed(fr, arr)
            st = end.stats
            # every corrupted copy is caught: detected as corrupted or refused, never delivered
            assert ch.stats.corrupted > 0.25 * ch.stats.sent
            assert st.corrupted <= ch.stats.corrupted <= st.corrupted + st.rejected + st.ignored
            assert st.delivered == ch.stats.sent - ch.stats.corrupted == len(got)
        for c in got_cmd:  # what arrives is exactly what was sent
            assert c.omega_flu == pytest.approx(sent_cmd[c.time_boot_ms], abs=1e-6)
            assert c.a_mps2 == pytest.approx(9.0, rel=1e-6)
        for p in got_pose:
            assert p.position_o == pytest.approx(sent_pose[p.time_usec], abs=1e-6)
        rec = channel_record(up.stats, v.stats)
        assert set(rec) == {
            "sent",
            "delivered",
            "lost",
            "corrupted",
            "duplicated",
            "rejected",
            "ignored",
            "mean_latency_s",
            "max_latency_s",
        }
        assert rec["delivered"] == v.stats.delivered
        assert rec["mean_latency_s"] == pytest.approx(0.02)


def test_scheduled_outages():
    cfg = RadioConfig(latency_s=0.0, loss_rate=0.0, outages=((2.0, 3.0), (1.0, 1.5)))
    assert cfg.outages == ((1.0, 1.5), (2.0, 3.0))
    ch, got = run(cfg, 1000, period=0.005)
    ts = {i * 0.005 for _, i, _ in got}
    in_out = [i for i in range(1000) if 1.0 <= i * 0.005 < 1.5 or 2.0 <= i * 0.005 < 3.0]
    assert ch.stats.lost_outage == ch.stats.lost == len(in_out) == 300
    assert not any(1.0 <= t < 1.5 or 2.0 <= t < 3.0 for t in ts)
    with pytest.raises(ValueError, match="t_to > t_from"):
        RadioConfig(outages=((1.0, 1.0),))


def test_bandwidth_serialisation_and_queueing():
    bw, lat, size, ovh = 8000.0, 0.01, 50, 10  # 1000 byte/s: 60 ms per frame on air
    cfg = RadioConfig(latency_s=lat, loss_rate=0.0, bandwidth_bps=bw, overhead_bytes=ovh)
    ch = VirtualChannel(cfg, 1, "radio")
    for _ in range(5):  # a burst of 5 frames at t = 0 queues up
        ch.send(0.0, bytes(size))
    arr = [a for a, _ in ch.pop_due(math.inf)]
    ser = (size + ovh) * 8 / bw
    assert arr == pytest.approx([lat + ser * (k + 1) for k in range(5)])
    ch.send(10.0, bytes(size))  # idle transmitter: just one serialisation time
    assert ch.pop_due(math.inf)[0][0] == pytest.approx(10.0 + ser + lat)
    # a bounded queue drops what does not fit
    cfg = RadioConfig(latency_s=lat, loss_rate=0.0, bandwidth_bps=bw, queue_limit_bytes=150)
    ch = VirtualChannel(cfg, 1, "radio")
    for _ in range(5):
        ch.send(0.0, bytes(size))
    assert ch.stats.lost_queue == 2 and len(ch.pop_due(math.inf)) == 3
    # offered load above capacity: latency grows, throughput equals the capacity
    ch, got = run(
        RadioConfig(latency_s=0.0, loss_rate=0.0, bandwidth_bps=bw), 200, period=0.02, size=40
    )
    span = got[-1][0] - got[0][0]
    assert (len(got) - 1) / span == pytest.approx(bw / 8 / 40, rel=1e-9)


def test_config_validation_and_presets():
    up, down, mocap = (
        RadioConfig.paper_uplink(),
        RadioConfig.paper_downlink(),
        RadioConfig.paper_mocap(),
    )
    assert (up.latency_s, up.loss_rate) == (0.020, 0.001)
    assert (down.latency_s, down.loss_rate) == (0.020, 0.001)
    assert (mocap.latency_s, mocap.loss_rate) == (0.010, 0.0)
    assert up.latency_s + mocap.latency_s == pytest.approx(0.030)  # the paper's ~30 ms
    assert RadioConfig.paper_uplink(jitter_s=0.002).jitter_s == 0.002
    with pytest.raises(ValueError, match="unknown RadioConfig keys"):
        RadioConfig.from_mapping({"latency": 0.1})
    with pytest.raises(ValueError, match="loss_rate"):
        RadioConfig(loss_rate=0.7)
    with pytest.raises(ValueError, match="burst_length"):
        RadioConfig(burst_length=0.5)
    with pytest.raises(ValueError, match="latency_s"):
        RadioConfig(latency_s=-1.0)
    with pytest.raises(ValueError, match="bandwidth_bps"):
        RadioConfig(bandwidth_bps=0.0)
    with pytest.raises(ValueError, match="seed"):
        VirtualChannel(RadioConfig(), -1, "x")
    cfg = RadioConfig.from_mapping({"latency_s": 0.03, "outages": [[1, 2]]})
    assert cfg.outages == ((1.0, 2.0),)


def test_an_empty_frame_on_a_corrupting_channel_arrives_empty_and_uncounted():
    ch = VirtualChannel(RadioConfig.ideal(corrupt_prob=1.0), 1, "empty")
    ch.send(0.0, b"")
    assert ch.pop_due(0.0) == [(0.0, b"")]
    assert ch.stats.corrupted == 0


def test_multi_frame_datagrams_are_counted_in_frames():
    """A datagram of two frames (the mocap pose + marker): one loss decision, two frames."""
    cfg = RadioConfig(latency_s=0.01, loss_rate=0.2, duplicate_prob=0.1)
    ch = VirtualChannel(cfg, 4, "mocap")
    copies = 0
    for i in range(2000):
        ch.send(i * 0.005, bytes(60), 2)
        if i == 1000:
            assert ch.in_flight() == 2 * len(ch._heap) > 0
        copies += len(ch.pop_due(i * 0.005))
    st = ch.stats
    assert st.datagrams == 2000 and st.sent == 4000
    assert st.lost % 2 == 0 and st.duplicated % 2 == 0 and st.lost_random == st.lost
    assert 0.15 < st.lost / st.sent < 0.25
    assert st.delivered + ch.in_flight() == st.sent - st.lost + st.duplicated
    assert st.delivered == 2 * copies
    assert st.mean_latency_s == pytest.approx(0.01)
    rec = channel_record(st)
    assert rec["sent"] == 4000 and rec["delivered"] == st.delivered


def test_a_corrupted_multi_frame_datagram_counts_once():
    ch = VirtualChannel(RadioConfig(latency_s=0.0, loss_rate=0.0, corrupt_prob=1.0), 2, "mocap")
    for i in range(100):
        ch.send(i * 0.005, bytes(range(60)), 2)
    copies = ch.pop_due(math.inf)
    assert ch.stats.sent == ch.stats.delivered == 200
    assert ch.stats.corrupted == len(copies) == 100  # copies, as a receiver counts them


@pytest.mark.parametrize(
    "cfg",
    [
        RadioConfig.paper_uplink(),
        RadioConfig(latency_s=0.01, loss_rate=0.3),
        RadioConfig(latency_s=0.0, loss_rate=0.0),
        RadioConfig(latency_s=0.02, loss_rate=0.1, reorder=True),
    ],
)
def test_plain_send_is_transmit(cfg):
    """A plain model's inline send (latency, FIFO, Bernoulli loss) gives what the
    general RadioModel.transmit path gives, and its FIFO queue what the heap gives: the
    same arrivals, bytes, next_arrival and frames in flight after each step and every
    counter, with and without frames per datagram."""
    fast = VirtualChannel(cfg, 7, "uplink")  # in C where it is built and cfg is FIFO
    slow = VirtualChannel(cfg, 7, "uplink", compiled=False)
    heap = VirtualChannel(cfg, 7, "uplink", compiled=False)
    assert fast._plain and slow._model.plain and fast._fifo == (not cfg.reorder)
    slow._plain = False  # every send through transmit and _emit
    heap._plain = heap._fifo = False  # and into the heap, not the FIFO queue
    heap._heap = []
    chans = (fast, slow, heap)
    got = {id(ch): [] for ch in chans}
    rng = np.random.default_rng(0)
    t = 0.0
    for i in range(4000):
        t += float(rng.choice([0.0, 0.001, 0.005, 0.0201]))  # equal times too
        for ch in chans:
            ch.send(t, i.to_bytes(4, "little"), 1 + i % 2)
            got[id(ch)].append(ch.next_arrival())
            got[id(ch)].append(ch.in_flight())
            got[id(ch)] += ch.pop_due(t - 0.003 * (i % 3))
    assert got[id(fast)] == got[id(slow)] == got[id(heap)]
    assert fast.stats == slow.stats == heap.stats
    assert fast.stats.lost_random == fast.stats.lost
    assert fast.pop_due(math.inf) == slow.pop_due(math.inf) == heap.pop_due(math.inf)
    assert fast.next_arrival() == slow.next_arrival() == heap.next_arrival() == math.inf


def test_shaped_or_lossy_kinds_are_not_plain():
    """Anything besides latency, FIFO order and Bernoulli loss takes transmit."""
    for kw in (
        {"jitter_s": 0.01},
        {"burst_length": 2.0},
        {"duplicate_prob": 0.1},
        {"corrupt_prob": 0.1},
        {"reorder_prob": 0.1, "reorder_delay_s": 0.01},
        {"bandwidth_bps": 1e5},
        {"serial_bps": 57600.0},
        {"outages": ((1.0, 2.0),)},
    ):
        assert not VirtualChannel(RadioConfig(**kw), 1, "x")._plain, kw


def test_streams_made_at_first_draw_are_the_eager_ones():
    """A channel's generators are made from their seeds at the first draw (none before):
    each stream (loss, jitter, duplicates, reordering, corruption, the corrupted bytes'
    positions) is the one an eager Generator of the same child seed gives, after a reset
    too."""
    import zlib

    from flypend.link.radio import RadioModel

    cfg = RadioConfig(latency_s=0.01, jitter_s=0.003, loss_rate=0.1, duplicate_prob=0.05,
                      reorder=True, reorder_prob=0.05, reorder_delay_s=0.004,
                      corrupt_prob=0.2, corrupt_bytes=3)  # fmt: skip

    def eager(seed):
        ss = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(b"uplink"),))
        return [np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(6)]

    m = RadioModel(cfg, 7, "uplink")
    streams = (m._u_loss, m._u_jit, m._u_dup, m._u_reo, m._u_cor)
    assert all(u._rng is None for u in streams) and m._rng_cor is None
    for u, g in zip(streams, eager(7)[:5], strict=True):
        assert [u() for _ in range(1500)] == g.random(1500).tolist()  # past one buffer
    for seed in (7, 8):
        m.reset(seed)
        gens = eager(seed)
        pos = gens[5].choice(64, size=3, replace=False)
        flips = iter(gens[4].random(1024).tolist())
        want = bytearray(64)
        for i in pos:
            want[int(i)] ^= 1 + int(next(flips) * 255)
        assert m._corrupt(bytes(64)) == bytes(want)
