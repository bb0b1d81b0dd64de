"""The plain FIFO channel in C (link/_cradio.c) against its Python twin, bit for bit.

Two :class:`VirtualChannel` of each plain configuration, one with ``compiled=True``
(queue, counters and next_t in C) and one with ``compiled=False``, get the same random
sends (equal and decreasing times, datagrams of one and two frames, some named with
``kind=``), pops and resets: every pop, ``next_t``, ``in_flight`` and counter must be the
same, floats by their bits, over enough sends that the loss stream refills its block.
"""

from __future__ import annotations

import gc
import math
import os
import struct
import subprocess
import sys
import weakref

import numpy as np
import pytest

from flypend.link import radio
from flypend.link.radio import ChannelStats, RadioConfig, VirtualChannel

pytestmark = pytest.mark.skipif(radio._cradio is None, reason="the radio's C channel is not built")

PLAIN = [
    RadioConfig.ideal(),  # loss 0, latency 0
    RadioConfig.paper_uplink(),  # 0.1 % loss
    RadioConfig.paper_mocap(),  # latency only
    RadioConfig(latency_s=0.01, loss_rate=0.2),
    RadioConfig(latency_s=0.0371, loss_rate=0.5),
]


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def same_pops(a, b) -> bool:
    return len(a) == len(b) and all(
        type(x[0]) is type(y[0]) is float and bits(x[0]) == bits(y[0]) and x[1] is y[1]
        for x, y in zip(a, b, strict=True)
    )


def same(a, b) -> bool:
    """Equal, floats by their bits (NaN included), dicts item by item."""
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and bits(a) == bits(b)
    if isinstance(a, dict):
        return type(b) is dict and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def same_stats(a: ChannelStats, b: ChannelStats) -> bool:
    return same(a.as_dict(), b.as_dict())


def twins(cfg: RadioConfig, seed: int = 7, name: str = "uplink"):
    c = VirtualChannel(cfg, seed, name, compiled=True)
    p = VirtualChannel(cfg, seed, name, compiled=False)
    assert c.compiled and type(c) is radio._FifoChannel and isinstance(c, VirtualChannel)
    assert not p.compiled and type(p) is VirtualChannel
    return c, p


@pytest.mark.parametrize("cfg", PLAIN)
def test_the_c_channel_is_its_python_twin(cfg):
    c, p = twins(cfg)
    rng = np.random.default_rng(3)
    t = 0.0
    for i in range(6000):
        step = float(rng.choice([0.0, 0.001, 0.004, 0.0107, 0.05]))
        t = t + step if i % 97 else t - 0.003  # now and then a time before the last
        data = rng.bytes(int(rng.integers(0, 80)))
        frames = 1 + i % 2
        kind = ("HEARTBEAT", "ATTITUDE")[i % 2] if i % 13 == 0 else None
        for ch in (c, p):
            if kind is None:
                ch.send(t, data, frames)
            else:
                ch.send(t, data, frames=frames, kind=kind)
        assert bits(c.next_t) == bits(p.next_t)
        assert bits(c.next_arrival()) == bits(p.next_arrival())
        assert c.in_flight() == p.in_flight()
        if i % 3:
            at = t - float(rng.choice([0.0, 0.01, 0.03]))
            assert same_pops(c.pop_due(at), p.pop_due(at))
            assert bits(c.next_t) == bits(p.next_t)
        if i % 500 == 0:
            assert same_stats(c.stats, p.stats)
        if i == 3100:
            for ch in (c, p):
                ch.reset(11)
    assert same_pops(c.pop_due(math.inf), p.pop_due(math.inf))
    assert c.next_t == p.next_t == math.inf and c.in_flight() == p.in_flight() == 0
    assert same_stats(c.stats, p.stats) and c.stats == p.stats
    st = c.stats
    assert st.sent > st.datagrams > 0 and st.by_kind
    if cfg.loss_rate >= 0.1:
        assert st.lost_random == st.lost > 0 and st.loss_bursts > 0
    assert c.stats is c._model.stats  # the counters are written into the model's
    with pytest.raises(TypeError, match="slot"):
        c._setup(0.0, 0.0, type("Loose", (), {f: 0 for f in ChannelStats.__slots__})(), None)


def test_a_held_stats_object_reads_the_counters_as_they_change():
    """The counters are written through: a caller may keep ``stats`` and poll it."""
    c, p = twins(RadioConfig(latency_s=0.01, loss_rate=0.2))
    cs, ps = c.stats, p.stats
    for i in range(2000):
        for ch in (c, p):
            ch.send(i * 0.004, b"abcd", 1 + i % 2)
            ch.pop_due(i * 0.004)
        assert same_stats(cs, ps)
    assert cs is c.stats and cs.sent == 3000 and cs.delivered > 0
    c.reset()
    assert c.stats is not cs and c.stats == ChannelStats() and cs.sent == 3000


