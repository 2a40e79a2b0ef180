"""BimanualTask: a gymnasium environment around one task definition.

A task is two pieces composed, not inherited: a :class:`TaskDef` says what is on the table
(objects, randomisation, observations, success, the expert's plan) and
:class:`BimanualTask` runs it — scene building, the rig, the PoseTracker, actions,
observations, state capture — the same way for every task.

Timing: one ``step`` is one 20 Hz control step of 25 physics substeps at 500 Hz.

Actions (``action_mode``, one :mod:`kinbi.ik.actions` object each: ``env.actions``):
    ``delta``: the thesis's delta action, (14,) in [-1, 1] (left then right: Δp̃, Δr̃, g̃;
        (12,) for a task without grippers); values outside are clipped and counted in
        ``info["action_clipped"]``.
    ``pose``: PoseTargets as a (2, 8) array (per arm position, wxyz quaternion, gripper) or a
        :class:`~kinbi.ik.targets.PoseTargets`; with ``pose_limits="thesis"`` a target
        beyond the delta action's range is moved onto it and counted likewise.

Observations: a dict of float64 arrays in the world frame: per arm ``{side}_pos`` (3),
``{side}_quat`` (4, wxyz), ``{side}_gripper`` (1, -1 open … +1 closed), plus the task's
object observations. :meth:`BimanualTask.poses` gives every observed pose as SE(3) with its
features, for pose-based policies.
"""

from __future__ import annotations

import abc
import copy
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.ik.actions import ACTION_MODES, DeltaAction, make_action_mode
from kinbi.ik.backend import TrackerBackend
from kinbi.ik.targets import POSE_LIMITS, PoseTargets
from kinbi.ik.tracker import BACKENDS, PoseTracker
from kinbi.robots.rig import SIDES, BimanualRig, RigKinematics
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.render import OffscreenRenderer
from kinbi.sim.scene import FrictionModel, TableSpec, build_scene
from kinbi.sim.timing import CONTROL_DT  # noqa: F401 (the control period of every task)
from kinbi.tasks.state import check_state
from kinbi.tasks.state import physics_slices as _physics_slices  # noqa: F401 (tests read it)

JOINT_NOISE_DRAWS = 7
"""Normal draws per arm for its initial joint noise, at least (the Panda's joint count): an
arm with fewer joints uses the first of them, so it takes as many numbers from the episode's
random stream as the Panda does, and the objects the task draws next are the same for the
same seed on every arm type of up to seven joints (a paired comparison across arms; an arm
with more joints draws one per joint)."""


class PoseFeature(NamedTuple):
    """An observed pose and the features that go with it (e.g. the gripper state)."""

    T_world: pin.SE3
    features: np.ndarray


@dataclass(frozen=True)
class TaskConfig:
    """Options every task accepts.

    Attributes:
        arm: registered arm type of both arms.
        backend: PoseTracker backend, ``osc`` or ``ik``.
        action_mode: ``delta`` or ``pose``.
        horizon: episode length in control steps (``None``: the task's default).
        joint_noise: std of the Gaussian noise on the initial arm joints [rad].
        global_transform: moves the rig and every task object (the world frame stays).
        pose_limits: ``pose`` actions: ``none`` (a target anywhere) or ``thesis`` (moved
            into the delta action's ±5 cm / ±0.5 rad range around the TCP along the
            geodesic, :func:`~kinbi.ik.targets.limit_targets`; counted in
            ``info["action_clipped"]``).
    """

    arm: str = "panda"
    backend: str = "osc"
    action_mode: str = "delta"
    horizon: int | None = None
    joint_noise: float = 0.02
    global_transform: pin.SE3 = field(default_factory=pin.SE3.Identity)
    pose_limits: str = "none"

    def __post_init__(self) -> None:
        if self.pose_limits not in POSE_LIMITS:
            raise UnknownNameError("pose limits", self.pose_limits, POSE_LIMITS)
        if self.backend not in BACKENDS:
            raise UnknownNameError("tracker backend", self.backend, BACKENDS)
        if self.action_mode not in ACTION_MODES:
            raise UnknownNameError("action mode", self.action_mode, ACTION_MODES)
        if self.horizon is not None and self.horizon < 1:
            raise ConfigError(f"horizon must be >= 1, got {self.horizon}")
        if not self.joint_noise >= 0:
            raise ConfigError(f"joint_noise must be >= 0, got {self.joint_noise}")
        if not isinstance(self.global_transform, pin.SE3):
            raise ConfigError("global_transform must be a pinocchio.SE3")


