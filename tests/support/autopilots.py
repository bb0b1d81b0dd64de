"""Real autopilot SITL binaries for end-to-end tests, run in a private network namespace.

The binaries are found through ``FLYPEND_ARDUCOPTER`` (the arducopter SITL binary) and
``FLYPEND_PX4`` (PX4's run-px4.sh, or its bin directory), or on PATH (``arducopter``,
``run-px4.sh``); a test skips with the reason when one is absent. They listen on all
interfaces, so each runs only inside ``unshare -n`` with loopback up, together with
the ``flypend control`` that talks to it; the script reports through files.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from locations import REPO

#: the autopilots' parameter files (docs/autopilots/README.md)
DOCS = REPO / "docs" / "autopilots"
ARDUCOPTER_PARM = DOCS / "arducopter-flypend.parm"
#: ArduCopter with the FMU as its JSON physics (``flypend physics ardupilot``)
JSON_PARM = DOCS / "arducopter-json.parm"
PX4_IRIS_PARAMS = DOCS / "px4-iris.params"
#: the circle flights on the FMU: take-off and 20 s of balancing come first [s, ground time]
CIRCLE_START = 38.0
#: a flight's length in GUIDED_NOGPS (PX4: OFFBOARD); the circle runs for the last ~7 s [s]
FLIGHT_S = 44.0
# a user without root maps itself to root in a new user namespace to get a network one
_UNSHARE = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-rn"]


def _netns_ok() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "needs unshare and ip for a private network namespace"
    r = subprocess.run(
        [*_UNSHARE, "sh", "-c", "ip link set lo up"], capture_output=True, timeout=10
    )
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.decode(errors='replace').strip()}"
    return None


def arducopter() -> Path:
    """The ArduCopter SITL binary, or skip."""
    p = os.environ.get("FLYPEND_ARDUCOPTER") or shutil.which("arducopter")
    if not p or not Path(p).is_file():
        pytest.skip("no ArduCopter SITL: set FLYPEND_ARDUCOPTER or put arducopter on PATH")
    why = _netns_ok()
    if why:
        pytest.skip(why)
    return Path(p).resolve()


def copter_parm(binary: Path) -> Path:
    """ArduPilot's copter.parm beside the binary (FLYPEND_ARDUCOPTER_PARM overrides), or skip."""
    p = Path(os.environ.get("FLYPEND_ARDUCOPTER_PARM") or binary.with_name("copter.parm"))
    if not p.is_file():
        pytest.skip(f"no copter.parm beside {binary} (set FLYPEND_ARDUCOPTER_PARM)")
    return p


def px4() -> Path:
    """PX4's run-px4.sh, or skip."""
    p = os.environ.get("FLYPEND_PX4") or shutil.which("run-px4.sh")
    if p and Path(p).is_dir():
        cand = [Path(p) / "run-px4.sh", Path(p).parent / "run-px4.sh"]
        p = next((str(c) for c in cand if c.is_file()), None)
    if not p or not Path(p).is_file():
        pytest.skip("no PX4 SITL: set FLYPEND_PX4 to run-px4.sh (or its bin dir)")
    why = _netns_ok()
    if why:
        pytest.skip(why)
    return Path(p).resolve()


def flypend_argv(*args: str) -> str:
    """``python -m flypend.harness ARGS`` as one shell-quoted command line."""
    import shlex

    return " ".join(shlex.quote(a) for a in (sys.executable, "-m", "flypend.harness", *args))


