"""The Rerun side of a recording: the only module that imports ``rerun``.

:func:`start` (in the flight's process, no ``rerun`` import) starts a viewer process
(``multiprocessing`` spawn) and returns a :class:`ViewerProcess` whose
:meth:`~ViewerProcess.put` never blocks. The viewer process imports ``rerun``, opens
the sink of the :class:`~flypend.harness.viz.recorder.RerunMode` and turns each batch of
:class:`~flypend.harness.viz.recorder.FlightRecorder` rows into Rerun data. The flight's
process waits for it only to start (:meth:`~ViewerProcess.wait_ready`, bounded: a sink
that cannot open is an error before the flight) and to end (:meth:`~ViewerProcess.close`,
bounded, and not at all for a viewer process that is gone). ``spawn`` runs the bundled
native viewer (``rerun_cli``) on 127.0.0.1 in a session of its own, so that it outlives
the flight, and waits until its window answers (``rerun.Viewer.get_state``).
:func:`open_recorder` gives ``--rerun MODE``'s recorder (a ``FlightRecorder`` feeding a
viewer process) and :func:`close_recorder` ends it.

Timelines: ``sim_time`` (the run's clock: virtual time in co-simulation, the
vehicle's or the ground's clock in SITL) and ``wall_time`` (Unix time). Entities
(frame O, z up, SI units; body FLU):

- ``world/vehicle``: the vehicle body frame (Transform3D) with ``frame`` (body axes),
  ``arms`` and ``rotors`` drawn in it;
- ``world/pendulum`` (base to marker), ``world/marker``; ``world/trail/vehicle``,
  ``world/trail/marker``: the last ``trail_s``;
- ``world/nominal/vehicle``, ``world/nominal/pendulum`` (now) and
  ``world/nominal/vehicle_path``, ``world/nominal/marker_path`` (so far);
- ``world/mocap/vehicle``, ``world/mocap/marker``: the samples as the ground got them;
- ``plots/errors/O`` (x~, y~, r~, s~), ``plots/errors/C`` (u~, v~, p~, q~);
- ``plots/command/rates`` and ``plots/command/thrust`` with their limits;
- ``plots/state/<x|y|z|r|s>/estimate`` and ``/truth``; ``plots/pendulum/angle``
  (the pendulum's angle from upright [rad], truth);
- ``plots/link/<link>/<lost|late|rejected>``;
- ``log/events`` (TextLog).

``flypend`` runs Rerun with its usage analytics off (Rerun does not collect them
when the ``CI`` environment variable is set); servers bind 127.0.0.1 on free ports.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any
from urllib.parse import quote

from flypend.harness.nodes.recording import (
    GROUND_FIELDS,
    NULL_RECORDER,
    VEHICLE_FIELDS,
    Recorder,
    fields_getter,
)
from flypend.harness.viz.recorder import FlightRecorder, RerunMode, ViewOptions, scene_info

__all__ = [
    "ViewerProcess",
    "close_recorder",
    "close_viewer",
    "convert_run",
    "open_recorder",
    "start",
    "web_url",
]

_CLOSE_WAIT_S = 120.0  # a recording of a long run may take this long to write out
_READY_WAIT_S = 60.0  # rerun's import and a native viewer's window, on a busy machine
_VIEWER_MEMORY = "25%"  # the native viewer drops its oldest data beyond this. Assumed.


def _free_port() -> int:
    from flypend.link.transport import free_tcp_port

    return free_tcp_port()


def web_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's address showing the recording served on ``grpc_port``."""
    proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return f"http://127.0.0.1:{web_port}/?url={quote(proxy, safe='')}"


