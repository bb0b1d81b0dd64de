"""The air outside the FMU (harness/nodes/wind.py): the standard's numbers, the Dryden
spectra and variances of the generated turbulence (Welch, long runs), reproducibility,
independence of how the plant is stepped, gusts, pushes and their configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from flypend.harness.nodes.wind import (
    FT,
    KNOT,
    PUSH,
    WIND,
    AirSchedule,
    DrydenTurbulence,
    GustConfig,
    PushConfig,
    WindConfig,
    dryden_low_altitude,
    dryden_psd,
    gust_velocity,
    mean_wind_mps,
)


def test_low_altitude_values_are_the_standards_and_clamped_at_10_ft():
    # MIL-F-8785C 3.7.2.3 at h = 200 ft, moderate (W20 = 30 kn), by hand
    h = 200.0
    k = 0.177 + 0.000823 * h
    sigma, scale = dryden_low_altitude("moderate", h * FT)
    assert sigma[2] == pytest.approx(0.1 * 30 * KNOT, rel=1e-12)
    assert sigma[0] == sigma[1] == pytest.approx(0.1 * 30 * KNOT / k**0.4, rel=1e-12)
    assert scale[2] == pytest.approx(h * FT, rel=1e-12)
    assert scale[0] == scale[1] == pytest.approx(h / k**1.2 * FT, rel=1e-12)
    # below the model's lowest height (10 ft) the 10 ft values; above 1000 ft, 1000 ft's
    for low in (0.1, 1.0, 10 * FT):
        assert dryden_low_altitude("light", low) == dryden_low_altitude("light", 10 * FT)
    assert dryden_low_altitude("severe", 2000.0) == dryden_low_altitude("severe", 1000 * FT)
    # the levels scale the intensities 1 : 2 : 3 and leave the lengths
    (s1, l1), (s3, l3) = dryden_low_altitude("light", 1.0), dryden_low_altitude("severe", 1.0)
    assert np.allclose(np.array(s3) / np.array(s1), 3.0) and l1 == l3
    assert dryden_low_altitude("off", 1.0)[0] == (0.0, 0.0, 0.0)
    # the mean wind profile: W20 at 20 ft
    assert mean_wind_mps("light", 20 * FT) == pytest.approx(15 * KNOT, rel=1e-12)
    with pytest.raises(ValueError, match="turbulence level"):
        dryden_low_altitude("strong", 1.0)


def test_the_spectra_integrate_to_the_variance():
    from scipy import integrate

    for axis in "uvw":
        var = integrate.quad(lambda w, a=axis: dryden_psd(w, 1.3, 20.0, 5.0, a), 0, np.inf)[0]
        assert var == pytest.approx(1.3**2, rel=1e-9)


CASES = [  # (level, height [m], speed [m/s] or None, rate [Hz], seconds)
    ("light", 1.0, None, 100.0, 45_000.0),  # the vehicle's case: the 10 ft values
    ("moderate", 10.0, 10.0, 20.0, 80_000.0),
]


@pytest.mark.parametrize("level, height, speed, rate, seconds", CASES)
def test_turbulence_matches_the_dryden_spectra_and_variances(level, height, speed, rate, seconds):
    """Welch PSD within 2 dB of the Dryden spectrum in every fifth of a decade from a tenth
    to ten times each component's break frequency V / L; variance within 5 % (about 13000
    correlation times of the slowest component)."""
    sigma, scale = dryden_low_altitude(level, height)
    v = speed if speed is not None else mean_wind_mps(level, height)
    x = DrydenTurbulence(sigma, scale, v, rate, seed=11).series(int(seconds * rate))
    for i, axis in enumerate("uvw"):
        assert x[:, i].var() == pytest.approx(sigma[i] ** 2, rel=0.05), axis
        fb = v / scale[i] / (2 * math.pi)  # Hz
        nper = 2 ** round(math.log2(20 * rate / fb))
        f, p = signal.welch(x[:, i], fs=rate, nperseg=nper)
        want = 2 * math.pi * dryden_psd(2 * math.pi * f, sigma[i], scale[i], v, axis)
        edges = fb * np.logspace(-1, 1, 11)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            band = (f >= lo) & (f < hi)
            assert band.any()
            db = 10 * math.log10(p[band].mean() / want[band].mean())
            assert abs(db) < 2.0, f"{axis}: {db:.2f} dB at {lo:.3g}-{hi:.3g} Hz"


def test_turbulence_is_stationary_from_the_first_sample():
    """Started from its stationary distribution: the state covariance P of each filter is
    the sampled recursion's fixed point (Ad P Ad^T + Qd = P) with output variance sigma^2,
    and the first sample's spread over many seeds is sigma already."""
    from flypend.harness.nodes.wind import _shaping

    sigma, scale = dryden_low_altitude("light", 1.0)
    for i, axis in enumerate("uvw"):
        f = _shaping(sigma[i], scale[i], 6.0, 0.01, axis)
        p = f.p_chol @ f.p_chol.T
        q = f.chol @ f.chol.T
        np.testing.assert_allclose(f.ad @ p @ f.ad.T + q, p, rtol=1e-10, atol=1e-12)
        assert f.c @ p @ f.c == pytest.approx(sigma[i] ** 2, rel=1e-10)
    first = np.array(
        [DrydenTurbulence(sigma, scale, 6.0, 100.0, seed=s).sample(0) for s in range(600)]
    )
    np.testing.assert_allclose(first.std(axis=0), sigma, rtol=0.15)