def run_in_netns(script: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run a bash ``script`` in a new network namespace (loopback up), in ``cwd``.

    The whole process group is killed on a timeout, so nothing is left behind.
    """
    full = "set -u\nip link set lo up\n" + script
    proc = subprocess.Popen(
        [*_UNSHARE, "bash", "-c", full],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise AssertionError(
            f"autopilot run did not end within {timeout} s:\n{out[-3000:]}"
        ) from None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


def px4_command_links(run_px4: Path, where: Path) -> Path:
    """A directory of ``px4-<module>`` links to ``bin/px4``, to put first on PATH.

    PX4's startup script runs its modules as ``px4-<module>`` commands, links to the
    one ``px4`` binary; a copy of the build that kept them as plain files (as in
    ../shared/autopilots/px4/bin) cannot run them.
    """
    bindir = run_px4.parent / "bin"
    where.mkdir(parents=True, exist_ok=True)
    for f in bindir.glob("px4-*"):
        if f.suffix != ".sh":
            (where / f.name).symlink_to(bindir / "px4")
    return where


def px4_free_instance() -> int | None:
    """A PX4 instance 1..9 whose socket /tmp/px4-sock-N (outside the namespace) is free.

    A socket file nobody listens on is a leftover of a killed PX4: it is removed and
    the instance taken. None if every instance is in use.
    """
    import socket

    for n in range(1, 10):
        path = Path(f"/tmp/px4-sock-{n}")
        if not path.exists():
            return n
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.connect(str(path))
        except ConnectionRefusedError:
            path.unlink(missing_ok=True)
            return n
        except OSError:
            continue
        finally:
            s.close()
    return None


def px4_params(path: Path) -> dict[str, float]:
    """The ``NAME VALUE`` lines of a PX4 parameter file (``#`` comments), in order.

    Raises
    ------
    ValueError
        On a line that is not an upper-case name and one finite number, naming the file
        and line.
    """
    import math
    import re

    out: dict[str, float] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        try:
            value = float(parts[1]) if len(parts) == 2 else math.nan
        except ValueError:
            value = math.nan
        if not re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", parts[0]) or not math.isfinite(value):
            raise ValueError(f"{path}:{n}: not 'NAME VALUE': {line!r}")
        out[parts[0]] = value
    return out


def px4_param_env(path: Path) -> str:
    """``PX4_PARAM_NAME=VALUE ...`` for a shell command line: PX4's rcS sets each of them
    after the airframe's defaults."""
    return " ".join(f"PX4_PARAM_{k}={v:g}" for k, v in px4_params(path).items())


# --- flights on the FMU: the autopilot, ``flypend physics`` and ``flypend control`` ------


def arducopter_on_fmu(speedup: float, *parms: Path) -> str:
    """The shell command of ArduCopter SITL on ``flypend physics ardupilot`` (JSON physics
    on 127.0.0.1) at ``speedup``, its log in arducopter.log, or skip without the binary.

    Its defaults are copter.parm, arducopter-flypend.parm, arducopter-json.parm, then
    ``parms`` (later files override earlier ones).
    """
    binary = arducopter()
    files = (copter_parm(binary), ARDUCOPTER_PARM, JSON_PARM, *parms)
    return (
        f"{binary} --model JSON:127.0.0.1 --speedup {speedup:g} "
        f"--defaults {','.join(str(f) for f in files)} -I0 > arducopter.log 2>&1"
    )


@dataclass(frozen=True)
class Px4OnFmu:
    """One PX4 SITL instance on ``flypend physics px4`` (SIH airframe 10016 with its own
    simulator off): the instance number N (physics on TCP 4560 + N, offboard link from
    14580 + N to 14540 + N, system N + 1), its ``px4-*`` command links and working folder.
    """

    script: Path  # run-px4.sh
    instance: int
    links: Path
    wd: Path

    def start(self, env: str = "") -> str:
        """Shell lines: the command links first on PATH, the instance's socket removed at
        the script's exit, then PX4 with ``env`` (``PX4_PARAM_NAME=VALUE ...``), its log in
        px4.log; the last line is PX4 alone, to be put in the background."""
        n = self.instance
        return (
            f"export PATH={self.links}:$PATH\ntrap 'rm -f /tmp/px4-sock-{n}' EXIT\n"
            f"{env} PX4_SYS_AUTOSTART=10016 PX4_SIMULATOR= PX4_WD={self.wd} "
            f"{self.script} -i {n} > px4.log 2>&1"
        )

    def keep_battery_full(self) -> str:
        """A shell command: PX4's simulated battery drains within a minute, with a
        failsafe; this keeps it full (run once PX4 is up)."""
        return f"(cd {self.wd} && px4-param --instance {self.instance} set SIM_BAT_MIN_PCT 100)"


def px4_on_fmu(where: Path) -> Px4OnFmu:
    """A free PX4 instance with its command links and working folder in ``where``, or skip
    without PX4 or when every instance socket /tmp/px4-sock-1..9 is in use."""
    script = px4()
    links = px4_command_links(script, where / "px4bin")
    n = px4_free_instance()
    if n is None:
        pytest.skip("every PX4 instance socket /tmp/px4-sock-1..9 is in use")
    return Px4OnFmu(script, n, links, where / "px4wd")


def flight_script(physics: str, autopilot: str, control: str, setup: str = "") -> str:
    """Physics first, then the autopilot (its last command in the background), ``setup``,
    then the controller; the physics stops (SIGINT, results written) when it is done."""
    return (
        f"{physics} > physics.out 2>&1 &\nPH=$!\nsleep 2\n{autopilot} &\nAP=$!\n{setup}"
        "sleep 1\n"
        f"{control} > control.out 2>&1\necho $? > control.rc\n"
        "kill -INT $PH; wait $PH\n"
        "kill -KILL $AP 2>/dev/null; wait $AP 2>/dev/null\nexit 0\n"
    )


def flight_results(where: Path, r: subprocess.CompletedProcess) -> tuple[int, dict, dict, object]:
    """What a :func:`flight_script` run left in ``where``: the controller's exit code, its
    last ``control stats`` line, the physics' summary.json and its time series."""
    from flypend.harness.results import read_timeseries

    out = (where / "control.out").read_text() if (where / "control.out").exists() else ""
    assert (where / "control.rc").exists(), r.stdout[-3000:] + out[-3000:]
    lines = [ln for ln in out.splitlines() if ln.startswith("control stats ")]
    assert lines, out[-3000:]
    phys = where / "run" / "summary.json"
    assert phys.exists(), (where / "physics.out").read_text()[-3000:]
    return (
        int((where / "control.rc").read_text()),
        json.loads(lines[-1][len("control stats ") :]),
        json.loads(phys.read_text()),
        read_timeseries(where / "run" / "timeseries.csv"),
    )


def control_log(path: Path) -> list[dict[str, float]]:
    """The rows of ``flypend control --log`` (its per-tick CSV), as floats."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [{k: float(v) for k, v in r.items()} for r in rows]
