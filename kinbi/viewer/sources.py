"""What drives the viewed episode: the expert, a policy checkpoint, a stored demo, or a person.

A source starts an episode (:meth:`Source.start`) and advances it one 20 Hz control step
at a time (:meth:`Source.step`), and draws what it intends over the scene
(:meth:`Source.draw`): the PoseTargets of the step, and its own layer — an expert's plan and
current waypoint, a policy's predicted chunk. It also says what it fixes of the env (a
dataset: its task, backend and arm) and how the banner names it. The expert,
the policy and teleoperation step the physics through the env's PoseTracker; a dataset
source restores stored states instead (exact playback, any frame reachable by
:meth:`DatasetSource.seek`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np

from kinbi.errors import ConfigError, KinbiError
from kinbi.ik.targets import PoseTargets, targets_to_delta
from kinbi.tasks.base import BimanualTask

if TYPE_CHECKING:
    from kinbi.learn.runner import PolicyRunner
    from kinbi.tasks.expert import ExpertStep, Waypoint, WaypointExpert
    from kinbi.viewer.overlays import Overlays

SOURCES = ("expert", "policy", "dataset", "teleop")


class Outcome(NamedTuple):
    """Result of one :meth:`Source.step`.

    Attributes:
        stepped: the state advanced (False when the episode had already ended).
        done: the episode is over (success, horizon, a failed waypoint, end of a demo).
        success: the task's success criterion holds.
        reason: why it ended without success ('' otherwise).
    """

    stepped: bool
    done: bool
    success: bool
    reason: str = ""


class Source(abc.ABC):
    """Drives one episode at a time in a :class:`BimanualTask` (see the module docstring)."""

    kind: ClassVar[str]
    action_mode: str = "delta"
    """The env's action mode this source needs (``delta`` or ``pose``)."""
    pose_limits: str = "none"
    """The env's limits on pose targets (a pose policy's: the thesis's, as in evaluation)."""
    task: str | None = None
    """The task this source is bound to (a checkpoint's or dataset's), or None for any."""
    teleoperated: ClassVar[bool] = False
    """A person drives it through the gizmos (shown, recordable, never auto-advanced)."""
    fixed: ClassVar[dict[str, str]] = {}
    """Settings (``task``, ``backend``) this source fixes, each with the reason a change is
    refused."""
    predictions: int = 0
    """Chunks (or plans) produced so far (an overlay redraws when this changes)."""

    @abc.abstractmethod
    def start(self, env: BimanualTask, seed: int) -> None:
        """Begin the episode ``seed`` in ``env``."""

    @abc.abstractmethod
    def step(self, env: BimanualTask) -> Outcome:
        """Advance one control step."""

    def targets(self, env: BimanualTask) -> PoseTargets | None:
        """The PoseTargets being tracked now."""
        return env.last_targets

    def env_settings(self, task: str, backend: str, arm: str) -> tuple[str, str, str]:
        """(task, backend, arm) of the env this source runs in, given the viewer's."""
        return task, backend, arm

    def describe(self, task: str, seed: int) -> str:
        """What the banner says the episode is (``lift · expert · seed 3``)."""
        return f"{task} · {self.kind} · seed {seed}"

    def draw(self, overlays: Overlays, env: BimanualTask, episode: int) -> None:
        """Draw the PoseTargets and this source's own layer; ``episode`` (a counter of
        started episodes) keys what is drawn once per episode. This base draws no layer of
        its own: no waypoints, no chunk."""
        overlays.show_targets(self.targets(env))
        overlays.show_plan(None)
        overlays.show_chunk(None)


