"""The policy registry and the data forms: every kind has one class and one form."""

import pytest

from kinbi.errors import UnknownNameError
from kinbi.learn.forms import FORMS, POSE, VECTOR, get_form
from kinbi.learn.policies.base import KINDS, POSE_KINDS, PolicyConfig
from kinbi.learn.policies.registry import POLICIES, build_policy, data_form, policy_kind


def test_every_kind_is_registered_with_its_class_and_form():
    assert set(KINDS) <= set(POLICIES)  # (a test may have registered a kind of its own)
    for kind in KINDS:
        entry = policy_kind(kind)
        assert entry.cls.form == entry.form.name
        assert entry.form is (POSE if kind in POSE_KINDS else VECTOR)


def test_forms_name_their_env_action_mode():
    assert set(FORMS) == {"vector", "pose"}
    assert (VECTOR.action_mode, POSE.action_mode) == ("delta", "pose")
    assert VECTOR.stat_keys == ["action", "action_poses", "obs"]
    assert POSE.stat_keys == ["action", "action_poses", "obs_poses", "obs_features"]


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(UnknownNameError, match="pose, vector"):
        get_form("image")
    with pytest.raises(UnknownNameError, match="actionflow"):
        policy_kind("bc")


@pytest.mark.parametrize("kind", KINDS)
def test_built_policy_is_of_the_registered_class(kind):
    config = PolicyConfig(kind=kind, d_emb=16, heads=2, layers=1)
    sizes = {"obs_dim": 5, "action_dim": 14, "poses": 3, "features": 2}
    policy = build_policy(config, sizes)
    assert type(policy) is policy_kind(kind).cls
    assert data_form(policy) is data_form(kind)
