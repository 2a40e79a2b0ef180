"""The guide's example policy is executed as written, so docs/adding-a-policy.md cannot rot:
its file registers a new kind, which kinbi's trainer trains and which then acts."""

import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np

from kinbi.learn.policies.registry import POLICIES, build_policy, data_form, policy_kind

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "adding-a-policy.md"
KIND = "chunk_mlp"


def _blocks() -> list[str]:
    code = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)
    assert len(code) == 2, "the guide should hold two python blocks: the file, its use"
    return code


def _load_example() -> None:
    if KIND in POLICIES:
        return
    module = types.ModuleType("chunk_mlp_example")
    exec(compile(_blocks()[0], str(GUIDE), "exec"), module.__dict__)


def test_the_file_registers_a_kind_that_every_kind_lookup_knows():
    from kinbi.experiments.figures import colour, label
    from kinbi.experiments.report import short_label
    from kinbi.learn.policies.base import PolicyConfig

    _load_example()
    entry = policy_kind(KIND)
    assert data_form(KIND).name == "vector"
    assert (label(KIND), short_label(KIND), colour(KIND)) == ("chunk MLP", "MLP", "#7f7f7f")
    config = PolicyConfig(kind=KIND, d_emb=32, ipa="points", noise="thesis")
    assert "ipa" not in config.model_fields() and "noise" not in config.model_fields()
    policy = build_policy(config, {"obs_dim": 5, "action_dim": 14})
    assert type(policy) is entry.cls
    groups = policy.param_groups()
    assert len(groups) == 1 and groups[0]["weight_decay"] == 1e-4
    assert len(groups[0]["params"]) == len(list(policy.parameters()))


def test_the_guide_trains_and_acts(tmp_path, monkeypatch):
    _load_example()
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_blocks()[1], str(GUIDE), "exec"), scope)
    run = tmp_path / "runs" / "chunk_mlp-lift"
    meta = json.loads((run / "policy.json").read_text())
    assert meta["kind"] == KIND and meta["config"]["d_emb"] == 32
    assert scope["trained"]["steps"] > 0 and np.isfinite(scope["trained"]["final_loss"])
    action = scope["action"]
    assert action.shape == (14,) and np.isfinite(action).all()
    result = scope["result"]  # one whole episode rolled out by its own (eager) step
    assert result["episodes"] == 1 and result["sampler"] == "eager"
    assert result["control_steps"] == result["lengths"][0] > 0


def test_an_entry_point_brings_the_kind_to_a_fresh_process(tmp_path):
    """A package of one's own, installed (a dist-info with the guide's entry point): a new
    interpreter, as a worker process or the ``kinbi`` command is, knows its kind."""
    package = tmp_path / "my_package"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "chunk_mlp.py").write_text(_blocks()[0])
    info = tmp_path / "my_package-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-package\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        '[kinbi.policies]\nchunk_mlp = my_package.chunk_mlp\n')
    probe = ("from kinbi.learn.policies.base import PolicyConfig\n"
             "from kinbi.learn.policies.registry import policy_kind\n"
             f"print(PolicyConfig(kind={KIND!r}).kind, policy_kind({KIND!r}).label)\n")
    path = os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         env=os.environ | {"PYTHONPATH": path}, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [KIND, "chunk", "MLP"]
