"""flypend's commands as child processes: their output collected as it comes, their last
``stats`` line, and a fixture that kills every child a test started (``flypend sitl`` and
``flypend control`` on loopback ports the OS chooses)."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


class Child:
    """A child process whose stdout+stderr lines are collected as they come."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None, cwd=None) -> None:
        self.argv = argv
        self.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            env=env or _ENV,
            cwd=cwd,
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self._seen = 0

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def _pump(self, timeout: float) -> bool:
        try:
            line = self._q.get(timeout=timeout)
        except queue.Empty:
            return True
        if line is None:
            self._q.put(None)
            return False
        self.lines.append(line)
        return True

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        """Wait for a line matching ``pattern`` (searched from the last match on)."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while True:
            for i in range(self._seen, len(self.lines)):
                m = rx.search(self.lines[i])
                if m:
                    self._seen = i + 1
                    return m
            self._seen = len(self.lines)
            left = end - time.monotonic()
            if left <= 0 or not self._pump(min(left, 0.2)):
                # one last look at lines that came with the end of the output
                for i in range(self._seen, len(self.lines)):
                    m = rx.search(self.lines[i])
                    if m:
                        self._seen = i + 1
                        return m
                raise AssertionError(
                    f"no line matching {pattern!r} within {timeout} s from {self.argv[3:]}; "
                    f"output:\n" + "\n".join(self.lines[-40:])
                )

    def finish(self, timeout: float, sig: int | None = signal.SIGTERM) -> int:
        """Send ``sig`` (None: none), wait for the exit, collect all output; the exit code."""
        if sig is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{self.argv[3:]} did not exit within {timeout} s") from None
        self._t.join(timeout=2.0)
        while self._pump(0.0) and not self._q.empty():
            pass
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        self._t.join(timeout=2.0)
        while self._pump(0.0) and not self._q.empty():
            pass


def start_flypend(*args: str, env: dict[str, str] | None = None) -> Child:
    """``python -m flypend.harness ARGS`` as a child process."""
    return Child([sys.executable, "-m", "flypend.harness", *args], env=env)


def run_script(source: str, *args: str, timeout: float) -> dict:
    """Run a user script (python -c) with MAVLINK20=1; return the JSON of its last line."""
    env = {**_ENV, "MAVLINK20": "1"}
    res = subprocess.run(
        [sys.executable, "-c", source, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    if res.returncode != 0:
        raise AssertionError(f"user script failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def stats_of(child: Child, prefix: str = "stats ") -> dict:
    """The JSON of the child's last ``prefix{...}`` line."""
    for line in reversed(child.lines):
        if line.startswith(prefix):
            return json.loads(line[len(prefix) :])
    raise AssertionError(f"no {prefix!r} line in:\n" + "\n".join(child.lines[-40:]))


# --- fixtures ---------------------------------------------------------------------------


@pytest.fixture
def procs():
    """Start children with ``procs.sitl(...)``/``procs.control(...)``; all killed at the end."""

    class Procs:
        def __init__(self) -> None:
            self.children: list[Child] = []

        def sitl(self, *args: str) -> tuple[Child, int]:
            child = start_flypend("sitl", "--port", "0", *args)
            self.children.append(child)
            m = child.wait_for(r"listening on udp 127\.0\.0\.1:(\d+)", timeout=30)
            return child, int(m.group(1))

        def control(self, port: int, *args: str) -> Child:
            child = start_flypend("control", "--connect", f"udpout:127.0.0.1:{port}", *args)
            self.children.append(child)
            return child

    p = Procs()
    yield p
    for child in p.children:
        child.kill()
        # shown by pytest only when the test failed
        print(f"--- output of {child.argv[3:]}:", *child.lines[-60:], sep="\n")