def test_int_times_numpy_floats_and_empty_datagrams_give_the_same():
    c, p = twins(RadioConfig(latency_s=0.02, loss_rate=0.3))
    for i in range(3000):
        t = i if i % 3 == 0 else np.float64(i * 0.5)
        data = b"" if i % 7 == 0 else bytes([i % 256]) * 3
        for ch in (c, p):
            ch.send(t, data)
        got_c, got_p = c.pop_due(i - 1), p.pop_due(i - 1)
        assert [(a, d) for a, d in got_c] == [(float(a), d) for a, d in got_p]
        assert bits(c.next_t) == bits(float(p.next_t))
    cs, ps = c.stats, p.stats
    assert cs == ps  # the Python path's latencies are numpy floats here, the C path's floats
    assert bits(cs.latency_sum_s) == bits(float(ps.latency_sum_s))


def test_only_a_plain_fifo_channel_is_in_c():
    for kw in (
        {"reorder": True},
        {"jitter_s": 0.01},
        {"bandwidth_bps": 1e5},
        {"serial_bps": 57600.0},
        {"burst_length": 2.0},
        {"duplicate_prob": 0.1},
        {"outages": ((1.0, 2.0),)},
    ):
        ch = VirtualChannel(RadioConfig(**kw), 1, "x", compiled=True)
        assert type(ch) is VirtualChannel and not ch.compiled, kw
    ch = VirtualChannel(RadioConfig(), 1, "x")
    assert ch.compiled == radio.COMPILED


def test_bad_input_is_refused_before_anything_is_counted():
    c, p = twins(RadioConfig.paper_uplink())
    for args, kw in (
        (("0.0", b"x"), {}),
        ((0.0, 5), {}),
        ((0.0, b"x", 1.5), {}),
        ((0.0,), {}),
        ((0.0, b"x"), {"nope": 1}),
        ((0.0, b"x", 1), {"frames": 2}),
        ((0.0, b"x", 1, None, 0), {}),
    ):
        with pytest.raises(TypeError):
            c.send(*args, **kw)
    with pytest.raises(TypeError):
        p.send(0.0, 5)  # the Python path measures the datagram first too
    with pytest.raises(TypeError):
        c.pop_due("1")
    assert c.stats == ChannelStats() and c.in_flight() == 0 and c.next_t == math.inf
    with pytest.raises(AttributeError):
        c.next_t = 0.0  # read-only: the queue says when the next arrival is
    with pytest.raises(ValueError, match="seed"):
        c.reset(-1)


def test_the_c_channel_holds_its_datagrams_and_lets_them_go():
    class Frame(bytearray):
        pass

    ch = VirtualChannel(RadioConfig.ideal(), 1, "x", compiled=True)
    frames = [Frame(b"abc") for _ in range(200)]  # more than the first ring
    refs = [weakref.ref(f) for f in frames]
    for f in frames:
        ch.send(0.0, f)
    del f, frames
    gc.collect()
    assert all(r() is not None for r in refs)
    got = ch.pop_due(0.0)
    assert [d for _, d in got] == [bytearray(b"abc")] * 200 and got[0][1] is refs[0]()
    del got
    gc.collect()
    assert all(r() is None for r in refs)
    keep = Frame(b"x")
    ref = weakref.ref(keep)
    ch.send(1.0, keep)
    ch.reset()
    del keep
    assert ref() is None and ch.in_flight() == 0
    keep = Frame(b"y")
    ref = weakref.ref(keep)
    ch.send(1.0, keep)
    ch.loop = ch  # a cycle through the instance's dict
    del keep, ch
    gc.collect()
    assert ref() is None


def test_compiled_needs_the_extension_and_the_environment_turns_it_off(monkeypatch):
    monkeypatch.setattr(radio, "_cradio", None)
    with pytest.raises(ValueError, match="_cradio"):
        VirtualChannel(RadioConfig(), 1, "x", compiled=True)
    monkeypatch.undo()
    code = (
        "from flypend.link import radio\n"
        "ch = radio.VirtualChannel(radio.RadioConfig(), 1, 'x')\n"
        "print(radio.COMPILED, ch.compiled, type(ch).__name__)\n"
    )
    env = {**os.environ, "FLYPEND_NO_C_KERNELS": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["False", "False", "VirtualChannel"], out.stderr
