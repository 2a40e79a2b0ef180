"""A screenshot of a running viewer, taken by headless Chromium (``kinbi view --screenshot``).

The viewer's control loop runs in a background thread while the calling thread opens the
page, waits until the 3-D canvas shows the scene, starts the episode of the viewer's seed,
lets it play to ``after_steps``
control steps, pauses it there (a reproducible picture), hides viser's notifications and
saves the page as PNG. docs/viewer.md's screenshots are made this way.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from kinbi.outputs import atomic_path
from kinbi.viewer.app import Viewer
from kinbi.viewer.browser import Browser, canvas_std


def take_screenshot(viewer: Viewer, path: Path, after_steps: int = 60,
                    size: tuple[int, int] = (1280, 720), timeout: float = 120.0) -> float:
    """Save a screenshot of ``viewer`` at step ``after_steps`` of its episode to ``path``;
    returns the canvas region's grey-level standard deviation (0–255). ``after_steps`` in
    [0, 10^6]; the PNG is written beside ``path`` and renamed (an existing file is replaced
    whole or not at all)."""
    from kinbi.limits import check_count

    check_count("--screenshot-step", after_steps, 0, 1_000_000)
    path = Path(path)
    seed = viewer.seed
    viewer.set_playing(False)  # the episode starts once the browser shows the scene
    loop = threading.Thread(target=viewer.run, name="kinbi-viewer-loop", daemon=True)
    loop.start()
    try:
        with Browser(size, timeout=timeout) as browser:
            browser.open(f"http://{viewer.server.get_host()}:{viewer.server.get_port()}/")
            browser.wait_for_scene(timeout=timeout)
            episodes = viewer.episodes
            viewer.submit(viewer.reset, seed)
            viewer.submit(viewer.set_playing, True)
            deadline = time.monotonic() + timeout
            while viewer.episodes == episodes and time.monotonic() < deadline:
                time.sleep(0.05)
            while (viewer.env.steps < after_steps and not viewer.done
                   and time.monotonic() < deadline):
                time.sleep(0.05)
            viewer.submit(viewer.set_playing, False)
            time.sleep(1.0)  # the paused state reaches the browser and is drawn
            browser.hide_notifications()
            time.sleep(0.5)
            image, png = browser.screenshot()
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            tmp.write_bytes(png)
        return canvas_std(image)
    finally:
        viewer.stop()
        loop.join(timeout=10.0)
