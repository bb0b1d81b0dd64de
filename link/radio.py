"""Emulated radio: one direction of a link, seeded, on any clock.

:class:`RadioModel` is the clock-agnostic core. Given a send time and a frame it
decides, with its own seeded random streams, whether the frame is lost, when each
copy arrives and whether it arrives corrupted. Two channels wrap it:

- :class:`VirtualChannel` on virtual time, for co-simulation (a heap of arrivals
  the master polls with :meth:`~VirtualChannel.next_arrival` and
  :meth:`~VirtualChannel.pop_due`);
- :class:`flypend.link.transport.WallClockChannel`, which applies the same model on
  the wall clock in front of a real transport (UDP, serial).

Per datagram (usually one MAVLink frame), in this order:

1. **Outage**: a frame whose send time falls in one of ``outages`` is lost.
2. **Bandwidth**: with ``bandwidth_bps`` the frame waits for the transmitter
   (FIFO queue), then takes ``8 * (len + overhead_bytes) / bandwidth_bps`` seconds
   on the air; if the backlog would exceed ``queue_limit_bytes`` it is dropped.
3. **Loss**: independent (Bernoulli) with ``burst_length == 1``, otherwise the
   Gilbert model (Gilbert-Elliott with no loss in Good and total loss in Bad),
   ``P(B->G) = 1/burst_length``, ``P(G->B) = loss_rate / (burst_length (1 - loss_rate))``;
   stationary loss rate is ``loss_rate`` and mean burst length ``burst_length``.
4. **Duplication**: with ``duplicate_prob`` a second copy is delivered (it takes
   airtime too).
5. **Delay**: each copy arrives ``latency_s + U(0, jitter_s)`` after it left the
   transmitter. With ``reorder=False`` arrivals stay in send order (as on a serial
   radio); with ``reorder=True`` jitter may reorder them. Independently,
   ``reorder_prob`` holds a copy back by ``reorder_delay_s`` to force reordering.
6. **Corruption**: with ``corrupt_prob`` a copy has ``corrupt_bytes`` bytes flipped
   (XOR with a random non-zero byte, at distinct random positions), header included.
   The MAVLink CRC (or framing) catches it at the receiver.

Every random decision has its own stream (spawned from ``seed`` and the channel's
name), so changing one knob does not reshuffle the others, and the same seed gives
the same run.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Channel",
    "RadioConfig",
    "ChannelStats",
    "RadioModel",
    "VirtualChannel",
    "channel_record",
]


@dataclass(frozen=True, slots=True)
class RadioConfig:
    """Knobs of one direction of an emulated link. Defaults: the paper's command radio.

    Attributes
    ----------
    latency_s : float
        Fixed one-way latency [s]. Default 0.020: the project's split of the paper's
        ~30 ms closed-loop latency (Sec. VI) into 10 ms mocap + 20 ms radio (assumed).
    jitter_s : float
        Extra delay, uniform on [0, jitter_s] [s]. Default 0 (assumed).
    loss_rate : float
        Mean fraction of frames lost, in [0, 0.5]. Default 0.001 (paper, Sec. VI:
        "about 0.1 % command loss").
    burst_length : float
        Mean length of a loss burst [datagrams], >= 1. 1 selects independent loss.
        Default 1 (assumed).
    duplicate_prob : float
        Probability that a frame is delivered twice. Default 0 (assumed).
    reorder : bool
        Let jitter reorder frames. Default False: FIFO, as on a serial radio (assumed).
    reorder_prob : float
        Probability of holding a copy back by ``reorder_delay_s``. Default 0.
    reorder_delay_s : float
        Hold-back delay for forced reordering [s]. Default 0.
    corrupt_prob : float
        Probability that a copy arrives with flipped bytes. Default 0 (assumed).
    corrupt_bytes : int
        Number of bytes flipped in a corrupted copy, >= 1. Default 1.
    bandwidth_bps : float or None
        Air data rate [bit/s]; None = unlimited (no serialisation delay). Default None.
        (A SiK 433/915 MHz radio runs 64-250 kbit/s on air.)
    overhead_bytes : int
        Per-frame air overhead added for serialisation [bytes]. Default 0.
    queue_limit_bytes : int or None
        Transmit backlog beyond which frames are dropped [bytes]; None = unlimited.
    outages : tuple of (float, float)
        Scheduled outages ``[t_from, t_to)`` [s, channel clock]; frames sent inside
        one are lost. Default none.
    """

    latency_s: float = 0.020
    jitter_s: float = 0.0
    loss_rate: float = 0.001
    burst_length: float = 1.0
    duplicate_prob: float = 0.0
    reorder: bool = False
    reorder_prob: float = 0.0
    reorder_delay_s: float = 0.0
    corrupt_prob: float = 0.0
    corrupt_bytes: int = 1
    bandwidth_bps: float | None = None
    overhead_bytes: int = 0
    queue_limit_bytes: int | None = None
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"RadioConfig: {what}")

        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            need(math.isfinite(v) and v >= 0.0, f"{name} must be finite and >= 0, got {v}")
        for name in ("duplicate_prob", "reorder_prob", "corrupt_prob"):
            v = getattr(self, name)
            need(0.0 <= v <= 1.0, f"{name} must be in [0, 1], got {v}")
        need(0.0 <= self.loss_rate <= 0.5, f"loss_rate must be in [0, 0.5], got {self.loss_rate}")
        need(
            math.isfinite(self.burst_length) and self.burst_length >= 1.0,
            f"burst_length must be >= 1, got {self.burst_length}",
        )
        need(
            isinstance(self.corrupt_bytes, int) and self.corrupt_bytes >= 1,
            f"corrupt_bytes must be an int >= 1, got {self.corrupt_bytes}",
        )
        need(
            self.bandwidth_bps is None
            or (math.isfinite(self.bandwidth_bps) and self.bandwidth_bps > 0),
            f"bandwidth_bps must be > 0 or None, got {self.bandwidth_bps}",
        )
        need(self.overhead_bytes >= 0, f"overhead_bytes must be >= 0, got {self.overhead_bytes}")
        need(
            self.queue_limit_bytes is None or self.queue_limit_bytes > 0,
            f"queue_limit_bytes must be > 0 or None, got {self.queue_limit_bytes}",
        )
        outs = tuple(sorted((float(a), float(b)) for a, b in self.outages))
        for a, b in outs:
            need(b > a, f"outage ({a}, {b}) must have t_to > t_from")
        object.__setattr__(self, "outages", outs)

    # --- presets (the project's documented split of the paper's numbers) --------------

    @classmethod
    def paper_uplink(cls, **overrides: Any) -> RadioConfig:
        """Command radio, ground -> vehicle: 20 ms, 0.1 % Bernoulli loss (paper Sec. VI)."""
        return cls.from_mapping({"latency_s": 0.020, "loss_rate": 0.001, **overrides})

    @classmethod
    def paper_downlink(cls, **overrides: Any) -> RadioConfig:
        """Telemetry radio, vehicle -> ground: 20 ms, 0.1 % loss (assumed like the uplink)."""
        return cls.from_mapping({"latency_s": 0.020, "loss_rate": 0.001, **overrides})

    @classmethod
    def paper_mocap(cls, **overrides: Any) -> RadioConfig:
        """Motion-capture feed to the ground station: 10 ms, lossless (assumed)."""
        return cls.from_mapping({"latency_s": 0.010, "loss_rate": 0.0, **overrides})

    @classmethod
    def ideal(cls, **overrides: Any) -> RadioConfig:
        """No latency, no loss: a wire."""
        return cls.from_mapping({"latency_s": 0.0, "loss_rate": 0.0, **overrides})

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> RadioConfig:
        """Build from a mapping (e.g. a TOML table); unknown keys are a ValueError."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown RadioConfig keys: {sorted(unknown)}; known: {sorted(names)}")
        kw = dict(d)
        if "outages" in kw:
            kw["outages"] = tuple(tuple(o) for o in kw["outages"])
        return cls(**kw)


