"""One real-firmware flight, isolated and supervised: nothing of it is left behind.

:func:`run_flight` (in a sweep's worker) runs the programs of
:func:`flypend.harness.sweeps.firmware.flight_commands` and returns the run's
``runs.csv`` fields. Isolation (:func:`isolation`, ``FLYPEND_SWEEP_ISOLATION`` to force
one):

``netns``
    Each run in its own network namespace *and* PID namespace (``unshare -n -p -f
    --kill-child``; ``-r`` too without root, mapping the user to root in a new user
    namespace), loopback up. The autopilots listen on all interfaces; there they
    reach nobody else, and every run has the usual ports. The supervisor is PID 1 of
    its namespace: when it ends, the kernel kills whatever is left in it.
``ports``
    Where a namespace cannot be had: each run takes a slot N (an exclusive lock in
    ``$TMPDIR/flypend-slots-UID/``, its ports checked free) and runs ArduCopter
    ``-I N`` / PX4 ``-i N`` with a port block of its own
    (:class:`~flypend.harness.sweeps.firmware.Ports`).

The supervisor (``python -m flypend.harness.sweeps.launch RUN_DIR FD``, the namespace's
first process) starts the programs in order, waits for the client, then stops them,
each by its PID: the client (if it still runs) and the physics with SIGINT (it writes
its results), SIGKILL after a grace time; the autopilot with SIGKILL (it keeps
nothing; ArduCopter can outlive a SIGTERM, PX4 ignores SIGINT).
It ends at once, killing them, when the worker that started it goes away (its
lifeline pipe closes). The worker kills the supervisor's whole process group at the
run's time-out, and once more after it ended, before it reaps it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from flypend.link.transport import port_free, unix_socket_free

__all__ = [
    "ISOLATION_ENV",
    "MAX_SLOTS",
    "claim_slot",
    "isolation",
    "main",
    "run_flight",
    "unshare_prefix",
]

#: ``netns`` or ``ports`` forces an isolation (default: netns where it works).
ISOLATION_ENV = "FLYPEND_SWEEP_ISOLATION"
#: Slots (autopilot instances, port blocks) per user: at most this many runs at once.
MAX_SLOTS = 32
#: Grace times [s, wall] before SIGKILL: the physics writes its results on SIGINT;
#: the client runs its exit steps. The autopilot gets SIGKILL at once: it keeps nothing
#: (its folder is the run's), ArduCopter can outlive a SIGTERM, PX4 ignores SIGINT.
GRACE_S = {"physics": 30.0, "control": 10.0, "autopilot": 0.0}
#: How long the supervisor waits for the physics' first line before it gives up [s].
PHYSICS_READY_S = 60.0
#: PX4 instance N's socket (outside any network namespace: /tmp is shared).
PX4_SOCKET = "/tmp/px4-sock-{}"
#: Lines of each program's log a run that was not flown keeps (``logs``).
LOG_TAIL_LINES = 40

_UNSHARE: list[str] | None | bool = False  # False: not probed yet


def unshare_prefix() -> list[str] | None:
    """The ``unshare`` argv prefix of a private network and PID namespace here, or None
    if this machine cannot make one (probed once: a namespace is made and its loopback
    brought up)."""
    global _UNSHARE
    if _UNSHARE is not False:
        return _UNSHARE  # type: ignore[return-value]
    prefix = ["unshare", "-n", "-p", "-f", "--kill-child"]
    if os.geteuid() != 0:
        prefix.insert(1, "-r")
    ok = shutil.which("unshare") is not None and shutil.which("ip") is not None
    if ok:
        try:
            r = subprocess.run(
                [*prefix, "ip", "link", "set", "lo", "up"],
                capture_output=True,
                timeout=10,
                stdin=subprocess.DEVNULL,
            )
            ok = r.returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            ok = False
    _UNSHARE = prefix if ok else None
    return _UNSHARE


def isolation() -> str:
    """``"netns"`` or ``"ports"`` (module doc); :data:`ISOLATION_ENV` forces one.

    Raises
    ------
    RuntimeError
        If ``netns`` is forced and this machine cannot make a namespace.
    """
    forced = os.environ.get(ISOLATION_ENV, "")
    if forced not in ("", "netns", "ports"):
        raise RuntimeError(f"{ISOLATION_ENV} must be netns or ports, got {forced!r}")
    if forced == "ports":
        return "ports"
    if unshare_prefix() is not None:
        return "netns"
    if forced == "netns":
        raise RuntimeError(
            f"{ISOLATION_ENV}=netns, but this machine cannot make a network namespace "
            "(unshare -n, or -rn without root)"
        )
    return "ports"


# --- slots -------------------------------------------------------------------------------


def _slot_dir() -> Path:
    d = Path(tempfile.gettempdir()) / f"flypend-slots-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    st = d.lstat()
    if not d.is_dir() or d.is_symlink() or st.st_uid != os.getuid():
        raise RuntimeError(f"{d} is not a folder of this user's")
    return d


def _px4_socket_free(n: int) -> bool:
    """PX4 instance ``n``'s socket /tmp/px4-sock-N is absent, or a leftover nobody
    listens on (removed)."""
    return unix_socket_free(PX4_SOCKET.format(n))


@contextlib.contextmanager
def claim_slot(
    ports_of=None,  # noqa: ANN001  (callable slot -> ((proto, port), ...)) or None
    *,
    px4: bool = False,
    first: int = 0,
) -> Iterator[int]:
    """Hold slot N (the first free one from ``first``) for a run: an exclusive lock of
    this user's, the ports ``ports_of(N)`` free, PX4 instance N's socket free.

    Raises
    ------
    RuntimeError
        If every slot of :data:`MAX_SLOTS` is taken.
    """
    d = _slot_dir()
    for n in range(first, MAX_SLOTS):
        fh = (d / f"{n}.lock").open("a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        ok = (not px4 or _px4_socket_free(n)) and (
            ports_of is None or all(port_free(*p) for p in ports_of(n))
        )
        if not ok:
            fh.close()
            continue
        try:
            yield n
        finally:
            if px4:
                _px4_socket_free(n)  # a killed PX4 leaves its socket
            fh.close()
        return
    raise RuntimeError(f"every one of the {MAX_SLOTS} autopilot slots is in use")


# --- the worker's side ---------------------------------------------------------------------


def _prepare(flight, run_dir: Path, procs) -> None:  # noqa: ANN001
    """Files a run's programs need before they start."""
    if flight.signing:
        fd = os.open(run_dir / "signing.key", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(os.urandom(32))
    fw = flight.firmware
    if fw.vehicle == "px4":
        # PX4's rcS runs its modules as px4-<module>: links to the one binary (a copy of
        # the build may hold them as plain files)
        links = run_dir / "px4bin"
        links.mkdir()
        for f in fw.scripts:  # flypend's start-up files, found before the build's
            shutil.copyfile(f, links / f.name)
        for f in (fw.binary.parent / "bin").glob("px4-*"):
            if f.suffix != ".sh" and not (links / f.name).exists():
                (links / f.name).symlink_to(fw.executable)
        (run_dir / "px4wd").mkdir()
    plan = {
        "procs": [asdict(p) | {"log": p.log} for p in procs],
        "deadline_s": max(flight.timeout_s - 45.0, 0.5 * flight.timeout_s),
    }
    (run_dir / "plan.json").write_text(json.dumps(plan, indent=1), encoding="utf-8")


def _alive(pid: int) -> bool:
    """The child ``pid`` has not ended (it is not reaped: its id stays ours)."""
    try:
        info = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    except ChildProcessError:
        return False
    return info is None


def _supervise(argv: list[str], run_dir: Path, timeout_s: float) -> bool:
    """Run the supervisor ``argv`` with a lifeline; kill its process group at
    ``timeout_s`` and once more when it ended, then reap it. True if it timed out."""
    r, w = os.pipe()
    log = (run_dir / "supervisor.log").open("wb")
    try:
        proc = subprocess.Popen(
            [*argv, str(r)],
            cwd=run_dir,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            pass_fds=(r,),
            start_new_session=True,
        )
    finally:
        os.close(r)
        log.close()
    timed_out = False
    try:
        end = time.monotonic() + timeout_s
        while _alive(proc.pid):
            if time.monotonic() > end:
                timed_out = True
                break
            time.sleep(0.2)
    finally:
        os.close(w)  # the lifeline: the supervisor stops the programs at once
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)  # its group: the id is still reserved
        proc.wait()
    return timed_out


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(fh.tell() - 64 * 1024, 0))
            text = fh.read().decode("utf-8", errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


def run_flight(flight, *, keep_dir: Path | None = None) -> dict[str, Any]:  # noqa: ANN001
    """Fly one :class:`~flypend.harness.sweeps.firmware.Flight`; return its ``runs.csv``
    fields (:func:`~flypend.harness.sweeps.firmware.verdict`) plus ``wall_time_s``
    (start-up included), ``timings`` (see :func:`main`) and, for a run not flown,
    ``logs`` (the last lines of each program's log).

    Parameters
    ----------
    flight : Flight
    keep_dir : Path, optional
        Copy the run's folder there (logs, the physics' results).

    Raises
    ------
    flypend.harness.sweeps.store.SweepError
        If the binary is missing or another build than the sweep's.
    """
    from flypend.harness.results import read_timeseries
    from flypend.harness.sweeps.firmware import Ports, flight_commands, verdict

    wall0 = time.monotonic()
    fw = flight.firmware
    fw.check()
    mode = isolation()
    netns = mode == "netns"
    px4 = fw.vehicle == "px4"
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="flypend-flight-")))
        if netns and not px4:
            slot = 0  # its own namespace: ArduCopter's usual ports
        else:

            def block(n: int):  # noqa: ANN202
                p = Ports(n, netns)
                return None if netns else (p.px4_block() if px4 else p.arducopter_block())

            slot = stack.enter_context(
                claim_slot(None if netns else block, px4=px4, first=1 if px4 else 0)
            )
        ports = Ports(slot, netns)
        procs = flight_commands(flight, ports, tmp)
        _prepare(flight, tmp, procs)
        prefix = unshare_prefix() if netns else []
        argv = [*prefix, sys.executable, "-m", "flypend.harness.sweeps.launch", str(tmp)]
        timed_out = _supervise(argv, tmp, flight.timeout_s)
        report = _read_json(tmp / "result.json") or {}
        processes = report.get("processes", {})
        control_out = _read_text(tmp / "control.log")
        physics = _read_json(tmp / "physics" / "summary.json")
        ts = None
        if (tmp / "physics" / "timeseries.csv").is_file() and physics is not None:
            try:
                ts = read_timeseries(tmp / "physics" / "timeseries.csv")
            except (OSError, ValueError):
                ts = None
        timed_out = timed_out or bool(report.get("timed_out"))
        row = verdict(
            control_out, physics, ts, processes, circle=flight.circle, timed_out=timed_out
        )
        if not report and row["outcome"] == "error":
            row["reason"] = "the supervisor failed: " + _last(_tail(tmp / "supervisor.log"))
        row["wall_time_s"] = time.monotonic() - wall0
        row["timings"] = report.get("timings", {}) | {"isolation": mode, "slot": slot}
        row["timings"]["cpu_s"] = {n: p.get("cpu_s") for n, p in processes.items()}
        if row["outcome"] != "flown":
            row["logs"] = {p.name: _tail(tmp / p.log) for p in procs} | {
                "supervisor": _tail(tmp / "supervisor.log")
            }
        if keep_dir is not None:
            shutil.copytree(tmp, keep_dir, symlinks=True, dirs_exist_ok=True)
    return row


