"""Study plans at every preset: sizes, thesis settings, bad input."""

from __future__ import annotations

import pytest

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.experiments import PRESETS, STUDIES, get_study
from kinbi.experiments import thesis_results as thesis
from kinbi.experiments.plan import Cell, EvalSetup, TrainSettings
from kinbi.experiments.runner import select_seeds


@pytest.mark.parametrize("name", sorted(STUDIES))
@pytest.mark.parametrize("preset", PRESETS)
def test_every_study_has_every_preset(name, preset):
    plan = get_study(name).plan(preset, ())
    assert plan.study == name and plan.preset == preset and plan.description
    assert plan.cells and plan.evals
    if preset == "ci":
        assert len(plan.collect) == 1 and set(plan.collect.values()) == {2}
        assert plan.eval_episodes == 2 and {c.epochs for c in plan.cells} == {1}
        assert plan.train.batch_size == 16
    plan.to_json()


def test_thesis_presets_follow_the_thesis():
    sanity = get_study("sanity").plan("thesis", ())
    assert len(sanity.cells) == 7 * 4 * 5 and sanity.keep_seeds == 3
    assert sanity.eval_episodes == 100 and sanity.train.lr == 1e-4
    assert {(c.task, c.epochs) for c in sanity.cells} == set(thesis.EPOCHS_SANITY.items())
    assert {c.demos for c in sanity.cells if c.task == "transport"} == {500}
    eff = get_study("sample_efficiency").plan("thesis", ())
    assert len(eff.cells) == 3 * 4 * 6 * 3 and eff.keep_seeds is None
    assert {c.epochs for c in eff.cells if c.task == "pick_place" and c.demos < 1000} == {1500}
    # the 1 000-demo models are the sanity check's: same cells, shared through the cache
    assert {c for c in eff.cells if c.demos == 1000} <= set(sanity.cells)
    inv = get_study("invariance").plan("thesis", ())
    assert set(inv.cells) <= set(sanity.cells)
    assert [e.label for e in inv.evals][:2] == ["lift", "lift_rotated"]


def test_cpu_invariance_is_the_known_good_setting():
    plan = get_study("invariance").plan("cpu", ())
    epochs = {c.name: c.epochs for c in plan.cells}
    assert epochs == {"dp": 300, "fm": 300, "actionflow": 70, "noipa": 100,
                      "actionflow[noise=thesis]": 70,
                      "actionflow[ipa=points,pose_limits=none]": 70}
    assert [plan.limits(c) for c in plan.cells] == ["none", "none", "thesis", "thesis",
                                                    "thesis", "none"]
    assert {(c.demos, c.seed) for c in plan.cells} == {(100, 0)}
    assert plan.train.lr == 5e-4 and plan.eval_episodes == 100
    # lift and lift_rotated at 100 rollouts, the two further transforms at 50
    assert [(e.label, e.episodes) for e in plan.evals] == [
        ("lift", None), ("lift_rotated", None), ("T(0 -0.35 0 -90)", 50),
        ("T(0.1 0.1 0 45)", 50)]


def test_transforms_replace_the_extra_ones():
    setups = (EvalSetup.from_text("0.1 -0.2 0 30"),)
    plan = get_study("invariance").plan("cpu", setups)
    assert [e.label for e in plan.evals] == ["lift", "lift_rotated", "T(0.1 -0.2 0 30)"]
    assert plan.evals[2].transform == (0.1, -0.2, 0.0, 30.0)
    assert plan.evals[2].episodes == 50


@pytest.mark.parametrize("text", ["1 2 3", "a b c d", "", "1 2 3 4 5"])
def test_bad_transform(text):
    with pytest.raises(ConfigError, match="x y z yaw_deg"):
        EvalSetup.from_text(text)