class TaskDef(abc.ABC):
    """What one task puts on the table and how it is judged (see the module docstring).

    Object poses are drawn in the task frame ``T_world_task`` (the rig frame: identity
    unless a global transform is applied) and mapped to the world through it.
    """

    name: ClassVar[str]
    """The task's registered name (:func:`~kinbi.tasks.registry.register_task` reads it)."""
    prompt: ClassVar[str | None] = None
    """The task as one instruction in words (a LeRobot export's task string)."""
    horizon: ClassVar[int] = 200
    layout: ClassVar[str] = "opposed"
    separation: ClassVar[float] = 1.1
    """Distance between the two arm bases [m] (see ``BimanualRig.make``)."""
    table: ClassVar[TableSpec] = TableSpec()
    friction: ClassVar[FrictionModel] = FrictionModel()
    """Friction cone and impratio of the scene (see :class:`~kinbi.sim.scene.FrictionModel`)."""
    grippers: ClassVar[bool] = True
    """False for tasks whose tools replace the grippers: the fingers stay closed, the action
    has 6 values per arm (12) and the observation no gripper state (thesis section 4.2.3)."""

    params: tuple[float, ...] = ()
    """The current episode's geometry parameters (see :meth:`sample_params`)."""

    def initial_grippers(self) -> dict[str, float]:
        """Gripper command of each arm at reset (-1 open, +1 closed)."""
        g = -1.0 if self.grippers else 1.0
        return {side: g for side in SIDES}

    def sample_params(self, rng: np.random.Generator) -> tuple[float, ...]:
        """Per-episode geometry (e.g. object sizes), drawn before :meth:`randomize`.

        The scene is rebuilt whenever the parameters change; ``()`` (the default) means the
        geometry is fixed. The parameters are part of :meth:`BimanualTask.get_state`.
        """
        return ()

    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's objects to the scene (sized by ``self.params``)."""

    @abc.abstractmethod
    def randomize(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator,
                  T_world_task: pin.SE3) -> None:
        """Place the objects for a new episode (after the arms are set)."""

    @abc.abstractmethod
    def observe(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Object observations in the world frame (float64 arrays)."""

    @abc.abstractmethod
    def poses(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, PoseFeature]:
        """Every observed object pose as SE(3) plus features."""

    @abc.abstractmethod
    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        """Whether the task is solved in the current state."""

    def failure(self, model: mujoco.MjModel, data: mujoco.MjData) -> str:
        """Why the current state is not a success, in a few words (the evaluation's
        per-episode record); tasks name the first condition of :meth:`success` that
        fails, with its measured value."""
        return "not solved"

    @abc.abstractmethod
    def plan(self, env: BimanualTask) -> list:
        """Waypoints of the scripted expert for the episode just reset (see expert.py)."""

    def plans(self, env: BimanualTask) -> list[list]:
        """Alternative plans, best first; the expert runs the first one that passes the
        reachability check. By default the single :meth:`plan`."""
        return [self.plan(env)]


class _Build(NamedTuple):
    """What an environment built when it was made: the geometry params, the compiled model
    and its spec, the task definition as its ``build`` left it (tasks derive sizes from
    their params there) and the rig's Pinocchio kinematics."""

    params: tuple[float, ...]
    model: mujoco.MjModel
    spec: mujoco.MjSpec
    task: TaskDef
    kin: RigKinematics


class BimanualTask(gym.Env):
    """A task definition run as a gymnasium environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}
    # set by _compile (at construction and whenever the task geometry changes)
    model: mujoco.MjModel
    data: mujoco.MjData
    mj_spec: mujoco.MjSpec
    tracker: PoseTracker

    def __init__(self, task: TaskDef, config: TaskConfig = TaskConfig(),
                 render_mode: str | None = None, *, _first: _Build | None = None):
        if render_mode not in (None, "rgb_array"):
            raise UnknownNameError("render mode", str(render_mode), ("rgb_array",))
        self.task = task
        self.config = config
        self.render_mode = render_mode
        self.horizon = config.horizon if config.horizon is not None else task.horizon
        self.rig = BimanualRig.make(config.arm, layout=task.layout,
                                    separation=task.separation).transformed(
            config.global_transform)
        self.kin = self.rig.build_kinematics() if _first is None else _first.kin.copy()
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._steps = 0
        self.last_targets: PoseTargets | None = None
        """The PoseTargets of the last step (what a delta action mapped to)."""
        self._renderer = OffscreenRenderer(480, 640)
        rng = np.random.default_rng(0)
        self._compile(task.sample_params(rng), config.backend, _first)
        self._first = _first if _first is not None and _first.params == self.task.params else (
            _Build(self.task.params, self.model, self.mj_spec, copy.deepcopy(task), self.kin))
        self._n_params = len(task.params)
        self._home_reset(rng)
        sample = self._observe()
        self.observation_space = gym.spaces.Dict({
            k: gym.spaces.Box(-np.inf, np.inf, shape=v.shape, dtype=np.float64)
            for k, v in sample.items()})
        self.delta = DeltaAction(task.grippers)
        """The layout of this task's delta actions (whatever the action mode)."""
        self.actions = make_action_mode(config.action_mode, grippers=task.grippers,
                                        pose_limits=config.pose_limits)
        """How this env reads an action (its :class:`~kinbi.ik.actions.ActionMode`)."""
        self.action_space = gym.spaces.Box(*self.actions.bounds, dtype=np.float64)

    @property
    def action_dim(self) -> int:
        """Length of a delta action: 14, or 12 for a task without grippers."""
        return self.delta.dim

    def delta_action(self, full: np.ndarray) -> np.ndarray:
        """This env's delta action from a 14-value one (drops the gripper entries if none)."""
        return self.delta.reduce(full)

    # ----------------------------------------------------------------- episode
    def replica(self) -> BimanualTask:
        """A new environment of this one's task, config and render mode, equal to one made
        afresh (same model, same state after any reset), made without compiling again: it
        copies the ``MjModel`` this one compiled when it was made (``mj_copyModel``, 2 ms,
        against 12 ms for a compile; no task writes its model). A batched evaluation makes
        its environments this way."""
        return BimanualTask(copy.deepcopy(self._first.task), self.config, self.render_mode,
                            _first=self._first)

    def _compile(self, params: tuple[float, ...], backend: str | TrackerBackend | None = None,
                 built: _Build | None = None) -> None:
        """(Re)build the MuJoCo model for the task geometry ``params`` (a copy of ``built``'s
        model where that was compiled for the same params)."""
        self.task.params = tuple(float(p) for p in params)
        if built is not None and built.params == self.task.params:
            spec, self.model = built.spec, copy.copy(built.model)
        else:
            spec = build_scene(self.rig, self.task.table, self.task.friction)
            self.task.build(spec)
            self.model = spec.compile()
        self.mj_spec = spec
        self.data = mujoco.MjData(self.model)
        self.tracker = PoseTracker(self.model, self.kin,
                                   backend if backend is not None else self.tracker.backend)
        self.binding = self.tracker.binding
        self._renderer.close()  # a new model: the next render builds a renderer for it

    def _home_reset(self, rng: np.random.Generator) -> None:
        model, data, kin = self.model, self.data, self.kin
        mujoco.mj_resetData(model, data)
        q = kin.home_q()
        for arm in kin.arms.values():
            if not self.task.grippers:
                q[arm.gripper_q] = arm.spec.gripper_closed
            n = len(arm.arm_q)
            q[arm.arm_q] += rng.normal(0.0, self.config.joint_noise,
                                       size=max(n, JOINT_NOISE_DRAWS))[:n]
            q[arm.arm_q] = np.clip(q[arm.arm_q], kin.model.lowerPositionLimit[arm.arm_q],
                                   kin.model.upperPositionLimit[arm.arm_q])
        self.binding.set_q(data, q)
        self.task.randomize(model, data, rng, self.rig.T_world_rig)
        mujoco.mj_forward(model, data)
        self.tracker.reset(data, gripper=self.task.initial_grippers())
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None and (not isinstance(seed, int | np.integer) or isinstance(seed, bool)
                                 or not 0 <= seed < 2**63):
            raise ConfigError(f"seed must be an integer in [0, 2**63), got {seed!r}")
        super().reset(seed=seed)
        params = tuple(float(p) for p in self.task.sample_params(self.np_random))
        if params != self.task.params:
            self._compile(params)
        self._home_reset(self.np_random)
        return self._observe(), {"success": self.task.success(self.model, self.data)}

    def step(self, action: npt.ArrayLike | PoseTargets
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        targets, clipped = self.actions.targets(action, self.tcp_poses())
        self.last_targets = targets
        result = self.tracker.step(self.data, targets)
        # mj_step leaves positions and contacts of the state before its last integration;
        # observe (and judge success on) the state that the step produced
        mujoco.mj_forward(self.model, self.data)
        self._steps += 1
        success = self.task.success(self.model, self.data)
        truncated = self._steps >= self.horizon and not success
        info = {"success": success, "action_clipped": clipped, "steps": self._steps,
                "tracking_error": result.position_error.copy()}
        if result.ik is not None:
            info["ik_reached"] = result.ik.reached.copy()
        return self._observe(), float(success), success, truncated, info

    def failure(self) -> str | None:
        """None where the task is solved, else its :meth:`TaskDef.failure` reason."""
        if self.task.success(self.model, self.data):
            return None
        return self.task.failure(self.model, self.data)

    # ------------------------------------------------------------ observation
    def tcp_poses(self) -> dict[str, pin.SE3]:
        """Current world TCP pose of each arm."""
        return self.kin.tcp_poses(self.binding.q(self.data))

    def gripper_states(self) -> dict[str, float]:
        """Opening of each gripper from its finger position: -1 open … +1 closed."""
        q = self.binding.q(self.data)
        out = {}
        for side in SIDES:
            g = self.tracker.grippers[side]
            out[side] = g.state(float(q[self.kin.arms[side].gripper_q[0]])) if g else 0.0
        return out

    def _observe(self) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        tcp, grip = self.tcp_poses(), self.gripper_states()
        for side in SIDES:
            obs[f"{side}_pos"] = tcp[side].translation.copy()
            obs[f"{side}_quat"] = matrix_to_quat(tcp[side].rotation)
            if self.task.grippers:
                obs[f"{side}_gripper"] = np.array([grip[side]])
        for key, value in self.task.observe(self.model, self.data).items():
            obs[key] = np.asarray(value, dtype=np.float64)
        return obs

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation (what ``reset``/``step`` return)."""
        return self._observe()

    def poses(self) -> dict[str, PoseFeature]:
        """Every observed pose as SE(3) plus features (TCPs carry the gripper state)."""
        tcp, grip = self.tcp_poses(), self.gripper_states()
        out = {f"{s}_tcp": PoseFeature(tcp[s], np.array([grip[s]]) if self.task.grippers
                                       else np.zeros(0)) for s in SIDES}
        out.update(self.task.poses(self.model, self.data))
        return out

    @property
    def steps(self) -> int:
        return self._steps

    def model_xml(self) -> str:
        """MJCF of the current scene (the task geometry of this episode).

        MJCF stores numbers in decimal, so a model loaded from it steps like this one to
        about 1e-6 over an episode; exact replay goes through :meth:`set_state`.
        """
        return self.mj_spec.to_xml()

    def state_layout(self) -> dict[str, list[int]]:
        """[start, stop) of each part of a :meth:`get_state` vector: ``params``,
        ``physics`` (MuJoCo ``mjSTATE_INTEGRATION``), ``tracker``, ``steps``."""
        sizes = {"params": len(self.task.params),
                 "physics": mujoco.mj_stateSize(self.model, self._state_spec),
                 "tracker": len(self.tracker.get_state()), "steps": 1}
        out, start = {}, 0
        for key, n in sizes.items():
            out[key] = [start, start + n]
            start += n
        return out

    # ------------------------------------------------------------------ state
    def get_state(self) -> np.ndarray:
        """Geometry parameters, full physics state (MuJoCo ``mjSTATE_INTEGRATION``), tracker
        state and step count, as one float64 vector."""
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        physics = np.empty(size)
        mujoco.mj_getState(self.model, self.data, physics, self._state_spec)
        return np.concatenate([self.task.params, physics, self.tracker.get_state(),
                               [self._steps]])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state`; observations then match exactly.

        Refused (InvalidTargetError, nothing changed): what
        :func:`~kinbi.tasks.state.check_state` refuses (a vector of another length, NaN or
        inf, values beyond their bounds, a step counter that is not a whole number >= 0)."""
        n_params = self._n_params
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        n_tracker = len(self.tracker.get_state())
        state = check_state(state, self.model, n_params, n_tracker)
        params = tuple(float(p) for p in state[:n_params])
        if params != self.task.params:
            self._compile(params)
        physics = state[n_params:n_params + size]
        mujoco.mj_setState(self.model, self.data, physics, self._state_spec)
        mujoco.mj_forward(self.model, self.data)
        self.tracker.set_state(state[n_params + size:n_params + size + n_tracker])
        self._steps = int(state[-1])

    # ----------------------------------------------------------------- render
    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._renderer.render(self.model, self.data)

    def close(self) -> None:
        self._renderer.close()
