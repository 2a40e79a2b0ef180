"""noIPA: ActionFlow's model with plain multi-head attention (thesis section 8.5, figure 8.10).

The same pose tokens, flow, loss and sampler as ActionFlow
(:class:`~kinbi.learn.policies.actionflow.ActionFlowPolicy`); its encoder blocks are
:class:`~kinbi.learn.nets.blocks.MHABlock`, which ignore the tokens' frames, so every token
gets an MLP embedding of its absolute pose added to its features before the first block.
The network is therefore not invariant to a global transform of the scene: the thesis's
ablation of IPA.
"""

from __future__ import annotations

from kinbi.learn.nets.blocks import MHABlock
from kinbi.learn.policies.actionflow import ActionFlowPolicy
from kinbi.learn.policies.config import PolicyConfig
from kinbi.learn.policies.kind import PolicyKind


def attention_block(config: PolicyConfig) -> MHABlock:
    """noIPA's encoder block: post-norm multi-head self-attention and MLP."""
    return MHABlock(config.d_emb, config.heads, dropout=config.dropout)


def build_noipa(config: PolicyConfig, sizes: dict[str, int]) -> ActionFlowPolicy:
    """noIPA for a pose dataset's sizes (``poses``, ``features``): plain attention blocks,
    with the pose embedding."""
    return ActionFlowPolicy(config, sizes["poses"], sizes["features"], block=attention_block,
                            pose_embedding=True)


NOIPA = PolicyKind("noipa", ActionFlowPolicy, build_noipa, label="noIPA", short_label="noIPA",
                   colour="#2ca02c", options=("noise",), native_sampler=True)
"""noIPA's registry entry."""