class ExpertSource(Source):
    """The task's waypoint expert (:meth:`WaypointExpert.steps`), plan check included."""

    kind = "expert"

    def __init__(self) -> None:
        self._expert: WaypointExpert | None = None
        self._env: BimanualTask | None = None
        self._steps: Iterator[ExpertStep] | None = None
        self.plan: list[Waypoint] | None = None
        """The plan (waypoints) of the episode, once the first step made it."""
        self.waypoint: Waypoint | None = None
        """The waypoint of the last step."""

    def start(self, env: BimanualTask, seed: int) -> None:
        from kinbi.tasks.expert import WaypointExpert

        if env is not self._env or self._expert is None:
            self._expert, self._env = WaypointExpert(env), env
        env.reset(seed=seed)  # shown before the first step; the expert resets the same way
        env.last_targets = None
        self._steps = self._expert.steps(seed)
        self.plan = self.waypoint = None
        self.predictions += 1

    def step(self, env: BimanualTask) -> Outcome:
        if self._steps is None:
            raise RuntimeError("ExpertSource.step before start")
        try:
            s = next(self._steps)
        except StopIteration as stop:
            episode = stop.value
            return Outcome(False, True, episode.success, episode.reason)
        self.plan, self.waypoint = s.plan, s.waypoint
        if s.terminated or s.truncated:
            self._steps = iter(())  # the generator's return value is not needed any more
            return Outcome(True, True, s.terminated,
                           "" if s.terminated else f"horizon reached at waypoint {s.index}"
                           f" ({s.waypoint.name})")
        return Outcome(True, False, False)

    def draw(self, overlays: Overlays, env: BimanualTask, episode: int) -> None:
        """The PoseTargets and the plan's waypoints, the current one larger (the trail is
        sent once per episode)."""
        overlays.show_targets(self.targets(env))
        overlays.show_plan(self.plan, episode, self.waypoint)
        overlays.show_chunk(None)


class PolicySource(Source):
    """A trained policy from a checkpoint directory, run by :class:`PolicyRunner`."""

    kind = "policy"

    def __init__(self, checkpoint: Path, action_horizon: int | None = None,
                 device: str = "cpu") -> None:
        from kinbi.learn.checkpoint import CheckpointError, load_policy
        from kinbi.learn.inference import make_sampler
        from kinbi.learn.policies.registry import data_form
        from kinbi.learn.pretrained import resolve_checkpoint

        checkpoint = resolve_checkpoint(checkpoint)  # pretrained:NAME: the shipped one
        if not checkpoint.is_dir():
            raise CheckpointError(f"{checkpoint}: no such checkpoint directory")
        self.checkpoint = checkpoint
        self.bundle = load_policy(checkpoint)
        self.sampler = make_sampler(self.bundle.policy, device)
        self.task = self.bundle.env_args["task"]
        form = data_form(self.bundle.policy)
        self.action_mode = form.action_mode
        self.pose_limits = "thesis" if form.limits_poses else "none"
        self.action_horizon = action_horizon
        self._runner: PolicyRunner | None = None
        self._env: BimanualTask | None = None
        self.chunk: list[PoseTargets] | None = None
        """The last predicted chunk (T_p PoseTargets)."""

    def start(self, env: BimanualTask, seed: int) -> None:
        from kinbi.learn.runner import PolicyRunner

        if env is not self._env or self._runner is None:
            self._runner = PolicyRunner(self.bundle, env, seed, self.action_horizon,
                                        self.sampler)
            self._env = env
        env.reset(seed=seed)
        env.last_targets = None
        self._runner.reset(seed)
        self.chunk = None

    def step(self, env: BimanualTask) -> Outcome:
        runner = self._runner
        if runner is None:
            raise RuntimeError("PolicySource.step before start")
        predicts = not runner.plan
        action = runner.act()
        if predicts:
            self.chunk = runner.last_chunk
            self.predictions += 1
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        return Outcome(True, done, bool(info["success"]),
                       "horizon reached" if truncated else "")

    def draw(self, overlays: Overlays, env: BimanualTask, episode: int) -> None:
        """The PoseTargets and the predicted chunk (redrawn at each prediction)."""
        overlays.show_targets(self.targets(env))
        overlays.show_plan(None)
        overlays.show_chunk(self.chunk, self.predictions)


