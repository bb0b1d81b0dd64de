"""Lockstep SITL across processes (``flypend bench --target lockstep``).

Fresh process pairs, ``flypend sitl --lockstep`` and ``flypend control`` on loopback
UDP, fly the hover scenario, each pair launched at once (the SITL on a port picked
free just before). The client's event lines, stamped with its ground time, are timed
as they arrive: the steady-state real-time factor is the ground time from the line
saying the flight began (``in offboard; flying``) to the one saying it ended
(``stopping the setpoint stream``) over the wall time between them; the start-up of
both processes is the wall time from the launch to the first of those lines (the
interpreters, the FMU, the designs, the link handshake, arming and the mode change).
The SITL's own start-up (launch to its listening line) is measured too. The processes
have their modules' bytecode, as an installed flypend (in a private folder, written by
a first, untimed flight: :func:`~flypend.harness.core.processes.bytecode_env`).
"""

from __future__ import annotations

import json
import re
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

from flypend.harness.core.processes import bytecode_env
from flypend.link.transport import free_udp_port

__all__ = ["bench_lockstep"]


def _stats(text: str, prefix: str) -> dict[str, Any]:
    for line in reversed(text.splitlines()):
        if line.startswith(prefix):
            return json.loads(line[len(prefix) :])
    raise RuntimeError(f"no {prefix.strip()!r} line in: {text[-2000:]}")


_STAMP = re.compile(r"\[control +([\d.]+)\] (.*)")
_BEGUN, _ENDED = "in offboard; flying", "stopping the setpoint stream"


def _lines(proc: subprocess.Popen, t0: float, into: list[tuple[float, str]]) -> threading.Thread:
    """A thread reading all of ``proc``'s output (so its pipe never fills), each line
    with its arrival [s after t0]."""

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            into.append((time.perf_counter() - t0, line.rstrip("\n")))

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


def _flight(
    scenario: str, duration_s: float, timeout_s: float, env: dict[str, str]
) -> dict[str, Any]:
    """One sitl + control pair, launched together; its wall times [s] and outcome."""
    port = free_udp_port()
    flypend = [sys.executable, "-m", "flypend.harness"]
    popen = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True}
    sitl_out: list[tuple[float, str]] = []
    ctl_out: list[tuple[float, str]] = []
    t0 = time.perf_counter()
    sitl = subprocess.Popen(
        [*flypend, "sitl", "--port", str(port), "--lockstep", "--lockstep-timeout", "30"]
        + ["--scenario", scenario],
        stdin=subprocess.DEVNULL,
        env=env,
        **popen,
    )
    readers = [_lines(sitl, t0, sitl_out)]
    try:
        ctl = subprocess.Popen(
            [*flypend, "control", "--connect", f"udpout:127.0.0.1:{port}"]
            + ["--scenario", scenario, "--duration", repr(duration_s)],
            stdin=subprocess.DEVNULL,
            env=env,
            **popen,
        )
        readers.append(_lines(ctl, t0, ctl_out))
        try:
            ctl.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            ctl.kill()
            ctl.wait()
            raise RuntimeError(
                f"lockstep flight of {duration_s:g} s: no end in {timeout_s:g} s"
            ) from None
    finally:
        sitl.terminate()
        try:
            sitl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
            sitl.wait()
        for r in readers:
            r.join(timeout=5.0)
    text = "\n".join(line for _, line in ctl_out)
    if ctl.returncode != 0:
        raise RuntimeError(f"flypend control exited {ctl.returncode}: {text[-2000:]}")
    cstats = _stats(text, "control stats ")
    marks = {}
    for wall, line in ctl_out:
        m = _STAMP.match(line)
        for key in (_BEGUN, _ENDED):
            if m and m.group(2).startswith(key) and key not in marks:
                marks[key] = (wall, float(m.group(1)))
    listening = next((w for w, line in sitl_out if "listening on udp" in line), None)
    if listening is None or len(marks) < 2:
        raise RuntimeError(f"no listening line, or the flight's begin/end lines: {text[-2000:]}")
    (w0, g0), (w1, g1) = marks[_BEGUN], marks[_ENDED]
    return {
        "real_time_factor": (g1 - g0) / (w1 - w0),
        "startup_s": w0,
        "sitl_listening_s": listening,
        "flight_wall_s": w1 - w0,
        "flight_sim_s": g1 - g0,
        "balanced": bool(cstats["balanced"]),
        "lockstep": bool(cstats["lockstep"]),
    }


def bench_lockstep(
    scenario: str = "hover", *, duration_s: float = 20.0, runs: int = 3
) -> dict[str, Any]:
    """Steady-state pace and start-up of lockstep SITL flights across two processes.

    Parameters
    ----------
    scenario : str
        Built-in scenario name (both processes load it).
    duration_s : float
        Each flight's ``flypend control --duration`` [s].
    runs : int
        Flights, each by a fresh process pair; medians are reported.

    Returns
    -------
    dict
        ``real_time_factor`` (steady state: ground s per wall s of the flight),
        ``startup_s`` (both processes, launch to the flight's start),
        ``sitl_listening_s`` (the SITL's launch to its listening line), medians;
        ``flights`` (each one's figures, ``flight_wall_s`` and ``flight_sim_s`` too),
        ``balanced`` and ``lockstep`` (every flight).
    """
    if runs < 1 or not duration_s > 0.0:
        raise ValueError(f"need runs >= 1 and duration_s > 0, got {runs!r}, {duration_s!r}")
    import tempfile

    timeout_s = 60.0 + 2.0 * duration_s
    with tempfile.TemporaryDirectory(prefix="flypend-bytecode-") as pycache:
        env = bytecode_env(pycache) | {"PYTHONUNBUFFERED": "1"}
        _flight(scenario, 1.0, timeout_s, env)  # writes the bytecode, warms the caches
        flights = [_flight(scenario, duration_s, timeout_s, env) for _ in range(runs)]

    def med(key: str) -> float:
        return statistics.median(f[key] for f in flights)

    return {
        "scenario": scenario,
        "duration_s": duration_s,
        "runs": runs,
        "real_time_factor": med("real_time_factor"),
        "startup_s": med("startup_s"),
        "sitl_listening_s": med("sitl_listening_s"),
        "flights": flights,
        "balanced": all(f["balanced"] for f in flights),
        "lockstep": all(f["lockstep"] for f in flights),
    }
