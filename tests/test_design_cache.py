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
