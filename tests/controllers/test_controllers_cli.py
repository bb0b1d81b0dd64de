"""``flypend design`` and ControllerConfig parsing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flypend.controllers.controller import DIAGNOSTIC_KEYS, ControllerConfig, PendulumController
from flypend.controllers.nominal import circle_nominal
from flypend.controllers.params import HoverTuning
from flypend.harness.cli.design import design_dict
from flypend.harness.cli.main import main


def _json(capsys, *argv):
    assert main(["design", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_design_hover_json(capsys):
    d = _json(capsys, "hover")
    assert d["nominal"] == {"omega": 0.0, "p0": 0.0, "mu0": 0.0, "a0": 9.81, "radius": 0.0,
                            "zeta0": 0.565}  # fmt: skip
    names = [e["name"] for e in d["designs"]]
    assert names == ["lateral_x", "lateral_y", "vertical"]
    lx = d["designs"][0]
    assert lx["states"] == ["x", "vx", "r", "r_dot", "beta"] and lx["inputs"] == ["omega_y"]
    A, B, K = (np.array(lx[k]) for k in ("A", "B", "K"))
    poles = np.linalg.eigvals(A - B @ K)
    listed = np.array([p["re"] + 1j * p["im"] for p in lx["poles"]])
    assert np.allclose(np.sort_complex(poles), np.sort_complex(listed), atol=1e-6)
    assert all(p["re"] < 0 for e in d["designs"] for p in e["poles"])


def test_design_circle_json(capsys):
    d = _json(capsys, "circle", "--radius", "0.1")
    n = circle_nominal(0.1)
    assert d["nominal"]["omega"] == pytest.approx(n.omega)
    assert d["nominal"]["p0"] == pytest.approx(-0.05)
    assert d["nominal"]["mu0"] == pytest.approx(n.mu0)
    assert d["nominal"]["a0"] == pytest.approx(n.a0)
    (e,) = d["designs"]
    assert len(e["states"]) == 12 and e["inputs"] == ["mu_dot", "nu_dot", "a"]
    assert np.array(e["A"]).shape == (12, 12) and np.array(e["K"]).shape == (3, 12)
    d2 = _json(capsys, "circle", "--radius", "0.2", "--omega", "3")
    assert d2["nominal"]["omega"] == 3.0 and -0.2 < d2["nominal"]["p0"] < 0
    d3 = _json(capsys, "circle", "--radius", "0.2", "--p0", "-0.05")
    assert d3["nominal"]["p0"] == -0.05


def test_design_table(capsys):
    assert main(["design", "circle", "--radius", "0.1"]) == 0
    out = capsys.readouterr().out
    for word in ("omega", "p0", "mu0", "a0", "radius", "closed-loop poles", "mu_dot"):
        assert word in out


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["circle"], "needs --radius"),
        (["circle", "--radius", "0"], "--radius: must be in (0, 1000] m, got 0"),
        (["circle", "--radius", "-1"], "--radius: must be in (0, 1000] m, got -1"),
        (["circle", "--radius", "0.1", "--p0", "0.3"], "strictly inside"),
        (["circle", "--radius", "0.1", "--omega", "0"], "nonzero"),
        (["circle", "--radius", "nan"], "--radius: must be in (0, 1000] m, got nan"),
        (["hover", "--radius", "0.1"], "circle only"),
    ],
)
def test_design_bad_input_is_one_line(capsys, argv, match):
    try:
        code = main(["design", *argv])
    except SystemExit as stop:  # refused while parsing
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and match in err


def test_design_dict_rejects_unknown_trajectory():
    with pytest.raises(ValueError, match="hover' or 'circle"):
        design_dict("figure8")


# ---------------------------------------------------------------- config
def test_config_from_mapping():
    cfg = ControllerConfig.from_mapping(
        {"scenario": "circle", "radius": 0.2, "setpoint": [1.0, 0.0, 1.5],
         "hover_tuning": {"lateral_ratio": 2.0}, "timing": {"command_latency": 0.03}}
    )  # fmt: skip
    assert cfg.setpoint == (1.0, 0.0, 1.5)
    assert cfg.hover_tuning == HoverTuning(lateral_ratio=2.0)
    assert cfg.timing.command_latency == 0.03
    ctrl = PendulumController(cfg)
    assert ctrl.nominal.radius == 0.2
    assert set(ctrl.diagnostics()) == set(DIAGNOSTIC_KEYS)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"radius_m": 0.1}, "unknown controller config keys"),
        ({"timing": {"latency": 0.1}}, "unknown keys .* in timing"),
        ({"scenario": "figure8"}, "scenario must be"),
        ({"scenario": "circle"}, "needs a radius"),
        ({"scenario": "circle", "radius": 0.1, "p0": 0.05}, "strictly inside"),
        ({"radius": 0.1}, "circle scenario only"),
        ({"setpoint": [0.0, 1.0]}, "3 finite"),
        ({"setpoint": [0.0, 1.0, math.inf]}, "3 finite"),
        ({"plant": {"L": -1.0}}, "L must be > 0"),
        ({"plant": {"L": True}}, "L must be a finite number"),
        ({"timing": {"command_latency": "0.02"}}, "command_latency must be a finite number"),
        ({"circle_start": "2"}, "circle_start must be a finite number"),
        ({"circle_start": math.nan}, "circle_start must be a finite number"),
        ({"scenario": "circle", "radius": [0.1]}, "radius must be a finite number"),
        ({"scenario": "circle", "radius": True}, "radius must be a finite number"),
        ({"scenario": "circle", "radius": 0.1, "omega": "4"}, "omega must be a finite number"),
    ],
)
def test_config_errors(data, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig.from_mapping(data)
