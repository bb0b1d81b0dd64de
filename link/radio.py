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
2. **Serial in** (``serial_bps``): the frame crosses the serial line into the radio,
   ``10 * len / serial_bps`` seconds (8N1), FIFO behind the frames before it.
3. **Bandwidth**: with ``bandwidth_bps`` the frame waits for the transmitter
   (FIFO queue), then takes ``8 * (len + overhead_bytes) / bandwidth_bps`` seconds
   on the air; if the bytes waiting in the radio would exceed ``queue_limit_bytes``
   it is dropped. With ``packet_bytes``, frames that wait together share one air
   packet (up to ``packet_bytes`` of payload, ``overhead_bytes`` once per packet, as
   a MAVLink-framing radio packs them), and ``packet_gap_s`` of air stays idle after
   each packet. With ``tdm_round_s`` the transmitter keeps a time-division schedule
   (see :class:`RadioConfig`: SiK's TDM): it may start sending only at the start of
   its own window (or of the other side's window, once that side yields), goes on
   while frames keep waiting, and stops at the window's end or when its queue
   empties. A frame's time on the air ends with its own last byte (the receiving
   radio hands on whole packets: at most one packet's air time later).
4. **Loss**: independent (Bernoulli) with ``burst_length == 1``, otherwise the
   Gilbert model (Gilbert-Elliott with no loss in Good and total loss in Bad),
   ``P(B->G) = 1/burst_length``, ``P(G->B) = loss_rate / (burst_length (1 - loss_rate))``;
   stationary loss rate is ``loss_rate`` and mean burst length ``burst_length``.
5. **Duplication**: with ``duplicate_prob`` a second copy is delivered (it takes
   airtime too).
6. **Delay**: each copy arrives ``latency_s + U(0, jitter_s)`` after it left the
   transmitter, then crosses the receiving end's serial line (``serial_bps``, FIFO).
   With ``reorder=False`` arrivals stay in send order (as on a serial
   radio); with ``reorder=True`` jitter may reorder them. Independently,
   ``reorder_prob`` holds a copy back by ``reorder_delay_s`` to force reordering.
7. **Corruption**: with ``corrupt_prob`` a copy has ``corrupt_bytes`` bytes flipped
   (XOR with a random non-zero byte, at distinct random positions), header included.
   The MAVLink CRC (or framing) catches it at the receiver.

Counters are kept per channel (:class:`ChannelStats`) and, for senders that name
each frame's kind (``kind=``, e.g. its MAVLink message name), per kind
(:class:`KindStats`).

Every random decision has its own stream (spawned from ``seed`` and the channel's
name), so changing one knob does not reshuffle the others, and the same seed gives
the same run.
"""

from __future__ import annotations

import heapq
import math
import os
import zlib
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from functools import partial
from typing import Any, Protocol, runtime_checkable

import numpy as np

try:  # optional C extension (setup.py): the plain FIFO channel's queue and send/pop
    from . import _cradio
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _cradio = None

__all__ = [
    "COMPILED",
    "Channel",
    "RadioConfig",
    "ChannelStats",
    "KindStats",
    "RadioModel",
    "VirtualChannel",
    "channel_record",
    "is_plain",
]

#: True when the C channel (``flypend.link._cradio``) is built in this install and the
#: environment variable ``FLYPEND_NO_C_KERNELS`` is unset or empty: a plain FIFO
#: :class:`VirtualChannel` then keeps its queue and counters in C.
COMPILED: bool = _cradio is not None and not os.environ.get("FLYPEND_NO_C_KERNELS")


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
        Air overhead of each packet added for serialisation [bytes] (of each frame
        without ``packet_bytes``). Default 0.
    queue_limit_bytes : int or None
        Payload bytes waiting in the radio (not yet sent on air) beyond which a frame
        is dropped [bytes]; None = unlimited.
    serial_bps : float or None
        Baud rate of the serial line at each end [bit/s, 8N1: 10 bits a byte]; None:
        no serial line (a network or an in-process link). Default None.
    packet_bytes : int or None
        Largest payload of one air packet [bytes]: frames waiting together share a
        packet up to this size (a radio that packs whole MAVLink frames); None: one
        frame per packet. Default None.
    packet_gap_s : float
        Idle air time after each packet [s] (SiK waits one packet latency before the
        next). Default 0.
    tdm_round_s : float or None
        Length of one time-division round [s]: this side's window, a silence, the
        other side's window, a silence (half duplex: the two directions take turns
        on one frequency). None: no TDM, the transmitter sends whenever it is free.
    tdm_window_s : float or None
        This side's transmit window in each round [s], at most half the round
        (required with ``tdm_round_s``); with ``packet_bytes`` it must hold the longest
        packet (a longer frame starts at a window start and overruns it).
    tdm_offset_s : float
        Where this side's window starts in the round [s] (the uplink at 0, the
        downlink half a round later). Default 0.
    tdm_yield_s : float or None
        When the other side has nothing to send it yields its window: this side may
        send from ``tdm_yield_s`` after the other window starts to its end [s] (SiK's
        zero-length packet, then "bonus" time). None: never. The model assumes the
        other side yields at once (its traffic is light next to the window);
        ``flypend link budget`` shows the other direction's load.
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
    serial_bps: float | None = None
    packet_bytes: int | None = None
    packet_gap_s: float = 0.0
    tdm_round_s: float | None = None
    tdm_window_s: float | None = None
    tdm_offset_s: float = 0.0
    tdm_yield_s: float | None = None
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"RadioConfig: {what}")

        for name in ("latency_s", "jitter_s", "reorder_delay_s", "packet_gap_s", "tdm_offset_s"):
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
        for name in ("serial_bps", "tdm_round_s", "tdm_window_s"):
            v = getattr(self, name)
            need(v is None or (math.isfinite(v) and v > 0), f"{name} must be > 0 or None, got {v}")
        need(
            self.packet_bytes is None
            or (isinstance(self.packet_bytes, int) and self.packet_bytes >= 1),
            f"packet_bytes must be an int >= 1 or None, got {self.packet_bytes}",
        )
        rnd, win, yld = self.tdm_round_s, self.tdm_window_s, self.tdm_yield_s
        if rnd is None:
            need(
                win is None and yld is None and self.tdm_offset_s == 0.0,
                "tdm_window_s, tdm_offset_s and tdm_yield_s need tdm_round_s",
            )
        else:
            need(
                win is not None and win <= rnd / 2,
                f"tdm_window_s must be given and at most half of tdm_round_s ({rnd}), got {win}",
            )
            need(
                self.tdm_offset_s < rnd,
                f"tdm_offset_s must be < tdm_round_s, got {self.tdm_offset_s}",
            )
            need(
                yld is None or (math.isfinite(yld) and 0.0 <= yld < win),
                f"tdm_yield_s must be in [0, tdm_window_s) or None, got {yld}",
            )
            if self.bandwidth_bps is not None and self.packet_bytes is not None:
                longest = (self.overhead_bytes + self.packet_bytes) * 8.0
                need(
                    longest / self.bandwidth_bps <= win,
                    f"tdm_window_s ({win} s) must hold the longest packet "
                    f"({longest / self.bandwidth_bps:.4g} s at {self.bandwidth_bps:g} bit/s)",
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
class KindStats:
    """Counters of one kind of frame on a channel (e.g. one MAVLink message type).

    ``sent`` frames were offered, ``lost`` never left (any cause), ``duplicated``
    extra copies were made, ``corrupted`` copies had bytes flipped, ``delivered``
    copies arrived, with latency ``latency_sum_s`` / ``latency_max_s`` [s].
    """

    sent: int = 0
    lost: int = 0
    duplicated: int = 0
    corrupted: int = 0
    delivered: int = 0
    bytes_sent: int = 0
    latency_sum_s: float = 0.0
    latency_max_s: float = 0.0

    def as_dict(self) -> dict[str, float | int]:
        d: dict[str, float | int] = {f.name: getattr(self, f.name) for f in fields(self)}
        d["mean_latency_s"] = self.latency_sum_s / self.delivered if self.delivered else math.nan
        return d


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
    framing). Every random decision is made per datagram. ``by_kind`` holds
    :class:`KindStats` for the frames a sender named (``kind=``).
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
    by_kind: dict[str, KindStats] = field(default_factory=dict)

    def kind(self, name: str) -> KindStats:
        """The counters of frames of kind ``name`` (created on first use)."""
        k = self.by_kind.get(name)
        if k is None:
            k = self.by_kind[name] = KindStats()
        return k

    def delivered_copy(self, latency_s: float, frames: int = 1, kind: str | None = None) -> None:
        """Count a copy handed over after ``latency_s`` [s] (what a channel does on arrival)."""
        self.delivered += frames
        self.latency_sum_s += latency_s * frames
        if latency_s > self.latency_max_s:
            self.latency_max_s = latency_s
        if kind is not None:
            k = self.kind(kind)
            k.delivered += 1
            k.latency_sum_s += latency_s
            if latency_s > k.latency_max_s:
                k.latency_max_s = latency_s

    @property
    def mean_latency_s(self) -> float:
        """Mean latency of delivered copies [s] (NaN before the first arrival)."""
        return self.latency_sum_s / self.delivered if self.delivered else math.nan

    @property
    def mean_burst_length(self) -> float:
        """Mean length of the random-loss bursts [frames; datagrams when each holds one
        frame] (NaN without losses)."""
        return self.lost_random / self.loss_bursts if self.loss_bursts else math.nan

    def as_dict(self) -> dict[str, object]:
        """Plain-dict copy, for logs and JSON (``by_kind`` only when a sender named kinds)."""
        d: dict[str, object] = {
            f.name: getattr(self, f.name) for f in fields(self) if f.name != "by_kind"
        }
        d["mean_latency_s"] = self.mean_latency_s
        d["mean_burst_length"] = self.mean_burst_length
        if self.by_kind:
            d["by_kind"] = {k: v.as_dict() for k, v in sorted(self.by_kind.items())}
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


def is_plain(config: RadioConfig) -> bool:
    """Whether ``config`` is a plain model (:attr:`RadioModel.plain`): latency and
    Bernoulli loss only (no shaping, outage, jitter, duplication, forced reordering or
    corruption; ``reorder`` either way)."""
    c = config
    return not (
        c.serial_bps
        or c.packet_bytes
        or c.packet_gap_s
        or c.tdm_round_s
        or c.queue_limit_bytes
        or c.bandwidth_bps
        or c.outages
        or c.jitter_s
        or c.duplicate_prob
        or c.reorder_prob
        or c.corrupt_prob
        or c.burst_length != 1.0
    )


def _generator(seed: np.random.SeedSequence) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(seed))


class _Uniforms:
    """Buffered U[0, 1) draws from one numpy Generator (cheap scalar access), the
    generator made from its seed at the first draw: a stream a run never draws from
    (no jitter, no duplicates, ...) costs nothing, and one drawn from is the same."""

    __slots__ = ("_seed", "_rng", "_buf", "_i")

    def __init__(self, seed: np.random.SeedSequence) -> None:
        self._seed = seed
        self._rng: np.random.Generator | None = None
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        i = self._i
        buf = self._buf
        if i >= len(buf):
            if self._rng is None:
                self._rng = _generator(self._seed)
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
        self._ser_byte = 10.0 / c.serial_bps if c.serial_bps else 0.0  # 8N1
        self._pmax = c.packet_bytes or 0
        self._gap = c.packet_gap_s
        self._round = c.tdm_round_s or 0.0
        self._win = c.tdm_window_s or 0.0
        self._off = c.tdm_offset_s
        self._yield = c.tdm_yield_s
        # the plain path (no serial line, no packets, no TDM, no queue limit) as before
        self._shaped = bool(self._ser_byte or self._pmax or self._gap or self._round or self._qlim)
        #: Only latency, FIFO and independent loss: :meth:`VirtualChannel.send` takes
        #: these frames without :meth:`transmit` (the same draws, arrivals and counters).
        self.plain = is_plain(c)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart: new (or the same) seed, empty queue, zero statistics."""
        if seed is not None:
            if not isinstance(seed, int | np.integer) or seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed!r}")
            self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed, spawn_key=(zlib.crc32(self.name.encode()),))
        seeds = ss.spawn(6)
        self._u_loss, self._u_jit, self._u_dup, self._u_reo, self._u_cor = (
            _Uniforms(s) for s in seeds[:5]
        )
        self._cor_seed, self._rng_cor = seeds[5], None  # made at the first use
        self.stats = ChannelStats()
        self._free = -math.inf  # transmitter busy until (after the packet gap)
        self._last_arrival = -math.inf
        self._prev_lost = False
        self._bad = (not self._bernoulli) and self._u_loss() < self._L
        self._ser_in_free = -math.inf  # the sending end's serial line busy until
        self._ser_out_free = -math.inf  # the receiving end's serial line busy until
        self._pkt_start = -math.inf  # start of the last air packet
        self._pkt_bytes = 0  # payload bytes in it
        self._win_end = math.inf if not self._round else -math.inf  # end of the open window
        self._queue: deque[tuple[float, int]] = deque()  # (off the air at, bytes)
        self._queued = 0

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
        if k > 1:
            if self._rng_cor is None:
                self._rng_cor = _generator(self._cor_seed)
            pos = self._rng_cor.choice(n, size=k, replace=False)
        else:
            pos = (int(self._u_cor() * n),)
        for i in pos:
            b[int(i)] ^= 1 + int(self._u_cor() * 255)
        return bytes(b)

    def _tdm_start(self, t: float, dur: float) -> float:
        """Earliest start [s] of a packet of ``dur`` seconds ready at ``t`` under the TDM
        schedule: the busy period goes on if the packet was waiting when the transmitter
        came free and still fits in the window; else the next window start (own, or the
        other side's plus ``tdm_yield_s``) at or after it, where it fits."""
        free = self._free
        if t <= free and free + dur <= self._win_end:
            return free
        c = t if t > free else free
        rnd, win, off, yld = self._round, self._win, self._off, self._yield
        half = rnd / 2.0
        k = math.floor((c - off) / rnd)
        while True:
            base = off + k * rnd
            if base >= c:  # a frame longer than the window overruns it (never with packets)
                self._win_end = base + win
                return base
            if yld is not None:
                ws = base + half + yld
                if ws >= c and ws + dur <= base + half + win:
                    self._win_end = base + half + win
                    return ws
            k += 1

    def _air(self, t: float, n: int) -> float:
        """Put ``n`` payload bytes ready at ``t`` on the air; return when their last
        byte is sent [s]."""
        bw = self._bw_byte
        if not self._shaped:  # one FIFO transmitter (the plain model)
            start = self._free if self._free > t else t
            self._free = start + (n + self._ovh) * bw
            return self._free
        pmax = self._pmax
        if pmax and t <= self._pkt_start and self._pkt_bytes + n <= pmax:
            end = self._pkt_start + (self._ovh + self._pkt_bytes + n) * bw
            if end <= self._win_end:  # joins the packet that has not started yet
                self._pkt_bytes += n
                self._free = end + self._gap
                return end
        dur = (self._ovh + n) * bw
        if self._round:
            start = self._tdm_start(t, dur)
        else:
            start = self._free if self._free > t else t
        self._pkt_start = start
        self._pkt_bytes = n
        end = start + dur
        self._free = end + self._gap
        return end

    def transmit(
        self, t: float, data: bytes, emit: Emit, frames: int = 1, kind: str | None = None
    ) -> None:
        """Offer the datagram ``data`` of ``frames`` frames at time ``t`` [s]; call
        ``emit(arrival, t, datagram)`` per copy. ``kind`` (e.g. the MAVLink message
        name) also counts it in ``stats.by_kind``."""
        st = self.stats
        st.sent += frames
        st.datagrams += 1
        n = len(data)
        st.bytes_sent += n
        ks = None
        if kind is not None:
            ks = st.kind(kind)
            ks.sent += 1
            ks.bytes_sent += n
        if self._outages and self._in_outage(t):
            st.lost += frames
            st.lost_outage += frames
            if ks is not None:
                ks.lost += 1
            return
        ready = t
        ser = self._ser_byte
        if ser:
            start = self._ser_in_free if self._ser_in_free > t else t
            ready = self._ser_in_free = start + n * ser
        bw = self._bw_byte
        qlim = self._qlim
        if bw and qlim is not None:
            q = self._queue
            while q and q[0][0] <= ready:
                self._queued -= q.popleft()[1]
            if self._queued + n > qlim:
                st.lost += frames
                st.lost_queue += frames
                if ks is not None:
                    ks.lost += 1
                return
        t_out = self._air(ready, n) if bw else ready
        if bw and qlim is not None:
            self._queue.append((t_out, n))
            self._queued += n
        if self._lost():
            st.lost += frames
            st.lost_random += frames
            if ks is not None:
                ks.lost += 1
            if not self._prev_lost:
                st.loss_bursts += 1
            self._prev_lost = True
            return
        self._prev_lost = False
        copies = 1
        if self._dup and self._u_dup() < self._dup:
            copies = 2
            st.duplicated += frames
            if ks is not None:
                ks.duplicated += 1
        for k in range(copies):
            if k and bw:
                t_out = self._air(ready, n)
            arr = t_out + self._lat
            if self._jit:
                arr += self._jit * self._u_jit()
            if self._rp and self._u_reo() < self._rp:
                arr += self._rd
            elif self._fifo:
                if arr < self._last_arrival:
                    arr = self._last_arrival
                self._last_arrival = arr
            if ser:  # the receiving end's serial line, FIFO
                start = self._ser_out_free if self._ser_out_free > arr else arr
                arr = self._ser_out_free = start + n * ser
            frame = data
            if self._cp and n and self._u_cor() < self._cp:  # nothing to flip in b""
                frame = self._corrupt(data)
                st.corrupted += 1
                if ks is not None:
                    ks.corrupted += 1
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
    compiled : bool or None
        Keep a plain FIFO channel (:func:`is_plain`, ``reorder=False``) in C
        (``flypend.link._cradio``: the same arrivals, bytes and counters, faster);
        other channels take the Python path either way. None: :data:`COMPILED`.
        True without the extension raises ValueError.

    Examples
    --------
    >>> ch = VirtualChannel(RadioConfig.paper_mocap(), seed=1, name="mocap")
    >>> ch.send(0.0, b"frame")
    >>> ch.next_arrival()
    0.01
    >>> ch.pop_due(0.01)
    [(0.01, b'frame')]
    """

    # no __slots__: the C channel (_FifoChannel) derives from this class and _cradio.Fifo

    def __new__(
        cls, config: RadioConfig, seed: int, name: str, compiled: bool | None = None
    ) -> VirtualChannel:
        if compiled and _cradio is None:
            raise ValueError("compiled=True but flypend.link._cradio is not built")
        use_c = COMPILED if compiled is None else bool(compiled)
        if (
            cls is VirtualChannel
            and use_c
            and isinstance(config, RadioConfig)
            and not config.reorder
            and is_plain(config)
        ):
            return _cradio.Fifo.__new__(_FifoChannel)
        return object.__new__(cls)

    def __init__(
        self, config: RadioConfig, seed: int, name: str, compiled: bool | None = None
    ) -> None:
        self._model = RadioModel(config, seed, name)
        self.name = name
        self._plain = self._model.plain
        # entries ``(arrival, seq, t_send, frame, frames, kind)``: a plain FIFO model's
        # arrivals never decrease (constant latency, each arrival at or after the one
        # before), so a queue in send order; else a heap ordered by ``(arrival, seq)``
        self._fifo = self._plain and not config.reorder
        self._heap: Any = deque() if self._fifo else []
        self._seq = 0
        self._frames = 1
        self._kind: str | None = None
        #: Time [s] of the earliest pending arrival, ``math.inf`` if none (what
        #: :meth:`next_arrival` returns, as an attribute for an event loop).
        self.next_t = math.inf

    @property
    def compiled(self) -> bool:
        """Whether this channel's queue and counters are in C."""
        return False

    @property
    def config(self) -> RadioConfig:
        return self._model.config

    @property
    def stats(self) -> ChannelStats:
        return self._model.stats

    @property
    def seed(self) -> int:
        return self._model.seed

    def _emit(self, arrival: float, t_send: float, frame: bytes) -> None:
        self._seq += 1
        entry = (arrival, self._seq, t_send, frame, self._frames, self._kind)
        if self._fifo:  # arrival is at or after every one queued
            self._heap.append(entry)
        else:
            heapq.heappush(self._heap, entry)
        if arrival < self.next_t:
            self.next_t = arrival

    def send(self, t: float, data: bytes, frames: int = 1, kind: str | None = None) -> None:
        """Send the datagram ``data`` holding ``frames`` MAVLink frames at virtual time
        ``t`` [s] (non-decreasing across calls); ``kind`` names it in ``stats.by_kind``."""
        if kind is None and self._plain:
            # RadioModel.transmit's steps for a plain model (RadioModel.plain), inline:
            # latency, FIFO order, Bernoulli loss; tests/link test it against transmit
            # (and _cradio.Fifo.send, its C twin, against it)
            n = len(data)
            m = self._model
            st = m.stats
            st.sent += frames
            st.datagrams += 1
            st.bytes_sent += n
            if m._L > 0.0 and m._u_loss() < m._L:
                st.lost += frames
                st.lost_random += frames
                if not m._prev_lost:
                    st.loss_bursts += 1
                m._prev_lost = True
                return
            m._prev_lost = False
            arr = t + m._lat
            if m._fifo:
                if arr < m._last_arrival:
                    arr = m._last_arrival
                m._last_arrival = arr
            self._seq += 1
            if self._fifo:
                self._heap.append((arr, self._seq, t, data, frames, None))
            else:
                heapq.heappush(self._heap, (arr, self._seq, t, data, frames, None))
            if arr < self.next_t:
                self.next_t = arr
            return
        self._frames = frames
        self._kind = kind
        self._model.transmit(t, data, self._emit, frames, kind)

    def next_arrival(self) -> float:
        """Time [s] of the earliest pending arrival, ``math.inf`` if none."""
        return self.next_t

    def pop_due(self, t: float) -> list[tuple[float, bytes]]:
        """Remove and return every ``(arrival, datagram)`` with arrival <= ``t``, in
        arrival order."""
        heap = self._heap
        out: list[tuple[float, bytes]] = []
        if not heap or heap[0][0] > t:
            return out
        st = self._model.stats
        pop = heap.popleft if self._fifo else partial(heapq.heappop, heap)
        while heap and heap[0][0] <= t:
            arr, _, ts, frame, nf, kind = pop()
            lat = arr - ts
            if kind is None:
                st.delivered += nf
                st.latency_sum_s += lat * nf
                if lat > st.latency_max_s:
                    st.latency_max_s = lat
            else:
                st.delivered_copy(lat, nf, kind)
            out.append((arr, frame))
        self.next_t = heap[0][0] if heap else math.inf
        return out

    def in_flight(self) -> int:
        """Number of frames in the copies sent but not yet popped."""
        return sum(entry[4] for entry in self._heap)

    def reset(self, seed: int | None = None) -> None:
        """Drop everything in flight, zero the statistics, reseed (same seed if None)."""
        self._heap.clear()
        self.next_t = math.inf
        self._seq = 0
        self._model.reset(seed)


if _cradio is not None:

    class _FifoChannel(_cradio.Fifo, VirtualChannel):
        """A plain FIFO :class:`VirtualChannel` in C: ``send``, ``pop_due``,
        ``next_arrival``, ``in_flight``, ``next_t`` and ``stats`` are
        ``_cradio.Fifo``'s, which holds the queue, the last arrival, the loss run and
        the counters (each written through into the model's :class:`ChannelStats` as it
        changes); the loss draws come from the model's stream, read in place. Made by
        ``VirtualChannel(...)`` (see ``compiled``); its Python twin is
        :meth:`VirtualChannel.send`'s plain path and :meth:`VirtualChannel.pop_due`."""

        def __init__(
            self, config: RadioConfig, seed: int, name: str, compiled: bool | None = None
        ) -> None:
            self._model = RadioModel(config, seed, name)
            self.name = name
            self._plain = self._fifo = True
            self._take_model()

        def _take_model(self) -> None:
            m = self._model
            self._setup(m._lat, m._L, m.stats, m._u_loss)

        @property
        def compiled(self) -> bool:
            return True

        def reset(self, seed: int | None = None) -> None:
            """Drop everything in flight, zero the statistics, reseed (same seed if None)."""
            self._model.reset(seed)
            self._take_model()