def _last(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1][:300] if lines else "no output"


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


# --- the supervisor (the namespace's first process) -----------------------------------------


class _Child:
    def __init__(self, spec: Mapping[str, Any], run_dir: Path) -> None:
        self.spec = spec
        self.name = spec["name"]
        self.kind = "autopilot" if spec["autopilot"] else self.name
        self.log = run_dir / spec["log"]
        self.proc: subprocess.Popen | None = None
        self.rc: int | None = None
        self.cpu_s: float | None = None
        self.started = self.ended = None
        self.stopped_by_us = False

    def start(self, t0: float) -> None:
        env = dict(os.environ)
        env.update(self.spec["env"])
        with self.log.open("wb") as out:
            self.proc = subprocess.Popen(
                self.spec["argv"],
                cwd=self.log.parent,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.started = time.monotonic() - t0

    def poll(self, t0: float) -> bool:
        """True while it runs; reaps it (rusage) once it ended."""
        if self.proc is None or self.rc is not None:
            return False
        pid, status, ru = os.wait4(self.proc.pid, os.WNOHANG)
        if pid == 0:
            return True
        self.rc = os.waitstatus_to_exitcode(status)
        self.proc.returncode = self.rc
        self.cpu_s = ru.ru_utime + ru.ru_stime
        self.ended = time.monotonic() - t0
        return False

    def signal(self, sig: int) -> None:
        """``sig`` to it by its PID (not reaped yet: the PID is still its own)."""
        if self.proc is None or self.rc is not None:
            return
        self.stopped_by_us = True
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, sig)

    def wait(self, grace_s: float, t0: float) -> None:
        """Wait for it to end, SIGKILL after ``grace_s``; reaped."""
        end = time.monotonic() + grace_s
        while self.poll(t0):
            if time.monotonic() > end:
                self.signal(signal.SIGKILL)
                end = float("inf")
            time.sleep(0.02)

    def report(self) -> dict[str, Any]:
        return {
            "rc": self.rc,
            "ended_by_itself": self.rc is not None and not self.stopped_by_us,
            "cpu_s": self.cpu_s,
            "started_s": self.started,
            "ended_s": self.ended,
            "last_line": _last(_tail(self.log, 5)) if self.proc is not None else "",
        }


