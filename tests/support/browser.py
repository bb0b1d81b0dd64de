"""A headless Chromium driven over the DevTools protocol on a pipe (no port, no
network): open a page, evaluate JavaScript, take a screenshot.

Chromium's ``--remote-debugging-pipe`` reads NUL-terminated JSON commands on file
descriptor 3 and answers on 4. Every host but 127.0.0.1 resolves to nothing, so the
page cannot reach beyond the machine.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time

__all__ = ["Browser", "chromium_path"]


def chromium_path() -> str | None:
    """The Chromium binary (``FLYPEND_CHROMIUM`` or ``chromium`` on PATH), or None."""
    return os.environ.get("FLYPEND_CHROMIUM") or shutil.which("chromium")


class Browser:
    """One headless Chromium with one page; use as a context manager."""

    def __init__(self, binary: str, width: int = 1200, height: int = 800) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="flypend-chromium-")
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()
        # the child's fds 3 and 4 must be these pipe ends
        args = [
            binary, "--headless", "--no-sandbox", "--remote-debugging-pipe",
            "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--no-first-run",
            "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--metrics-recording-only", "--disable-default-apps",
            "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
            f"--user-data-dir={self._profile.name}", f"--window-size={width},{height}",
        ]  # fmt: skip

        def fds() -> None:
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)  # safe if either is 3 or 4
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=fds,  # noqa: PLW1509 (no threads here that could deadlock)
            pass_fds=(3, 4, to_chrome_r, from_chrome_w),
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._id = 0
        self._buf = b""
        self._size = (width, height)
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self._attach(target)

    def _attach(self, target: str) -> None:
        self._session = self.call("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        self.call(
            "Emulation.setDeviceMetricsOverride",
            session=True,
            width=self._size[0],
            height=self._size[1],
            deviceScaleFactor=1,
            mobile=False,
        )

    def reattach(self, url: str) -> None:
        """A new page at ``url``, attached, after the old page's session was lost (its
        renderer swapped or crashed: "Not attached to an active page")."""
        self._attach(self.call("Target.createTarget", url=url)["targetId"])

    def call(self, method: str, *, session: bool = False, timeout_s: float = 60.0, **params):
        """Send one command; its result (RuntimeError for an error answer)."""
        self._id += 1
        msg: dict = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self._session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                answer = json.loads(raw)
                if answer.get("id") == self._id:
                    if "error" in answer:
                        raise RuntimeError(f"{method}: {answer['error']}")
                    return answer.get("result", {})
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the pipe")
            self._buf += chunk
        raise TimeoutError(f"{method}: no answer in {timeout_s} s")

    def open(self, url: str) -> None:
        self.call("Page.navigate", session=True, url=url)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", session=True, expression=expression, returnByValue=True)
        return r.get("result", {}).get("value")

    def screenshot(self) -> bytes:
        """The page as PNG bytes."""
        data = self.call("Page.captureScreenshot", session=True, format="png")["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=5.0)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._r, self._w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
