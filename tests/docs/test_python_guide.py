"""docs/python.md's example (the kinematic layer alone, the README's before) is executed as
written, so it cannot rot."""

import contextlib
import io
import re
from pathlib import Path

import numpy as np

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "python.md"


def test_the_kinematic_layer_example_runs_and_tracks_its_targets():
    code = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)
    assert len(code) == 1, "the guide should hold exactly one python block"
    namespace: dict = {}
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(code[0], str(GUIDE), "exec"), namespace)
    error = np.asarray(namespace["result"].position_error)
    assert error.shape == (2,) and (error < 1e-3).all(), error  # metres, both arms 10 cm up
    tcp = namespace["kin"].tcp_poses(namespace["tracker"].binding.q(namespace["data"]))
    for side in ("left", "right"):
        assert np.allclose(tcp[side].translation, namespace["up"][side].translation, atol=1e-3)
