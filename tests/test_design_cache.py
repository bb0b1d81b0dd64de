"""The LQR designs' disk cache: same gains as a fresh solve, keyed by every input,
corrupt entries ignored and rewritten, and a warm cache spares python-control's import
(start-up time; measured by ``flypend bench --target startup``, not here)."""

from __future__ import annotations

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
        from flypend.harness.cosim.master import Runner, _Simulation
        from flypend.harness.scenario import load_scenario
        assert "scipy.linalg" not in sys.modules, "imported at module level"
        design_cache.default_dir = lambda: design_cache.Path({str(tmp_path)!r})
        _Simulation(Runner().plant, load_scenario("circle"))
        print("control" in sys.modules, "scipy.linalg" in sys.modules)
        """
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        for _ in range(2)
    ]
    assert [r.stdout.split() for r in runs] == [["True", "True"], ["False", "False"]]