@dataclass(slots=True)
class ChannelStats:
    """Counters of one channel direction (mutable; read them, don't write them).

    The channel carries datagrams (``datagrams`` of them were offered); a datagram
    holds one MAVLink frame or several (the mocap feed's pose + marker pair), and the
    other counters count frames: ``sent`` were offered; ``lost`` never left
    (``lost_random`` by the loss process in ``loss_bursts`` bursts, ``lost_outage``,
    ``lost_queue``); ``duplicated`` extra copies were made; ``delivered`` copies
    arrived (popped), with latency
    ``latency_sum_s`` / ``latency_max_s`` measured on arrival (arrival time minus send
    time) [s], per datagram. ``corrupted`` counts the copies (datagrams) that had bytes
    flipped, as a receiver counts them (a flip hits one frame of a datagram, or its
    framing). Every random decision is made per datagram.
    """

    sent: int = 0
    datagrams: int = 0
    bytes_sent: int = 0
    delivered: int = 0
    lost: int = 0
    lost_random: int = 0
    lost_outage: int = 0
    lost_queue: int = 0
    loss_bursts: int = 0
    duplicated: int = 0
    corrupted: int = 0
    latency_sum_s: float = 0.0
    latency_max_s: float = 0.0

    @property
    def mean_latency_s(self) -> float:
        """Mean latency of delivered copies [s] (NaN before the first arrival)."""
        return self.latency_sum_s / self.delivered if self.delivered else math.nan

    @property
    def mean_burst_length(self) -> float:
        """Mean length of the random-loss bursts [frames; datagrams when each holds one
        frame] (NaN without losses)."""
        return self.lost_random / self.loss_bursts if self.loss_bursts else math.nan

    def as_dict(self) -> dict[str, float | int]:
        """Plain-dict copy, for logs and JSON."""
        d: dict[str, float | int] = {f.name: getattr(self, f.name) for f in fields(self)}
        d["mean_latency_s"] = self.mean_latency_s
        d["mean_burst_length"] = self.mean_burst_length
        return d


