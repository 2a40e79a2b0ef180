"""The viewer's GUI panel: episode control, sources, dataset scrubber, teleoperation, video.

Every widget only queues a command (:meth:`Viewer.submit`); the viewer's control loop runs
it between two control steps, so the simulation is never touched from viser's threads.
Values the loop changes itself (frame of a playback, seed after auto-advance) are written
back to the widgets; such server-side writes are ignored by the callbacks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import viser

from kinbi.ik.tracker import BACKENDS
from kinbi.robots.rig import SIDES
from kinbi.tasks import list_tasks
from kinbi.viewer.overlays import banner_html

if TYPE_CHECKING:
    from kinbi.viewer.app import Viewer

SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0, "8x": 8.0,
          "max": float("inf")}
"""Speed choices: multiples of real time; ``max`` steps as fast as the machine allows."""


def speed_label(speed: float) -> str:
    for label, value in SPEEDS.items():
        if value == speed:
            return label
    return f"{speed:g}x"


def _from_user(event) -> bool:
    """A widget change made in a browser (not a write-back by the viewer itself)."""
    return event.client is not None


class Panel:
    """The GUI of one :class:`~kinbi.viewer.app.Viewer`."""

    def __init__(self, server: viser.ViserServer, viewer: Viewer):
        self.viewer = viewer
        gui = server.gui
        v = viewer
        self.banner = gui.add_html(banner_html("paused", "starting"))

        with gui.add_folder("Episode"):
            self.task = gui.add_dropdown("Task", list_tasks(), initial_value=v.task)
            self.source = gui.add_dropdown("Source", tuple(v.sources), initial_value=v.source.kind)
            self.backend = gui.add_dropdown("Backend", BACKENDS, initial_value=v.backend)
            self.seed = gui.add_number("Seed", v.seed, min=0, step=1)
            self.reset = gui.add_button("Reset with seed", icon=viser.Icon.REFRESH)
            self.play = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            labels = tuple(SPEEDS) if speed_label(v.speed) in SPEEDS \
                else (*SPEEDS, speed_label(v.speed))
            self.speed = gui.add_dropdown("Speed", labels, initial_value=speed_label(v.speed))
            self.advance = gui.add_checkbox("Next seed when done", v.auto_advance)

        self.dataset_folder = gui.add_folder("Dataset episode", visible=False)
        with self.dataset_folder:
            n = max(v.dataset.episodes - 1, 0) if v.dataset else 0
            length = v.dataset.length if v.dataset else 1
            self.episode = gui.add_slider("Episode", 0, max(n, 1), 1,
                                          v.dataset.episode if v.dataset else 0,
                                          disabled=n == 0)
            self.frame = gui.add_slider("Time step", 0, max(length, 1), 1, 0)

        self.teleop_folder = gui.add_folder("Teleoperation", visible=False)
        with self.teleop_folder:
            self.grippers = {s: gui.add_button_group(f"{s.capitalize()} gripper",
                                                     ("open", "close")) for s in SIDES}
            self.snap = gui.add_button("Gizmos to hands", icon=viser.Icon.HAND_GRAB)
            self.record = gui.add_button("Record demo", icon=viser.Icon.PLAYER_RECORD,
                                         color="red")
            self.save = gui.add_button("Save demo", icon=viser.Icon.DEVICE_FLOPPY,
                                       disabled=True)
            self.discard = gui.add_button("Discard demo", icon=viser.Icon.TRASH, disabled=True)
            self.teleop_status = gui.add_markdown(f"Demos go to `{v.teleop_path}`")

        with gui.add_folder("Video", expand_by_default=False):
            self.video = gui.add_button("Record MP4", icon=viser.Icon.VIDEO)
            self.video_status = gui.add_markdown(f"MP4 files go to `{v.video_dir}/`")

        with gui.add_folder("Overlays", expand_by_default=False):
            self.layers = {layer: gui.add_checkbox(label, True) for layer, label in (
                ("tcp", "End-effector frames"), ("targets", "Pose targets"),
                ("waypoints", "Expert waypoints"), ("chunk", "Predicted chunk"))}

        self.stats = gui.add_markdown("")
        self._bind()

    def _bind(self) -> None:
        v = self.viewer

        @self.task.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.set_task, self.task.value)

        @self.source.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.set_source, self.source.value)

        @self.backend.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.set_backend, self.backend.value)

        @self.reset.on_click
        def _(_) -> None:
            v.submit(v.reset, int(self.seed.value))

        @self.play.on_click
        def _(_) -> None:
            v.submit(v.toggle_play)

        @self.step.on_click
        def _(_) -> None:
            v.submit(v.step_once)

        @self.speed.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.set_speed, SPEEDS.get(self.speed.value, 1.0))

        @self.advance.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(setattr, v, "auto_advance", bool(self.advance.value))

        @self.episode.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.set_episode, int(self.episode.value))

        @self.frame.on_update
        def _(event) -> None:
            if _from_user(event):
                v.submit(v.seek, int(self.frame.value))

        for side, group in self.grippers.items():
            group.on_click(lambda event, s=side: v.submit(
                v.set_gripper, s, 1.0 if event.target.value == "close" else -1.0))

        @self.snap.on_click
        def _(_) -> None:
            v.submit(v.snap_gizmos)

        @self.record.on_click
        def _(_) -> None:
            v.submit(v.start_recording)

        @self.save.on_click
        def _(_) -> None:
            v.submit(v.save_recording)

        @self.discard.on_click
        def _(_) -> None:
            v.submit(v.discard_recording)

        @self.video.on_click
        def _(_) -> None:
            v.submit(v.toggle_video)

        for layer, box in self.layers.items():
            box.on_update(lambda event, name=layer, b=box: v.submit(
                v.overlays.set_visible, name, bool(b.value)))

    # ------------------------------------------------------- write-backs
    def sync(self) -> None:
        """Show the viewer's current settings (after a change made by the loop)."""
        v = self.viewer
        self.task.value = v.task
        self.source.value = v.source.kind
        self.backend.value = v.backend
        self.seed.value = v.seed
        self.play.label = "Pause" if v.playing else "Play"
        self.play.icon = viser.Icon.PLAYER_PAUSE if v.playing else viser.Icon.PLAYER_PLAY
        self.speed.value = speed_label(v.speed)
        self.dataset_folder.visible = v.source.kind == "dataset"
        self.teleop_folder.visible = v.source.kind == "teleop"
        self.task.disabled = self.backend.disabled = v.source.kind == "dataset"
        if v.dataset is not None:
            self.episode.value = v.dataset.episode
            self.frame.max = max(v.dataset.length, 1)
            self.frame.value = v.dataset.frame
        recording = v.recorder.active
        self.record.disabled = recording
        self.save.disabled = self.discard.disabled = not (recording and v.recorder.steps)
        self.video.label = "Stop MP4" if v.video is not None else "Record MP4"

    def show_frame(self, frame: int) -> None:
        self.frame.value = frame
