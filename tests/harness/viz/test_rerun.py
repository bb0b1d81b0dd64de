"""Rerun recordings: a hover recorded to .rrd and read back with Rerun's own API, a run
directory converted, the flag without Rerun installed, a recorder that never waits."""

import importlib.util
import math
import signal
import subprocess
import sys

import numpy as np
import pytest

from flypend.harness.results import read_timeseries
from flypend.harness.viz.recorder import (
    INSTALL_HINT,
    FlightRecorder,
    ViewOptions,
    parse_rerun_mode,
)

needs_rerun = pytest.mark.skipif(
    importlib.util.find_spec("rerun") is None, reason="rerun-sdk (the viz extra) not installed"
)

DURATION_S = 8.0  # the hover balances from about 5 s


def _flypend(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "flypend.harness", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def _read(path):
    """Entity path -> (sim_time [s], values) of its rows on the sim_time timeline,
    through rerun.chunk.RrdReader; also the text log."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    rows: dict[str, tuple[list, list]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static or "sim_time" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        ns = batch.column("sim_time").cast(pa.int64()).to_pylist()
        times = [v * 1e-9 for v in ns]
        comp = [n for n in batch.schema.names if ":" in n]
        comp.sort(key=lambda n: not n.endswith(":text"))  # a TextLog's text, not its level
        values = batch.column(comp[0]).to_pylist()
        t, v = rows.setdefault(chunk.entity_path, ([], []))
        t += times
        v += values
    return {k: (np.array(t), v) for k, (t, v) in rows.items()}


def _angle_from_csv(ts):
    return np.arctan2(np.hypot(ts["r"], ts["s"]), ts["zeta"])


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    d = tmp_path_factory.mktemp("rerun")
    rrd = d / "hover.rrd"
    p = _flypend(
        "run", "hover", "--duration", str(DURATION_S), "--out", str(d / "run"), "--no-figures",
        "--rerun", f"save:{rrd}",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    return d, rrd, p.stdout


EXPECTED = (
    "/world/vehicle", "/world/pendulum", "/world/marker", "/world/trail/vehicle",
    "/world/trail/marker", "/world/nominal/vehicle", "/world/nominal/pendulum",
    "/world/nominal/vehicle_path", "/world/nominal/marker_path", "/world/mocap/vehicle",
    "/world/mocap/marker", "/plots/errors/O", "/plots/errors/C", "/plots/command/rates",
    "/plots/command/thrust", "/plots/pendulum/angle", "/plots/state/r/estimate",
    "/plots/state/r/truth", "/plots/link/uplink/lost", "/plots/link/mocap/late",
    "/log/events",
)  # fmt: skip


@needs_rerun
def test_a_hover_recording_reads_back_with_rerun(hover):
    d, rrd, out = hover
    assert "none dropped" in out
    assert not list(d.glob(".*.part"))
    rows = _read(rrd)
    assert set(EXPECTED) <= set(rows), sorted(set(EXPECTED) - set(rows))
    opt = ViewOptions()
    ts = read_timeseries(d / "run" / "timeseries.csv")
    ticks = int(np.sum(ts["t"] < DURATION_S))  # the last row is the end, not a tick
    assert ticks == round(DURATION_S * 50)
    # the vehicle's truth at the scene rate, the ground's ticks at the plot rate
    assert len(rows["/world/vehicle"][0]) == math.ceil(DURATION_S * opt.scene_rate_hz)
    every = round(50 / opt.plot_rate_hz)  # the controller ticks at 50 Hz
    assert len(rows["/plots/errors/O"][0]) == len(range(0, ticks, every))
    assert len(rows["/plots/command/thrust"][0]) == len(range(0, ticks, every))
    n_mocap = len(rows["/world/mocap/vehicle"][0])  # by arrival time, 20 ms late
    assert abs(n_mocap - DURATION_S * opt.scene_rate_hz) <= 1
    # the pendulum angle equals the time series' at the same simulated times
    t_rec, angle = rows["/plots/pendulum/angle"]
    angle = np.array([a[0] for a in angle])
    i = np.searchsorted(ts["t"], t_rec - 1e-6)  # times are rounded: the nearest row
    assert np.allclose(ts["t"][i], t_rec, atol=1e-8)
    expected = _angle_from_csv(ts)[i]
    assert np.allclose(angle, expected, rtol=1e-7, atol=1e-9)
    assert np.nanmax(angle) > 0.01  # a moving pendulum, not zeros on both sides
    # mode changes and events as text
    texts = [t[0] for t in rows["/log/events"][1]]
    assert any("BALANCING" in t for t in texts), texts
    assert any("hand: released" in t for t in texts), texts


@needs_rerun
def test_plot_turns_a_run_directory_into_the_same_recording(hover, tmp_path):
    d, live, _ = hover
    rrd = tmp_path / "converted.rrd"
    p = _flypend("plot", str(d / "run"), "--rerun", str(rrd))
    assert p.returncode == 0, p.stderr
    assert f"rows recorded in {rrd}" in p.stdout
    conv, rec = _read(rrd), _read(live)
    no_mocap = {e for e in EXPECTED if "/mocap/" not in e}
    assert no_mocap <= set(conv), sorted(no_mocap - set(conv))
    for entity in ("/plots/pendulum/angle", "/plots/errors/O", "/world/vehicle"):
        n = len(rec[entity][0])  # the file also has the run's last row (its end, no tick)
        assert len(conv[entity][0]) in (n, n + 1), entity
        assert np.allclose(conv[entity][0][:n], rec[entity][0], atol=1e-8), entity
    a, b = (np.array([x[0] for x in r["/plots/pendulum/angle"][1]]) for r in (conv, rec))
    assert np.allclose(a[: len(b)], b, rtol=1e-7, atol=1e-9)


def test_plot_rerun_refuses_a_bad_path_at_argument_time(tmp_path):
    p = _flypend("plot", str(tmp_path), "--rerun", str(tmp_path / "x.txt"))
    assert p.returncode == 2
    assert "PATH.rrd" in p.stderr and not list(tmp_path.iterdir())


def test_without_rerun_nothing_imports_it_and_the_flag_says_how_to_install(tmp_path):
    code = (
        "import importlib.util, sys\n"
        "real = importlib.util.find_spec\n"
        "importlib.util.find_spec = lambda n, *a: None if n == 'rerun' else real(n, *a)\n"
        "from flypend.harness.cli.main import main\n"
        f"rc = main(['run', 'hover', '--duration', '1', '--out', {str(tmp_path / 'r')!r},"
        " '--no-figures'])\n"
        "assert rc == 0 and 'rerun' not in sys.modules, sorted(sys.modules)\n"
        f"main(['run', 'hover', '--rerun', 'save:{tmp_path / 'x.rrd'}'])\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert INSTALL_HINT in lines[-1] and "--rerun" in lines[-1]
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize(
    "text",
    ["save", "save:run.txt", "spawn:x", "serve:1234", "show", ""],
)
def test_bad_modes_are_refused(text):
    with pytest.raises(ValueError, match="spawn, serve|PATH.rrd"):
        parse_rerun_mode(text)


def test_good_modes_parse(tmp_path):
    assert parse_rerun_mode(f"save:{tmp_path}/b.rrd").target == f"{tmp_path}/b.rrd"
    with pytest.raises(ValueError, match="no folder"):  # refused before the flight
        parse_rerun_mode(f"save:{tmp_path}/a/b.rrd")
    assert parse_rerun_mode("connect").kind == "connect"
    assert parse_rerun_mode("connect:rerun+http://127.0.0.1:9876/proxy").target.endswith("proxy")


def test_a_sink_that_cannot_take_a_batch_costs_rows_not_time():
    """The recorder never waits: a refused batch is dropped and counted."""
    wall = [0.0]
    taken = []

    def sink(batch):
        taken.append(sum(len(v) for v in batch.values()))
        return len(taken) % 2 == 0  # every other batch refused

    rec = FlightRecorder(sink, ViewOptions(plot_rate_hz=50.0, flush_s=0.1), clock=lambda: wall[0])
    for k in range(200):
        wall[0] = k * 0.01  # 10 ms of wall time per row: a batch every 10 rows
        if k * 0.02 >= rec.next_ground_t:
            rec.ground(k * 0.02, (0.0,) * 22)
    counts = rec.close()
    assert counts["rows"] + counts["dropped_rows"] == 200 == sum(taken)
    assert counts["dropped_rows"] > 0 and counts["rows"] > 0


def test_decimation_is_at_k_over_rate():
    wall = [0.0]
    rec = FlightRecorder(lambda b: True, ViewOptions(scene_rate_hz=25.0), clock=lambda: wall[0])
    taken = []
    for k in range(2000):  # captures at 200 Hz for 10 s
        t = k / 200.0
        if t >= rec.next_vehicle_t:
            taken.append(t)
            rec.vehicle(t, (0.0,) * 17)
    assert len(taken) == 250
    assert np.allclose(np.diff(taken), 0.04)


def test_rerun_is_importable_only_in_its_module():
    """The Rerun implementation is one module; everything else stays free of it."""
    import pathlib

    import flypend.harness as pkg

    root = pathlib.Path(pkg.__file__).parent
    importers = sorted(
        p.relative_to(root).as_posix()
        for p in root.rglob("*.py")
        if "import rerun" in p.read_text() or "from rerun" in p.read_text()
    )
    assert importers == ["viz/rerun_view.py"]


@needs_rerun
def test_sitl_and_control_each_record_their_side(tmp_path):
    """The vehicle side (flypend sitl) records the truth, the ground (flypend control)
    what it received and computed, each on its own clock."""
    from processes import start_flypend, stats_of

    vehicle, ground = tmp_path / "vehicle.rrd", tmp_path / "ground.rrd"
    sitl = start_flypend(
        "sitl", "--port", "0", "--lockstep", "--scenario", "circle", "--rerun", f"save:{vehicle}"
    )
    ctl = None
    try:
        port = int(sitl.wait_for(r"listening on udp 127\.0\.0\.1:(\d+)", timeout=60).group(1))
        ctl = start_flypend(
            "control", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "circle",
            "--duration", "4", "--rerun", f"save:{ground}",
        )  # fmt: skip
        assert ctl.finish(timeout=120, sig=None) == 0
        assert stats_of(ctl, "control stats ")["balanced"]
        sitl.finish(timeout=60)
    finally:
        for child in (sitl, ctl):
            if child is not None:
                child.kill()
    v, g = _read(vehicle), _read(ground)
    assert {"/world/vehicle", "/plots/pendulum/angle", "/plots/link/uplink/lost"} <= set(v)
    assert not {"/plots/errors/O", "/world/mocap/vehicle"} & set(v)
    assert {"/plots/errors/C", "/world/mocap/marker", "/plots/command/rates"} <= set(g)
    assert "/world/vehicle" not in g
    t = v["/world/vehicle"][0]
    assert np.allclose(np.diff(t), 1.0 / ViewOptions().scene_rate_hz, atol=1e-6)  # lockstep
    texts = [x[0] for x in g["/log/events"][1]]
    assert any("CIRCLING" in x for x in texts), texts


def test_physics_records_the_vehicle_side(tmp_path):
    """flypend physics ardupilot records the truth of the FMU it serves (the same
    vehicle-side hook as flypend sitl), one scene row per scene period of simulated time."""
    import socket

    from flypend.link import ardupilot_json as aj

    rrd, out = tmp_path / "physics.rrd", tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "physics", "ardupilot", "--port", "0",
         "--mocap-port", "0", "--out", str(out), "--no-figures", "--rerun", f"save:{rrd}",
         "--autopilot-port", "none"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        line = ""
        while "udp 127.0.0.1:" not in line:  # the recorder says where it records first
            line = p.stdout.readline()
            assert line, "flypend physics ended before it listened"
        port = int(line.split("udp 127.0.0.1:")[1].split(";")[0])
        ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ap.settimeout(30)
        idle = [1000] * 16
        for k in range(1200):  # 1 s of simulated time at 1200 Hz
            ap.sendto(aj.pack_servo(1200, k, idle), ("127.0.0.1", port))
            ap.recv(4096)
        ap.close()
        p.send_signal(signal.SIGTERM)
        rest, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, rest
    v = _read(rrd)
    assert {"/world/vehicle", "/plots/pendulum/angle"} <= set(v)
    t = v["/world/vehicle"][0]
    assert len(t) >= 0.9 * ViewOptions().scene_rate_hz
    assert np.allclose(np.diff(t), 1.0 / ViewOptions().scene_rate_hz, atol=1e-6)


@needs_rerun
def test_close_returns_when_the_viewer_process_died_with_its_queue_full(tmp_path):
    """As found with ``--rerun spawn``: the viewer process gone while batches kept
    coming, its queue's pipe full, and ``close()`` waited for that pipe for ever. Now
    a gone viewer process takes no more batches and is not waited for."""
    import os
    import threading

    from flypend.harness.viz.recorder import RerunMode
    from flypend.harness.viz.rerun_view import ViewerProcess

    opt = ViewOptions(queue_batches=64)
    proc = ViewerProcess(RerunMode("save", str(tmp_path / "x.rrd")), "t", opt, {})
    assert proc.wait_ready() is None
    child = proc._proc.pid
    os.kill(child, signal.SIGSTOP)  # it reads nothing more
    try:
        text = "x" * (1 << 16)
        big = {"vehicle": [], "mocap": [], "ground": [], "link": [], "event": [(0, 0, text)]}
        assert sum(proc.put(big) for _ in range(64)) > 8  # more than a pipe holds
    finally:
        os.kill(child, signal.SIGKILL)
    result: dict = {}
    closing = threading.Thread(target=lambda: result.update(proc.close()), daemon=True)
    closing.start()
    closing.join(60.0)  # a guard against the hang, not a timing
    assert not closing.is_alive(), "close() hung on the dead viewer process's queue"
    assert result["viewer_exit"] == -signal.SIGKILL
    assert proc.put(big) is False
    assert not (tmp_path / "x.rrd").exists()  # nothing half-written
