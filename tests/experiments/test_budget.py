"""The budget preset: a fixed CPU time per model, the thesis's demonstrations, the chosen
recipe; and a ci-sized run of exactly that path, end to end."""

from __future__ import annotations

from dataclasses import replace

import pytest

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments import get_study
from kinbi.experiments.cache import StepCache
from kinbi.experiments.compute import COMPILED_STEP_SECONDS
from kinbi.experiments.plan import Cell, Plan
from kinbi.experiments.presets import (
    BUDGET_LONG_SECONDS,
    BUDGET_SHORT_SECONDS,
    BUDGET_TRAIN,
    CI_POLICY,
    SAME_TASK,
    budget_cell,
)
from kinbi.experiments.schedule import run_plan
from kinbi.experiments.steps import train_config
from kinbi.learn.policies.base import KINDS


def _seconds(cell, settings=BUDGET_TRAIN) -> float:
    batch = cell.settings(settings).batch_size
    return cell.step_budget * COMPILED_STEP_SECONDS[(cell.policy, 8, batch)]


def test_budget_sanity_cells_and_their_cpu_time():
    plan = get_study("sanity").plan("budget", ())
    short = [c for c in plan.cells if c.task in ("lift", "handover_simple", "place_ball")]
    long = [c for c in plan.cells if c not in short]
    assert len(short) == 3 * 4 * 3 and {c.seed for c in short} == {0, 1, 2}
    assert len(long) == 4 * 2 and {c.policy for c in long} == {"actionflow", "noipa"}
    assert all(BUDGET_SHORT_SECONDS - 1 < _seconds(c) <= BUDGET_SHORT_SECONDS for c in short)
    assert all(BUDGET_LONG_SECONDS - 1 < _seconds(c) <= BUDGET_LONG_SECONDS for c in long)
    assert plan.collect == dict(thesis.TRAIN_DEMOS_SANITY)
    assert plan.eval_episodes == 50 and plan.eval_seed == 100_000 and plan.train.compile
    assert plan.train.ema_power > 0  # the fixed EMA
    assert [(c.task, c.policy) for c in short[:12]] == [  # seed 0 of the whole table first
        (t, p) for t in ("lift", "handover_simple", "place_ball") for p in KINDS]
    names = {c.policy: c.name for c in plan.cells}
    assert names == {"dp": "dp[lr=0.001]", "fm": "fm[lr=0.001]",
                     "actionflow": "actionflow[batch_size=32]",
                     "noipa": "noipa[batch_size=32]"}
    # the invariance study evaluates the same lift models (shared through the cache)
    inv = get_study("invariance").plan("budget", ())
    assert set(inv.cells) == {c for c in plan.cells if c.task == "lift"}
    assert [e.label for e in inv.evals][:2] == ["lift", "lift_rotated"]


def test_budget_sample_efficiency_is_pick_place_at_three_ks():
    plan = get_study("sample_efficiency").plan("budget", ())
    assert {(c.task, c.policy, c.demos) for c in plan.cells} == {
        ("pick_place", p, k) for p in ("actionflow", "noipa") for k in (16, 64, 100)}


def test_ci_sized_budget_run_end_to_end(tmp_path, lift2):
    """The budget path at ci size: a cell from a CPU time, the budget recipe (compiled
    loss, EMA warm-up) on a tiny network, collected, trained, evaluated through the cache."""
    settings = replace(BUDGET_TRAIN, batch_size=32, policy=CI_POLICY)
    cell = budget_cell("lift", "fm", 2, 0, 0.2, settings)
    assert cell.step_budget == int(0.2 / COMPILED_STEP_SECONDS[("fm", 8, 32)])
    plan = Plan("sanity", "budget", "ci-sized budget smoke run", {"lift": 2}, (cell,),
                (SAME_TASK,), 2, train=settings)
    config = train_config(cell, settings, lift2, tmp_path / "probe")
    assert config.compile and config.ema_power == 0.75 and config.batch_size == 32
    assert config.lr == 1e-3  # FM's budget recipe
    datasets, models, chosen, evals = run_plan(plan, StepCache(tmp_path / "out"))
    record = models[cell].record
    assert record["steps"] >= cell.step_budget and record["final_ema_loss"] > 0
    result = evals[(cell, "train_task")].record
    assert result["episodes"] == 2 and len(result["success"]) == 2


