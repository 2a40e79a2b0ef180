"""The viewer's teleoperation: the gizmos, the demo being recorded, and its status line.

:class:`TeleopControl` ties :class:`~kinbi.viewer.teleop.Gizmos` and
:class:`~kinbi.viewer.teleop.TeleopRecorder` to the episode: gizmos shown (on the hands)
when a teleoperated source starts, a recording discarded when its episode is reset, every
step of a teleoperated episode recorded while recording is on, and the demo appended to the
teleop dataset on *Save*.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from kinbi.data.records import EpisodeRecord
from kinbi.errors import ConfigError
from kinbi.ik.targets import PoseTargets
from kinbi.tasks.base import BimanualTask
from kinbi.viewer.sources import Outcome, Source
from kinbi.viewer.teleop import Gizmos, TeleopRecorder, teleop_env_args


class TeleopControl:
    """Gizmos and demo recording of one viewer.

    Attributes:
        gizmos: one transform gizmo per arm, and the gripper commands.
        recorder: the demo being recorded (``recorder.active``).
        path: the teleop dataset demos are appended to.
        note: the status line (Markdown) the panel shows.
    """

    def __init__(self, server: viser.ViserServer, path: Path,
                 notify: Callable[[str, str], None]):
        self.path = Path(path)
        self.gizmos = Gizmos(server)
        self.recorder = TeleopRecorder(self.path)
        self.notify = notify
        self.note = f"Demos go to `{self.path}`"

    def targets(self) -> PoseTargets:
        """The PoseTargets the gizmos describe (what a teleoperated source tracks)."""
        return self.gizmos.targets()

    # ------------------------------------------------------------ episode
    def started(self, env: BimanualTask, source: Source) -> None:
        """An episode of ``source`` was just reset: gizmos on the hands (a teleoperated
        source) or hidden (any other)."""
        if source.teleoperated:
            self.gizmos.place(env.tcp_poses(), env.task.initial_grippers())
        self.gizmos.show(source.teleoperated)

    def discard_on_reset(self) -> None:
        """Before a reset: a recording in progress is dropped (and the browsers told)."""
        if self.recorder.active:
            self.recorder.discard()
            self.notify("Recording discarded", "the episode was reset")

    def records(self, source: Source) -> bool:
        """Whether the steps of ``source`` are recorded now."""
        return self.recorder.active and source.teleoperated

    def ended(self, outcome: Outcome) -> None:
        """The recorded episode ended: ask to save or discard it."""
        self.note = (f"Episode over ({'success' if outcome.success else outcome.reason}): "
                     f"save or discard the {self.recorder.steps} recorded steps")

    # ------------------------------------------------------------ commands
    def set_gripper(self, side: str, command: float) -> None:
        self.gizmos.gripper[side] = float(command)

    def snap(self, env: BimanualTask) -> None:
        """The gizmos back on the TCPs."""
        self.gizmos.place(env.tcp_poses())

    def begin(self, env: BimanualTask, seed: int) -> None:
        """Record the episode ``env`` was just reset to with ``seed``."""
        self.recorder.begin(env, seed)

    def before(self, env: BimanualTask) -> None:
        self.recorder.before(env)

    def after(self, env: BimanualTask, action: np.ndarray, success: bool) -> None:
        self.recorder.after(env, action, success)

    def save(self, env: BimanualTask, task: str) -> EpisodeRecord:
        """Append the recorded demo to :attr:`path`; returns what was written."""
        if not self.recorder.active:
            raise ConfigError("not recording: press Record first")
        record = self.recorder.save(teleop_env_args(env, task))
        self.note = (f"Saved seed {record.seed} ({record.num_samples} steps, "
                     f"{'success' if record.success else 'no success'}) to `{self.path}`")
        self.notify("Demo saved", f"{self.path}: seed {record.seed}")
        return record

    def discard(self) -> None:
        self.recorder.discard()
        self.note = "Recording discarded"
