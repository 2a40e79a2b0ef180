"""`demos/expert_quad_insert.py --view` serves the viewer on the quad-insert expert."""

import signal
import subprocess
import sys
import time
from pathlib import Path

from kinbi.viewer.server import free_port, port_is_free

DEMO = Path(__file__).parents[2] / "demos" / "expert_quad_insert.py"


def default_sigint() -> None:
    """In the child: SIGINT back to its default. A child inherits an *ignored* SIGINT (a
    pool worker of an earlier test may leave it so), and Python then never raises
    KeyboardInterrupt: in a full run the viewer ignored the test's Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_demo_view_serves_and_stops_on_ctrl_c():
    port = free_port()
    proc = subprocess.Popen([sys.executable, str(DEMO), "--view", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=default_sigint)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "quad_insert expert at" not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "the demo exited"
            assert time.monotonic() < deadline
        assert f"http://127.0.0.1:{port}" in line
        assert not port_is_free("127.0.0.1", port)
        time.sleep(1.0)  # a few control steps
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=90)  # a loaded 2-core machine is slow to shut down
    assert proc.returncode == 0, out
    assert port_is_free("127.0.0.1", port)