class DatasetSource(Source):
    """Playback of one stored demo: ``seek(t)`` restores the state before action t
    (t = T: the final state); ``step`` moves one frame on.

    Attributes:
        path: the dataset file.
        episodes: number of demos in it.
        episode: index of the demo shown (demos in seed order).
        seed: that demo's episode seed.
        frame: the frame shown, 0 … T.
    """

    kind = "dataset"
    fixed: ClassVar[dict[str, str]] = {
        "task": "a dataset's task is fixed; choose another source first",
        "backend": "a dataset replays with the backend it was recorded with"}

    def __init__(self, path: Path, episode: int = 0) -> None:
        from kinbi.data.store import demo_names, env_args, open_every_member, reading

        self.path = Path(path)
        with reading(self.path) as f:
            self.env_args = env_args(f)
            self.names = demo_names(f)
            open_every_member(f["data"])  # a damaged one is refused before serving
        self.episodes = len(self.names)
        self.task = self.env_args.get("task")
        self.load(episode)

    def load(self, episode: int) -> None:
        """Read demo number ``episode`` (0 … episodes − 1)."""
        from kinbi.data.store import reading

        if not 0 <= episode < self.episodes:
            raise ConfigError(
                f"{self.path}: episode {episode} is out of range; the dataset has "
                f"{self.episodes} episode{'s' if self.episodes != 1 else ''}"
                + (f" (0 … {self.episodes - 1})" if self.episodes else ""))
        with reading(self.path) as f:
            g = f["data"][self.names[episode]]
            self.states = np.vstack([g["states"][()], g["final_state"][()][None]])
            self.action_poses = g["action_poses"][()]
            self.seed = int(g.attrs["seed"])
            self.rewards = g["rewards"][()]
        self.episode = episode
        self.frame = 0

    @property
    def length(self) -> int:
        """T, the number of actions of the demo (frames 0 … T)."""
        return len(self.action_poses)

    def start(self, env: BimanualTask, seed: int) -> None:
        self.seek(env, 0)

    def seek(self, env: BimanualTask, frame: int) -> None:
        """Show frame ``frame`` (clamped to 0 … T)."""
        self.frame = int(np.clip(frame, 0, self.length))
        env.set_state(self.states[self.frame])

    def step(self, env: BimanualTask) -> Outcome:
        if self.frame >= self.length:
            return Outcome(False, True, self._success())
        self.seek(env, self.frame + 1)
        done = self.frame >= self.length
        return Outcome(True, done, done and self._success())

    def _success(self) -> bool:
        return bool(len(self.rewards) and self.rewards[-1] > 0)

    def targets(self, env: BimanualTask) -> PoseTargets | None:
        t = min(self.frame, self.length - 1)
        return PoseTargets.from_array(self.action_poses[t]) if self.length else None

    def env_settings(self, task: str, backend: str, arm: str) -> tuple[str, str, str]:
        """The demo's own task, backend and arm (exact playback), whatever the viewer's."""
        if self.task is None:
            raise KinbiError(f"{self.path}: the dataset names no task")
        return self.task, self.env_args["backend"], self.env_args["arm"]

    def describe(self, task: str, seed: int) -> str:
        return (f"{self.task} · demo {self.episode} of {self.episodes} (seed {self.seed}) · "
                f"frame {self.frame}/{self.length}")


class TeleopSource(Source):
    """A person in the browser: each step tracks the PoseTargets that ``read_targets``
    returns (the gizmos), as the delta action toward them clipped to [-1, 1] per value
    (at most 5 cm and 0.5 rad per axis and step), so that what is stored replays exactly.

    Attributes:
        last_action: the delta action of the last step (A,), what a recording stores.
    """

    kind = "teleop"
    teleoperated = True

    def __init__(self, read_targets: Callable[[], PoseTargets]) -> None:
        self.read_targets = read_targets
        self.last_action: np.ndarray | None = None

    def start(self, env: BimanualTask, seed: int) -> None:
        env.reset(seed=seed)
        env.last_targets = None
        self.last_action = None

    def action(self, env: BimanualTask) -> np.ndarray:
        """The delta action toward the current gizmo targets."""
        full = np.clip(targets_to_delta(self.read_targets(), env.tcp_poses()), -1.0, 1.0)
        return env.delta_action(full)

    def step(self, env: BimanualTask) -> Outcome:
        action = self.action(env)
        _, _, terminated, truncated, info = env.step(action)
        self.last_action = action
        return Outcome(True, terminated or truncated, bool(info["success"]),
                       "horizon reached" if truncated else "")

    def targets(self, env: BimanualTask) -> PoseTargets | None:
        return self.read_targets()