def channel_record(channel: ChannelStats, receiver: Any | None = None) -> dict[str, float | int]:
    """The harness's per-channel summary.

    Parameters
    ----------
    channel : ChannelStats
        The channel's counters.
    receiver : LinkStats or None
        Counters of the link end that received this channel's bytes, if any.

    Returns
    -------
    dict
        ``{sent, delivered, lost, corrupted, duplicated, rejected, ignored,
        mean_latency_s, max_latency_s}``. ``sent``, ``lost``, ``duplicated`` and the
        latencies are the channel's. With a receiver, ``delivered``, ``corrupted``,
        ``rejected`` and ``ignored`` are what the receiving end delivered, detected
        as corrupted, refused, and set aside as types it does not take; without one
        they are the channel's arrivals, its injected corruptions, 0 and 0.
    """
    rec: dict[str, float | int] = {
        "sent": channel.sent,
        "delivered": channel.delivered,
        "lost": channel.lost,
        "corrupted": channel.corrupted,
        "duplicated": channel.duplicated,
        "rejected": 0,
        "ignored": 0,
        "mean_latency_s": channel.mean_latency_s,
        "max_latency_s": channel.latency_max_s,
    }
    if receiver is not None:
        rec["delivered"] = receiver.delivered
        rec["corrupted"] = receiver.corrupted
        rec["rejected"] = receiver.rejected
        rec["ignored"] = receiver.ignored
    return rec


class _Uniforms:
    """Buffered U[0, 1) draws from one numpy Generator (cheap scalar access)."""

    __slots__ = ("_rng", "_buf", "_i")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        i = self._i
        buf = self._buf
        if i >= len(buf):
            buf = self._buf = self._rng.random(1024).tolist()
            i = 0
        self._i = i + 1
        return buf[i]


