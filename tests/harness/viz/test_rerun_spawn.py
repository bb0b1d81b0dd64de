"""``--rerun spawn`` under a real X server: Xvfb and the bundled native viewer. A
window appears, the flight ends, the command exits, and the viewer (left open for the
user, as Rerun's spawn does) has drawn the whole flight.

An X screenshot (``import``, ``xwd``) of the viewer's window under Xvfb is black:
Mesa's software Vulkan (lavapipe) presents outside Xvfb's frame buffer. The screenshot
is therefore the viewer's own (``rerun.Viewer.save_screenshot``), and the window is
checked through X (``xwininfo``, ``xprop``)."""

import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

needs_rerun = pytest.mark.skipif(
    importlib.util.find_spec("rerun") is None, reason="rerun-sdk (the viz extra) not installed"
)
needs_x = pytest.mark.skipif(
    not (shutil.which("Xvfb") and shutil.which("xwininfo") and shutil.which("xprop")),
    reason="no Xvfb/xwininfo/xprop (apt-get install xvfb x11-utils mesa-vulkan-drivers)",
)
PENDULUM_RGB = (240, 140, 20)  # rerun_view's colour of the pendulum
DURATION_S = 6.0


def _flypend(args, env, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "flypend.harness", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


@pytest.fixture
def xvfb():
    """A private Xvfb (no TCP); its DISPLAY. It picks a free display number itself."""
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    if not number:
        server.kill()
        server.wait()
        pytest.skip("Xvfb did not start")
    try:
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(10)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:\tZ") for line in f)
    except FileNotFoundError:
        return True


def _end_viewer(pid: int) -> None:
    """The viewer outlives the command by design: end it (its own process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not _gone(pid):
            time.sleep(0.1)
        if _gone(pid):
            return


def _listening(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on ``port`` (/proc/net/tcp*)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for row in f.readlines()[1:]:
                local, state = row.split()[1], row.split()[3]
                addr, hexport = local.rsplit(":", 1)
                if state == "0A" and int(hexport, 16) == port:
                    raw = bytes.fromhex(addr)
                    out.add(".".join(str(b) for b in raw[::-1]) if len(raw) == 4 else addr)
    return out


def _windows_of(pid: int, env: dict) -> list[str]:
    """Ids of the viewable top-level windows whose _NET_WM_PID is ``pid``."""
    tree = subprocess.run(
        ["xwininfo", "-root", "-children"], env=env, capture_output=True, text=True, check=True
    ).stdout
    out = []
    for wid in re.findall(r"^\s+(0x[0-9a-f]+) ", tree, re.MULTILINE):
        prop = subprocess.run(
            ["xprop", "-id", wid, "_NET_WM_PID"], env=env, capture_output=True, text=True
        ).stdout
        if prop.strip().endswith(f"= {pid}"):
            info = subprocess.run(
                ["xwininfo", "-id", wid], env=env, capture_output=True, text=True
            ).stdout
            if "Map State: IsViewable" in info:
                out.append(wid)
    return out


def _mapped_windows(pid: int, env: dict, within_s: float = 30.0) -> list[str]:
    """:func:`_windows_of`, waiting up to ``within_s`` [s] for the first: the viewer
    may map its window after the command has exited (seen under load)."""
    end = time.monotonic() + within_s
    while True:
        wins = _windows_of(pid, env)
        if wins or time.monotonic() > end or _gone(pid):
            return wins
        time.sleep(0.2)


@needs_rerun
@needs_x
def test_spawn_opens_the_native_viewer_and_the_command_exits(xvfb, tmp_path):
    import matplotlib.image as mpimg
    import rerun as rr

    env = {**os.environ, "DISPLAY": xvfb}
    env.pop("WAYLAND_DISPLAY", None)
    run = tmp_path / "run"
    args = ["run", "hover", "--duration", str(DURATION_S), "--no-figures", "--quiet"]
    p = _flypend([*args, "--out", str(run), "--rerun", "spawn"], env)
    said = re.search(
        r"rerun: native viewer \(pid (\d+)\) at (rerun\+http://127\.0\.0\.1:\d+/proxy)", p.stdout
    )
    if p.returncode == 2 and "the native viewer did not start" in p.stderr:
        if re.search(r"graphics|adapter", p.stderr, re.IGNORECASE):
            pytest.skip(f"no Vulkan driver for the viewer (mesa-vulkan-drivers): {p.stderr}")
    assert p.returncode == 0, p.stderr  # the flight ended and the command exited
    assert said, p.stdout
    pid, url = int(said.group(1)), said.group(2)
    try:
        assert (run / "summary.json").is_file()
        assert re.search(r"rerun: \d+ rows recorded, none dropped", p.stdout), p.stdout
        assert len(_mapped_windows(pid, env)) == 1  # the viewer's window, mapped
        assert _listening(int(url.rsplit(":", 1)[1].split("/")[0])) == {"127.0.0.1"}
        viewer = rr.Viewer(url)
        state = viewer.get_state()
        (recording,) = state.recordings
        sim = next(t for t in recording.timelines if t.name == "sim_time")
        assert sim.end >= (DURATION_S - 0.1) * 1e9  # the whole flight reached it
        shot = tmp_path / "viewer.png"
        viewer.save_screenshot(str(shot))
        img = mpimg.imread(shot)[..., :3] * 255.0
        assert img.shape[0] > 300 and img.shape[1] > 400, img.shape
        pendulum = np.all(np.abs(img - PENDULUM_RGB) < 40, axis=-1)
        assert pendulum.sum() > 50, "the scene shows no pendulum"
        assert img.std() > 10.0  # not a blank frame
    finally:
        _end_viewer(pid)


@needs_rerun
def test_spawn_without_a_display_is_one_line_before_the_flight(tmp_path):
    """No display: the viewer's own reason, exit code 2, and no flight (no run
    directory). The bundled viewer binary is enough; no X server needed."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    run = tmp_path / "run"
    p = _flypend(["run", "hover", "--duration", "6", "--out", str(run), "--rerun", "spawn"], env)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert lines[0].startswith("flypend run: error: rerun spawn: the native viewer did not start")
    assert not Path(run).exists()