class ViewerProcess:
    """The viewer process, seen from the flight: :meth:`wait_ready`, :meth:`put`
    batches, :meth:`close`. No call waits unboundedly (but ``serve``'s wait for the
    user in :meth:`close`, which ends on Ctrl-C or SIGTERM)."""

    def __init__(self, mode: RerunMode, name: str, options: ViewOptions, info: dict) -> None:
        import multiprocessing  # only with --rerun: a run without one does not pay for it

        self.mode = mode
        ctx = multiprocessing.get_context("spawn")
        self._q = ctx.Queue(maxsize=options.queue_batches)
        self._done = ctx.Event()
        self._status, status = ctx.Pipe(duplex=False)
        ports = (_free_port(), _free_port()) if mode.kind == "serve" else (0, 0)
        self.ports = ports
        self.url = web_url(ports[1], ports[0]) if mode.kind == "serve" else ""
        self.viewer: dict[str, Any] = {}  # spawn: the native viewer's pid and url
        self.ready = False
        self.ended = False  # the viewer process ended before the flight did
        self._proc = ctx.Process(
            target=_viewer_main,
            args=(mode, name, asdict(options), info, self._q, status, self._done, ports),
            name="flypend-rerun",
            daemon=True,
        )
        self._proc.start()
        status.close()  # the child's end: a child that dies closes the pipe

    def wait_ready(self, timeout_s: float = _READY_WAIT_S) -> str | None:
        """Wait until the viewer process has its sink open (``serve``: the server
        listens; ``spawn``: the native viewer's window answers). None when it has, else
        why not (it failed, ended, or did not in ``timeout_s`` [s]). Once ready, ready."""
        if self.ready:
            return None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                if self._status.poll(0.1):
                    what, detail = self._status.recv()
                    if what == "ready":
                        self.viewer, self.ready = dict(detail), True
                        return None
                    return str(detail)
            except (EOFError, OSError):  # the child ended without a word
                self._proc.join(5.0)
                return f"the viewer process ended (exit code {self._proc.exitcode})"
            if not self._proc.is_alive() and not self._status.poll(0):
                return f"the viewer process ended (exit code {self._proc.exitcode})"
        return f"the viewer process was not ready in {timeout_s:g} s"

    def put(self, batch: dict[str, list]) -> bool:
        """Queue a batch; False (nothing queued) if the viewer process is behind or
        gone."""
        if self.ended or not self._proc.is_alive():
            self.ended = True
            return False
        try:
            self._q.put_nowait(batch)
        except queue.Full:
            return False
        return True

    def close(self, wait_for_user: Callable[[], None] | None = None) -> dict[str, Any]:
        """Send the end, wait (at most :data:`_CLOSE_WAIT_S`) for the viewer process to
        write out what it has; with ``serve``, ``wait_for_user`` first (the web viewer
        stays up until it returns). A viewer process that is gone is not waited for."""
        end = time.monotonic() + _CLOSE_WAIT_S
        while self._proc.is_alive() and time.monotonic() < end:
            try:
                self._q.put(None, timeout=0.5)
                break
            except queue.Full:
                continue
        out: dict[str, Any] = {"mode": self.mode.kind}
        if self.mode.kind == "serve":
            while self._proc.is_alive() and not self._done.wait(0.2) and time.monotonic() < end:
                pass
            if wait_for_user is not None and self._proc.is_alive():
                wait_for_user()
            self._proc.terminate()
        self._proc.join(max(0.0, end - time.monotonic()))
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
            out["viewer_exit"] = "killed"
        else:
            out["viewer_exit"] = self._proc.exitcode
        # nobody reads the queue any more: its feeder thread must not wait for room
        self._q.cancel_join_thread()
        self._q.close()
        self._status.close()
        if self.mode.kind == "save":
            out["file"] = self.mode.target
        if self.url:
            out["url"] = self.url
        out.update({f"viewer_{k}": v for k, v in self.viewer.items()})
        return out


