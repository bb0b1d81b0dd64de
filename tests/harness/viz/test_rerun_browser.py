"""A real browser on the live view: headless Chromium opens the ``serve`` URL of a
running ``flypend sitl`` and sees the viewer draw the scene."""

import importlib.util
import io
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from browser import Browser, chromium_path

CHROMIUM = chromium_path()
pytestmark = [
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)"),
    pytest.mark.skipif(
        importlib.util.find_spec("rerun") is None, reason="rerun-sdk (the viz extra) not installed"
    ),
]
PENDULUM_RGB = (240, 140, 20)  # rerun_view's colour of the pendulum


def _line(proc, pattern, timeout_s=120.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matching {pattern!r}")


def test_headless_chromium_shows_the_live_view_of_a_running_sitl(tmp_path):
    import matplotlib.image as mpimg

    proc = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "sitl", "--port", "0", "--duration", "600",
         "--rerun", "serve"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        url = _line(proc, r"rerun: web viewer at (http://127\.0\.0\.1:\d+/\S+)").group(1)
        with Browser(CHROMIUM) as browser:
            browser.open(url)
            shot = None
            end = time.monotonic() + 240.0  # a software-rendered wasm viewer starts slowly
            while time.monotonic() < end:
                time.sleep(2.0)
                try:
                    png = browser.screenshot()
                except RuntimeError as exc:  # the renderer went away under load: the page again
                    if "attached" not in str(exc) and "crashed" not in str(exc):
                        raise
                    browser.reattach(url)
                    continue
                img = mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255.0
                near = np.all(np.abs(img - PENDULUM_RGB) < 40, axis=-1)
                if near.sum() > 20:
                    shot = png
                    break
            canvas = browser.evaluate(
                "(() => { const c = document.querySelector('canvas');"
                " return c ? [c.clientWidth, c.clientHeight] : null; })()"
            )
        assert shot is not None, "the viewer never drew the pendulum"
        (tmp_path / "live.png").write_bytes(shot)
        assert canvas is not None and canvas[0] > 600 and canvas[1] > 400, canvas
        assert proc.poll() is None  # seen while the flight runs
        proc.send_signal(signal.SIGTERM)
        _line(proc, r"the web viewer stays at")
        proc.send_signal(signal.SIGTERM)
        last = _line(proc, r"rerun: \d+ rows recorded.*").group(0)
        assert "none dropped" in last, last
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
