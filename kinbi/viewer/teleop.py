"""Teleoperation from the browser: a transform gizmo per end-effector, gripper commands, and
recording demonstrations into a dataset in the ``kinbi collect`` layout.

Dragging a gizmo moves that arm's PoseTarget; :class:`~kinbi.viewer.sources.TeleopSource`
steps the env toward it through the env's own PoseTracker (joint limits and, with the
``ik`` backend, collision avoidance hold), as a delta action, so that the stored episode
(states, delta actions, action poses, observations) replays bit for bit under
``kinbi dataset verify``. The file's ``env_args`` carry ``"source": "teleop"``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import viser

from kinbi.data.records import EpisodeRecord
from kinbi.data.store import DatasetWriter
from kinbi.errors import ConfigError
from kinbi.ik.targets import ArmTarget, PoseTargets
from kinbi.robots.rig import SIDES
from kinbi.sim.lie import matrix_to_quat, pose
from kinbi.tasks.base import BimanualTask

TELEOP_SOURCE = "teleop"
"""The ``source`` entry of a teleoperated dataset's ``env_args``."""


def teleop_env_args(env: BimanualTask, task: str) -> dict:
    """``env_args`` of a teleoperated dataset: those of ``kinbi collect`` plus the source."""
    from kinbi.data.collect import CollectConfig

    args = CollectConfig(task, 1, Path("unused.hdf5"), backend=env.tracker.backend.name,
                         arm=env.config.arm).env_args()
    args["source"] = TELEOP_SOURCE
    return args


class Gizmos:
    """One transform gizmo per arm (``/teleop/<side>``) and a gripper command per arm.

    The gizmo poses are the targets: :meth:`targets` reads them (a browser drags them, a
    script sets ``gizmos.handles[side].position`` / ``.wxyz``).
    """

    def __init__(self, server: viser.ViserServer, scale: float = 0.18):
        self.handles = {s: server.scene.add_transform_controls(
            f"/teleop/{s}", scale=scale, depth_test=False, visible=False) for s in SIDES}
        self.gripper = dict.fromkeys(SIDES, -1.0)

    def place(self, tcp: dict[str, pin.SE3], gripper: dict[str, float] | None = None) -> None:
        """Put each gizmo at the given TCP pose (and set the gripper commands)."""
        for s in SIDES:
            h = self.handles[s]
            h.position = tcp[s].translation
            h.wxyz = matrix_to_quat(tcp[s].rotation)
        if gripper is not None:
            self.gripper.update(gripper)

    def show(self, visible: bool) -> None:
        for h in self.handles.values():
            h.visible = visible

    def targets(self) -> PoseTargets:
        """The PoseTargets the gizmos and gripper buttons describe."""
        arms = []
        for s in SIDES:
            h = self.handles[s]
            arms.append(ArmTarget(pose(np.asarray(h.position, dtype=float),
                                       np.asarray(h.wxyz, dtype=float)), self.gripper[s]))
        return PoseTargets(*arms)


class TeleopRecorder:
    """Collects one teleoperated episode step by step and appends it to a dataset.

    Attributes:
        path: the dataset file (created, or appended to if it holds teleoperated data of the
            same task, backend and arm).
        seed: the episode seed of the recording (the env was reset with it).
        steps: control steps recorded so far.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.seed: int | None = None
        self._states: list[np.ndarray] = []
        self._obs: list[dict[str, np.ndarray]] = []
        self._actions: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._rewards: list[float] = []
        self._model_xml = ""
        self._layout: dict = {}
        self.final_state: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return len(self._actions)

    @property
    def active(self) -> bool:
        return self.seed is not None

    def free_seed(self, seed: int) -> int:
        """The first seed >= ``seed`` that the dataset does not hold yet."""
        taken: set[int] = set()
        if self.path.exists():
            from kinbi.data.replay import info

            taken = set(info(self.path)["seeds"])
        while seed in taken:
            seed += 1
        return seed

    def begin(self, env: BimanualTask, seed: int) -> None:
        """Start recording the episode that ``env`` was just reset to with ``seed``."""
        self.discard()
        self.seed = int(seed)
        self._model_xml = env.model_xml()
        self._layout = env.state_layout()

    def before(self, env: BimanualTask) -> None:
        """Call before each recorded step: the state and observation the action sees."""
        self._states.append(env.get_state())
        self._obs.append(env.observe())

    def after(self, env: BimanualTask, action: np.ndarray, success: bool) -> None:
        """Call after each recorded step with the delta action it consumed."""
        targets = env.last_targets
        if targets is None:
            raise RuntimeError("TeleopRecorder.after: the env has not stepped since its reset")
        self._actions.append(np.asarray(action, dtype=float).copy())
        self._poses.append(targets.to_array())
        self._rewards.append(float(success))
        self.final_state = env.get_state()

    def record(self) -> EpisodeRecord:
        """The recorded episode as an :class:`EpisodeRecord`."""
        if not self.steps:
            raise ConfigError("nothing recorded yet: step the episode while recording")
        if self.seed is None:
            raise ConfigError("no recording begun: begin() it before the steps")
        assert self.final_state is not None  # after() sets it with every step
        T = self.steps
        dones = np.zeros(T, dtype=bool)
        dones[-1] = True
        obs = {k: np.stack([o[k] for o in self._obs]) for k in self._obs[0]}
        return EpisodeRecord(seed=self.seed, states=np.array(self._states),
                             final_state=self.final_state, actions=np.array(self._actions),
                             action_poses=np.array(self._poses), obs=obs,
                             rewards=np.array(self._rewards), dones=dones,
                             success=bool(self._rewards[-1] > 0), model_xml=self._model_xml,
                             state_layout=self._layout)

    def save(self, env_args: dict) -> EpisodeRecord:
        """Append the recording to the dataset (crash-safe, via :class:`DatasetWriter`) and
        forget it; returns what was written."""
        record = self.record()
        with DatasetWriter(self.path, env_args) as writer:
            writer.add(record)
            writer.finalize()
        self.discard()
        return record

    def discard(self) -> None:
        """Forget the recording (nothing is written)."""
        self.seed = None
        self._states, self._obs, self._actions, self._poses, self._rewards = [], [], [], [], []
        self.final_state = None