def _wait_for_signal(then: Callable[[], None]) -> None:
    """Catch SIGINT and SIGTERM, call ``then``, block until one comes (the previous
    handlers are restored): a signal right after ``then`` is not missed."""
    got = threading.Event()

    def handler(signum: int, frame: object) -> None:
        got.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        then()
        while not got.wait(0.2):
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def start(
    mode: RerunMode,
    *,
    name: str,
    options: ViewOptions,
    info: dict | None = None,
    say: Callable[[str], None] = print,
) -> ViewerProcess:
    """Start the viewer process for ``mode``; ``say`` gets the lines for the user.

    ``info`` holds what the scene needs beyond the rows: ``L`` [m] (pendulum length),
    ``rate_limits`` (xy, z) [rad/s], ``thrust_limits`` (min, max) [m/s^2].
    """
    if mode.kind == "save":
        path = Path(mode.target)
        if not path.parent.is_dir():
            raise FileNotFoundError(f"--rerun save: no directory {path.parent} for {path}")
    proc = ViewerProcess(mode, name, options, info or {})
    why = proc.wait_ready()
    if why is not None:
        proc.close()
        raise OSError(f"rerun {mode.kind}: {why}")
    if mode.kind == "serve":
        say(f"rerun: web viewer at {proc.url}")
    elif mode.kind == "save":
        say(f"rerun: recording to {Path(mode.target).resolve()}")
    elif mode.kind == "spawn":
        say(
            f"rerun: native viewer (pid {proc.viewer['pid']}) at {proc.viewer['url']}; "
            "it stays open after the flight"
        )
    return proc


def close_viewer(proc: ViewerProcess, say: Callable[[str], None] = print) -> dict[str, Any]:
    """End ``proc``; with ``serve`` keep the web viewer up until Ctrl-C or SIGTERM."""

    def wait() -> None:
        _wait_for_signal(lambda: say(f"rerun: the web viewer stays at {proc.url}; Ctrl-C ends it"))

    return proc.close(wait)


# --- the viewer process -------------------------------------------------------------


def _rerun_cli() -> str:
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise RuntimeError("the rerun viewer binary (package rerun_cli) is missing")
    return str(Path(spec.origin).parent / "rerun")


def _blueprint():  # noqa: ANN202
    import rerun.blueprint as rrb

    def plots(*origins: str):  # noqa: ANN202
        return [rrb.TimeSeriesView(origin=o, name=o.removeprefix("plots/")) for o in origins]

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="scene in O"),
                rrb.TextLogView(origin="log", name="modes and events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Grid(
                    *plots(
                        "plots/errors/O",
                        "plots/errors/C",
                        "plots/pendulum",
                        "plots/command/rates",
                        "plots/command/thrust",
                        "plots/link",
                        "plots/state/x",
                        "plots/state/y",
                        "plots/state/r",
                    ),  # fmt: skip
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=True,
    )


def _spawn_viewer(rr: Any, port: int) -> tuple[int, str]:
    """Start the bundled native viewer on 127.0.0.1:``port`` in a session of its own (it
    outlives the flight, and a Ctrl-C of the flight's terminal does not reach it), and
    wait until its window answers. Its pid and gRPC url.

    Raises
    ------
    RuntimeError
        With the viewer's own error line (no display, no graphics adapter, ...) if it
        ends or does not answer.
    """
    log = tempfile.TemporaryFile()  # the viewer's output; gone with the viewer
    viewer = subprocess.Popen(
        [_rerun_cli(), "--bind", "127.0.0.1", "--port", str(port)]
        + ["--memory-limit", _VIEWER_MEMORY, "--expect-data-soon"],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=log,
        start_new_session=True,
        env={**os.environ, "RERUN_APP_ONLY": "true"},  # as the SDK's spawn: no opt-in
    )
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    try:
        _wait_port(port, viewer)
        rr.Viewer(url).get_state()  # answered by the window's event loop (15 s at most)
    except Exception as exc:
        with contextlib.suppress(OSError):
            viewer.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            viewer.wait(5.0)
        log.seek(0)
        lines = log.read().decode("utf-8", "replace").splitlines()
        said = [ln for ln in lines if ln.startswith("Error")] or [str(exc)]
        raise RuntimeError(f"the native viewer did not start: {said[-1][:400]}") from None
    finally:
        log.close()  # the viewer keeps its own descriptor
    return viewer.pid, url


