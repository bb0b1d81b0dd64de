"""The LQR designs' disk cache: same gains as a fresh solve, keyed by every input,
corrupt entries ignored and rewritten, and a warm cache spares python-control's import
(start-up time; measured by ``flypend bench --target startup``, not here)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from flypend.controllers.linear import hover_lateral_x
from flypend.controllers.lqr import dlqr_design, lqr_design
from flypend.harness.core.design_cache import DiskDesignCache

Q = np.diag([1.0, 0.0, 0.0, 0.0, 0.0])
R = np.eye(1)


def _no_solve(monkeypatch):
    import control

    def refuse(*args, **kwargs):
        raise AssertionError("the Riccati equation was solved again")

    monkeypatch.setattr(control, "lqr", refuse)
    monkeypatch.setattr(control, "dlqr", refuse)


def test_a_cached_design_is_the_fresh_design_bit_for_bit(tmp_path, monkeypatch):
    model = hover_lateral_x()
    cache = DiskDesignCache(tmp_path)
    fresh = lqr_design(model, Q, R)
    first = lqr_design(model, Q, R, cache=cache)
    discrete = dlqr_design(model, Q, R, 0.02, cache=cache)
    assert len(list(tmp_path.glob("*.npz"))) == 2
    _no_solve(monkeypatch)
    again = lqr_design(model, Q, R, cache=cache)
    assert dlqr_design(model, Q, R, 0.02, cache=cache).K.tobytes() == discrete.K.tobytes()
    for d in (first, again):
        assert d.K.tobytes() == fresh.K.tobytes() and d.S.tobytes() == fresh.S.tobytes()
        np.testing.assert_array_equal(d.poles, fresh.poles)


def test_every_input_is_part_of_the_key(tmp_path):
    model = hover_lateral_x()
    cache = DiskDesignCache(tmp_path)
    a = lqr_design(model, Q, R, cache=cache)
    b = lqr_design(model, 2.0 * Q, R, cache=cache)
    c = lqr_design(model, Q, 3.0 * R, cache=cache)
    d = dlqr_design(model, Q, R, 0.02, cache=cache)
    e = dlqr_design(model, Q, R, 0.01, cache=cache)
    assert len(list(tmp_path.glob("*.npz"))) == 5
    assert len({x.K.tobytes() for x in (a, b, c, d, e)}) == 5


@pytest.mark.parametrize("content", [b"", b"not a zip file", b"PK\x03\x04truncated"])
def test_a_corrupt_entry_is_ignored_and_rewritten(tmp_path, content):
    model = hover_lateral_x()
    fresh = lqr_design(model, Q, R)
    lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path))
    (entry,) = tmp_path.glob("*.npz")
    entry.write_bytes(content)
    again = lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path))
    assert again.K.tobytes() == fresh.K.tobytes()
    with np.load(entry) as data:  # rewritten whole
        assert data["K"].tobytes() == fresh.K.tobytes()
    assert [p.name for p in tmp_path.iterdir()] == [entry.name]  # no temporary file left


def test_an_entry_of_the_wrong_shape_is_ignored(tmp_path):
    model = hover_lateral_x()
    cache = DiskDesignCache(tmp_path)
    fresh = lqr_design(model, Q, R, cache=cache)
    (entry,) = tmp_path.glob("*.npz")
    np.savez(entry.with_suffix(""), K=np.zeros(3))  # no S, K a vector
    assert lqr_design(model, Q, R, cache=cache).K.tobytes() == fresh.K.tobytes()


def test_an_unwritable_cache_folder_costs_only_the_cache(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    model = hover_lateral_x()
    d = lqr_design(model, Q, R, cache=DiskDesignCache(blocker / "designs"))
    assert d.K.tobytes() == lqr_design(model, Q, R).K.tobytes()
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_caches_on_one_folder_are_equal_so_in_memory_caches_hit():
    assert DiskDesignCache("/x") == DiskDesignCache("/x") != DiskDesignCache("/y")
    assert hash(DiskDesignCache("/x")) == hash(DiskDesignCache("/x"))


def test_a_warm_cache_spares_the_python_control_import(tmp_path):
    code = textwrap.dedent(
        f"""
        import sys
        import flypend.harness.cosim.master, flypend.harness.live.control_client
        assert "control" not in sys.modules, "imported at module level"
        from flypend.controllers import ControllerConfig, PendulumController
        from flypend.harness.core.design_cache import DiskDesignCache
        cache = DiskDesignCache({str(tmp_path)!r})
        for cfg in (ControllerConfig(scenario="circle", radius=0.1),
                    ControllerConfig(scenario="circle", radius=0.1, design="discrete")):
            PendulumController(cfg, design_cache=cache)
        print("control" in sys.modules, "scipy.optimize" in sys.modules)
        """
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        for _ in range(2)
    ]
    # the first solves (python-control pulls in scipy.optimize itself); the second finds
    # both designs on disk and needs neither (the circle is given by its p0)
    assert [r.stdout.split() for r in runs] == [["True", "True"], ["False", "False"]]


def test_a_cached_observer_gain_is_the_fresh_gain_bit_for_bit(tmp_path, monkeypatch):
    from flypend.controllers import observer
    from flypend.controllers.params import ObserverTuning, PlantModel, Timing

    args = (PlantModel(), Timing(), ObserverTuning())
    observer.observer_gains.cache_clear()
    fresh = observer.observer_gains(*args)
    observer.observer_gains.cache_clear()
    first = observer.observer_gains(*args, DiskDesignCache(tmp_path))
    assert len(list(tmp_path.glob("*.npz"))) == 1
    observer.observer_gains.cache_clear()

    def refuse(inputs):
        raise AssertionError("the observer's Riccati equation was solved again")

    monkeypatch.setattr(observer, "_solve_gains", refuse)
    again = observer.observer_gains(*args, DiskDesignCache(tmp_path))
    observer.observer_gains.cache_clear()
    for gains in (first, again):
        for g, f in zip(gains, fresh, strict=True):
            assert g.shape == f.shape and g.tobytes() == f.tobytes()
            assert not g.flags.writeable


def test_every_observer_input_is_part_of_the_key(tmp_path):
    import dataclasses

    from flypend.controllers import observer
    from flypend.controllers.params import ObserverTuning, PlantModel, Timing

    base = (PlantModel(), Timing(), ObserverTuning())
    variants = [base, (dataclasses.replace(base[0], L=0.7), *base[1:])]
    variants.append((base[0], dataclasses.replace(base[1], mocap_rate=100.0), base[2]))
    for name in (
        "accel_noise",
        "rate_noise",
        "pendulum_accel_noise",
        "position_noise",
        "angle_noise",
        "pendulum_noise",
    ):
        tuned = dataclasses.replace(base[2], **{name: 2.0 * getattr(base[2], name)})
        variants.append((*base[:2], tuned))
    cache = DiskDesignCache(tmp_path)
    observer.observer_gains.cache_clear()
    gains = [observer.observer_gains(*v, cache) for v in variants]
    observer.observer_gains.cache_clear()
    assert len(list(tmp_path.glob("*.npz"))) == len(variants)
    assert len({g.tobytes() for g, _ in gains}) == len(variants)


def test_a_malformed_observer_entry_is_ignored(tmp_path):
    from flypend.controllers import observer
    from flypend.controllers.params import ObserverTuning, PlantModel, Timing

    args = (PlantModel(), Timing(), ObserverTuning())
    cache = DiskDesignCache(tmp_path)
    observer.observer_gains.cache_clear()
    fresh = observer.observer_gains(*args, cache)
    (entry,) = tmp_path.glob("*.npz")
    np.savez(entry.with_suffix(""), M=np.zeros((8, 13)), Mv=np.zeros(3))  # wrong shapes
    observer.observer_gains.cache_clear()
    again = observer.observer_gains(*args, cache)
    observer.observer_gains.cache_clear()
    assert again[0].tobytes() == fresh[0].tobytes()


def test_a_warm_cache_spares_scipy_linalg_on_the_cosimulation_path(tmp_path):
    """Building a co-simulation (what happens before its first plant step) with the
    designs on disk imports neither python-control nor scipy.linalg."""
    code = textwrap.dedent(
        f"""
        import sys
        from flypend.harness.core import design_cache
        from flypend.harness.cosim.master import Runner, Simulation
        from flypend.harness.scenario import load_scenario
        assert "scipy.linalg" not in sys.modules, "imported at module level"
        design_cache.default_dir = lambda: design_cache.Path({str(tmp_path)!r})
        Simulation(Runner().plant, load_scenario("circle"))
        print("control" in sys.modules, "scipy.linalg" in sys.modules)
        """
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        for _ in range(2)
    ]
    assert [r.stdout.split() for r in runs] == [["True", "True"], ["False", "False"]]


# --- entries that do not solve their equation (found by hostile testing) ---------------


def _kalman_args():
    from flypend.controllers.params import ObserverTuning, PlantModel, Timing

    return PlantModel(), Timing(), ObserverTuning()


def _tamper(entry, **change):
    """Rewrite the .npz ``entry`` with ``change`` applied ({name: f(array)})."""
    with np.load(entry) as data:
        arrays = {k: data[k] for k in data.files}
    for name, f in change.items():
        arrays[name] = f(arrays[name])
    np.savez(entry.with_suffix(""), **arrays)


def _rejections(caplog):
    return [r.getMessage() for r in caplog.records if "failed its check" in r.getMessage()]


LQR_DAMAGE = {
    "K wrong shape": ({"K": lambda K: K[:, :-1]}, "K has shape"),
    "S wrong shape": ({"S": lambda S: S[:-1]}, "S has shape"),
    "K NaN": ({"K": lambda K: np.full_like(K, np.nan)}, "K is not finite"),
    "S NaN": ({"S": lambda S: np.full_like(S, np.nan)}, "S is not finite"),
    "K x 20": ({"K": lambda K: 20 * K}, r"K is not .* \(off by"),
    "K and S x 20": ({"K": lambda K: 20 * K, "S": lambda S: 20 * S}, "residual"),
    "S not symmetric": ({"S": lambda S: S + np.triu(np.ones_like(S), 1)}, "not symmetric"),
    "K negated": ({"K": lambda K: -K}, r"K is not"),
}


@pytest.mark.parametrize("discrete", [False, True], ids=["lqr", "dlqr"])
@pytest.mark.parametrize("damage", LQR_DAMAGE.values(), ids=LQR_DAMAGE.keys())
def test_a_wrong_lqr_entry_is_solved_again_rewritten_and_said_once(
    tmp_path, caplog, discrete, damage
):
    import re

    change, match = damage
    model = hover_lateral_x()

    def design(cache=None):
        if discrete:
            return dlqr_design(model, Q, R, 0.02, cache=cache)
        return lqr_design(model, Q, R, cache=cache)

    fresh = design()
    cache = DiskDesignCache(tmp_path)
    design(cache)
    (entry,) = tmp_path.glob("*.npz")
    _tamper(entry, **change)
    with caplog.at_level("WARNING"):
        again = design(cache)
    assert again.K.tobytes() == fresh.K.tobytes() and again.S.tobytes() == fresh.S.tobytes()
    (line,) = _rejections(caplog)
    assert str(entry) in line and "solved again and rewritten" in line
    assert re.search(match, line), line
    with np.load(entry) as data:  # rewritten with the fresh solution
        assert data["K"].tobytes() == fresh.K.tobytes()
    caplog.clear()
    with caplog.at_level("WARNING"):
        design(cache)
    assert _rejections(caplog) == []  # once: the rewritten entry passes


def test_an_entry_of_another_equation_is_refused(tmp_path, caplog):
    """A consistent solution (K = R^-1 B^T S, stable) of the CARE for another Q."""
    model = hover_lateral_x()
    cache = DiskDesignCache(tmp_path)
    lqr_design(model, Q, R, cache=cache)
    (entry,) = tmp_path.glob("*.npz")
    other = lqr_design(model, 9.0 * Q, R)
    np.savez(entry.with_suffix(""), K=other.K, S=other.S)
    with caplog.at_level("WARNING"):
        d = lqr_design(model, Q, R, cache=cache)
    assert d.K.tobytes() == lqr_design(model, Q, R).K.tobytes()
    (line,) = _rejections(caplog)
    assert "the CARE residual" in line


def test_the_checks_accept_every_design_of_the_project_as_solved(tmp_path, monkeypatch):
    """Fresh solutions pass the checks (else they would be solved in every process):
    hover, circle, the integral and discrete options; and the warm start finds them."""
    from flypend.controllers import ControllerConfig, PendulumController, lqr

    configs = [
        {"scenario": "hover"},
        {"scenario": "circle", "radius": 0.1},
        {"scenario": "circle", "radius": 0.5},
        {"scenario": "hover", "integral": True},
        {"scenario": "circle", "radius": 0.1, "integral": True},
        {"scenario": "hover", "design": "discrete"},
        {"scenario": "circle", "radius": 0.1, "design": "discrete", "integral": True},
    ]
    cache = DiskDesignCache(tmp_path)
    for c in configs:
        PendulumController(ControllerConfig.from_mapping(c), design_cache=cache)
    lqr._hover_design.cache_clear()
    lqr._circle_design.cache_clear()
    from flypend.controllers import observer

    observer.observer_gains.cache_clear()
    _no_solve(monkeypatch)
    monkeypatch.setattr(observer, "_solve_gains", lambda inputs: pytest.fail("solved again"))
    try:
        for c in configs:
            PendulumController(ControllerConfig.from_mapping(c), design_cache=cache)
    finally:
        lqr._hover_design.cache_clear()
        lqr._circle_design.cache_clear()
        observer.observer_gains.cache_clear()


KALMAN_DAMAGE = {
    "M wrong shape": ({"M": lambda M: M.T}, "M has shape"),
    "M NaN": ({"M": lambda M: np.full_like(M, np.nan)}, "M is not finite"),
    "M x 3": ({"M": lambda M: 3 * M}, r"M is not P C\^T G\^-1"),
    "Mv x 3": ({"Mv": lambda M: 3 * M}, r"vehicle-only gain: M is not"),
    "M and P x 3": ({"M": lambda M: 3 * M, "P": lambda P: 3 * P}, "DARE residual"),
    "no P": ({"P": lambda P: P[:0]}, "S has shape"),
}


@pytest.mark.parametrize("damage", KALMAN_DAMAGE.values(), ids=KALMAN_DAMAGE.keys())
def test_a_wrong_observer_entry_is_solved_again_rewritten_and_said_once(tmp_path, caplog, damage):
    import re

    from flypend.controllers import observer

    change, match = damage
    observer.observer_gains.cache_clear()
    fresh = observer.observer_gains(*_kalman_args())
    cache = DiskDesignCache(tmp_path)
    observer.observer_gains.cache_clear()
    observer.observer_gains(*_kalman_args(), cache)
    (entry,) = tmp_path.glob("*.npz")
    _tamper(entry, **change)
    observer.observer_gains.cache_clear()
    with caplog.at_level("WARNING"):
        again = observer.observer_gains(*_kalman_args(), cache)
    observer.observer_gains.cache_clear()
    for g, f in zip(again, fresh, strict=True):
        assert g.tobytes() == f.tobytes()
    (line,) = _rejections(caplog)
    assert re.search(match, line), line
    with np.load(entry) as data:
        assert data["M"].tobytes() == fresh[0].tobytes()


def test_the_numpy_exponential_is_scipys_to_rounding_level():
    import scipy.linalg

    from flypend.controllers.linear import hover_full
    from flypend.controllers.observer import expm_taylor

    A = hover_full().A  # the observer's model, at motion-capture periods of 1 ms to 0.5 s
    rng = np.random.default_rng(5)
    cases = [A * dt for dt in (1e-3, 5e-3, 0.02, 0.1, 0.5)]
    cases += [0.1 * rng.normal(size=(6, 6)), np.zeros((3, 3))]
    for M in cases:
        ref = scipy.linalg.expm(M)
        # 16 eps: squaring (s <= 5 here) doubles the rounding error at most per step
        assert np.abs(expm_taylor(M) - ref).max() <= 16 * np.finfo(float).eps * np.abs(ref).max()


def test_a_folder_of_someone_elses_or_a_writable_entry_is_not_read(tmp_path, caplog):
    import os

    model = hover_lateral_x()
    fresh = lqr_design(model, Q, R)
    cache = DiskDesignCache(tmp_path / "designs")
    lqr_design(model, Q, R, cache=cache)
    assert (tmp_path / "designs").stat().st_mode & 0o777 == 0o700  # created private
    (entry,) = (tmp_path / "designs").glob("*.npz")
    assert entry.stat().st_mode & 0o777 == 0o600
    _tamper(entry, K=lambda K: 20 * K)
    os.chmod(entry, 0o666)  # as if another user of the group had written it
    with caplog.at_level("WARNING"):
        d = lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path / "designs"))
    assert d.K.tobytes() == fresh.K.tobytes()
    assert any("writable by others (mode 0666)" in r.getMessage() for r in caplog.records)
    assert entry.stat().st_mode & 0o777 == 0o600  # rewritten, private


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a file to another user needs root")
def test_entries_and_folders_of_another_user_are_not_trusted(tmp_path, caplog):
    model = hover_lateral_x()
    fresh = lqr_design(model, Q, R)
    cache = DiskDesignCache(tmp_path / "d")
    lqr_design(model, Q, R, cache=cache)
    (entry,) = (tmp_path / "d").glob("*.npz")
    _tamper(entry, K=lambda K: 20 * K)
    os.chown(entry, 12345, 12345)
    with caplog.at_level("WARNING"):
        assert lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path / "d")).K.tobytes() == (
            fresh.K.tobytes()
        )
    assert any("belongs to uid 12345" in r.getMessage() for r in caplog.records)
    assert entry.stat().st_uid == os.geteuid()  # replaced by the user's own
    # a folder of another user's: not read, not written
    os.chown(tmp_path / "d", 12345, 12345)
    _tamper(entry, K=lambda K: 20 * K)
    caplog.clear()
    with caplog.at_level("WARNING"):
        d = lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path / "d"))
    assert d.K.tobytes() == fresh.K.tobytes()
    assert any("design cache not used" in r.getMessage() for r in caplog.records)
    with np.load(entry) as data:  # left as it was
        assert not np.array_equal(data["K"], fresh.K)


def test_a_symbolic_link_entry_is_not_followed(tmp_path, caplog):
    model = hover_lateral_x()
    fresh = lqr_design(model, Q, R)
    cache = DiskDesignCache(tmp_path / "d")
    lqr_design(model, Q, R, cache=cache)
    (entry,) = (tmp_path / "d").glob("*.npz")
    elsewhere = tmp_path / "elsewhere.npz"
    entry.rename(elsewhere)
    _tamper(elsewhere, K=lambda K: 20 * K)
    entry.symlink_to(elsewhere)
    with caplog.at_level("WARNING"):
        d = lqr_design(model, Q, R, cache=DiskDesignCache(tmp_path / "d"))
    assert d.K.tobytes() == fresh.K.tobytes()
    assert any("is a symbolic link" in r.getMessage() for r in caplog.records)
    assert not entry.is_symlink()


def test_a_flight_with_scaled_or_nan_entries_flies_as_with_fresh_ones(tmp_path):
    """The attack as found: the designs' cache entries of a hover run rewritten with the
    LQR gains x 20 and the observer's x 3 (used silently: steady error 0.029 -> 0.050
    m), or with NaN (every run failed). The run solves them again, says so, and flies
    exactly as with the fresh designs."""
    import json

    env = {**os.environ, "FLYPEND_CACHE": str(tmp_path / "cache")}
    args = ["run", "hover", "--duration", "6", "--no-figures", "--quiet", "--seed", "3"]

    def fly(name):
        cmd = [sys.executable, "-m", "flypend.harness", *args, "--out", str(tmp_path / name)]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        return summary["steady_position_error_m"], summary["max_pendulum_angle_deg"], p.stderr

    reference = fly("fresh")[:2]
    folders = [tmp_path / "cache", *(p for p in (tmp_path / "cache").rglob("*") if p.is_dir())]
    assert {f.name for f in folders} >= {"cache", "designs", "mavlink", "fmu", "__pycache__"}
    assert {oct(f.stat().st_mode & 0o777) for f in folders} == {"0o700"}  # the user's alone
    entries = sorted((tmp_path / "cache" / "designs").glob("*.npz"))
    assert len(entries) >= 6  # five LQR designs and the observer's gains
    for label, lqr_change, kalman_change in [
        ("scaled", lambda K: 20 * K, lambda M: 3 * M),
        ("nan", lambda K: np.full_like(K, np.nan), lambda M: np.full_like(M, np.nan)),
    ]:
        for entry in entries:
            with np.load(entry) as data:
                kalman = "M" in data.files
            if kalman:
                _tamper(entry, M=kalman_change, Mv=kalman_change)
            else:
                _tamper(entry, K=lqr_change)
        *figures, err = fly(label)
        assert tuple(figures) == reference, label
        said = [line for line in err.splitlines() if "failed its check" in line]
        assert len(said) == len(entries), err
    assert fly("again")[2].count("failed its check") == 0  # rewritten: said once
