"""Screenshots of a web page in headless Chromium (Debian's ``chromium``), through the DevTools
protocol: to check and document the viewer the way a person sees it.

:func:`screenshot_when` starts Chromium on a fresh profile with remote debugging on a local port
(``--remote-debugging-port=0``: Chromium picks a free port and writes it to ``DevToolsActivePort``
in the profile), opens ``url`` in a new tab and takes a screenshot every ``poll`` seconds until
``ready(image)`` is true or ``timeout`` s have passed; it returns the last image (H,W,3 RGB uint8)
and the seconds from the call to the first ready screenshot (None if never). Chromium is always
ended, and its profile folder removed. Needs ``websockets`` (a dependency of viser).

WebGL runs on SwiftShader (``--enable-unsafe-swiftshader``): software rendering, no GPU.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError, import_optional

__all__ = ["CHROMIUM_FLAGS", "find_chromium", "screenshot_when"]

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
    "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-default-apps", "--disable-extensions", "--mute-audio", "--hide-scrollbars",
)


_STYLE_JS = ("(() => {{ if (!document.getElementById('trophies-graph-css')) {{ const s = document.createElement('style');"
             " s.id = 'trophies-graph-css'; s.textContent = {css};"
             " (document.head || document.documentElement).appendChild(s); }} }})()")


def find_chromium() -> str | None:
    """Path of a Chromium executable (``chromium``, ``chromium-browser``, ``google-chrome``) or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class _CDP:
    """Minimal DevTools-protocol client over one websocket (flattened target sessions)."""

    def __init__(self, ws_url: str, timeout: float):
        client = import_optional("websockets.sync.client", "viewer", "headless screenshots")
        self.ws = client.connect(ws_url, max_size=None, open_timeout=timeout)
        self.n = 0

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 10.0):
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"DevTools {method}: no answer in {timeout:.0f} s")
            reply = json.loads(self.ws.recv(timeout=left))
            if reply.get("id") == self.n:
                if "error" in reply:
                    raise RuntimeError(f"DevTools {method}: {reply['error']}")
                return reply.get("result", {})

    def close(self):
        self.ws.close()


def _decode_png(data: str) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
    return img[..., ::-1].copy()


def screenshot_when(url: str, ready, *, size=(1280, 720), timeout: float = 20.0, poll: float = 0.25,
                    chromium: str | None = None, out_png=None, css: str | None = None
                    ) -> tuple[np.ndarray | None, float | None]:
    """Screenshots of ``url`` until ``ready(img)`` (see the module docstring); also writes the
    last screenshot to ``out_png`` when given; ``css`` is added to the page before each
    screenshot (e.g. to hide pop-up notifications). Raises :class:`InputError` without Chromium."""
    exe = chromium or find_chromium()
    if exe is None:
        raise InputError("headless screenshots need Chromium (apt-get install chromium)")
    t0 = time.monotonic()
    profile = Path(tempfile.mkdtemp(prefix="trophies-graph-chromium-"))
    proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                             "--remote-debugging-address=127.0.0.1", f"--window-size={size[0]},{size[1]}",
                             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    cdp = None
    img, ready_s = None, None
    try:
        port_file = profile / "DevToolsActivePort"
        while not port_file.is_file() or len(port_file.read_text().split()) < 2:
            if proc.poll() is not None:
                raise InputError(f"{exe} exited with code {proc.returncode} before opening its debugging port")
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"{exe}: no debugging port after {timeout:.0f} s")
            time.sleep(0.05)
        port, ws_path = port_file.read_text().split()[:2]
        cdp = _CDP(f"ws://127.0.0.1:{port}{ws_path}", timeout)
        target = cdp.call("Target.createTarget", {"url": url})
        sess = cdp.call("Target.attachToTarget", {"targetId": target["targetId"], "flatten": True})["sessionId"]
        cdp.call("Emulation.setDeviceMetricsOverride", {"width": int(size[0]), "height": int(size[1]),
                                                        "deviceScaleFactor": 1, "mobile": False}, sess)
        while time.monotonic() - t0 < timeout:
            if css:
                cdp.call("Runtime.evaluate", {"expression": _STYLE_JS.format(css=json.dumps(css))}, sess)
            shot = cdp.call("Page.captureScreenshot", {"format": "png"}, sess, timeout=max(1.0, timeout))
            img = _decode_png(shot["data"])
            if ready(img):
                ready_s = time.monotonic() - t0
                break
            time.sleep(poll)
        if out_png is not None and img is not None:
            import cv2

            Path(out_png).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(out_png), img[..., ::-1])
    finally:
        if cdp is not None:
            try:
                cdp.close()
            except Exception:  # noqa: BLE001 - the browser is ended below anyway
                pass
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        try:  # its renderer / GPU helpers share the process group it leads
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        shutil.rmtree(profile, ignore_errors=True)
    return img, ready_s