def _stop(child: _Child, sig: int, grace_s: float, t0: float) -> None:
    """``sig`` to ``child`` (if it still runs), SIGKILL after ``grace_s``; reaped."""
    if child.poll(t0):
        child.signal(sig)
    child.wait(grace_s, t0)


def _first_line(path: Path, prefix: str) -> bool:
    try:
        with path.open("rb") as fh:
            return any(line.startswith(prefix.encode()) for line in fh)
    except OSError:
        return False


def main(argv: list[str] | None = None) -> int:
    """The supervisor: ``RUN_DIR LIFELINE_FD`` (module doc). Writes ``result.json``:
    per program its exit status, whether it ended by itself, CPU time and start/end
    [s, wall, from the supervisor's start]; ``timings``; ``timed_out``."""
    args = sys.argv[1:] if argv is None else argv
    run_dir, lifeline = Path(args[0]), int(args[1])
    plan = json.loads((run_dir / "plan.json").read_text(encoding="utf-8"))
    t0 = time.monotonic()
    if os.getpid() == 1:  # PID 1 of a new namespace: the network one is new too
        subprocess.run(["ip", "link", "set", "lo", "up"], check=True, stdin=subprocess.DEVNULL)
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)  # the worker decides; it closes the lifeline
    children = [_Child(p, run_dir) for p in plan["procs"]]
    by_name = {c.name: c for c in children}
    deadline = t0 + float(plan["deadline_s"])
    timings: dict[str, float] = {}
    timed_out = aborted = False
    physics = by_name["physics"]
    control = by_name["control"]
    pending = list(children)
    try:
        while True:
            r, _, _ = select.select([lifeline], [], [], 0.05)
            if r and not os.read(lifeline, 1):
                aborted = True  # the worker is gone
                break
            now = time.monotonic()
            for c in list(pending):
                after = c.spec["after"]
                if after is None or (
                    by_name[after].proc is not None and _first_line(by_name[after].log, f"[{after}")
                ):
                    c.start(t0)
                    pending.remove(c)
            if "physics_ready_s" not in timings and _first_line(physics.log, "[physics"):
                timings["physics_ready_s"] = now - t0
            for c in children:
                c.poll(t0)  # each reaped as it ends: its end time is when it ended
            if physics.proc is not None and physics.rc is not None:
                break  # nothing flies without it
            if pending and now - t0 > PHYSICS_READY_S:
                break
            if control.proc is not None and control.rc is not None:
                break
            if now > deadline:
                timed_out = True
                break
    finally:
        fast = aborted
        timings["flight_end_s"] = time.monotonic() - t0
        _stop(control, signal.SIGKILL if fast else signal.SIGINT, GRACE_S["control"], t0)
        rest = [c for c in children if c is not control]
        for c in rest:  # the physics writes its results; the autopilot keeps nothing
            c.signal(signal.SIGINT if c is physics and not fast else signal.SIGKILL)
        for c in rest:
            c.wait(0.0 if fast else GRACE_S[c.kind], t0)
        timings["stopped_s"] = time.monotonic() - t0
        report = {
            "processes": {c.name: c.report() for c in children},
            "timings": timings,
            "timed_out": timed_out,
            "aborted": aborted,
        }
        tmp = run_dir / "result.json.tmp"
        tmp.write_text(json.dumps(report, indent=1), encoding="utf-8")
        os.replace(tmp, run_dir / "result.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