@pytest.mark.parametrize("study", ["sanity", "sample_efficiency", "invariance", "recipe"])
def test_budget_plans_are_sized_for_a_laptop(study):
    plan = get_study(study).plan("budget", ())
    hours = sum(_seconds(c) if c.step_budget and study != "recipe" else 0
                for c in plan.cells) / 3600
    assert hours <= 36 and plan.description


def test_budget_base_is_the_recipe_studys_base_compiled():
    from kinbi.experiments.variants import BASE_TRAIN

    assert BUDGET_TRAIN == replace(BASE_TRAIN, compile=True)


def test_budget_recipes_are_what_the_recipe_study_chose_on_the_short_tasks():
    """BUDGET_RECIPES is chosen_recipes' pick on the committed lift and handover_simple
    results (validation seeds only); FM follows DP, noIPA follows ActionFlow."""
    from pathlib import Path

    from kinbi.experiments.presets import BUDGET_KINDS_OF, BUDGET_RECIPES
    from kinbi.experiments.recipe import chosen_recipes
    from kinbi.experiments.report import merged_results
    from kinbi.experiments.variants import variant

    payload = merged_results(Path(__file__).parents[2] / "docs" / "results", "recipe")
    assert payload is not None
    short = {"lift", "handover_simple"}
    payload = {"results": [r for r in payload["results"] if r["task"] in short],
               "models": [m for m in payload["models"] if m["task"] in short]}
    assert {m["task"] for m in payload["models"]} == short
    chosen = chosen_recipes(payload)
    for kind, recipe in BUDGET_RECIPES.items():
        study_kind = BUDGET_KINDS_OF[kind]
        assert budget_cell("lift", study_kind, 1, 0, 60.0).name == chosen[study_kind]
        assert budget_cell("lift", kind, 1, 0, 60.0).name.partition("[")[2] == \
            chosen[study_kind].partition("[")[2]
        assert variant(recipe).applies_to(kind)


def test_budget_cell_refuses_a_recipe_its_policy_cannot_take():
    from kinbi.errors import ConfigError, UnknownNameError

    with pytest.raises(ConfigError, match="actionflow does not read"):
        budget_cell("lift", "actionflow", 1, 0, 60.0, recipe="tcpobs")
    with pytest.raises(UnknownNameError, match="unknown recipe 'b16'"):
        budget_cell("lift", "dp", 1, 0, 60.0, recipe="b16")


def test_trainings_run_in_the_plans_order_of_cells_across_tasks(tmp_path):
    """Seed by seed as the plan lists them, not task by task as the data lands: with one
    worker, lift seed 0, then handover_simple seed 0, then lift seed 1."""
    from kinbi.experiments.presets import CI_TRAIN

    cells = (Cell("lift", "fm", 1, 0, epochs=1), Cell("handover_simple", "fm", 1, 0, epochs=1),
             Cell("lift", "fm", 1, 1, epochs=1))
    plan = Plan("sanity", "ci", "order", {"lift": 1, "handover_simple": 1}, cells,
                (SAME_TASK,), 1, train=CI_TRAIN)
    cache = StepCache(tmp_path / "out")
    _, models, _, _ = run_plan(plan, cache)
    trained = [key for kind, key in cache.executed if kind == "train"]
    assert trained == [models[c].key for c in cells]


def test_the_part_with_every_seed_wins_over_its_seed_0_part(tmp_path):
    """bench/table_runs.sh names a seed subset's JSON ``...-seeds0.json``: it sorts before
    the same part with every seed, whose rows then replace its rows in the report."""
    import json

    from kinbi.experiments.report import merged_results

    def part(name: str, seeds: list[int], successes: int) -> None:
        row = {"task": "lift", "policy": "dp", "demos": 1000, "setup": "train_task",
               "successes": successes, "seeds": len(seeds)}
        models = [{"task": "lift", "policy": "dp", "demos": 1000, "seed": s} for s in seeds]
        (tmp_path / name).write_text(json.dumps({"study": "sanity", "preset": "budget",
                                                 "results": [row], "models": models}))

    part("sanity-budget-lift-place_ball-seeds0.json", [0], 50)
    part("sanity-budget-lift-place_ball.json", [0, 1, 2], 148)
    merged = merged_results(tmp_path, "sanity", "budget")
    assert merged is not None
    assert [r["successes"] for r in merged["results"]] == [148]
    assert sorted(m["seed"] for m in merged["models"]) == [0, 1, 2]