Emit = Callable[[float, float, bytes], None]


class RadioModel:
    """The clock-agnostic radio core (see the module docstring for the model).

    Parameters
    ----------
    config : RadioConfig
        Knobs.
    seed : int
        Seed of this direction's random streams.
    name : str
        Channel name; mixed into the seed so equal seeds on different channels
        give independent streams.
    """

    def __init__(self, config: RadioConfig, seed: int, name: str) -> None:
        if not isinstance(config, RadioConfig):
            raise TypeError("config must be a RadioConfig")
        self.config = config
        self.name = name
        c = config
        self._lat = c.latency_s
        self._jit = c.jitter_s
        self._L = c.loss_rate
        self._bernoulli = c.burst_length == 1.0
        self._r = 1.0 / c.burst_length
        self._p = c.loss_rate * self._r / (1.0 - c.loss_rate) if c.loss_rate < 1.0 else 1.0
        self._dup = c.duplicate_prob
        self._fifo = not c.reorder
        self._rp = c.reorder_prob
        self._rd = c.reorder_delay_s
        self._cp = c.corrupt_prob
        self._cb = c.corrupt_bytes
        self._bw_byte = 8.0 / c.bandwidth_bps if c.bandwidth_bps else 0.0
        self._ovh = c.overhead_bytes
        self._qlim = c.queue_limit_bytes
        self._outages = c.outages
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart: new (or the same) seed, empty queue, zero statistics."""
        if seed is not None:
            if not isinstance(seed, int | np.integer) or seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed!r}")
            self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed, spawn_key=(zlib.crc32(self.name.encode()),))
        gens = [np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(6)]
        self._u_loss, self._u_jit, self._u_dup, self._u_reo, self._u_cor = (
            _Uniforms(g) for g in gens[:5]
        )
        self._rng_cor = gens[5]
        self.stats = ChannelStats()
        self._free = -math.inf  # transmitter busy until
        self._last_arrival = -math.inf
        self._prev_lost = False
        self._bad = (not self._bernoulli) and self._u_loss() < self._L

    def _in_outage(self, t: float) -> bool:
        for a, b in self._outages:
            if t < a:
                return False
            if t < b:
                return True
        return False

    def _lost(self) -> bool:
        if self._bernoulli:
            return self._L > 0.0 and self._u_loss() < self._L
        lost = self._bad
        u = self._u_loss()
        self._bad = u >= self._r if lost else u < self._p
        return lost

    def _corrupt(self, data: bytes) -> bytes:
        b = bytearray(data)
        n = len(b)
        k = min(self._cb, n)
        pos = self._rng_cor.choice(n, size=k, replace=False) if k > 1 else (int(self._u_cor() * n),)
        for i in pos:
            b[int(i)] ^= 1 + int(self._u_cor() * 255)
        return bytes(b)

    def transmit(self, t: float, data: bytes, emit: Emit, frames: int = 1) -> None:
        """Offer the datagram ``data`` of ``frames`` frames at time ``t`` [s]; call
        ``emit(arrival, t, datagram)`` per copy."""
        st = self.stats
        st.sent += frames
        st.datagrams += 1
        n = len(data)
        st.bytes_sent += n
        if self._outages and self._in_outage(t):
            st.lost += frames
            st.lost_outage += frames
            return
        t_out = t
        bw = self._bw_byte
        if bw:
            start = self._free if self._free > t else t
            if self._qlim is not None and (start - t) / bw + n > self._qlim:
                st.lost += frames
                st.lost_queue += frames
                return
            t_out = self._free = start + (n + self._ovh) * bw
        if self._lost():
            st.lost += frames
            st.lost_random += frames
            if not self._prev_lost:
                st.loss_bursts += 1
            self._prev_lost = True
            return
        self._prev_lost = False
        copies = 1
        if self._dup and self._u_dup() < self._dup:
            copies = 2
            st.duplicated += frames
        for k in range(copies):
            if k and bw:
                t_out = self._free = self._free + (n + self._ovh) * bw
            arr = t_out + self._lat
            if self._jit:
                arr += self._jit * self._u_jit()
            if self._rp and self._u_reo() < self._rp:
                arr += self._rd
            elif self._fifo:
                if arr < self._last_arrival:
                    arr = self._last_arrival
                self._last_arrival = arr
            frame = data
            if self._cp and n and self._u_cor() < self._cp:  # nothing to flip in b""
                frame = self._corrupt(data)
                st.corrupted += 1
            emit(arr, t, frame)


@runtime_checkable
class Channel(Protocol):
    """One direction of a link on the master's clock (what the co-simulation master drives)."""

    def send(self, t: float, data: bytes) -> None:
        """Offer a frame at time ``t`` [s]."""

    def next_arrival(self) -> float:
        """Earliest pending arrival [s], ``math.inf`` if none."""

    def pop_due(self, t: float) -> list[tuple[float, bytes]]:
        """Every ``(arrival, frame)`` with arrival <= ``t``, in arrival order."""

    def reset(self, seed: int | None = None) -> None:
        """Empty the channel and restart its random streams."""


