"""Network building blocks of the policies (attention blocks over pose tokens)."""

from kinbi.learn.nets.ipa import InvariantPointAttention, IPABlock, MHABlock

__all__ = ["IPABlock", "InvariantPointAttention", "MHABlock"]