def test_unknown_names():
    with pytest.raises(UnknownNameError,
                       match="valid: invariance, recipe, sample_efficiency, sanity"):
        get_study("robustness")
    with pytest.raises(UnknownNameError, match="valid: budget, ci, cpu, thesis"):
        get_study("sanity").plan("gpu", ())


def test_cell_needs_one_training_length():
    with pytest.raises(ConfigError):
        Cell("lift", "fm", 10, 0)
    with pytest.raises(ConfigError):
        Cell("lift", "fm", 10, 0, epochs=5, step_budget=100)


def test_warmup_is_short_on_short_runs():
    settings = TrainSettings(warmup_epochs=5)
    assert [settings.warmup(e) for e in (1, 2, 9, 55, 300, 3000)] == [0, 1, 1, 2, 5, 5]


def test_periodic_evaluation_interval():
    assert TrainSettings().eval_every(400) == 0
    assert TrainSettings(periodic_eval_episodes=10).eval_every(400) == 40
    assert TrainSettings(periodic_eval_episodes=10).eval_every(5) == 1


def test_best_seeds_are_selected_by_periodic_evaluation():
    class Model:
        def __init__(self, rate):
            self.record = {"best": {"success_rate": rate}}

    plan = get_study("invariance").plan("thesis", ())
    rates = {0: 0.5, 1: 0.9, 2: 0.1, 3: 0.9, 4: 0.7}
    models = {c: Model(rates[c.seed]) for c in plan.cells}
    chosen = select_seeds(plan, models)
    assert len(chosen) == 4 * 3
    assert {c.seed for c in chosen} == {1, 3, 4}


def test_a_subset_keeps_the_cells_of_the_full_plan():
    full = get_study("sanity").plan("cpu", ())
    part = full.subset(("place_ball",), ("fm", "noipa"))
    assert [(c.task, c.policy) for c in part.cells] == [("place_ball", "fm"),
                                                        ("place_ball", "noipa")]
    assert set(part.cells) <= set(full.cells)  # same settings, so the same cache keys
    assert part.collect == {"place_ball": 100} and "only tasks place_ball" in part.description
    assert full.subset() is full


def test_a_seed_subset_keeps_those_seeds_and_refuses_where_seeds_are_chosen():
    full = get_study("sanity").plan("budget", ())
    first = full.subset(("lift",), (), (0,))
    assert {c.seed for c in first.cells} == {0} and len(first.cells) == 4
    assert set(first.cells) <= set(full.cells) and "only tasks lift and seeds 0" \
        in first.description
    with pytest.raises(ConfigError, match="no seed 7; it has: 0, 1, 2"):
        full.subset((), (), (7,))
    with pytest.raises(ConfigError, match="best 3 seeds"):  # the thesis keeps 3 of 5 seeds
        get_study("sanity").plan("thesis", ()).subset((), (), (0,))


def test_variant_cells_train_their_variant_and_are_named_by_it(tmp_path):
    from kinbi.data.collect import CollectConfig, collect
    from kinbi.experiments.plan import Cell, Plan
    from kinbi.experiments.steps import train_config

    collect(CollectConfig("lift", 1, tmp_path / "d.hdf5"), progress=False)
    plain = Cell("lift", "actionflow", 1, 0, epochs=1)
    points = Cell("lift", "actionflow", 1, 0, epochs=1, variant=(("ipa", "points"),),
                  pose_limits="none")
    assert (plain.name, points.name) == ("actionflow", "actionflow[ipa=points,pose_limits=none]")
    configs = [train_config(c, get_study("sanity").plan("ci").train, tmp_path / "d.hdf5",
                            tmp_path / "o").policy for c in (plain, points)]
    assert [c.ipa for c in configs] == ["thesis", "points"]
    assert "ipa" in configs[0].model_fields() and "ipa" not in configs[1].model_fields()
    with pytest.raises(ConfigError, match="two cells of one name"):
        Plan("x", "ci", "", {"lift": 1}, (plain, plain), (EvalSetup("lift"),), 1)
