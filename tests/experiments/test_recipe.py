"""The recipe study: cells that differ in their training settings, at a fixed CPU budget,
rolled out on validation seeds apart from the reported evaluation seeds."""

from __future__ import annotations

import pytest
from test_experiment_studies import check_outputs

from kinbi.errors import ConfigError
from kinbi.experiments import run_study
from kinbi.experiments.compute import STEP_SECONDS, budget_steps
from kinbi.experiments.plan import Cell, TrainSettings
from kinbi.experiments.recipe import (
    BASE_TRAIN,
    LONG_VARIANTS,
    VALIDATION_SEED,
    VARIANTS,
    plan,
)
from kinbi.experiments.steps import train_config


def test_ci_recipe_end_to_end(ci_out):
    r = run_study("recipe", "ci", ci_out)
    check_outputs(ci_out, r, "recipe")
    names = {m["policy"]: m["batch_size"] for m in r["models"]}
    assert names == {"fm": 16, "fm[batch_size=8]": 8, "actionflow": 16,
                     "actionflow[batch_size=8]": 8}
    # the smaller batch takes more steps over the same epoch
    steps = {m["policy"]: m["steps"] for m in r["models"]}
    assert steps["fm[batch_size=8]"] >= 2 * steps["fm"] - 1
    seeds = {(e["policy"], e["setup"]): e["seeds"] for e in r["episodes"]}
    assert seeds[("fm", "validation")] == [VALIDATION_SEED, VALIDATION_SEED + 1]
    assert seeds[("fm", "train_task")] == [100_000, 100_001]


def test_every_model_gets_the_same_cpu_time():
    p = plan("cpu")
    # every variant for dp; all but tcpobs (obs_frames: a vector policy's) for actionflow;
    # on the long task the LONG_VARIANTS at three times the CPU time
    assert len(p.cells) == 2 * (2 * len(VARIANTS) - 1) + 2 * len(LONG_VARIANTS) - 1
    assert {c.task for c in p.cells} == {"lift", "handover_simple", "transport"}
    tcp = [c for c in p.cells if ("obs_frames", "tcp") in c.variant]
    assert [(c.task, c.name) for c in tcp] == [(t, "dp[obs_frames=tcp]")
                                               for t in ("lift", "handover_simple",
                                                         "transport")]
    for cell in p.cells:
        settings = cell.settings(p.train)
        t_p = dict(cell.variant).get("pred_horizon", 8)
        seconds = cell.step_budget * STEP_SECONDS[(cell.policy, t_p, settings.batch_size)]
        budget = 1800 if cell.task == "transport" else 600
        assert budget - 1 < seconds <= budget, cell
    by_name = {c.name: c.step_budget for c in p.cells if c.task == "lift"}
    assert by_name["dp[batch_size=32]"] > 3 * by_name["dp"]
    assert by_name["dp[ema_power=0.0]"] == by_name["dp"]
    assert by_name["dp[obs_frames=tcp]"] == by_name["dp"]  # DP's step cost
    assert [e.seed for e in p.evals] == [VALIDATION_SEED, None]


def test_cell_training_fields_reach_the_run(tmp_path, lift2):
    cell = Cell("lift", "dp", 2, 0, epochs=1, train=(("batch_size", 8), ("lr", 3e-4),
                                                     ("ema_power", 0.0)))
    config = train_config(cell, TrainSettings(batch_size=16, lr=1e-3), lift2, tmp_path)
    assert (config.batch_size, config.lr, config.ema_power) == (8, 3e-4, 0.0)
    assert cell.name == "dp[batch_size=8,lr=0.0003,ema_power=0.0]"
    plain = train_config(Cell("lift", "dp", 2, 0, epochs=1), BASE_TRAIN, lift2, tmp_path)
    assert plain.ema_power == 0.75 and plain.lr == 5e-4
    with pytest.raises(ConfigError, match="may set the training fields"):
        Cell("lift", "dp", 2, 0, epochs=1, train=(("epochs", 3),))


def test_unmeasured_step_costs_are_refused():
    assert budget_steps("dp", 8, 32, 60.0) == int(60.0 / STEP_SECONDS[("dp", 8, 32)])
    with pytest.raises(ConfigError, match="kinbi bench train"):
        budget_steps("dp", 8, 256, 60.0)


def test_a_study_links_its_runs_for_tensorboard(ci_out):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_study("recipe", "ci", ci_out)
    links = sorted(p.name for p in (ci_out / "tensorboard").iterdir())
    assert "lift-fm[batch_size=8]-K2-seed0" in links and "lift-actionflow-K2-seed0" in links
    acc = EventAccumulator(str(ci_out / "tensorboard" / "lift-fm[batch_size=8]-K2-seed0"))
    acc.Reload()
    assert acc.Scalars("train/loss")


