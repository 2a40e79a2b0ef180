"""A headless Chromium driven over the DevTools protocol: open a page, wait, screenshot.

Used by the viewer's browser test and by ``kinbi view --screenshot``: Chromium
(``chromium`` from Debian, or ``chromium-browser`` / ``google-chrome``) renders WebGL in
software (SwiftShader), so no GPU or display is needed. The protocol runs over the
``websockets`` package viser already depends on; no other dependency.

Canvas blankness is judged on a screenshot's pixel variance inside the 3-D view, away
from viser's control panel (right), notifications (top left) and orientation gizmo
(bottom left): an empty scene is one flat colour there.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from kinbi.errors import KinbiError

if TYPE_CHECKING:
    from websockets.sync.client import ClientConnection

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--hide-scrollbars", "--mute-audio", "--no-first-run", "--disable-gpu-sandbox",
         "--disable-dev-shm-usage", "--remote-debugging-port=0")
BLANK_STD = 4.0
"""A canvas region whose grey-level standard deviation (0–255) is below this is blank."""


class BrowserError(KinbiError):
    """No Chromium to run, or it failed to start or to answer."""


def find_chromium() -> str | None:
    """Path of a Chromium-family browser on PATH (or ``$KINBI_CHROMIUM``), else None."""
    own = os.environ.get("KINBI_CHROMIUM")
    if own:
        return own if Path(own).is_file() else None
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def decode_png(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a PNG."""
    import imageio.v3 as iio

    image = iio.imread(io.BytesIO(data), extension=".png")
    return np.asarray(image)[..., :3]


