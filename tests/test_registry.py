"""The one registry type: names, refusals, and entry points of an installed package."""

from __future__ import annotations

import sys
import textwrap

import pytest

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.registry import Registry


def test_register_get_names_and_refusals():
    reg: Registry[int] = Registry("widget")
    assert reg.register("b", 2) == 2
    reg.register("a", 1)
    assert reg.names() == ["a", "b"] and list(reg) == ["a", "b"] and len(reg) == 2
    assert reg.get("a") == 1 and "a" in reg and "c" not in reg
    with pytest.raises(ConfigError, match="already registered"):
        reg.register("a", 3)
    reg.register("a", 3, overwrite=True)
    assert reg.get("a") == 3
    with pytest.raises(UnknownNameError, match="unknown widget 'z'; valid: a, b"):
        reg.get("z")
    with pytest.raises(ConfigError, match="non-empty name"):
        reg.register("", 0)


def test_entry_points_load_once_on_first_lookup(tmp_path, monkeypatch):
    """A distribution on sys.path whose entry points name a module and a hook."""
    pkg = tmp_path / "widgets_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent("""
        LOADS = []
        def hook(registry):
            LOADS.append(registry.kind)
            registry.register("from_hook", 7)
    """))
    dist = tmp_path / "widgets_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: widgets-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[kinbi.test_widgets]\nmine = widgets_plugin:hook\nmodule = widgets_plugin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg: Registry[int] = Registry("widget", group="kinbi.test_widgets")
    reg.register("builtin", 1)
    assert reg.names() == ["builtin", "from_hook"]
    assert reg.get("from_hook") == 7
    assert sys.modules["widgets_plugin"].LOADS == ["widget"]  # loaded once


def test_a_broken_entry_point_is_one_typed_error(tmp_path, monkeypatch):
    dist = tmp_path / "broken_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[kinbi.test_broken]\nbad = no_such_module_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg: Registry[int] = Registry("widget", group="kinbi.test_broken")
    with pytest.raises(ConfigError, match="entry point 'bad' of 'kinbi.test_broken'"):
        reg.names()
