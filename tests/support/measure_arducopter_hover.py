"""Hover error of ``flypend control`` on ArduCopter SITL against ``--full-thrust``.

Not a test (pytest does not collect it): a measurement for the README, run with
``FLYPEND_ARDUCOPTER=... python tests/support/measure_arducopter_hover.py [factor ...]``.
Each flight runs in its own network namespace; the true full thrust of ArduCopter's
built-in quad is about g / 0.369 = 26.6 m/s^2 (wire hover thrust 0.369 measured).
For every factor it prints the height error 5 s after lift-off and the largest
height and 3-D errors over the 20 s that follow.
"""

from __future__ import annotations

import math
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import pytest  # noqa: E402  (autopilots.py skips through pytest)
from autopilots import (  # noqa: E402
    ARDUCOPTER_PARM,
    arducopter,
    control_log,
    copter_parm,
    flypend_argv,
    run_in_netns,
)

TRUE_FULL = 9.80665 / 0.369


def fly(factor: float) -> str:
    binary = arducopter()
    parm = copter_parm(binary)
    with tempfile.TemporaryDirectory() as d:
        wd = Path(d)
        log = wd / "c.csv"
        script = (
            f"{binary} --model quad --speedup 1 --defaults {parm},{ARDUCOPTER_PARM} -I0 "
            "> ap.log 2>&1 &\nAP=$!\nsleep 1\n"
            + flypend_argv(
                "control",
                "--autopilot",
                "ardupilot",
                "--connect",
                "tcp:127.0.0.1:5760",
                "--pose-source",
                "vehicle",
                "--duration",
                "30",
                "--land-on-exit",
                "--wait",
                "90",
                "--full-thrust",
                f"{factor * TRUE_FULL:.3f}",
                "--log",
                str(log),
            )  # fmt: skip
            + " > c.out 2>&1\necho $? > rc\nkill -INT $AP; sleep 1; kill -KILL $AP 2>/dev/null\n"
        )
        run_in_netns(script, wd, timeout=240)
        rc = (wd / "rc").read_text().strip()
        rows = control_log(log)
        lift = next(r["t"] for r in rows if r["on_ground"] == 0.0)
        at5 = min(rows, key=lambda r: abs(r["t"] - (lift + 5.0)))
        hold = [r for r in rows if lift + 5.0 <= r["t"] <= lift + 25.0]
        dz = max(abs(r["est_z"] - 1.0) for r in hold)
        d3 = max(math.dist((r["est_x"], r["est_y"], r["est_z"]), (0, 0, 1)) for r in hold)
        return (
            f"{factor:4.2f}x ({factor * TRUE_FULL:5.1f} m/s^2): exit {rc}, "
            f"dz at lift-off+5 s {abs(at5['est_z'] - 1.0) * 100:5.2f} cm, "
            f"max dz {dz * 100:5.2f} cm, max 3-D {d3 * 100:5.2f} cm over 20 s"
        )


if __name__ == "__main__":
    factors = [float(a) for a in sys.argv[1:]] or [0.7, 0.85, 1.0, 1.15, 1.3]
    try:
        with ThreadPoolExecutor(max_workers=3) as pool:
            for line in pool.map(fly, factors):
                print(line, flush=True)
    except pytest.skip.Exception as e:
        sys.exit(f"skipped: {e}")