def _viewer_main(mode, name, options, info, q, status, done, ports) -> None:  # noqa: ANN001
    os.environ["CI"] = "1"  # Rerun collects no usage analytics under CI
    os.nice(10)  # on a busy machine the flight goes first
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the flight's process decides when to end
    server = None
    term = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: term.set())
    tmp = None
    try:
        try:
            import rerun as rr

            rec = rr.RecordingStream(
                "flypend", recording_id=f"{name}-{os.getpid()}-{time.time():.0f}"
            )
            ready: dict[str, Any] = {}
            if mode.kind == "save":
                tmp = Path(mode.target).with_name(f".{Path(mode.target).name}.part")
                rec.save(str(tmp))
            elif mode.kind == "spawn":
                pid, url = _spawn_viewer(rr, _free_port())
                rec.connect_grpc(url)
                ready = {"pid": pid, "url": url}
            elif mode.kind == "connect":
                rec.connect_grpc(mode.target or None)
            else:
                grpc_port, web_port = ports
                server = subprocess.Popen(
                    [_rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port)]
                    + ["--web-viewer-port", str(web_port), "--server-memory-limit", "512MiB"],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                _wait_port(grpc_port, server)
                rec.connect_grpc(f"rerun+http://127.0.0.1:{grpc_port}/proxy")
            rec.send_blueprint(_blueprint())
            scene = _Scene(rr, rec, ViewOptions(**options), info)
        except Exception as exc:  # said by the flight's process, which then ends
            status.send(("error", str(exc) or type(exc).__name__))
            return
        status.send(("ready", ready))
        parent = os.getppid()
        while True:
            try:
                batch = q.get(timeout=1.0)
            except queue.Empty:
                if os.getppid() != parent:  # the flight's process is gone
                    break
                continue
            if batch is None:
                break
            scene.log(batch)
        rec.flush(timeout_sec=60.0)
        done.set()
        if server is not None:
            while not term.wait(0.2) and server.poll() is None and os.getppid() == parent:
                pass
        rec.disconnect()
        if tmp is not None:
            os.replace(tmp, mode.target)
    finally:
        if server is not None:
            server.terminate()
            try:
                server.wait(5.0)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        if tmp is not None and tmp.exists():
            tmp.unlink()


def _wait_port(port: int, server: subprocess.Popen, timeout_s: float = 30.0) -> None:
    from flypend.link.transport import probe_tcp

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and server.poll() is None:
        if probe_tcp(("127.0.0.1", port), 1.0) is None:
            return
        time.sleep(0.05)
    raise RuntimeError(f"the rerun server did not listen on 127.0.0.1:{port}")


_RED, _GREEN, _BLUE = (220, 50, 47), (60, 170, 60), (38, 110, 220)
_ORANGE, _GREY, _PURPLE = (240, 140, 20), (140, 140, 140), (150, 80, 200)


