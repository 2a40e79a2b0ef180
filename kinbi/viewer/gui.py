"""The viewer's GUI panel: episode control, sources, dataset scrubber, teleoperation, video.

The panel knows the viewer only through :mod:`kinbi.viewer.interface`: every widget sends
a :class:`~kinbi.viewer.interface.Command` (the viewer's control loop runs it between two
control steps, so the simulation is never touched from viser's threads), and
:meth:`Panel.redraw` shows a :class:`~kinbi.viewer.interface.PanelState` snapshot, writing
only what changed since the last one. Such server-side writes are ignored by the callbacks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import viser

from kinbi.ik.tracker import BACKENDS
from kinbi.robots.rig import SIDES
from kinbi.tasks import list_tasks
from kinbi.viewer.interface import Command, PanelState

SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0, "8x": 8.0,
          "max": float("inf")}
"""Speed choices: multiples of real time; ``max`` steps as fast as the machine allows."""


def speed_label(speed: float) -> str:
    for label, value in SPEEDS.items():
        if value == speed:
            return label
    return f"{speed:g}x"


def _from_user(event: viser.GuiEvent[Any]) -> bool:
    """A widget change made in a browser (not a write-back by the viewer itself)."""
    return event.client is not None


T = TypeVar("T")


def _write(widget: viser.GuiInputHandle[T], value: T) -> None:
    """Set ``widget``'s value from the server (its callbacks see no client: ignored).

    viser (1.1.1) defines the setter of ``value`` apart from its getter, with another
    method in between, which mypy reads as a read-only property."""
    widget.value = value  # type: ignore[misc]  # viser's setter, see the docstring


class Panel:
    """The GUI of one viewer: built from its first :class:`PanelState`, sending each user
    action as a :class:`Command` to ``send``."""

    def __init__(self, server: viser.ViserServer, state: PanelState,
                 send: Callable[[Command], None]) -> None:
        self.send = send
        gui = server.gui
        self.banner = gui.add_html(state.banner)

        with gui.add_folder("Episode"):
            self.task = gui.add_dropdown("Task", list_tasks(), initial_value=state.task)
            self.source = gui.add_dropdown("Source", state.sources, initial_value=state.source)
            self.backend = gui.add_dropdown("Backend", BACKENDS, initial_value=state.backend)
            self.seed = gui.add_number("Seed", state.seed, min=0, step=1)
            self.reset = gui.add_button("Reset with seed", icon=viser.Icon.REFRESH)
            self.play = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            label = speed_label(state.speed)
            labels = tuple(SPEEDS) if label in SPEEDS else (*SPEEDS, label)
            self.speed = gui.add_dropdown("Speed", labels, initial_value=label)
            self.advance = gui.add_checkbox("Next seed when done", state.auto_advance)

        self.dataset_folder = gui.add_folder("Dataset episode", visible=False)
        with self.dataset_folder:
            d = state.dataset
            n = max(d.episodes - 1, 0) if d else 0
            self.episode = gui.add_slider("Episode", 0, max(n, 1), 1, d.episode if d else 0,
                                          disabled=n == 0)
            self.frame = gui.add_slider("Time step", 0, max(d.length if d else 1, 1), 1, 0)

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
            self.teleop_status = gui.add_markdown(state.teleop_note)

        with gui.add_folder("Video", expand_by_default=False):
            self.video = gui.add_button("Record MP4", icon=viser.Icon.VIDEO)
            self.video_status = gui.add_markdown(state.video_note)

        with gui.add_folder("Overlays", expand_by_default=False):
            self.layers = {layer: gui.add_checkbox(label, True) for layer, label in (
                ("tcp", "End-effector frames"), ("targets", "Pose targets"),
                ("waypoints", "Expert waypoints"), ("chunk", "Predicted chunk"))}

        self.stats = gui.add_markdown(state.stats)
        self._bind()
        self._shown: PanelState | None = None
        self.redraw(state)

    def _bind(self) -> None:
        send = self.send

        def on_user_update(handle: viser.GuiInputHandle[Any], name: str,
                           value: Callable[[], object]) -> None:
            """A browser's change of ``handle`` sends ``name(value())``."""
            @handle.on_update
            def _(event: viser.GuiEvent[Any]) -> None:
                if _from_user(event):
                    send(Command(name, (value(),)))

        def on_click_send(button: viser.GuiButtonHandle, name: str) -> None:
            """A click on ``button`` sends ``name()``."""
            button.on_click(lambda _: send(Command(name)))

        def on_gripper(group: viser.GuiButtonGroupHandle, side: str) -> None:
            """A click on ``group`` sends the ``side`` gripper's command (close: 1, open: -1)."""
            group.on_click(lambda event: send(Command(
                "set_gripper", (side, 1.0 if event.target.value == "close" else -1.0))))

        def on_overlay(box: viser.GuiCheckboxHandle, layer: str) -> None:
            """A change of ``box`` shows or hides overlay ``layer``."""
            box.on_update(lambda _: send(Command("set_overlay", (layer, bool(box.value)))))

        on_user_update(self.task, "set_task", lambda: self.task.value)
        on_user_update(self.source, "set_source", lambda: self.source.value)
        on_user_update(self.backend, "set_backend", lambda: self.backend.value)
        on_user_update(self.speed, "set_speed", lambda: SPEEDS.get(self.speed.value, 1.0))
        on_user_update(self.advance, "set_auto_advance", lambda: bool(self.advance.value))
        on_user_update(self.episode, "set_episode", lambda: int(self.episode.value))
        on_user_update(self.frame, "seek", lambda: int(self.frame.value))

        self.reset.on_click(lambda _: send(Command("reset", (int(self.seed.value),))))
        for button, name in ((self.play, "toggle_play"), (self.step, "step_once"),
                             (self.snap, "snap_gizmos"), (self.record, "start_recording"),
                             (self.save, "save_recording"),
                             (self.discard, "discard_recording"),
                             (self.video, "toggle_video")):
            on_click_send(button, name)
        for side, group in self.grippers.items():
            on_gripper(group, side)
        for layer, box in self.layers.items():
            on_overlay(box, layer)

    # ----------------------------------------------------------- redraw
    def redraw(self, state: PanelState) -> None:
        """Show ``state``: the widgets whose part of it changed since the last redraw (all
        setting widgets when ``state.settings`` changed)."""
        old = self._shown
        if state == old:
            return
        every = old is None or old.settings != state.settings

        def changed(*fields: str) -> bool:
            return every or any(getattr(old, f) != getattr(state, f) for f in fields)

        if changed("task"):
            _write(self.task, state.task)
        if changed("source"):
            _write(self.source, state.source)
        if changed("backend"):
            _write(self.backend, state.backend)
        if changed("seed"):
            _write(self.seed, state.seed)
        if changed("playing"):
            self.play.label = "Pause" if state.playing else "Play"
            self.play.icon = viser.Icon.PLAYER_PAUSE if state.playing else viser.Icon.PLAYER_PLAY
        if changed("speed"):
            _write(self.speed, speed_label(state.speed))
        if changed("auto_advance"):
            _write(self.advance, state.auto_advance)
        if changed("playing_dataset", "teleoperated", "fixed"):
            self.dataset_folder.visible = state.playing_dataset
            self.teleop_folder.visible = state.teleoperated
            self.task.disabled = "task" in state.fixed
            self.backend.disabled = "backend" in state.fixed
        d = state.dataset
        if d is not None and (every or old is None or old.dataset is None
                              or old.dataset[:3] != d[:3]):
            _write(self.episode, d.episode)
            self.frame.max = max(d.length, 1)
        if d is not None and changed("dataset"):
            _write(self.frame, d.frame)
        if changed("recording", "recorded"):
            self.record.disabled = state.recording
            self.save.disabled = self.discard.disabled = not (state.recording
                                                              and state.recorded)
        if changed("video"):
            self.video.label = "Stop MP4" if state.video else "Record MP4"
        for field, widget in (("banner", self.banner), ("teleop_note", self.teleop_status),
                              ("video_note", self.video_status), ("stats", self.stats)):
            if changed(field):
                widget.content = getattr(state, field)
        self._shown = state
