"""The thesis's tables as data: complete, self-consistent, and drawn by the figures."""

from __future__ import annotations

import pytest

from kinbi.experiments import figures
from kinbi.experiments import thesis_results as thesis


def _rates():
    for task in thesis.SANITY:
        yield from thesis.SANITY[task].values()
    for per_policy in thesis.SAMPLE_EFFICIENCY.values():
        for per_k in per_policy.values():
            yield from per_k.values()
    for setup in thesis.INVARIANCE.values():
        yield from setup.values()


def test_every_cell_is_present():
    assert set(thesis.SANITY) == set(thesis.SANITY_TASKS)
    for table in (*thesis.SANITY.values(), *thesis.INVARIANCE.values(),
                  *thesis.SAMPLE_EFFICIENCY.values()):
        assert set(table) == set(thesis.POLICIES)
    for per_policy in thesis.SAMPLE_EFFICIENCY.values():
        for per_k in per_policy.values():
            assert tuple(sorted(per_k)) == thesis.SAMPLE_EFFICIENCY_DEMOS
    assert set(thesis.EPOCHS_SANITY) == set(thesis.SANITY_TASKS) == set(thesis.DATASET_STEPS)
    assert set(thesis.EPOCHS_SAMPLE_EFFICIENCY) == set(thesis.SAMPLE_EFFICIENCY_TASKS)


def test_min_mean_max_ordered():
    for r in _rates():
        assert 0.0 <= r.min <= r.mean <= r.max <= 1.0, r


def test_tables_agree_where_the_thesis_reuses_models():
    # C.2's 1 000-demo column and C.3's lift column are C.1's models
    for task, per_policy in thesis.SAMPLE_EFFICIENCY.items():
        for policy, per_k in per_policy.items():
            assert per_k[1000] == thesis.SANITY[task][policy]
    assert thesis.INVARIANCE["lift"] == thesis.SANITY["lift"]


def test_a_few_values_read_off_the_tables():
    assert thesis.SANITY["transport"]["noipa"] == (0.95, 0.93, 0.97)
    assert thesis.SANITY["quad_insert"]["dp"] == (0.33, 0.24, 0.46)
    assert thesis.SAMPLE_EFFICIENCY["pick_place"]["noipa"][64] == (0.66, 0.51, 0.86)
    assert thesis.INVARIANCE["lift_rotated"]["noipa"] == (0.22, 0.05, 0.32)
    assert thesis.EPOCHS_SANITY["transport"] == 3000
    assert thesis.TRAIN_DEMOS_SANITY["transport"] == 500


@pytest.mark.parametrize("study, task, policy, demos, setup, expected", [
    ("sanity", "lift", "fm", 2, "train_task", 1.00),
    ("sample_efficiency", "hinged_bin", "actionflow", 16, "train_task", 0.20),
    ("sample_efficiency", "hinged_bin", "actionflow", 32, "train_task", None),
    ("invariance", "lift", "actionflow", 100, "lift_rotated", 0.99),
    ("invariance", "lift", "actionflow", 100, "T(0 -0.35 0 -90)", None),
])
def test_thesis_rate_lookup(study, task, policy, demos, setup, expected):
    r = thesis.thesis_rate(study, task, policy, demos, setup)
    assert (r is None) if expected is None else r.mean == expected


def test_figures_of_complete_studies(tmp_path):
    """Every task and policy of the thesis drawn beside a (made-up) kinbi measurement."""
    def row(task, policy, demos, setup, r):
        return {"task": task, "policy": policy, "demos": demos, "setup": setup,
                "mean": r.mean / 2, "min": r.min / 2, "max": r.max / 2}

    sanity = [row(t, p, 100, "train_task", r) for t, d in thesis.SANITY.items()
              for p, r in d.items()]
    efficiency = [row(t, p, k, "train_task", per_k[k])
                  for t, d in thesis.SAMPLE_EFFICIENCY.items() for p, per_k in d.items()
                  for k in (4, 16, 64)]
    invariance = [row("lift", p, 100, s, r) for s, d in thesis.INVARIANCE.items()
                  for p, r in d.items()]
    for draw, rows, name in ((figures.sanity_figure, sanity, "a.png"),
                             (figures.sample_efficiency_figure, efficiency, "b.png"),
                             (figures.invariance_figure, invariance, "c.png")):
        path = draw(rows, tmp_path / name, "title")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000


def test_a_figure_of_recipes_draws_each_beside_its_kinds_thesis_rate(tmp_path):
    """The budget preset's policies carry their recipe (``dp[lr=0.001]``): the sanity and
    sample-efficiency figures draw them in their kind's colour, beside its thesis rate,
    labelled with the recipe (a figure of recipe names alone once had no bars at all)."""
    from kinbi.experiments import figures

    names = ["noipa[batch_size=32]", "dp[lr=0.001]", "dp", "actionflow[batch_size=32]"]
    rows = [{"task": "lift", "policy": p, "demos": k, "setup": "train_task", "mean": 0.9,
             "min": 0.8, "max": 1.0} for p in names for k in (16, 64)]
    assert figures._policies(rows, recipes=True) == [
        "dp", "dp[lr=0.001]", "noipa[batch_size=32]", "actionflow[batch_size=32]"]  # its order
    assert figures._policies(rows) == ["dp"]  # 9.3's figures: the thesis's names only
    assert figures.label("dp[lr=0.001]") == figures.label("dp") + " [lr=0.001]"
    assert figures.colour("dp[lr=0.001]") == figures.colour("dp") != "grey"
    for draw in (figures.sanity_figure, figures.sample_efficiency_figure):
        path = draw(rows, tmp_path / f"{draw.__name__}.png", "budget")
        assert path.stat().st_size > 20_000


def test_report_tables(invariance_run):
    from kinbi.experiments.report import (
        NOT_IN_PRESET,
        NOT_RUN,
        invariance_table,
        sample_efficiency_table,
        sanity_table,
    )

    assert sanity_table().count(NOT_RUN) == 7 * 4
    # the cpu preset runs K = 4, 16, 64 of the thesis's six columns; the thesis preset all
    assert sample_efficiency_table().count(NOT_RUN) == 3 * 4 * 3
    assert sample_efficiency_table().count(NOT_IN_PRESET) == 3 * 4 * 3
    thesis_preset = sample_efficiency_table({"preset": "thesis", "results": []})
    assert thesis_preset.count(NOT_RUN) == 3 * 4 * 6 and NOT_IN_PRESET not in thesis_preset
    assert "0.99 [0.98-1.00]" in invariance_table()  # AF on lift_rotated
    table = invariance_table(invariance_run)
    af = next(line for line in table.splitlines() if line.startswith("| AF"))
    assert NOT_RUN not in af and "/2; " in af and "T(0 -0.35 0 -90) kinbi" in table
