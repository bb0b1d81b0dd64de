"""The parameter files of docs/autopilots/ against the real autopilots: every PX4
parameter against the PX4 build's own metadata (name, type, range, enum, bitmask), every
ArduCopter parameter read back from ArduCopter SITL after loading the file (ArduPilot
silently skips a name it does not know). Skipped without the binaries."""

from __future__ import annotations

import json
import lzma
import math
from pathlib import Path

import pytest
from autopilots import REPO, arducopter, copter_parm, px4, px4_params, run_in_netns

DOCS = REPO / "docs" / "autopilots"
PX4_FILES = ("px4-iris.params", "px4-mocap.params", "px4-sweep.params")
ARDUPILOT_FILES = (
    "arducopter-flypend.parm", "arducopter-json.parm", "arducopter-mocap.parm",
    "arducopter-sweep.parm",
)  # fmt: skip


def read_params(path: Path) -> dict[str, float]:
    """``NAME VALUE`` lines (the format of both autopilots' files), each name once."""
    text = [ln.split("#", 1)[0].split() for ln in path.read_text().splitlines()]
    names = [t[0] for t in text if t]
    assert len(names) == len(set(names)), f"{path.name}: a name given twice"
    return px4_params(path)


def _px4_metadata() -> dict[str, dict]:
    run = px4()
    meta = run.parent / "share" / "parameters.json.xz"
    if not meta.is_file():
        pytest.skip(f"no {meta}")
    with lzma.open(meta, "rt") as f:
        return {p["name"]: p for p in json.load(f)["parameters"]}


def test_the_files_parse():
    for name in PX4_FILES + ARDUPILOT_FILES:
        assert read_params(DOCS / name), name


@pytest.mark.parametrize("name", PX4_FILES)
def test_px4_params_are_valid_for_this_px4(name):
    meta = _px4_metadata()
    for param, value in read_params(DOCS / name).items():
        p = meta.get(param)
        assert p is not None, f"{name}: PX4 has no parameter {param}"
        if p["type"] == "Int32":
            assert value == int(value), f"{param} is an integer, got {value}"
        if p.get("min") is not None:
            assert value >= p["min"], f"{param} = {value} below its minimum {p['min']}"
        if p.get("max") is not None:
            assert value <= p["max"], f"{param} = {value} above its maximum {p['max']}"
        if p.get("values"):
            assert value in {v["value"] for v in p["values"]}, f"{param} = {value} not an enum"
        if p.get("bitmask"):
            allowed = sum(1 << b["index"] for b in p["bitmask"])
            assert int(value) & ~allowed == 0, f"{param} = {value} sets unknown bits"


_READBACK = r"""
import os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
names = sys.argv[1].split(",")
m = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255)
m.wait_heartbeat(timeout=60)
vals = {}
for n in names:
    for attempt in range(5):
        m.mav.param_request_read_send(1, 1, n.encode(), -1)
        end = time.time() + 1.0
        while time.time() < end and n not in vals:
            msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                vals[msg.param_id] = msg.param_value
        if n in vals:
            break
for n in names:
    print("PARAM", n, vals.get(n, "missing"))
"""


def test_arducopter_knows_every_parameter_of_the_files(tmp_path):
    binary = arducopter()
    parm = copter_parm(binary)
    want: dict[str, float] = {}
    for name in ARDUPILOT_FILES:
        want |= read_params(DOCS / name)
    (tmp_path / "readback.py").write_text(_READBACK)
    files = ",".join([str(parm), *(str(DOCS / n) for n in ARDUPILOT_FILES)])
    import sys

    script = (
        f"{binary} --model quad --speedup 1 --defaults {files} -I0 > arducopter.log 2>&1 &\n"
        "AP=$!\nsleep 1\n"
        f"{sys.executable} readback.py {','.join(want)}\n"
        "kill -9 $AP\n"
    )
    r = run_in_netns(script, tmp_path, timeout=180)
    got = {}
    for line in r.stdout.splitlines():
        if line.startswith("PARAM "):
            _, n, v = line.split()
            got[n] = v
    assert set(got) == set(want), r.stdout[-2000:]
    missing = [n for n, v in got.items() if v == "missing"]
    assert not missing, f"ArduCopter does not know {missing}"
    for n, v in want.items():
        assert math.isclose(float(got[n]), v, rel_tol=1e-6, abs_tol=1e-7), (n, got[n], v)
