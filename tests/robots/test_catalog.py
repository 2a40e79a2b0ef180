"""The built-in catalogue, the registries it fills and the cross-arm set read from its notes."""

import dataclasses

import pytest

import kinbi.robots.catalog as catalog
from kinbi.errors import ConfigError, UnknownNameError
from kinbi.robots import get_arm as get_arm_from_package
from kinbi.robots.catalog.ur import UR5
from kinbi.robots.cross_arm import cross_arm_rigs, rig_notes
from kinbi.robots.gripper import GRIPPERS, get_gripper, list_grippers
from kinbi.robots.spec import ARMS, ArmNotes, ArmSpec, arm_notes, get_arm, list_arms, register_arm


def test_every_catalogue_module_is_found_and_registers_its_arms():
    assert set(catalog.FAMILIES) == {"grippers", "panda", "ur", "xarm", "z1"}
    assert list_arms() == ["panda", "ur5", "xarm7", "z1", "z1_tool"]
    assert list_grippers() == ["panda_hand"]
    assert get_arm("ur5") is UR5 is get_arm_from_package("ur5") is ARMS.get("ur5")
    assert get_gripper("panda_hand") is GRIPPERS.get("panda_hand") is UR5.gripper_mount.gripper


def test_the_cross_arm_set_is_the_transfer_studys():
    """The transfer study's setups (and so its cache keys) come from the notes: today's set,
    in today's order."""
    from kinbi.experiments.transfer import ARMS as TRANSFER_ARMS

    assert cross_arm_rigs() == ("ur5", "xarm7", "z1", "panda+ur5") == TRANSFER_ARMS
    assert not arm_notes("panda").cross_arm and not arm_notes("z1_tool").cross_arm


def test_notes_of_a_rig():
    z1 = rig_notes("z1")
    assert z1.expert_seeds["pick_place"] == 2 and "quad_insert" in z1.unsolved
    assert rig_notes("panda+ur5") == ArmNotes() == rig_notes("panda")
    with pytest.raises(UnknownNameError, match="unknown robot 'kuka'"):
        rig_notes("panda+kuka")


def test_register_arm_refuses_a_second_name_and_keeps_notes(monkeypatch):
    import kinbi.robots.spec as spec

    list_arms()  # entry points loaded first, so that restoring keeps them
    monkeypatch.setattr(ARMS, "_entries", dict(ARMS._entries))  # this test's additions go
    monkeypatch.setattr(spec, "_NOTES", dict(spec._NOTES))
    spare = dataclasses.replace(get_arm("panda"), name="panda_spare")
    assert register_arm(spare, notes=ArmNotes(cross_arm=True)) is spare
    assert arm_notes("panda_spare").cross_arm and "panda_spare" in cross_arm_rigs()
    with pytest.raises(ConfigError, match="robot 'panda_spare' is already registered"):
        register_arm(spare)
    with pytest.raises(ConfigError, match="takes an ArmSpec"):
        register_arm("panda_spare")
    ARMS.register("bare", dataclasses.replace(spare, name="bare"))  # a hook's way: no notes
    assert arm_notes("bare") == ArmNotes()


@pytest.mark.parametrize("notes, message", [
    ({"expert_seeds": {"lift": -1}}, "ints >= 0"),
    ({"expert_seeds": {"lift": 1}, "unsolved": {"lift": "far"}}, "'lift' has an expert seed"),
    ({"mixed_rig_left": "panda"}, "only for an arm in the cross-arm set"),
])
def test_notes_refuse_what_cannot_hold(notes, message):
    with pytest.raises(ConfigError, match=message):
        ArmNotes(**notes)


def test_the_notes_are_not_part_of_an_arms_description():
    """An arm's fingerprint (every ArmSpec field: evaluation cache keys) holds no notes."""
    names = {f.name for f in dataclasses.fields(ArmSpec)}
    assert not names & {f.name for f in dataclasses.fields(ArmNotes)}
