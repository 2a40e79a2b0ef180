"""An interrupted collection, for the battery's resume cases."""

import pytest

from kinbi.data.collect import CollectConfig, collect


def interrupt_collection(monkeypatch, out, episodes: int = 3, at: int = 3) -> None:
    """Collect ``episodes`` lift episodes into ``out``, interrupted (KeyboardInterrupt) in
    the ``at``-th: the episodes before it stay in their part files, the file unmerged."""
    from kinbi.data import collect as collect_module

    run_episode, calls = collect_module.run_episode, {"n": 0}

    def interrupted(task, backend, arm, seed):
        calls["n"] += 1
        if calls["n"] == at:
            raise KeyboardInterrupt
        return run_episode(task, backend, arm, seed)

    with monkeypatch.context() as patch:
        patch.setattr(collect_module, "run_episode", interrupted)
        with pytest.raises(KeyboardInterrupt):
            collect(CollectConfig("lift", episodes, out), progress=False)