def test_pretrained_policies_are_copied_from_a_studys_cache(ci_out, tmp_path):
    import json

    from kinbi.errors import KinbiError
    from kinbi.experiments.pretrained import build
    from kinbi.learn.checkpoint import load_policy

    run_study("recipe", "ci", ci_out)
    cell = {"study": "recipe", "preset": "ci", "task": "lift", "policy": "fm", "seed": 0}
    [path] = build(ci_out, catalogue={"fm-lift-ci": cell}, into=tmp_path)
    record = json.loads((path / "provenance.json").read_text())
    assert record["success"]["episodes"] == 2 and record["steps"] > 0
    assert load_policy(path).policy.config.kind == "fm"
    with pytest.raises(KinbiError, match="no finished noipa"):
        build(ci_out, catalogue={"x": dict(cell, policy="noipa")}, into=tmp_path)


def test_the_figure_draws_cells_that_solved_every_episode(tmp_path):
    """The JSONs written before wilson_interval's ends were exact hold an upper end a hair
    below 1 at 30/30 and 50/50: the figure's whiskers are clipped at zero length
    (matplotlib refuses negative ones)."""
    from kinbi.experiments.figures import recipe_figure
    from kinbi.learn.evaluate import wilson_interval

    rows = [{"task": "lift", "policy": policy, "setup": setup, "mean": float(solved),
             "wilson95": [wilson_interval(n * solved, n)[0],
                          0.9999999999999999 if solved else wilson_interval(0, n)[1]]}
            for policy, solved in (("actionflow", True), ("actionflow[lr=0.001]", False))
            for setup, n in (("train_task", 50), ("validation", 30))]
    assert rows[0]["wilson95"][1] < rows[0]["mean"]  # the case that broke the figure
    out = recipe_figure(rows, tmp_path / "recipe.png", "recipe")
    assert out.stat().st_size > 1000


def test_a_variant_is_made_only_for_the_policies_that_read_its_fields():
    from kinbi.experiments.recipe import cells_for
    from kinbi.experiments.variants import Variant

    tcp = Variant("tcpobs", policy=(("obs_frames", "tcp"),))
    assert [tcp.applies_to(k) for k in ("dp", "fm", "actionflow", "noipa")] == \
        [True, True, False, False]
    assert Variant("ta4", policy=(("action_horizon", 4),)).applies_to("noipa")
    cells = cells_for(("lift",), ("dp", "actionflow"), (Variant("base"), tcp),
                      {"lift": 10}, 60.0, BASE_TRAIN)
    assert [c.name for c in cells] == ["dp", "dp[obs_frames=tcp]", "actionflow"]


def test_the_choice_is_made_on_validation_seeds_only():
    """Highest mean validation rate over the tasks where every trained recipe has one,
    among the recipes compared on all of them; ties to more steps, then to base;
    evaluation rates play no part."""
    from kinbi.experiments.recipe import chosen_recipes

    def rows(task, policy, val, ev, steps):
        return ([{"task": task, "policy": policy, "setup": "validation", "mean": val},
                 {"task": task, "policy": policy, "setup": "train_task", "mean": ev}],
                {"task": task, "policy": policy, "steps": steps})

    def payload(parts):
        return {"results": [r for p in parts for r in p[0]], "models": [p[1] for p in parts]}
    short = [rows("lift", "dp", 0.9, 1.0, 100), rows("lift", "dp[lr=0.001]", 1.0, 0.5, 100),
             rows("lift", "dp[batch_size=32]", 1.0, 0.5, 400),
             rows("handover_simple", "dp", 1.0, 1.0, 100),
             rows("handover_simple", "dp[lr=0.001]", 1.0, 1.0, 100),
             rows("handover_simple", "dp[batch_size=32]", 0.9, 1.0, 400),
             rows("lift", "actionflow", 1.0, 1.0, 10),
             rows("lift", "actionflow[lr=0.001]", 1.0, 1.0, 10)]
    # dp: lr 1e-3 averages 1.0 over lift and handover, b32 0.95, base 0.95; actionflow: a
    # tie in rate and steps goes to base
    assert chosen_recipes(payload(short)) == {"dp": "dp[lr=0.001]", "actionflow": "actionflow"}
    # the long task landed with two of the recipes: they are the candidates, over 3 tasks
    long = [rows("transport", "dp", 0.6, 0.0, 50), rows("transport", "dp[batch_size=32]",
                                                        0.2, 0.9, 200)]
    assert chosen_recipes(payload(short + long))["dp"] == "dp"  # 0.83 against 0.7
    # a task some of whose recipes lack a validation rate does not count
    partial = payload(short + long)
    partial["results"] = [r for r in partial["results"]
                          if (r["task"], r["policy"]) != ("transport", "dp")]
    assert chosen_recipes(partial)["dp"] == "dp[lr=0.001]"
