"""The GUI panel on its own: built from a PanelState on a bare viser server, it sends only
commands the viewer has, and redraws only what changed (an edit not yet applied survives
until the loop changes a setting itself)."""

import ast
from pathlib import Path

import pytest
from viser._gui_handles import GuiEvent

import kinbi.viewer.gui as gui_module
from kinbi.viewer.app import Viewer
from kinbi.viewer.gui import Panel
from kinbi.viewer.interface import COMMANDS, Command, DatasetView, PanelState
from kinbi.viewer.server import free_port, start_server

STATE = PanelState(
    task="lift", source="expert", sources=("expert", "dataset", "teleop"), backend="osc",
    seed=3, speed=1.0, playing=True, auto_advance=True, fixed=frozenset(),
    dataset=DatasetView(episode=0, episodes=2, length=40, frame=0), playing_dataset=False,
    teleoperated=False, recording=False, recorded=0, video=False, banner="<b>paused</b>",
    teleop_note="Demos go to `x.hdf5`", video_note="MP4 files go to `videos/`", stats="",
    settings=0)


class _Client:
    """Stands in for a browser: a non-None client marks an event as the user's."""


def _user(handle, value=None) -> None:
    """What a browser's change of ``handle`` (to ``value``) does on the server."""
    if value is not None:
        handle._impl.value = value
    for cb in handle._impl.update_cb:
        cb(GuiEvent(client=_Client(), client_id=1, target=handle))


@pytest.fixture
def panel():
    server = start_server("127.0.0.1", free_port())
    sent: list[Command] = []
    yield Panel(server, STATE, sent.append), sent
    server.stop()


def test_the_panel_never_imports_the_viewer():
    tree = ast.parse(Path(gui_module.__file__).read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert "kinbi.viewer.app" not in names and "kinbi.viewer.interface" in names


def test_every_command_is_a_viewer_method_and_unknown_ones_are_refused():
    for name in COMMANDS:
        assert callable(getattr(Viewer, name, None)), name
    with pytest.raises(KeyError, match="unknown viewer command 'close'"):
        Command("close").check()


def test_widgets_send_the_commands_of_the_users_actions(panel):
    p, sent = panel
    _user(p.task, "quad_insert")
    _user(p.seed, 7)
    _user(p.reset)
    _user(p.speed, "4x")
    _user(p.frame, 12)
    _user(p.play)
    _user(p.layers["chunk"], False)
    group = p.grippers["right"]
    group._impl.value = "close"
    for cb in group._impl.update_cb:
        cb(GuiEvent(client=_Client(), client_id=1, target=group))
    assert sent == [Command("set_task", ("quad_insert",)), Command("reset", (7,)),
                    Command("set_speed", (4.0,)), Command("seek", (12,)),
                    Command("toggle_play"), Command("set_overlay", ("chunk", False)),
                    Command("set_gripper", ("right", 1.0))]
    assert all(c.check() is c for c in sent)


def test_redraw_writes_what_changed_and_rewrites_settings_when_the_loop_bumps_them(panel):
    p, sent = panel
    assert p.seed.value == 3 and p.play.label == "Pause" and not p.dataset_folder.visible
    p.redraw(STATE._replace(playing=False, banner="<b>running</b>",
                            dataset=STATE.dataset._replace(frame=9)))
    assert p.play.label == "Play" and p.banner.content == "<b>running</b>"
    assert p.frame.value == 9 and p.frame.max == 40
    _user(p.seed, 11)  # typed, not yet reset
    p.redraw(STATE._replace(playing=False, stats="40 scene updates/s"))
    assert p.seed.value == 11 and p.stats.content == "40 scene updates/s"
    p.redraw(STATE._replace(settings=1, source="dataset", playing_dataset=True,
                            fixed=frozenset({"task", "backend"})))
    assert p.seed.value == 3  # the loop's value again
    assert p.dataset_folder.visible and p.task.disabled and p.backend.disabled
    assert not p.teleop_folder.visible
    p.redraw(STATE._replace(settings=2, teleoperated=True, recording=True, recorded=4,
                            video=True))
    assert p.teleop_folder.visible and p.record.disabled and not p.save.disabled
    assert p.video.label == "Stop MP4" and not p.task.disabled
    assert sent == []  # the panel's own writes are not the user's
