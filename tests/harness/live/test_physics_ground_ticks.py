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
    assert t.stats() == {"holds": 3, "timeouts": 1, "restarts": 1, "period_s": None}
