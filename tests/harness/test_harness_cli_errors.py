"""The flypend CLI on bad input and closed pipes: one clear line naming the file or
key, a non-zero exit, nothing half-written; no traceback."""

import os
import re
import shutil
import subprocess
import sys

import pytest

from flypend.harness.cli.main import main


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


def _with_closed_stdout(*args, tmp_path):
    """Run ``python -m flypend.harness ARGS`` with stdout a pipe whose reader is gone."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # as `| head -1` after its line: every write now fails (EPIPE)
    try:
        return subprocess.run(
            [sys.executable, "-m", "flypend.harness", *args],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
            timeout=300,
        )
    finally:
        os.close(write_end)


@pytest.mark.parametrize(
    "args",
    [
        ["run", "hover", "--duration", "0.5", "--no-figures", "--quiet", "--out", "r"],
        ["design", "hover"],
    ],
)
def test_a_closed_stdout_ends_the_output_quietly(tmp_path, args):
    p = _with_closed_stdout(*args, tmp_path=tmp_path)
    assert p.returncode == 141  # 128 + SIGPIPE, as a shell reports it
    assert "pipe" not in p.stderr.lower() and "Traceback" not in p.stderr, p.stderr


def test_a_broken_pipe_elsewhere_is_still_an_error(monkeypatch, capsys):
    from flypend.harness.cli import design as cmd_design

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cmd_design, "run", broken)
    assert main(["design", "hover"]) == 2
    assert "flypend design: error: broken pipe" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("udpout:127.0.0.1:99999", r"udpout:HOST:PORT with a port 1\.\.65535"),
        ("udpout:127.0.0.1:0", r"udpout:HOST:PORT with a port 1\.\.65535"),
        ("tcp:127.0.0.1:65536", r"tcp:HOST:PORT with a port 1\.\.65535"),
        ("udpin:127.0.0.1:http", r"udpin:HOST:PORT with a port 0\.\.65535"),
        ("udpout:127.0.0.1", r"udpout:HOST:PORT with a port"),
        ("udpout::14540", r"udpout:HOST:PORT with a host"),
    ],
)
def test_a_connection_string_with_a_bad_port_is_a_usage_error(capsys, url, match):
    for option in ("--connect", "--mocap"):
        args = ["control", "--connect", "udpout:127.0.0.1:14540", option, url, "--wait", "1"]
        with pytest.raises(SystemExit) as stop:
            main(args)
        assert stop.value.code == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert last.startswith(f"flypend control: error: argument {option}: give ")
        assert re.search(match, last) and last.endswith(f"got {url!r}"), last


def test_a_run_that_ends_before_balancing_can_engage_is_warned_about(tmp_path, capsys):
    out = ["--no-figures", "--quiet", "--out", str(tmp_path / "r")]
    assert main(["run", "hover", "--duration", "4.5", *out]) == 0
    err = capsys.readouterr().err
    assert "warning: the run ends at 4.5 s, before balancing can engage" in err
    assert "the pendulum is placed at 4.25 s" in err and "beyond 4.75 s" in err
    assert main(["run", "circle", "--duration", "1", *out]) == 0
    assert "warning" not in capsys.readouterr().err


_TRACKER = re.compile(r"\bissues?\s*#?\d+", re.IGNORECASE)


def test_help_and_docstrings_say_what_things_do_not_which_issue_asked_for_them():
    import argparse
    import ast

    from locations import REPO

    from flypend.harness.cli.main import build_parser

    parser = build_parser()
    texts = {"flypend --help": parser.format_help()}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                texts[f"flypend {name} --help"] = sub.format_help()
    root = REPO
    for path in sorted(root.glob("[!.]*/**/*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in [tree, *ast.walk(tree)]:
            if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef):
                texts[f"{path.relative_to(root)}: {getattr(node, 'name', 'module')}"] = (
                    ast.get_docstring(node) or ""
                )
    for path in sorted((root / "harness" / "scenarios").glob("*.toml")):
        texts[str(path.relative_to(root))] = path.read_text(encoding="utf-8")
    named = sorted(where for where, text in texts.items() if _TRACKER.search(text))
    assert named == []
