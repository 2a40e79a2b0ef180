"""What ``kinbi view`` opens (:class:`ViewerConfig`) and what that resolves to
(:func:`resolve`): the checkpoint and dataset loaded, the task, backend, arm and seed of the
first episode.

Everything that can fail on bad input fails here, before any server starts: a port already
in use (:class:`~kinbi.viewer.server.PortInUseError`), an unknown task or backend, a missing
or corrupt checkpoint, a dataset episode out of range (:class:`ConfigError` and the errors
of the modules that load them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from kinbi.errors import ConfigError, KinbiError, UnknownNameError
from kinbi.ik.tracker import BACKENDS
from kinbi.tasks import list_tasks
from kinbi.viewer.server import DEFAULT_HOST, DEFAULT_PORT, PortInUseError, port_is_free
from kinbi.viewer.sources import SOURCES, DatasetSource, PolicySource


@dataclass(frozen=True)
class ViewerConfig:
    """What ``kinbi view`` opens.

    Attributes:
        task: registered task (default: the checkpoint's or dataset's task).
        source: what drives the episode first: ``expert``, ``policy`` (needs
            ``checkpoint``), ``dataset`` (needs ``dataset``) or ``teleop``.
        checkpoint: a policy checkpoint directory (``kinbi train`` output).
        dataset: a dataset file to play back (``kinbi collect`` layout).
        episode: index of the dataset episode shown first (0 … episodes − 1).
        seed: the first episode seed.
        backend: PoseTracker backend (default: the dataset's / checkpoint's, else ``osc``).
        arm: arm type of both arms (a dataset's own arm always wins).
        host: where the viser server listens (loopback by default).
        port: the viser server's TCP port.
        token: websockets must carry ``?token=`` this (None: no check; ``kinbi view``
            sets one beyond loopback, see :mod:`kinbi.viewer.server`).
        speed: simulated seconds per wall second (``math.inf``: as fast as possible).
        update_rate: scene pushes to the browser per wall second [Hz].
        teleop_out: the dataset teleoperated demos are appended to
            (default ``data/teleop-<task>.hdf5``).
        video_dir: where MP4 recordings are written.
        auto_advance: start the next episode when one ends (the next seed, or the
            dataset's next demo; never while teleoperating).
        stats: a JSON file rewritten twice a second with live figures (update rate,
            real-time factor, memory, scene nodes, clients).
        shadows: the browser's lights cast shadows (off: cheaper software rendering).
        device: where the checkpoint's policy runs (``auto``, ``cpu``, ``cuda[:N]``,
            ``mps``).
    """

    task: str | None = None
    source: str = "expert"
    checkpoint: Path | None = None
    dataset: Path | None = None
    episode: int = 0
    seed: int = 0
    backend: str | None = None
    arm: str = "panda"
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    token: str | None = None
    speed: float = 1.0
    update_rate: float = 40.0
    teleop_out: Path | None = None
    video_dir: Path = Path("videos")
    auto_advance: bool = True
    stats: Path | None = None
    shadows: bool = True
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise UnknownNameError("viewer source", self.source, SOURCES)
        if self.backend is not None and self.backend not in BACKENDS:
            raise UnknownNameError("tracker backend", self.backend, BACKENDS)
        if not self.speed > 0:
            raise ConfigError(f"--speed must be > 0 (a multiple of real time), got {self.speed}")
        if not 1.0 <= self.update_rate <= 240.0:
            raise ConfigError(f"--update-rate must be in [1, 240] Hz, got {self.update_rate}")
        if self.seed < 0 or self.episode < 0:
            raise ConfigError("--seed and --episode must be >= 0")
        if not 1 <= self.port <= 65535:
            raise ConfigError(f"--port must be in [1, 65535], got {self.port}")
        if self.source == "policy" and self.checkpoint is None:
            raise ConfigError("the policy source needs --checkpoint DIR")
        if self.source == "dataset" and self.dataset is None:
            raise ConfigError("the dataset source needs --dataset FILE")


class Resolved(NamedTuple):
    """A :class:`ViewerConfig` resolved against its checkpoint and dataset.

    Attributes:
        task, backend, arm, seed: of the first episode (a dataset source: the demo's).
        policy: the checkpoint's source, or None.
        dataset: the dataset's source, or None.
        teleop_path: where teleoperated demos go.
    """

    task: str
    backend: str
    arm: str
    seed: int
    policy: PolicySource | None
    dataset: DatasetSource | None
    teleop_path: Path


def resolve(config: ViewerConfig) -> Resolved:
    """Check the port, load the checkpoint and dataset, and settle the first episode's task,
    backend, arm and seed (see the module docstring for the errors)."""
    if not port_is_free(config.host, config.port):  # again at the bind (start_server)
        raise PortInUseError(config.host, config.port)
    policy = PolicySource(config.checkpoint, device=config.device) if config.checkpoint \
        else None
    dataset = DatasetSource(config.dataset, config.episode) if config.dataset else None
    # the dataset when it is the first source (ViewerConfig: that source needs a dataset)
    playback = dataset if config.source == "dataset" else None
    task = config.task
    if task is None:
        bound = playback if playback is not None else policy or dataset
        task = bound.task if bound is not None else None
    if task is None:
        raise ConfigError("give --task NAME (or a --checkpoint / --dataset that names it)")
    if task not in list_tasks():
        raise UnknownNameError("task", task, list_tasks())
    if dataset is not None and dataset.task not in list_tasks():
        raise KinbiError(f"{config.dataset}: made with task {dataset.task!r}, which "
                         f"kinbi does not know")
    if playback is not None and config.task not in (None, playback.task):
        raise ConfigError(f"{config.dataset} holds {playback.task!r} demos, not "
                          f"{config.task!r}")
    default_backend = (playback.env_args["backend"] if playback is not None
                       else policy.bundle.env_args["backend"] if policy else "osc")
    backend, arm, seed = config.backend or default_backend, config.arm, config.seed
    if playback is not None:
        backend, arm, seed = (playback.env_args["backend"], playback.env_args["arm"],
                              playback.seed)
    return Resolved(task, backend, arm, seed, policy, dataset,
                    Path(config.teleop_out or f"data/teleop-{task}.hdf5"))
