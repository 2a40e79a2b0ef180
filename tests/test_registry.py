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


WIDGETS = Registry("widget", group="kinbi.test_widgets")
"""A registry of the test's own, like kinbi's catalogues: plugins register into it on import."""


def _distribution(root, name: str, entry_points: str) -> None:
    dist = root / f"{name}-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(entry_points)


def test_entry_points_load_once_on_first_lookup(tmp_path, monkeypatch):
    """A distribution on sys.path whose entry point names a module that registers."""
    (tmp_path / "widgets_plugin.py").write_text(textwrap.dedent("""
        from tests_registry_support import WIDGETS
        LOADS = []
        LOADS.append(WIDGETS.kind)
        WIDGETS.register("from_module", 7)
    """))
    (tmp_path / "tests_registry_support.py").write_text(
        "from test_registry import WIDGETS  # the registry under test\n")
    _distribution(tmp_path, "widgets_plugin", "[kinbi.test_widgets]\nmine = widgets_plugin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(sys.modules, "test_registry", sys.modules[__name__])
    WIDGETS.register("builtin", 1, overwrite=True)
    assert WIDGETS.names() == ["builtin", "from_module"]
    assert WIDGETS.get("from_module") == 7 and "from_module" in WIDGETS
    assert sys.modules["widgets_plugin"].LOADS == ["widget"]  # loaded once


def test_broken_entry_points_are_one_typed_error_every_time(tmp_path, monkeypatch):
    """Every entry point is tried; those that fail (no such module, a callable instead of a
    module) are named in one ConfigError, raised again on every lookup, never hidden
    behind an "unknown name" with nothing valid."""
    (tmp_path / "fine_plugin.py").write_text("def hook(registry):\n    pass\n")
    _distribution(tmp_path, "broken_plugin",
                  "[kinbi.test_broken]\nbad = no_such_module_xyz\nhook = fine_plugin:hook\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg: Registry[int] = Registry("widget", group="kinbi.test_broken")
    for _ in range(2):
        with pytest.raises(ConfigError) as e:
            reg.get("anything")
        assert "entry points of 'kinbi.test_broken'" in str(e.value)
        assert "'bad' (no_such_module_xyz) failed to load" in str(e.value)
        assert "'hook' (fine_plugin:hook) names a function, not a module" in str(e.value)
