"""Micro-benchmarks of the link: microseconds per message packed and parsed.

Run ``python -m flypend.link.bench [--n N]``; :func:`run` returns the figures as a
dict for ``flypend bench``. Timings are best of ``repeat`` runs of ``n`` messages
each, on this machine, one core. ``parse`` is :meth:`LinkEnd.feed` of one frame
(pymavlink decode, CRC, signature check, validation, frame conversion).
``loop_ms_per_sim_s`` is the link's share of one simulated second of the paper's
traffic (200 Hz pose + 200 Hz marker, 50 Hz signed commands, 50 Hz ATTITUDE +
LOCAL_POSITION_NED), all packed, passed through VirtualChannels and parsed: at
100x real time the whole loop has 10 ms per simulated second.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

from .codec import LinkEnd, ThrustScale
from .radio import RadioConfig, VirtualChannel
from .signing import SigningConfig

__all__ = ["run", "main"]

_KEY = bytes(range(32))
_SCALE = ThrustScale(20.0)


def _best(fn: Callable[[], None], n: int, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def _ends(signed: bool) -> tuple[LinkEnd, LinkEnd]:
    sg = SigningConfig(_KEY, 1, 10**9) if signed else None
    sv = SigningConfig(_KEY, 2, 10**9) if signed else None
    return LinkEnd.ground(thrust_scale=_SCALE, signing=sg), LinkEnd.vehicle(
        thrust_scale=_SCALE, signing=sv
    )


def _mocap_ends() -> tuple[LinkEnd, LinkEnd]:
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=100)
    return tx, rx


def _loop_ms(repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        g, v = _ends(True)
        mtx, mrx = _mocap_ends()
        up = VirtualChannel(RadioConfig.paper_uplink(), 1, "uplink")
        down = VirtualChannel(RadioConfig.paper_downlink(), 1, "downlink")
        mocap = VirtualChannel(RadioConfig.paper_mocap(), 1, "mocap")
        q = (1.0, 0.0, 0.0, 0.0)
        t0 = time.perf_counter()
        for k in range(200):  # one simulated second at the 200 Hz mocap rate
            t = k * 0.005
            us = k * 5000
            mocap.send(t, mtx.pack_mocap(us, (0.1, 0.2, 1.0), q))
            mocap.send(t, mtx.pack_marker(us, (0.1, 0.2, 2.15)))
            if k % 4 == 0:
                ms = k * 5
                up.send(t, g.pack_command(ms, (0.01, 0.02, 0.0), 9.81))
                down.send(t, v.pack_attitude(ms, q, (0.0, 0.0, 0.0)))
                down.send(t, v.pack_local_position(ms, (0.1, 0.2, 1.0), (0.0, 0.0, 0.0)))
            for ch, end in ((mocap, mrx), (up, v), (down, g)):
                if ch.next_arrival() <= t:
                    for arr, fr in ch.pop_due(t):
                        end.feed(fr, arr)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def run(n: int = 20000, repeat: int = 3) -> dict[str, float]:
    """Measure the link's per-message costs.

    Parameters
    ----------
    n : int
        Messages per timing run.
    repeat : int
        Timing runs; the best is kept.

    Returns
    -------
    dict
        ``pack_command_us``, ``parse_command_us``, the same with ``_signed``,
        ``pack_mocap_us``, ``parse_mocap_us``, ``pack_marker_us``,
        ``parse_marker_us``, ``channel_us`` (VirtualChannel send + pop per frame,
        paper uplink) and ``loop_ms_per_sim_s``.
    """
    if n < 1 or repeat < 1:
        raise ValueError("n and repeat must be >= 1")
    out: dict[str, float] = {}
    omega = (0.1, -0.2, 0.3)
    for signed in (False, True):
        sfx = "_signed" if signed else ""
        g, v = _ends(signed)
        out["pack_command_us" + sfx] = _best(
            lambda g=g: [g.pack_command(i, omega, 9.81) for i in range(n)], n, repeat
        )
        best = math.inf
        for _ in range(repeat):  # fresh frames each run: signed re-feeds would be replays
            g, v = _ends(signed)
            frames = [g.pack_command(i, omega, 9.81) for i in range(n)]
            feed = v.feed
            t0 = time.perf_counter()
            for fr in frames:
                feed(fr, 0.0)
            best = min(best, time.perf_counter() - t0)
            if v.stats.delivered != n:
                raise RuntimeError(f"benchmark frames not delivered: {v.stats.as_dict()}")
        out["parse_command_us" + sfx] = best / n * 1e6
    tx, rx = _mocap_ends()
    q = (0.9, 0.1, 0.2, math.sqrt(1 - 0.81 - 0.01 - 0.04))
    out["pack_mocap_us"] = _best(
        lambda: [tx.pack_mocap(i, (1.0, 2.0, 3.0), q) for i in range(n)], n, repeat
    )
    fr_pose = tx.pack_mocap(1, (1.0, 2.0, 3.0), q)
    out["parse_mocap_us"] = _best(lambda: [rx.feed(fr_pose, 0.0) for _ in range(n)], n, repeat)
    out["pack_marker_us"] = _best(
        lambda: [tx.pack_marker(i, (1.0, 2.0, 3.0)) for i in range(n)], n, repeat
    )
    fr_mark = tx.pack_marker(1, (1.0, 2.0, 3.0))
    out["parse_marker_us"] = _best(lambda: [rx.feed(fr_mark, 0.0) for _ in range(n)], n, repeat)

    def channel() -> None:
        ch = VirtualChannel(RadioConfig.paper_uplink(), 1, "uplink")
        for i in range(n):
            t = i * 0.005
            ch.send(t, fr_pose)
            if ch.next_arrival() <= t:
                ch.pop_due(t)
        ch.pop_due(math.inf)

    out["channel_us"] = _best(channel, n, repeat)
    out["loop_ms_per_sim_s"] = _loop_ms(repeat)
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark figures (``--json`` for machine-readable output)."""
    p = argparse.ArgumentParser(prog="python -m flypend.link.bench", description=__doc__)
    p.add_argument("--n", type=int, default=20000, help="messages per timing run")
    p.add_argument("--repeat", type=int, default=3, help="timing runs (best kept)")
    p.add_argument("--json", action="store_true", help="print JSON")
    a = p.parse_args(argv)
    res = run(a.n, a.repeat)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, val in res.items():
            print(f"{k:28s} {val:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
