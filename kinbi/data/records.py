"""One demonstration as arrays: what a dataset stores per episode (thesis sections 6.2, 7.2).

States and actions are the record; observations are stored too but can always be
recomputed from the states (``kinbi dataset verify`` does, and extraction derives other
observation sets from them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinbi.tasks.base import BimanualTask
from kinbi.tasks.expert import WaypointExpert


@dataclass
class EpisodeRecord:
    """A recorded episode of T control steps.

    Attributes:
        seed: the episode seed (``env.reset(seed=seed)`` regenerates it).
        states: (T, D) env states (:meth:`BimanualTask.get_state`) before each action.
        final_state: (D,) the state after the last action.
        actions: (T, A) the delta actions the env consumed (A = 14, or 12 without grippers).
        action_poses: (T, 2, 8) per arm the PoseTargets they mapped to: position, wxyz
            quaternion, gripper.
        obs: key → (T, ...) observations before each action.
        rewards, dones: (T,) per step.
        success: the task's criterion held at the end.
        model_xml: MJCF of the episode's scene.
        state_layout: where params, physics, tracker and step count sit in a state.
    """

    seed: int
    states: np.ndarray
    final_state: np.ndarray
    actions: np.ndarray
    action_poses: np.ndarray
    obs: dict[str, np.ndarray]
    rewards: np.ndarray
    dones: np.ndarray
    success: bool
    model_xml: str
    state_layout: dict[str, list[int]]

    @property
    def num_samples(self) -> int:
        return len(self.actions)


@dataclass(frozen=True)
class FailedEpisode:
    """An expert episode that did not succeed (not stored; counted with its reason)."""

    seed: int
    reason: str


def record_expert_episode(env: BimanualTask, expert: WaypointExpert,
                          seed: int) -> EpisodeRecord | FailedEpisode:
    """Run the expert on episode ``seed`` and record it, or report why it failed."""
    episode = expert.rollout(seed, record=True)
    if not episode.success:
        return FailedEpisode(seed, episode.reason)
    # record=True: the expert recorded every array
    assert episode.states is not None and episode.actions is not None
    assert episode.action_poses is not None and episode.observations is not None
    assert episode.rewards is not None
    T = episode.length
    dones = np.zeros(T, dtype=bool)
    dones[-1] = True  # the expert stops at success
    return EpisodeRecord(seed=seed, states=episode.states[:-1], final_state=episode.states[-1],
                         actions=episode.actions, action_poses=episode.action_poses,
                         obs=episode.observations, rewards=episode.rewards, dones=dones,
                         success=True, model_xml=env.model_xml(),
                         state_layout=env.state_layout())