class VirtualChannel:
    """One direction of an emulated link on virtual time (for co-simulation).

    Parameters
    ----------
    config : RadioConfig
        Knobs.
    seed : int
        Seed; the same seed and sends give the same arrivals and bytes.
    name : str
        Channel name (e.g. ``"uplink"``); part of the seed.

    Examples
    --------
    >>> ch = VirtualChannel(RadioConfig.paper_mocap(), seed=1, name="mocap")
    >>> ch.send(0.0, b"frame")
    >>> ch.next_arrival()
    0.01
    >>> ch.pop_due(0.01)
    [(0.01, b'frame')]
    """

    __slots__ = ("_model", "_heap", "_seq", "_frames", "name")

    def __init__(self, config: RadioConfig, seed: int, name: str) -> None:
        self._model = RadioModel(config, seed, name)
        self.name = name
        self._heap: list[tuple[float, int, float, bytes, int]] = []
        self._seq = 0
        self._frames = 1

    @property
    def config(self) -> RadioConfig:
        return self._model.config

    @property
    def stats(self) -> ChannelStats:
        return self._model.stats

    def _emit(self, arrival: float, t_send: float, frame: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (arrival, self._seq, t_send, frame, self._frames))

    def send(self, t: float, data: bytes, frames: int = 1) -> None:
        """Send the datagram ``data`` holding ``frames`` MAVLink frames at virtual time
        ``t`` [s] (non-decreasing across calls)."""
        self._frames = frames
        self._model.transmit(t, data, self._emit, frames)

    def next_arrival(self) -> float:
        """Time [s] of the earliest pending arrival, ``math.inf`` if none."""
        return self._heap[0][0] if self._heap else math.inf

    def pop_due(self, t: float) -> list[tuple[float, bytes]]:
        """Remove and return every ``(arrival, datagram)`` with arrival <= ``t``, in
        arrival order."""
        heap = self._heap
        out: list[tuple[float, bytes]] = []
        if not heap or heap[0][0] > t:
            return out
        st = self._model.stats
        pop = heapq.heappop
        while heap and heap[0][0] <= t:
            arr, _, ts, frame, nf = pop(heap)
            lat = arr - ts
            st.delivered += nf
            st.latency_sum_s += lat * nf
            if lat > st.latency_max_s:
                st.latency_max_s = lat
            out.append((arr, frame))
        return out

    def in_flight(self) -> int:
        """Number of frames in the copies sent but not yet popped."""
        return sum(entry[4] for entry in self._heap)

    def reset(self, seed: int | None = None) -> None:
        """Drop everything in flight, zero the statistics, reseed (same seed if None)."""
        self._heap.clear()
        self._seq = 0
        self._model.reset(seed)
