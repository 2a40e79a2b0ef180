"""The task registry: names said once (by the class), variants, the catalogue found without
a list, prompts on the task classes."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import kinbi.tasks.catalog
from kinbi.errors import ConfigError, UnknownNameError
from kinbi.tasks import list_tasks, make_task, register_task, task_prompt
from kinbi.tasks.catalog.lift import ROTATED_TRANSFORM, LiftTask
from kinbi.tasks.registry import TASKS


@pytest.fixture
def registry(monkeypatch):
    """The task registry, restored after the test (its registrations forgotten)."""
    monkeypatch.setattr(TASKS, "_entries", dict(TASKS._entries))
    return TASKS


def test_every_catalogue_module_is_found_and_registers_its_tasks():
    catalogue = Path(kinbi.tasks.catalog.__file__).parent
    files = {f"kinbi.tasks.catalog.{p.stem}" for p in catalogue.glob("*.py")
             if p.stem != "__init__"}
    modules = {entry.task.__module__ for name, entry in TASKS.items()
               if entry.task.__module__.startswith("kinbi.tasks.catalog.")}
    assert files == modules and len(files) == 8
    assert {"lift", "lift_rotated", "handover", "handover_simple", "hinged_bin", "peg_in_hole",
            "pick_place", "place_ball", "quad_insert", "transport"} <= set(list_tasks())


def test_names_come_from_the_class_and_variants_from_a_second_registration(registry):
    for name, entry in registry.items():
        if entry.task.__module__.startswith("kinbi.tasks.catalog."):
            assert entry.task.name == name or entry.transform is not None, name
    rotated = registry.get("lift_rotated")
    assert rotated.task is LiftTask and rotated.transform is ROTATED_TRANSFORM
    assert registry.get("lift").transform is None

    class Shifted(LiftTask):
        name = "lift_shifted_test"

    assert register_task(Shifted) is Shifted and "lift_shifted_test" in list_tasks()
    shift = pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0]))
    register_task(Shifted, name="lift_shifted_twice_test", transform=shift)
    env = make_task("lift_shifted_twice_test", global_transform=shift)
    assert np.allclose(env.config.global_transform.translation, [0.2, 0.0, 0.0])
    assert isinstance(env.task, Shifted)


def test_bad_registrations_are_refused(registry):
    with pytest.raises(ConfigError, match="already registered"):
        register_task(LiftTask)
    with pytest.raises(ConfigError, match="TaskDef subclass"):
        register_task("cube_lift", LiftTask)
    with pytest.raises(ConfigError, match="TaskDef subclass"):
        register_task(object)

    class Nameless(LiftTask):
        name = ""

    with pytest.raises(ConfigError, match="Nameless has no `name`"):
        register_task(Nameless)
    with pytest.raises(UnknownNameError, match="unknown task 'stack_cubes'; valid: .*lift"):
        task_prompt("stack_cubes")


def test_every_catalogue_task_has_a_prompt():
    for name in list_tasks():
        if TASKS.get(name).task.__module__.startswith("kinbi.tasks.catalog."):
            text = task_prompt(name)
            assert isinstance(text, str) and text.endswith(".") and len(text) > 20, name
    assert task_prompt("lift_rotated") == task_prompt("lift")
