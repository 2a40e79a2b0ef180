"""What the viewer and its GUI panel exchange: a state snapshot one way, commands the other.

The control loop builds a :class:`PanelState` (plain values, no references into the
viewer) and hands it to :meth:`Panel.redraw <kinbi.viewer.gui.Panel.redraw>`; the panel
answers a user's click with a :class:`Command`, which the loop queues and runs between two
control steps (:meth:`Viewer.submit_command <kinbi.viewer.app.Viewer.submit_command>`). So
the panel never sees the viewer, and the viewer never touches a widget.
"""

from __future__ import annotations

from typing import NamedTuple

from kinbi.errors import UnknownNameError


class DatasetView(NamedTuple):
    """The loaded demo as the panel's scrubber shows it.

    Attributes:
        episode: index of the demo (0 … episodes − 1).
        episodes: demos in the dataset.
        length: T, actions of the demo (frames 0 … T).
        frame: the frame shown.
    """

    episode: int
    episodes: int
    length: int
    frame: int


class PanelState(NamedTuple):
    """A snapshot of what the panel shows.

    Attributes:
        task, source, backend, seed: the current settings (``source``: a kind of
            :data:`~kinbi.viewer.sources.SOURCES`).
        sources: the source kinds this viewer offers.
        speed: simulated seconds per wall second (``inf``: max).
        playing, auto_advance: the loop steps the episode; it moves on when one ends.
        fixed: settings the active source fixes (``task``, ``backend``), not choosable.
        dataset: the loaded demo, or None without ``--dataset``.
        playing_dataset: the dataset is the active source (its folder shows).
        teleoperated: the active source is a person (the teleop folder shows).
        recording, recorded: a demo is being recorded; its steps so far.
        video: an MP4 is being recorded.
        banner: the banner's HTML.
        teleop_note, video_note, stats: the Markdown lines of those sections.
        settings: a counter the loop bumps whenever it changed a setting itself; the panel
            then writes every setting widget anew (an edit not yet applied, e.g. a seed typed
            but not reset, goes back to the loop's value).
    """

    task: str
    source: str
    sources: tuple[str, ...]
    backend: str
    seed: int
    speed: float
    playing: bool
    auto_advance: bool
    fixed: frozenset[str]
    dataset: DatasetView | None
    playing_dataset: bool
    teleoperated: bool
    recording: bool
    recorded: int
    video: bool
    banner: str
    teleop_note: str
    video_note: str
    stats: str
    settings: int


COMMANDS: dict[str, str] = {
    "set_task": "task name",
    "set_source": "source kind",
    "set_backend": "tracker backend",
    "reset": "episode seed",
    "toggle_play": "",
    "step_once": "",
    "set_speed": "simulated seconds per wall second",
    "set_auto_advance": "on or off",
    "set_episode": "dataset demo index",
    "seek": "dataset frame",
    "set_gripper": "side, command in [-1, 1]",
    "snap_gizmos": "",
    "start_recording": "",
    "save_recording": "",
    "discard_recording": "",
    "toggle_video": "",
    "set_overlay": "layer, visible",
}
"""Every command the panel sends, with its arguments (the viewer has a method of each
name)."""


class Command(NamedTuple):
    """One request of the panel: the viewer's method ``name`` called with ``args``."""

    name: str
    args: tuple = ()

    def check(self) -> Command:
        """This command, if it is one of :data:`COMMANDS`."""
        if self.name not in COMMANDS:
            raise UnknownNameError("viewer command", self.name, COMMANDS)
        return self
