"""The flypend CLI on bad input and closed pipes: one clear line naming the file or
key, a non-zero exit, nothing half-written; no traceback."""

import re
import shutil

import pytest

from flypend.harness.cli import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = tmp_path_factory.mktemp("cli") / "run"
    args = ["run", "hover", "--duration", "0.5", "--no-figures", "--quiet", "--out", str(run)]
    assert main(args) == 0
    return run


def _copy(run_dir, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    return out


def _one_error_line(capsys, command):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"flypend {command}: error: ")
    return err[0]


def _header_only(lines):
    return lines[0]


def _one_row(lines):
    return "".join(lines[:2])


def _no_t_column(lines):
    cols = lines[0].rstrip("\n").split(",")
    return ",".join("time" if c == "t" else c for c in cols) + "\n" + "".join(lines[1:])


def _all_nan(lines):
    t = lines[0].split(",").index("t")
    rows = [
        ",".join(v if k == t else "nan" for k, v in enumerate(row.rstrip("\n").split(",")))
        for row in lines[1:]
    ]
    return lines[0] + "\n".join(rows) + "\n"


def _half_written(lines):
    return "".join(lines[:5]) + lines[5][:40]


@pytest.mark.parametrize("animate", [False, True])
@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (_header_only, r"timeseries.csv: no rows of data \(a header only\)"),
        (_one_row, r"timeseries.csv: one row of data"),
        (_no_t_column, r"timeseries.csv: no column\(s\) t: not a flypend time series"),
        (_all_nan, r"timeseries.csv: nothing to draw in fig4: r_err, s_err, x_err, y_err are all"),
        (_half_written, r"timeseries.csv: the number of columns changed .* half-written"),
    ],
)
def test_plot_of_a_timeseries_with_nothing_to_draw_is_one_line(
    run_dir, tmp_path, capsys, damage, match, animate
):
    run = _copy(run_dir, tmp_path)
    ts = run / "timeseries.csv"
    ts.write_text(damage(ts.read_text().splitlines(keepends=True)))
    assert main(["plot", str(run), *(["--animate"] if animate else [])]) == 2
    line = _one_error_line(capsys, "plot")
    assert str(ts) in line
    assert re.search(match, line), line
    assert not (run / "figures").exists()


def test_plot_of_a_non_utf8_timeseries_names_the_file(run_dir, tmp_path, capsys):
    run = _copy(run_dir, tmp_path)
    ts = run / "timeseries.csv"
    ts.write_bytes(b"\xff\xfe" + ts.read_bytes())
    assert main(["plot", str(run)]) == 2
    assert f"{ts} is not UTF-8 text" in _one_error_line(capsys, "plot")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[1, 2]", "holds a JSON list, not a run's summary"),
        ('"hover"', "holds a JSON str, not a run's summary"),
        ("{}", '\'kind\' must be "hover" or "circle", got None'),
        ('{"kind": 3}', "'kind' must be .* got 3"),
        ("{", "is not valid JSON"),
        ("[" * 100_000, "is not valid JSON \\(nested too deeply\\)"),
    ],
)
def test_plot_of_a_summary_that_is_not_a_run_summary_is_one_line(
    run_dir, tmp_path, capsys, text, match
):
    run = _copy(run_dir, tmp_path)
    (run / "summary.json").write_text(text)
    assert main(["plot", str(run)]) == 2
    line = _one_error_line(capsys, "plot")
    assert str(run / "summary.json") in line
    assert re.search(match, line), line
    assert not (run / "figures").exists()


def test_plot_and_animation_still_draw_a_good_run(run_dir, tmp_path, capsys):
    run = _copy(run_dir, tmp_path)
    assert main(["plot", str(run), "--animate", "--fps", "5"]) == 0
    assert (run / "figures" / "fig4.png").is_file()
    assert (run / "figures" / "animation.gif").is_file()
