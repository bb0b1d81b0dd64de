"""What balances on flypend's own SITL, ArduCopter and PX4 (the README's table).

Not a test (pytest does not collect it): a measurement, run with
``FLYPEND_ARDUCOPTER=... FLYPEND_PX4=... python tests/support/measure_autopilots.py
[SPEEDUP [WHICH]]``
(WHICH: a comma-separated subset of sitl, ardupilot, px4). PX4 runs at real time
(``--max-speed 1``) with its simulated battery kept full and the rate gains of
docs/autopilots/px4-iris.params.
Each flight runs in its own network namespace. Four conditions per vehicle: hover,
circle, circle with 0.1 % loss and circle with 30 ms latency on the link the
controller's samples cross (flypend sitl: the radio both ways; the physics back-ends:
the motion capture, ``--set mocap.link.*``, with the physics' command radio a perfect
link, ``--latency 0 --loss 0``, as when the table was measured). A row says whether
the pendulum was released, never dropped while the controller flew, stayed under 10
degrees, and (circle) went round twice; and the real-time factor (simulated over wall
time).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import numpy as np  # noqa: E402
import pytest  # noqa: E402  (autopilots.py skips through pytest)
from autopilots import (  # noqa: E402
    CIRCLE_START,
    FLIGHT_S,
    PX4_IRIS_PARAMS,
    arducopter_on_fmu,
    flight_results,
    flight_script,
    flypend_argv,
    px4_on_fmu,
    px4_param_env,
    run_in_netns,
)

CONDITIONS = {
    "hover": ["--scenario", "hover"],
    "circle": ["--scenario", "circle", "--set", f"controller.circle_start={CIRCLE_START}"],
}
LINK = {"": [], "loss 0.1 %": ["--loss", "0.001"], "30 ms": ["--latency", "0.03"]}
# on the physics back-ends the same conditions act on the motion capture's own link
MOCAP_LINK = {
    "": ["--latency", "0", "--loss", "0"],
    "loss 0.1 %": ["--latency", "0", "--loss", "0", "--set", "mocap.link.loss_rate=0.001"],
    "30 ms": ["--latency", "0", "--loss", "0", "--set", "mocap.link.latency_s=0.03"],
}


def _verdict(control: dict, physics: dict, ts, circle: bool) -> str:
    base = control.get("clock_base_s") or 0.0
    t_end = control["ground_time_s"] + base
    rel = physics.get("released_at_s")
    if rel is None:
        return "not released"
    drop = physics.get("dropped_at_s")
    if drop is not None and drop <= t_end:
        return f"dropped at {drop - base:.1f} s"
    if "DROPPED" in control["modes"]:
        return "dropped (the controller saw it)"
    t = ts["t"]
    m = (t >= rel) & (t <= t_end)
    a = np.degrees(np.arctan2(np.hypot(ts["r"], ts["s"]), ts["zeta"]))[m]
    ang, t_max = a.max(), t[m][np.argmax(a)] - base
    text = f"balanced {t_end - rel:.0f} s, max {ang:.1f} deg (at {t_max:.1f} s)"
    if circle:
        c = (t >= CIRCLE_START + base + 1.0) & (t <= t_end)
        x, y = ts["x"][c], ts["y"][c]
        a = np.unwrap(np.arctan2(y - y.mean(), x - x.mean()))
        text += f", {abs(a[-1] - a[0]) / (2 * np.pi):.1f} laps"
    return text


def ardupilot(cond: list[str], link: list[str], speedup: int, where: Path) -> str:
    physics = flypend_argv(
        "physics", "ardupilot", *cond, *link, "--mocap-port", "14660", "--out", "run",
        "--no-figures",
    )  # fmt: skip
    ap = arducopter_on_fmu(speedup)
    lat = ["--set", "mocap.link.latency_s=0.03"] if "mocap.link.latency_s=0.03" in link else []
    control = flypend_argv(
        "control", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:14550",
        "--mocap", "udpout:127.0.0.1:14660", "--tick-clock", "stamps", *cond, *lat,
        "--duration", str(FLIGHT_S), "--wait", "90",
    )  # fmt: skip
    r = run_in_netns(flight_script(physics, ap, control), where, timeout=150 + 120 / speedup)
    _, c, p, ts = flight_results(where, r)
    return f"{_verdict(c, p, ts, 'circle' in cond)}; RTF {p['real_time_factor']:.1f}"


def px4_run(cond: list[str], link: list[str], where: Path) -> str:
    px = px4_on_fmu(where)
    n = px.instance
    physics = flypend_argv(
        "physics", "px4", *cond, *link, "--port", str(4560 + n), "--mocap-port", "14660",
        "--out", "run", "--no-figures", "--max-speed", "1",
        "--autopilot-port", f"udpin:127.0.0.1:{14540 + n}", "--system", str(n + 1),
    )  # fmt: skip
    ap = px.start(px4_param_env(PX4_IRIS_PARAMS))
    full = f"sleep 2\n{px.keep_battery_full()} > p.log\n"
    lat = ["--set", "mocap.link.latency_s=0.03"] if "mocap.link.latency_s=0.03" in link else []
    control = flypend_argv(
        "control", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:14550",
        "--vehicle-system", str(n + 1), "--mocap", "udpout:127.0.0.1:14660",
        "--tick-clock", "stamps", *cond, *lat, "--duration", str(FLIGHT_S), "--wait", "90",
    )  # fmt: skip
    r = run_in_netns(flight_script(physics, ap, control, full), where, timeout=300)
    _, c, p, ts = flight_results(where, r)
    return f"{_verdict(c, p, ts, 'circle' in cond)}; RTF {p['real_time_factor']:.1f}"


def sitl(cond: list[str], link: list[str], where: Path) -> str:
    s = flypend_argv("sitl", "--lockstep", "--port", "14540", *cond, *link)
    control = flypend_argv(
        "control", "--connect", "udpout:127.0.0.1:14540", *cond, *link, "--duration", "40"
    )
    script = (
        f"{s} > sitl.out 2>&1 &\nS=$!\nsleep 2\n{control} > control.out 2>&1\n"
        "kill -TERM $S; wait $S\nexit 0\n"
    )
    run_in_netns(script, where, timeout=300)
    st = json.loads(
        [ln for ln in (where / "sitl.out").read_text().splitlines() if ln.startswith("stats ")][-1][
            6:
        ]
    )
    ok = st["pendulum_released"] and not st["pendulum_dropped"]
    ang = np.degrees(st["max_angle_after_release_rad"])
    return (
        f"{'balanced' if ok else 'dropped'}, max {ang:.1f} deg; "
        f"RTF {st['vehicle_time_s'] / st['wall_s']:.1f}"
    )


def main() -> None:
    speedup = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    only = sys.argv[2].split(",") if len(sys.argv) > 2 else ("sitl", "ardupilot", "px4")
    for name in only:
        for cname, cond in CONDITIONS.items():
            for lname, link in LINK.items():
                if lname and cname == "hover":
                    continue
                with tempfile.TemporaryDirectory() as d:
                    try:
                        if name == "sitl":
                            v = sitl(cond, link, Path(d))
                        elif name == "ardupilot":
                            v = ardupilot(cond, MOCAP_LINK[lname], speedup, Path(d))
                        else:
                            v = px4_run(cond, MOCAP_LINK[lname], Path(d))
                    except (AssertionError, pytest.skip.Exception) as exc:
                        v = f"failed: {str(exc).splitlines()[0][:80]}"
                print(f"| {name} | {cname} {lname} | {v} |", flush=True)


if __name__ == "__main__":
    main()