def canvas_region(image: np.ndarray, panel_width: int = 380) -> np.ndarray:
    """The part of a viewer screenshot (H, W, 3) that only the 3-D canvas draws."""
    h, w = image.shape[:2]
    return image[min(170, h // 3):max(h - 80, h // 2), :max(w - panel_width, w // 2)]


def canvas_std(image: np.ndarray) -> float:
    """Grey-level standard deviation (0–255) of the canvas region of a screenshot."""
    return float(canvas_region(image).astype(float).mean(axis=2).std())


class Browser:
    """One headless Chromium with one page (a context manager).

    Attributes:
        size: (width, height) of the window [px].
    """

    def __init__(self, size: tuple[int, int] = (1280, 720), timeout: float = 30.0) -> None:
        self.size = size
        self.timeout = timeout
        self._proc: subprocess.Popen | None = None
        self._ws: ClientConnection | None = None
        self._session: str | None = None
        self._next_id = 0
        self._profile: tempfile.TemporaryDirectory[str] | None = None

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> Browser:
        from websockets.sync.client import connect

        if self._proc is not None:
            raise BrowserError("this Browser is already open")
        exe = find_chromium()
        if exe is None:
            raise BrowserError("no Chromium found (install Debian's 'chromium' package or set "
                               "KINBI_CHROMIUM)")
        self._profile = profile = tempfile.TemporaryDirectory(prefix="kinbi-chromium-",
                                                              ignore_cleanup_errors=True)
        args = [exe, *FLAGS, f"--user-data-dir={profile.name}",
                f"--window-size={self.size[0]},{self.size[1]}", "about:blank"]
        self._log = open(Path(profile.name) / "chromium.log", "w")
        self._proc = proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=self._log)
        try:
            url = self._devtools_url(Path(profile.name), proc)
            self._ws = connect(url, max_size=None, open_timeout=self.timeout)
            pages = [t for t in self._call("Target.getTargets")["targetInfos"]
                     if t["type"] == "page"]
            target = pages[0]["targetId"] if pages else \
                self._call("Target.createTarget", {"url": "about:blank"})["targetId"]
            self._session = self._call("Target.attachToTarget",
                                       {"targetId": target, "flatten": True})["sessionId"]
            self._call("Page.enable")
            self._call("Page.bringToFront")
            self._call("Emulation.setDeviceMetricsOverride", {
                "width": self.size[0], "height": self.size[1], "deviceScaleFactor": 1,
                "mobile": False})
        except BaseException:  # never leave a Chromium behind
            self.close()
            raise
        return self

    def _devtools_url(self, profile: Path, proc: subprocess.Popen) -> str:
        """The browser's DevTools websocket, from the ``DevToolsActivePort`` file Chromium
        (``proc``) writes into its ``profile`` directory (port, then path)."""
        marker = profile / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline and proc.poll() is None:
            lines = marker.read_text().split() if marker.is_file() else []
            if len(lines) >= 2:
                return f"ws://127.0.0.1:{lines[0]}{lines[1]}"
            time.sleep(0.1)
        log = (profile / "chromium.log").read_text(errors="replace")
        tail = " | ".join(line for line in log.splitlines()[-3:])
        self.close()
        raise BrowserError(f"Chromium did not start in {self.timeout:.0f} s: {tail}")

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Quit Chromium and remove its profile."""
        if self._ws is not None:
            try:
                self._call("Browser.close", session=False)
            except Exception:  # already gone
                pass
            self._ws.close()
            self._ws = None
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            self._proc = None
            self._log.close()
        if self._profile is not None:
            self._profile.cleanup()
            self._profile = None

    # ------------------------------------------------------------- protocol
    def _call(self, method: str, params: dict | None = None, session: bool = True) -> dict:
        if self._ws is None:
            raise BrowserError(f"{method}: this Browser is not open")
        self._next_id += 1
        msg = {"id": self._next_id, "method": method, "params": params or {}}
        if session and self._session is not None:
            msg["sessionId"] = self._session
        self._ws.send(json.dumps(msg))
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"Chromium did not answer {method} in {self.timeout:.0f} s")
            reply = json.loads(self._ws.recv(timeout=left))
            if reply.get("id") != self._next_id:
                continue  # an event
            if "error" in reply:
                raise BrowserError(f"{method}: {reply['error'].get('message')}")
            return reply.get("result", {})

    # ------------------------------------------------------------------ page
    def open(self, url: str) -> None:
        """Navigate to ``url`` and wait until the document has loaded."""
        self._call("Page.navigate", {"url": url})
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            try:
                if self.evaluate("document.readyState") == "complete":
                    return
            except BrowserError:  # the page is being swapped in
                pass
            time.sleep(0.1)
        raise BrowserError(f"{url} did not load in {self.timeout:.0f} s")

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        r = self._call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                            "awaitPromise": True})
        return r.get("result", {}).get("value")

    def screenshot(self) -> tuple[np.ndarray, bytes]:
        """The page as (H, W, 3) uint8 RGB and as PNG bytes."""
        for attempt in range(20):
            try:
                reply = self._call("Page.captureScreenshot", {"format": "png"})
                break
            except BrowserError as exc:  # "Not attached to an active page" while swapping
                if attempt == 19:
                    raise
                if "attached" not in str(exc):
                    raise
                time.sleep(0.25)
        data = base64.b64decode(reply["data"])
        return decode_png(data), data

    def hide_notifications(self) -> None:
        """Hide viser's notifications (e.g. its note about software WebGL)."""
        self.evaluate("document.querySelectorAll('[class*=\"Notifications-root\"], "
                      "[class*=\"notifications-root\"]').forEach(e => e.style.display = 'none')")

    def wait_for_scene(self, timeout: float = 60.0, poll: float = 0.5,
                       threshold: float = BLANK_STD) -> tuple[np.ndarray, bytes, float]:
        """Screenshots until the page has a WebGL canvas and its 3-D view is not blank and
        has settled (two screenshots within 5 % in standard deviation); returns the last one
        (image, PNG) and its canvas standard deviation. Raises :class:`BrowserError` after
        ``timeout``."""
        deadline = time.monotonic() + timeout
        std = previous = 0.0
        while True:
            image, png = self.screenshot()
            std = canvas_std(image)
            # not blank, and settled: viser fades the scene in over a few frames
            if (std >= threshold and abs(std - previous) <= 0.05 * std
                    and self.evaluate("!!document.querySelector('canvas')")):
                return image, png, std
            previous = std
            if time.monotonic() > deadline:
                raise BrowserError(f"the 3-D canvas stayed blank for {timeout:.0f} s "
                                   f"(grey-level std {std:.2f})")
            time.sleep(poll)
