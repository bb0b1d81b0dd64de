"""The flypend CLI: run, plot, errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from flypend.harness.cli.main import main


def _flypend(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "flypend.harness", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_run_writes_results_and_plot_redraws_them(tmp_path):
    out = tmp_path / "run"
    p = _flypend("run", "circle", "--duration", "3", "--out", str(out), "--seed", "4")
    assert p.returncode == 0, p.stderr
    assert f"results: {out}" in p.stdout
    assert "figure:" in p.stdout and "fig5.png" in p.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "circle" and summary["seed"] == 4
    assert summary["sim_time_s"] == pytest.approx(3.0)
    for key in (
        "wall_time_s", "real_time_factor", "balanced", "dropped_at_s", "max_pendulum_angle_deg",
        "rms_position_error_m", "steady_position_error_m", "rms_pendulum_error_m", "link",
    ):  # fmt: skip
        assert key in summary
    assert set(summary["link"]) == {"uplink", "downlink", "mocap"}
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "x", "r", "est_r", "cmd_a", "mode", "r_err", "p_err", "u_err"):
        assert col in header
    assert not any(p.name.startswith(".") for p in out.rglob("*"))
    (out / "figures" / "fig5.png").unlink()
    p = _flypend("plot", str(out), "--animate", "--fps", "5")
    assert p.returncode == 0, p.stderr
    from PIL import Image
    from pngcheck import assert_drawn, distinct_colours

    assert_drawn(out / "figures" / "fig5.png", line_colours=("C0", "C1"))
    with Image.open(out / "figures" / "animation.gif") as gif:
        assert gif.n_frames > 5
        first = np.asarray(gif.convert("RGB"), dtype=float) / 255.0
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"), dtype=float) / 255.0
    assert distinct_colours(first) > 3 and not np.array_equal(first, last)  # it moves


def test_loss_and_latency_options_reach_both_radio_directions(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "hover", "--duration", "1", "--loss", "0.2", "--latency", "0.05",
                 "--out", str(out), "--no-figures", "--quiet"]) == 0  # fmt: skip
    cfg = json.loads((out / "summary.json").read_text())["config"]
    for name in ("uplink", "downlink"):
        assert cfg[name]["loss_rate"] == 0.2 and cfg[name]["latency_s"] == 0.05
    assert cfg["mocap"]["link"]["loss_rate"] == 0.0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["run", "hover", "--set", "controller.nope=1"], "nope"),
        (["run", "hover", "--set", "plant.L=-1", "--duration", "1"], "L"),
        (
            ["run", "hover", "--set", "plant.max_solver_step=1e-300"],
            "plant.max_solver_step = 1e-300 s is outside [1e-06, 0.01] s",
        ),
        (["run", "hover", "--set", "plant.g=1e308"], "plant.g = 1e+308 m/s2 is outside [0, 30]"),
        # in the FMU, mid-run: the first substep overflows
        (["run", "hover", "--set", "plant.a=1e308", "--duration", "1"], "the state"),
        (["run", "nowhere"], "no scenario 'nowhere'"),
        (["run", "hover", "--set", "duration_s=1e9", "--quiet"], "out of memory"),
        (["run", "hover", "--duration", "1e9", "--quiet"], "--duration: must be in (0, 1e+06] s"),
        (["plot", "/nonexistent/run"], "argument DIR: no folder /nonexistent/run"),
        (["plot", "/tmp"], "not a complete run directory"),
    ],
)
def test_bad_input_is_one_clear_line(args, match, capsys, tmp_path):
    out = ["--out", str(tmp_path / "o")] if args[0] == "run" else []
    try:
        code = main([*args, *out])
    except SystemExit as stop:  # refused while parsing
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flypend ")
    assert match in err[0]
    assert not (tmp_path / "o").exists()


def test_a_rerun_into_the_same_directory_leaves_no_stale_figure(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "circle", "--duration", "0.5", "--quiet", "--out", str(run)]) == 0
    assert {p.name for p in (run / "figures").iterdir()} == {"fig5.png", "fig6.png"}
    assert main(["run", "hover", "--duration", "0.5", "--quiet", "--out", str(run)]) == 0
    assert {p.name for p in (run / "figures").iterdir()} == {"fig4.png"}
    assert main(["run", "hover", "--duration", "0.5", "--no-figures", "--out", str(run)]) == 0
    assert list((run / "figures").iterdir()) == []


def test_a_rerun_stopped_half_way_leaves_no_summary_to_vouch_for_it(tmp_path, monkeypatch):
    from flypend.harness.figures import paper as figures

    run = tmp_path / "run"
    assert main(["run", "hover", "--duration", "0.5", "--no-figures", "--out", str(run)]) == 0
    assert (run / "summary.json").is_file()

    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(figures, "draw_figures", stop)
    assert main(["run", "hover", "--duration", "0.5", "--out", str(run)]) == 130
    assert (run / "timeseries.csv").is_file() and not (run / "summary.json").exists()


def test_animation_needs_a_positive_frame_rate(capsys, tmp_path):
    run = str(tmp_path / "run")
    assert main(["run", "hover", "--duration", "0.5", "--no-figures", "--quiet", "--out", run]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main(["plot", run, "--animate", "--fps", "0"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["flypend plot: error: argument --fps: must be an integer 1..100, got 0"]
    assert not (tmp_path / "run" / "figures" / "animation.gif").exists()


def test_bad_option_values_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "hover", "--loss", "1.5"])
    assert exc.value.code == 2
    assert "must be in [0, 1)" in capsys.readouterr().err


def test_no_c_compiler_is_one_clear_line(tmp_path):
    env = dict(os.environ, CC=str(tmp_path / "no-cc"), FLYPEND_CACHE=str(tmp_path / "cache"))
    for args in (
        ["run", "hover", "--duration", "1", "--out", str(tmp_path / "o")],
        ["fmu", "build"],
    ):
        p = subprocess.run(
            [sys.executable, "-m", "flypend.harness", *args],
            capture_output=True, text=True, env=env, timeout=120,
        )  # fmt: skip
        assert p.returncode == 2, p.stderr
        err = p.stderr.strip().splitlines()
        assert len(err) == 1 and "no C compiler" in err[0]


def test_run_verdict_says_why_a_run_is_not_balanced(tmp_path, capsys):
    # 3 s of hover: the pendulum is placed at 4.25 s, so balancing never engages
    assert main(["run", "hover", "--duration", "3", "--out", str(tmp_path / "a"),
                 "--no-figures", "--quiet"]) == 0  # fmt: skip
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("hover: NOT balanced (balancing never engaged), ")
    assert "None" not in line and "nan" not in line


def test_true_and_estimated_errors_have_different_names_in_the_two_csvs():
    from flypend.harness.cosim.master import TIMESERIES_COLUMNS
    from flypend.harness.live.control_client import LOG_COLUMNS

    errs = ("x", "y", "z", "r", "s", "u", "v", "w", "p", "q")
    assert all(f"{k}_err" in TIMESERIES_COLUMNS for k in errs)  # true: plant - nominal
    assert all(f"{k}_est_err" in LOG_COLUMNS for k in errs)  # estimate - nominal
    assert not any(c.endswith("_err") and not c.endswith("_est_err") for c in LOG_COLUMNS)
