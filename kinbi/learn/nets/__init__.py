"""Network building blocks of the policies (attention blocks over pose tokens)."""

from kinbi.learn.nets.blocks import IPABlock, MHABlock
from kinbi.learn.nets.ipa import InvariantPointAttention

__all__ = ["IPABlock", "InvariantPointAttention", "MHABlock"]