def test_turbulence_is_reproducible_from_its_seed_one_by_one_or_in_blocks():
    sigma, scale = dryden_low_altitude("moderate", 2.0)
    a = DrydenTurbulence(sigma, scale, 5.0, 100.0, seed=3).series(1200)
    gen = DrydenTurbulence(sigma, scale, 5.0, 100.0, seed=3, block=7)
    b = np.array([gen.sample(k) for k in range(1200)])
    np.testing.assert_array_equal(a, b)
    c = DrydenTurbulence(sigma, scale, 5.0, 100.0, seed=4).series(1200)
    assert not np.allclose(a, c)
    with pytest.raises(ValueError, match="before the current block"):
        gen.sample(0)


def _schedule(**wind) -> AirSchedule:
    return AirSchedule(WindConfig(**wind), None, seed=5, height_m=1.0, pendulum_length=1.15)


def _wind_at(sched: AirSchedule, times) -> np.ndarray:
    """The wind the FMU holds at each of ``times`` (increasing), stepping there as a
    driver does: every event up to the time, then the time itself."""
    out = []
    for t in times:
        while sched.next_time() <= t:
            sched.advance(sched.next_time())
        sched.advance(t)
        out.append(sched.wind)
    return np.array(out)


def test_the_wind_does_not_depend_on_how_the_plant_is_stepped():
    """A fine 1 ms grid, a coarse irregular one and the events alone see one function of
    time: the sample at floor(t * rate) / rate."""
    cfg = {"velocity_mps": (2.0, 1.0, 0.0), "turbulence": "light",
           "gusts": (GustConfig(1.0, (1.0, 0.0, 0.0), 0.5),)}  # fmt: skip
    fine = np.arange(0.0, 3.0, 0.001)
    coarse = np.sort(np.random.default_rng(0).uniform(0, 3.0, 200))
    ref = _schedule(**cfg)
    ref_w = _wind_at(ref, fine)
    for times in (coarse, fine[::7]):
        got = _wind_at(_schedule(**cfg), times)
        want = ref_w[np.floor(times * 1000 + 1e-9).astype(int)]
        np.testing.assert_array_equal(got, want)


