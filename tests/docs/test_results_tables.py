"""docs/results.md's tables are generated from the committed study JSONs (docs/results/):
regenerating them changes nothing, and `kinbi experiment report` refuses unmeasured cells."""

import json
import shutil
from pathlib import Path

import pytest

from kinbi.cli import main
from kinbi.experiments.report import NOT_RUN, tables_from, update_document

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_committed_tables_match_the_committed_jsons():
    text = (DOCS / "results.md").read_text()
    tables = tables_from(DOCS / "results")
    assert text.count("<!-- kinbi-table: ") >= 3
    assert update_document(text, tables) == text, \
        "docs/results.md is stale: run `kinbi experiment report docs/results --doc " \
        "docs/results.md --partial`"


def test_report_merges_parts_and_fails_on_missing_cells(tmp_path, capsys):
    shutil.copy(DOCS / "results" / "sanity-cpu-handover_simple.json", tmp_path)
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
