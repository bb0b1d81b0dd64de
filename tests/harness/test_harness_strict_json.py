"""Every JSON flypend prints or writes is strict JSON: NaN and inf become null."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from flypend.harness.results import json_text, write_json

_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _refuse(constant: str):
    raise ValueError(f"not JSON: {constant}")


def strict_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity, as any other JSON reader does."""
    return json.loads(text, parse_constant=_refuse)


def test_json_text_maps_every_non_finite_number_to_null(tmp_path):
    data = {
        "nan": math.nan,
        "inf": -math.inf,
        "np": np.float64("nan"),
        "array": np.array([1.0, np.inf]),
        "nested": [{"x": (math.nan, 1)}],
        "int": np.int64(3),
    }
    want = {"nan": None, "inf": None, "np": None, "array": [1.0, None]}
    want |= {"nested": [{"x": [None, 1]}], "int": 3}
    assert strict_loads(json_text(data)) == want
    write_json(tmp_path / "s.json", data)
    assert strict_loads((tmp_path / "s.json").read_text()) == want


def _flypend(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env=_ENV,
        **kwargs,
    )


def _stats(output: str, prefix: str) -> dict:
    lines = [line for line in output.splitlines() if line.startswith(prefix)]
    assert lines, output[-3000:]
    return strict_loads(lines[-1][len(prefix) :])


def test_sitl_and_control_stats_lines_are_strict_json():
    # The SITL sends motion capture from a port of its own that the controller is not
    # told about: it never gets a sample, so its estimate is NaN.
    sitl = _flypend("sitl", "--port", "0", "--lockstep", "--mocap-port", "0")
    try:
        head = ""
        while (m := re.search(r"listening on udp 127\.0\.0\.1:(\d+)", head)) is None:
            line = sitl.stdout.readline()
            assert line, head
            head += line
        ctl = _flypend(
            "control", "--connect", f"udpout:127.0.0.1:{m.group(1)}", "--duration", "0.5"
        )
        try:
            ctl_out, _ = ctl.communicate(timeout=120)
        finally:
            ctl.kill()
            ctl.wait()
        sitl.terminate()
        sitl_out, _ = sitl.communicate(timeout=60)
    finally:
        sitl.kill()
        sitl.wait()
    control = _stats(ctl_out, "control stats ")
    assert control["estimate"]["est_x"] is None  # NaN: no mocap sample ever came
    vehicle = _stats(head + sitl_out, "stats ")
    assert "udp" in vehicle


@pytest.mark.parametrize("argv", [["design", "hover", "--json"]])
def test_printed_json_is_strict(argv, capsys):
    from flypend.harness.cli.main import main

    assert main(argv) == 0
    strict_loads(capsys.readouterr().out)