class _Scene:
    """Batches of rows into Rerun entities (the module doc's list)."""

    def __init__(self, rr: Any, rec: Any, opt: ViewOptions, info: dict) -> None:
        import numpy as np

        self.rr, self.rec, self.np, self.opt = rr, rec, np, opt
        self.L = float(info.get("L", math.nan))
        n = max(2, int(opt.trail_s * opt.scene_rate_hz))
        self._trail_v: deque = deque(maxlen=n)
        self._trail_m: deque = deque(maxlen=n)
        self._nom_v: list = []
        self._nom_m: list = []
        self._n_nom = 0
        self._next_path_t = 0.0
        self._static(info)

    def _static(self, info: dict) -> None:
        rr, rec, opt, np = self.rr, self.rec, self.opt, self.np
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/vehicle/frame",
            rr.Arrows3D(vectors=np.eye(3) * 0.15, colors=[_RED, _GREEN, _BLUE]),
            static=True,
        )
        a = opt.arm_m / math.sqrt(2.0)
        ends = [(a, a), (-a, -a), (a, -a), (-a, a)]
        rec.log(
            "world/vehicle/arms",
            rr.LineStrips3D([[(x, y, 0.0), (0.0, 0.0, 0.0)] for x, y in ends], colors=_GREY),
            static=True,
        )
        phi = np.linspace(0.0, 2.0 * np.pi, 17)
        circles = [
            np.stack([x + opt.rotor_m * np.cos(phi), y + opt.rotor_m * np.sin(phi), 0 * phi], 1)
            for x, y in ends
        ]
        rec.log("world/vehicle/rotors", rr.LineStrips3D(circles, colors=_GREY), static=True)
        styles = {
            "world/pendulum": rr.LineStrips3D.from_fields(colors=_ORANGE, radii=0.008),
            "world/marker": rr.Points3D.from_fields(colors=_ORANGE, radii=0.025),
            "world/trail/vehicle": rr.LineStrips3D.from_fields(colors=_BLUE),
            "world/trail/marker": rr.LineStrips3D.from_fields(colors=_ORANGE),
            "world/mocap/vehicle": rr.Points3D.from_fields(colors=_PURPLE, radii=0.02),
            "world/mocap/marker": rr.Points3D.from_fields(colors=_PURPLE, radii=0.015),
            "world/nominal/vehicle": rr.Points3D.from_fields(colors=_GREEN, radii=0.02),
        }
        for path in ("vehicle_path", "marker_path", "pendulum"):
            styles[f"world/nominal/{path}"] = rr.LineStrips3D.from_fields(colors=_GREEN)
        for path, style in styles.items():  # styles only: static data would hide the rows
            rec.log(path, style, static=True)
        names = {
            "plots/errors/O": ["x~", "y~", "r~", "s~"],
            "plots/errors/C": ["u~", "v~", "p~", "q~"],
            "plots/command/rates": [
                "omega_x", "omega_y", "omega_z", "+max xy", "-max xy", "+max z", "-max z",
            ],
            "plots/command/thrust": ["a", "a_min", "a_max"],
        }  # fmt: skip
        for path, labels in names.items():
            rec.log(path, rr.SeriesLines(names=labels), static=True)
        rl = info.get("rate_limits", (math.nan, math.nan))
        tl = info.get("thrust_limits", (math.nan, math.nan))
        self._limits = (rl[0], -rl[0], rl[1], -rl[1]), tuple(tl)

    def _times(self, rows: list) -> list:
        np, rr = self.np, self.rr
        t = np.array([r[0] for r in rows], dtype=float)
        w = np.array([r[1] for r in rows], dtype=float)
        return [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("wall_time", timestamp=w)]

    def _scalars(self, path: str, idx: list, values: Any) -> None:
        self.rec.send_columns(path, indexes=idx, columns=self.rr.Scalars.columns(scalars=values))

    def log(self, batch: dict[str, list]) -> None:
        if batch["vehicle"]:
            self._vehicle(batch["vehicle"])
        if batch["mocap"]:
            self._mocap(batch["mocap"])
        if batch["ground"]:
            self._ground(batch["ground"])
        for t, w, what, value in batch["link"]:
            self._at(t, w)
            self.rec.log(f"plots/link/{what}", self.rr.Scalars([value]))
        for t, w, text in batch["event"]:
            self._at(t, w)
            self.rec.log("log/events", self.rr.TextLog(text, level=_level(text)))

    def _at(self, t: float, w: float) -> None:
        self.rec.set_time("sim_time", duration=t)
        self.rec.set_time("wall_time", timestamp=w)

    def _vehicle(self, rows: list) -> None:
        np, rr, rec = self.np, self.rr, self.rec
        a = np.array([r[2:] for r in rows], dtype=float)
        f = {n: a[:, i] for i, n in enumerate(VEHICLE_FIELDS)}
        idx = self._times(rows)
        pos = np.stack([f["x"], f["y"], f["z"]], 1)
        quat = np.stack([f["qx"], f["qy"], f["qz"], f["qw"]], 1)
        tip = np.stack([f["tip_x"], f["tip_y"], f["tip_z"]], 1)
        rec.send_columns(
            "world/vehicle",
            indexes=idx,
            columns=rr.Transform3D.columns(translation=pos, quaternion=quat),
        )
        rec.send_columns("world/marker", indexes=idx, columns=rr.Points3D.columns(positions=tip))
        angle = np.arctan2(np.hypot(f["r"], f["s"]), f["zeta"])
        self._scalars("plots/pendulum/angle", idx, angle)
        for n in ("x", "y", "z", "r", "s"):
            self._scalars(f"plots/state/{n}/truth", idx, f[n])
        for k, row in enumerate(rows):
            self._at(row[0], row[1])
            self._trail_v.append(pos[k])
            self._trail_m.append(tip[k])
            rec.log("world/pendulum", rr.LineStrips3D([[pos[k], tip[k]]]))
            rec.log("world/trail/vehicle", rr.LineStrips3D([list(self._trail_v)]))
            rec.log("world/trail/marker", rr.LineStrips3D([list(self._trail_m)]))

    def _mocap(self, rows: list) -> None:
        np, rr = self.np, self.rr
        a = np.array([r[2:] for r in rows], dtype=float)
        idx = self._times(rows)
        self.rec.send_columns(
            "world/mocap/vehicle", indexes=idx, columns=rr.Points3D.columns(positions=a[:, :3])
        )
        seen = np.isfinite(a[:, 7:10]).all(axis=1)
        if seen.any():
            sel = [r for r, s in zip(rows, seen, strict=True) if s]
            self.rec.send_columns(
                "world/mocap/marker",
                indexes=self._times(sel),
                columns=rr.Points3D.columns(positions=a[seen, 7:10]),
            )

    def _ground(self, rows: list) -> None:
        np, rr, rec = self.np, self.rr, self.rec
        a = np.array([r[2:] for r in rows], dtype=float)
        f = {n: a[:, i] for i, n in enumerate(GROUND_FIELDS)}
        idx = self._times(rows)
        col = np.stack
        for path, keys in (("O", "xyrs"), ("C", "uvpq")):
            self._scalars(f"plots/errors/{path}", idx, col([f[f"{k}_err"] for k in keys], 1))
        n = len(rows)
        rate_lim, thrust_lim = self._limits
        rates = [f["cmd_omega_x"], f["cmd_omega_y"], f["cmd_omega_z"]]
        rates += [np.full(n, v) for v in rate_lim]
        self._scalars("plots/command/rates", idx, col(rates, 1))
        thrust = [f["cmd_a"]] + [np.full(n, v) for v in thrust_lim]
        self._scalars("plots/command/thrust", idx, col(thrust, 1))
        for k in ("x", "y", "z", "r", "s"):
            self._scalars(f"plots/state/{k}/estimate", idx, f[f"est_{k}"])
        nom = col([f["nom_x"], f["nom_y"], f["nom_z"]], 1)
        rec.send_columns(
            "world/nominal/vehicle", indexes=idx, columns=rr.Points3D.columns(positions=nom)
        )
        L = self.L
        zeta = np.sqrt(np.maximum(L * L - f["nom_r"] ** 2 - f["nom_s"] ** 2, 0.0))
        mk = nom + col([f["nom_r"], f["nom_s"], zeta], 1)
        step = max(1, round(self.opt.plot_rate_hz / self.opt.scene_rate_hz))
        for k, row in enumerate(rows):
            if not np.isfinite(nom[k]).all():
                continue
            self._at(row[0], row[1])
            if np.isfinite(mk[k]).all():
                rec.log("world/nominal/pendulum", rr.LineStrips3D([[nom[k], mk[k]]]))
            self._n_nom += 1
            if self._n_nom % step:
                continue
            self._nom_v.append(nom[k])
            if np.isfinite(mk[k]).all():
                self._nom_m.append(mk[k])
            if row[0] >= self._next_path_t:  # the paths so far, once a simulated second
                self._next_path_t = math.floor(row[0]) + 1.0
                rec.log("world/nominal/vehicle_path", rr.LineStrips3D([self._nom_v]))
                if self._nom_m:
                    rec.log("world/nominal/marker_path", rr.LineStrips3D([self._nom_m]))


