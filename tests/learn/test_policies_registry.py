"""The policy registry's entries: what every place that depends on a kind asks of it."""

import dataclasses

import pytest
import torch

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.forms import POSE, VECTOR
from kinbi.learn.policies.base import KINDS, POSE_KINDS, Policy, PolicyConfig, config_from_name
from kinbi.learn.policies.config import OPTION_FIELDS, SHARED_FIELDS
from kinbi.learn.policies.diffusion import DIFFUSION, DiffusionPolicy
from kinbi.learn.policies.flow_matching import FlowMatchingPolicy
from kinbi.learn.policies.kind import PolicyKind
from kinbi.learn.policies.registry import (
    build_policy,
    policy_kind,
    register_policy,
    registered_kinds,
)

SIZES = {"obs_dim": 5, "action_dim": 14, "poses": 3, "features": 2}
TINY = dict(d_emb=16, heads=2, layers=1, obs_horizon=2, pred_horizon=3)


def _policy(kind: str) -> Policy:
    torch.manual_seed(0)
    return build_policy(PolicyConfig(kind=kind, **TINY), SIZES)


def test_the_built_in_kinds_derive_from_the_registry_in_the_thesis_order():
    assert KINDS == ("dp", "fm", "actionflow", "noipa") == registered_kinds()[:4]
    assert POSE_KINDS == ("actionflow", "noipa")
    assert [type(_policy(k)) for k in ("dp", "fm")] == [DiffusionPolicy, FlowMatchingPolicy]
    for kind in KINDS:
        entry = policy_kind(kind)
        assert entry.name == kind and entry.form is (POSE if kind in POSE_KINDS else VECTOR)
    labels = [(policy_kind(k).label, policy_kind(k).short_label) for k in KINDS]
    assert labels == [("DP", "DP"), ("FM", "FM"), ("ActionFlow", "AF"), ("noIPA", "noIPA")]
    assert len({policy_kind(k).colour for k in KINDS}) == 4


def test_entries_say_what_depends_on_the_kind():
    assert [policy_kind(k).checks_obs_layout for k in KINDS] == [True, True, False, False]
    assert [policy_kind(k).native_sampler for k in KINDS] == [True, True, True, True]
    # DP and FM left TorchScript for the C sampler after results were cached: their
    # evaluations name it in their keys, ActionFlow's and noIPA's (always C) do not
    assert [policy_kind(k).keys_sampler for k in KINDS] == [True, True, False, False]
    assert [policy_kind(k).options for k in KINDS] == [("obs_frames",)] * 2 + \
        [("ipa", "noise"), ("noise",)]
    assert set(SHARED_FIELDS) | set(OPTION_FIELDS) == \
        {f.name for f in dataclasses.fields(PolicyConfig)}
    assert OPTION_FIELDS == ("ipa", "noise", "obs_frames")


@pytest.mark.parametrize("kind", KINDS)
def test_param_groups_are_the_optimiser_groups_of_each_kind(kind):
    """Diffusion Policy: the denoiser at 1e-3, then its observation encoder at 1e-6; the
    others one group at 1e-4. Every parameter once, in parameter order within a group."""
    policy = _policy(kind)
    groups = policy.param_groups()
    params = list(policy.parameters())
    if kind == "dp":
        encoder = list(policy.net.obs_in.parameters())
        assert [g["weight_decay"] for g in groups] == [1e-3, 1e-6]
        assert groups[1]["params"] == encoder and len(encoder) == 4
        assert groups[0]["params"] == [p for p in params if all(p is not e for e in encoder)]
    else:
        assert [g["weight_decay"] for g in groups] == [1e-4]
        assert groups[0]["params"] == params
    assert sum(len(g["params"]) for g in groups) == len(params)
    torch.optim.AdamW(groups, lr=1e-4)  # valid groups for the trainer's optimiser


def test_token_counts_of_the_bare_benchmark_twin():
    T_o, T_p, N = TINY["obs_horizon"], TINY["pred_horizon"], SIZES["poses"]
    assert [_policy(k).token_count() for k in KINDS] == [T_p + T_o + 1] * 2 + \
        [2 * T_p + N * T_o] * 2


def test_model_identity_holds_the_fields_the_kind_reads():
    for kind in KINDS:
        tcp = {"obs_frames": "tcp"} if "obs_frames" in policy_kind(kind).options else {}
        fields = PolicyConfig(kind=kind, ipa="thesis", noise="thesis", **tcp).model_fields()
        assert set(fields) - set(SHARED_FIELDS) == set(policy_kind(kind).options)
    # the values of models trained before an option existed stay out of the identity
    assert "ipa" not in PolicyConfig(kind="actionflow", ipa="points").model_fields()
    assert "noise" not in PolicyConfig(kind="noipa", noise="tcp").model_fields()
    assert "obs_frames" not in PolicyConfig(kind="dp", obs_frames="world").model_fields()
    assert config_from_name("actionflow[ipa=points,noise=thesis]").model_fields()["noise"] \
        == "thesis"
    with pytest.raises(ConfigError, match="is not ipa=... or noise=... or obs_frames=..."):
        config_from_name("fm[layers=2]")


def test_registration_refuses_bad_entries_and_unknown_kinds():
    with pytest.raises(ConfigError, match="already registered"):
        register_policy(DIFFUSION)
    with pytest.raises(ConfigError, match="not a Policy class"):
        register_policy(PolicyKind("x1", torch.nn.Linear, DIFFUSION.build, label="x",
                                   short_label="x", colour="k"))
    with pytest.raises(ConfigError, match="options must be"):
        register_policy(PolicyKind("x2", DiffusionPolicy, DIFFUSION.build, label="x",
                                   short_label="x", colour="k", options=("d_emb",)))
    assert "x1" not in registered_kinds() and "x2" not in registered_kinds()
    with pytest.raises(UnknownNameError, match="unknown policy 'bc'; valid: actionflow, "):
        PolicyConfig(kind="bc")
    with pytest.raises(UnknownNameError, match="actionflow"):
        policy_kind("bc")
