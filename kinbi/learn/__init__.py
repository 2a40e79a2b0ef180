"""Learning from demonstrations: training windows, normalisation, policies, evaluation.

``load_policy(path)`` (:mod:`kinbi.learn.policy_api`) loads a checkpoint with LeRobot's
inference methods (``select_action``, ``predict_action_chunk``, ``reset``); it is imported
on first use, so ``import kinbi.learn`` stays light.
"""

__all__ = ["load_policy"]


def __getattr__(name: str):
    if name == "load_policy":
        from kinbi.learn.policy_api import load_policy

        return load_policy
    raise AttributeError(f"module 'kinbi.learn' has no attribute {name!r}")
