"""The viewer in a real browser: headless Chromium renders the page served by `kinbi view`."""

import json
import signal
import subprocess
import sys
import time

import pytest

from kinbi.viewer.browser import BLANK_STD, Browser, find_chromium
from kinbi.viewer.server import free_port, port_is_free

pytestmark = pytest.mark.skipif(
    find_chromium() is None,
    reason="no Chromium here and none could be installed (make system / .ci/run install "
           "Debian's chromium package where apt and root are available)")

ROBOT = [f"/scene/{side}/panda_{link}" for side in ("left", "right")
         for link in (*(f"link{i}" for i in range(8)), "hand", "leftfinger", "rightfinger")]
OBJECTS = ["/scene/cup", "/scene/world/table"]


def _read(path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def default_sigint() -> None:
    """In the child: SIGINT back to its default. A child inherits an *ignored* SIGINT (a
    pool worker of an earlier test may leave it so), and Python then never raises
    KeyboardInterrupt: in a full run the viewer ignored the test's Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_scene_arrives_in_headless_chromium_and_the_port_is_freed(tmp_path):
    port = free_port()
    stats_path = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinbi.cli", "view", "--task", "lift", "--port", str(port),
         "--stats", str(stats_path), "--video-dir", str(tmp_path / "videos"),
         "--no-shadows"],  # software WebGL renders shadows slowly; they are not under test
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 60
        while _read(stats_path) is None:
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "the viewer did not start in 60 s"
            time.sleep(0.1)
        with Browser((800, 450), timeout=90) as browser:  # a loaded machine screenshots slowly
            browser.open(f"http://127.0.0.1:{port}/")
            image, png, std = browser.wait_for_scene(timeout=60)
            (tmp_path / "viewer.png").write_bytes(png)  # kept as the test's artifact
            while _read(stats_path)["clients"] < 1:
                assert time.monotonic() < deadline + 60, "the browser never connected"
                time.sleep(0.1)
        assert image.shape == (450, 800, 3)
        assert std > BLANK_STD, f"blank 3-D canvas (grey-level std {std:.2f})"
        stats = _read(stats_path)
        nodes = set(stats["scene_nodes"])
        assert set(ROBOT) <= nodes, sorted(set(ROBOT) - nodes)
        assert set(OBJECTS) <= nodes, sorted(set(OBJECTS) - nodes)
        assert stats["host"] == "127.0.0.1" and stats["port"] == port
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=90)  # a loaded 2-core machine is slow to shut down
    assert proc.returncode == 130, out  # Ctrl-C: every command's documented status
    assert port_is_free("127.0.0.1", port)