def test_turbulence_axes_follow_the_steady_wind():
    """u along the mean wind: with a steady wind along +y the larger (u) spread is on y."""
    sched = _schedule(velocity_mps=(0.0, 4.0, 0.0), turbulence="moderate")
    w = _wind_at(sched, np.arange(0.0, 2000.0, 0.05))
    sig = dryden_low_altitude("moderate", 1.0)[0]
    assert w[:, 1].mean() == pytest.approx(4.0, abs=0.5)
    assert w[:, 1].std() == pytest.approx(sig[0], rel=0.15)
    assert w[:, 0].std() == pytest.approx(sig[1], rel=0.15)
    assert w[:, 2].std() == pytest.approx(sig[2], rel=0.1)


def test_a_gust_is_1_minus_cosine_and_the_wind_is_steady_around_it():
    g = GustConfig(time_s=2.0, amplitude_mps=(3.0, 0.0, -1.0), duration_s=1.0)
    assert gust_velocity(g, 2.5) == pytest.approx((3.0, 0.0, -1.0))
    assert gust_velocity(g, 2.25) == pytest.approx((1.5, 0.0, -0.5))
    assert gust_velocity(g, 1.99) == gust_velocity(g, 3.01) == (0.0, 0.0, 0.0)
    sched = _schedule(velocity_mps=(1.0, 0.0, 0.0), gusts=(g,))
    # events only around the gust: at 100 Hz from 2.00 to 3.00 s
    assert sched.next_time() == pytest.approx(2.0)
    n = 0
    while sched.next_time() < math.inf:
        sched.advance(sched.next_time())
        n += 1
    assert n == 101 and sched.wind == (1.0, 0.0, 0.0)


def test_a_push_is_its_impulse_over_its_duration_between_two_events():
    push = PushConfig(time_s=3.0, impulse_Ns=(0.02, 0.0, 0.0), duration_s=0.01)
    sched = AirSchedule(None, push, seed=0, height_m=1.0, pendulum_length=1.15)
    assert sched.wind == (0.0, 0.0, 0.0) and sched.next_time() == 3.0
    assert sched.advance(3.0) == PUSH
    pole, height, vehicle = sched.push
    assert pole == pytest.approx((2.0, 0.0, 0.0)) and height == 1.15 and vehicle == (0, 0, 0)
    assert sched.next_time() == pytest.approx(3.01)
    assert sched.advance(3.01) == PUSH
    assert sched.push == ((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0))
    assert sched.next_time() == math.inf and sched.advance(100.0) == 0
    on_vehicle = PushConfig(time_s=0.0, impulse_Ns=(0.0, 0.3, 0.0), target="vehicle")
    sched = AirSchedule(WindConfig(turbulence="light"), on_vehicle, seed=0, height_m=1.0,
                        pendulum_length=1.15)  # fmt: skip
    assert sched.push[2] == pytest.approx((0.0, 15.0, 0.0))  # applied at t = 0
    assert sched.advance(0.02) & PUSH and sched.advance(0.03) == WIND


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: WindConfig(turbulence="gale"), r"wind.turbulence must be one of off, light"),
        (lambda: WindConfig(velocity_mps=(1.0, 2.0)), r"wind.velocity_mps must have 3"),
        (lambda: WindConfig(velocity_mps=(1.0, math.nan, 0)), r"wind.velocity_mps\[1\] must"),
        (lambda: WindConfig(sigma_mps=(1.0, 1.0, 1.0)), r"set wind.turbulence too"),
        (lambda: WindConfig(rate_hz=0.0), r"wind.rate_hz must be > 0"),
        (lambda: WindConfig(gusts=({"time_s": 1, "amp": 2},)), r"gusts\[0\]: unknown key\(s\) amp"),
        (lambda: GustConfig(1.0, (1, 0, 0), duration_s=0.0), r"gust.duration_s must be > 0"),
        (lambda: PushConfig(1.0, (1, 0, 0), height_m=0.5, target="vehicle"), r"pole only"),
        (lambda: PushConfig(1.0, (1, 0, 0), target="hand"), r"push.target must be pole"),
        (lambda: PushConfig(-1.0, (1, 0, 0)), r"push.time_s must be >= 0"),
    ],
)
def test_bad_air_configurations_are_refused_naming_the_key(make, match):
    with pytest.raises(ValueError, match=match):
        make()
