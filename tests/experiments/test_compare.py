"""Two runs of a study compared step by step name the first step whose outputs differ."""

import copy

from kinbi.experiments.compare import DIFFERS, SAME, compare_runs, first_difference, main


def test_identical_runs_agree_and_a_changed_weight_is_named_first(invariance_run, tmp_path):
    rows = compare_runs(invariance_run, invariance_run)
    assert rows and all(r.verdict == SAME for r in rows)
    assert [r.kind for r in rows][:2] == ["collect", "train"]
    other = copy.deepcopy(invariance_run)
    other["models"][0]["weights_sha256"] = "0" * 64
    for e in other["episodes"]:  # downstream of the model: its rollouts differ too
        e["outputs_sha256"] = "1" * 64
    first = first_difference(compare_runs(invariance_run, other))
    assert first.kind == "train" and first.verdict == DIFFERS
    import json

    (tmp_path / "a.json").write_text(json.dumps(invariance_run))
    (tmp_path / "b.json").write_text(json.dumps(other))
    assert main([str(tmp_path / "a.json"), str(tmp_path / "a.json")]) == 0
    assert main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 1