def _level(text: str) -> str:
    low = text.lower()
    if any(w in low for w in ("dropped", "failsafe", "error", "lost", "refused", "denied")):
        return "WARN"
    return "INFO"


def convert_run(ts: Any, summary: dict, rrd: Path, options: ViewOptions | None = None) -> int:
    """Record a finished run (its ``timeseries.csv`` as ``ts``, its ``summary.json``)
    to ``rrd`` in this process, with the live recording's entities and rates; the
    number of rows. Not in a run directory, so not in its recording: the
    motion-capture samples and the wall time of each row (spread evenly over the run's
    ``wall_time_s``, ending when the summary was written, ``summary_mtime``).

    The file appears whole or not at all.
    """
    os.environ["CI"] = "1"  # Rerun collects no usage analytics under CI
    import rerun as rr

    opt = options or ViewOptions()
    rrd = Path(rrd)
    tmp = rrd.with_name(f".{rrd.name}.part")
    cols = ts.columns
    data = ts.data[: ts.n]
    t = data[:, cols.index("t")]
    r, s_, zeta = (data[0, cols.index(k)] for k in ("r", "s", "zeta"))
    lim = summary.get("config", {}).get("controller", {}).get("limits", {})
    nan = math.nan
    info = {
        "L": math.sqrt(r * r + s_ * s_ + zeta * zeta),
        "rate_limits": (lim.get("max_rate_xy", nan), lim.get("max_rate_z", nan)),
        "thrust_limits": (lim.get("a_min", nan), lim.get("a_max", nan)),
    }
    sim_s = float(summary.get("sim_time_s") or (t[-1] if len(t) else 0.0)) or 1.0
    end = float(summary.get("summary_mtime", time.time()))
    wall_s = float(summary.get("wall_time_s") or 0.0)
    rec = rr.RecordingStream("flypend", recording_id=f"{summary.get('scenario', 'run')}-{end:.0f}")
    rec.save(str(tmp))
    try:
        scene = _Scene(rr, rec, opt, info)
        now = [0.0]  # the simulated time of the row being recorded [s]

        def clock() -> float:
            return end - wall_s + now[0] * wall_s / sim_s

        def sink(batch: dict[str, list]) -> bool:
            scene.log(batch)
            return True

        fr = FlightRecorder(sink, opt, clock=clock)
        vehicle = fields_getter(cols, VEHICLE_FIELDS)
        ground = fields_getter(cols, GROUND_FIELDS)
        for row in data.tolist():
            tk = row[0]
            if tk >= fr.next_vehicle_t:
                now[0] = tk
                fr.vehicle(tk, vehicle(row))
            if tk >= fr.next_ground_t:
                now[0] = tk
                fr.ground(tk, ground(row))
        for ev in summary.get("events", []):
            now[0] = float(ev["t"])
            fr.event(float(ev["t"]), str(ev["event"]))
        t_end = float(t[-1]) if len(t) else 0.0
        for name, counts in summary.get("link", {}).items():
            now[0] = t_end
            fr.link(t_end, name, {k: counts[k] for k in ("lost", "rejected") if k in counts})
        fr.flush()
        rec.flush()
        rec.disconnect()
        os.replace(tmp, rrd)
    finally:
        if tmp.exists():
            tmp.unlink()
    return fr.rows


def open_recorder(
    mode: RerunMode | None,
    scenario: Any,
    *,
    options: ViewOptions | None = None,
    say: Callable[[str], None] = print,
) -> Recorder:
    """The recorder for ``--rerun MODE`` (:data:`NULL_RECORDER` for None): a
    :class:`FlightRecorder` feeding a Rerun viewer process
    (:func:`start`). ``say`` gets the lines for the user
    (where the recording goes; with ``serve`` the web viewer's URL)."""
    if mode is None:
        return NULL_RECORDER
    opt = options or ViewOptions()
    proc = start(mode, name=scenario.name, options=opt, info=scene_info(scenario), say=say)
    return FlightRecorder(proc.put, opt, on_close=lambda: close_viewer(proc, say))


def close_recorder(recorder: Recorder, say: Callable[[str], None] = print) -> None:
    """Close ``recorder``; for a real one, one line with its counts."""
    counts = recorder.close()
    if recorder is NULL_RECORDER:
        return
    dropped = counts["dropped_rows"]
    tail = f", {dropped} dropped (the viewer was behind)" if dropped else ", none dropped"
    where = f" in {counts['file']}" if "file" in counts else ""
    say(f"rerun: {counts['rows']} rows recorded{where}{tail}")
