"""docs/results.md's tables are generated from the committed study JSONs (docs/results/):
regenerating them changes nothing, and `kinbi experiment report` refuses unmeasured cells."""

import json
import shutil
from pathlib import Path

import pytest

from kinbi.cli import main
from kinbi.experiments.report import NOT_RUN, tables_from, update_document

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.mark.parametrize("doc", ["results.md", "policies.md"])
def test_committed_tables_match_the_committed_jsons(doc):
    text = (DOCS / doc).read_text()
    tables = tables_from(DOCS / "results")
    assert text.count("<!-- kinbi-table: ") >= (3 if doc == "results.md" else 1)
    assert update_document(text, tables) == text, \
        f"docs/{doc} is stale: run `kinbi experiment report docs/results --doc " \
        f"docs/{doc} --partial`"


def test_report_merges_parts_and_fails_on_missing_cells(tmp_path, capsys):
    old = DOCS / "results" / "superseded" / "sanity-cpu-handover_simple-xeon-2026-12-14.json"
    shutil.copy(old, tmp_path / "sanity-cpu-handover_simple.json")
    assert main(["experiment", "report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cells without a JSON" in err and err.count("\n") == 1
    assert main(["experiment", "report", str(tmp_path), "--partial"]) == 0
    out = capsys.readouterr().out
    handover = next(line for line in out.splitlines() if line.startswith("| `handover_simple`"))
    assert NOT_RUN not in handover and "0.90 (18/20; 0.70-0.97)" in handover
    # a second part of the same study adds its cells; one of another preset is ignored
    part = json.loads((tmp_path / "sanity-cpu-handover_simple.json").read_text())
    for r in part["results"]:
        r["task"] = "lift"
    (tmp_path / "sanity-cpu-lift.json").write_text(json.dumps(part))
    other = dict(part, preset="ci")
    (tmp_path / "sanity-ci-lift.json").write_text(json.dumps(other))
    lift = next(line for line in tables_from(tmp_path)["sanity"].splitlines()
                if line.startswith("| `lift`"))
    assert NOT_RUN not in lift
    doc = tmp_path / "doc.md"
    doc.write_text("x\n<!-- kinbi-table: sanity -->\nold\n<!-- /kinbi-table -->\ny\n")
    assert main(["experiment", "report", str(tmp_path), "--doc", str(doc), "--partial"]) == 0
    assert "old" not in doc.read_text() and "| `lift` |" in doc.read_text()
    assert doc.read_text().startswith("x\n") and doc.read_text().endswith("y\n")
    with pytest.raises(Exception, match="has no end"):
        update_document("<!-- kinbi-table: sanity -->\n", {"sanity": ""})


def test_figures_and_the_evidence_of_cells_below_the_thesis(tmp_path):
    from kinbi.experiments.report import below_thesis_table, loss_drop, merged_results

    assert main(["experiment", "report", str(DOCS / "results"), "--partial",
                 "--figures", str(tmp_path)]) == 0
    for name in ("sanity.png", "sanity-loss.png", "invariance.png", "transfer.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert loss_drop([[s, 1.0] for s in range(1, 11)]) == 0.0
    assert abs(loss_drop([[s, 2.0 if s <= 8 else 1.0] for s in range(1, 11)]) - 0.5) < 1e-12
    assert loss_drop([[1, 1.0]]) is None
    sanity = merged_results(DOCS / "results", "sanity")
    table = below_thesis_table(sanity)
    lift_dp = next(line for line in table.splitlines() if line.startswith("| `lift` | DP"))
    assert "2/20" in lift_dp and "cup raised 0 cm (not lifted) (14)" in lift_dp
    for r in sanity["results"]:  # exactly the cells whose interval lies below the thesis
        below = r["thesis"] is not None and r["wilson95"][1] < r["thesis"]["min"]
        name = {"dp": "DP", "fm": "FM", "noipa": "noIPA", "actionflow": "AF"}[r["policy"]]
        assert (f"| `{r['task']}` | {name} |" in table) == below, (r["task"], name)


def test_all_successes_never_fall_below_a_thesis_rate_of_one():
    """n of n reaches the thesis's 1.00 even where the JSON's interval was written a hair
    below 1 (wilson_interval before its ends were exact); 45 of 50 does not."""
    from kinbi.experiments.report import below_thesis_table

    def row(policy, successes):
        return {"task": "lift", "policy": policy, "demos": 1000, "successes": successes,
                "rollouts": 50, "wilson95": [0.9, 0.9999999999999999],
                "thesis": {"mean": 1.0, "min": 1.0, "max": 1.0}}

    table = below_thesis_table({"results": [row("fm", 50), row("dp", 45)]})
    assert "| `lift` | DP |" in table and "| `lift` | FM |" not in table


def test_failure_reasons_are_bucketed_by_their_numbers():
    from collections import Counter

    from kinbi.experiments.report import _grouped

    grouped = _grouped(Counter({"pins 238.7 mm off their holes": 2,
                                "pins 201.0 mm off their holes": 1,
                                "pins 50.4 mm off their holes": 1, "pins 4.0 mm off": 1,
                                "pins 629.0 mm off their holes": 1,
                                "cup raised 0.0 cm of 10": 3, "cup raised 5.5 cm of 10": 1,
                                "ball not in the box": 2}))
    assert grouped == {"pins 200-500 mm off their holes": 3,
                       "pins 50-100 mm off their holes": 1, "pins < 10 mm off": 1,
                       "pins >= 500 mm off their holes": 1,
                       "cup raised 0 cm (not lifted)": 3, "cup raised < 10 cm": 1,
                       "ball not in the box": 2}


def test_budget_tables_put_each_budget_model_beside_cpu_and_the_thesis():
    """One row per budget model, matched to the cpu preset and the thesis by kind (the
    budget's names carry their recipe); steps, core-hours and the thesis's step ratio from
    the model records; a K the cpu preset does not plan reads 'not in preset'; a model
    measured on fewer seeds than planned says how many."""
    from kinbi.experiments.budget_report import budget_table
    from kinbi.experiments.compute import COMPILED_STEP_SECONDS, thesis_model_steps
    from kinbi.experiments.report import NOT_IN_PRESET, merged_results

    cpu = merged_results(DOCS / "results", "sanity")
    row = {"task": "lift", "policy": "dp[lr=0.001]", "demos": 1000, "setup": "train_task",
           "mean": 0.96, "min": 0.94, "max": 0.98, "seeds": [0, 1], "successes": 96,
           "rollouts": 100, "wilson95": [0.90, 0.98]}
    models = [{"task": "lift", "policy": "dp[lr=0.001]", "demos": 1000, "seed": s,
               "steps": n} for s, n in ((0, 70000), (1, 72000))]
    long_row = {**row, "task": "transport", "policy": "actionflow[batch_size=32]",
                "demos": 500, "seeds": [0]}  # the one seed the plan trains
    table = budget_table("sanity", cpu, {"results": [row, long_row], "models": models})
    lines = table.splitlines()
    assert len(lines) == 2 + 3 * 4 + 4 * 2  # header, the short tasks x 4, the long x 2
    dp = next(line for line in lines if line.startswith("| `lift` | DP |"))
    cells = [c.strip() for c in dp.split("|")[1:-1]]
    assert cells[3] == "0.99 [0.98-1.00]" and cells[4] == "0.10 (2/20; 0.03-0.30)"
    assert cells[5] == "0.96 [0.94-0.98] (96/100; 0.90-0.98), 2 of 3 seeds so far"
    assert cells[6] == "lr=0.001"
    assert cells[7] == "71,000"
    assert float(cells[8]) == pytest.approx(71000 * COMPILED_STEP_SECONDS[("dp", 8, 128)]
                                            / 3600, abs=0.006)
    assert cells[9] == f"{thesis_model_steps('lift') / 71000:,.0f}x"
    af = next(line for line in lines if line.startswith("| `transport` | AF |"))
    assert "(96/100; 0.90-0.98) |" in af and "so far" not in af
    fm = next(line for line in lines if line.startswith("| `lift` | FM |"))
    assert fm.count(NOT_RUN) == 2  # its budget rate and steps
    c2 = budget_table("sample_efficiency", merged_results(DOCS / "results",
                                                          "sample_efficiency"), None)
    k100 = [line for line in c2.splitlines() if "| 100 |" in line]
    assert len(k100) == 2 and all(NOT_IN_PRESET in line for line in k100)
