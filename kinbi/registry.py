"""One small registry type for kinbi's catalogues (arms, grippers, tasks, policies).

A :class:`Registry` maps a name to an entry. Entries registered twice are refused unless
``overwrite`` is given; an unknown name raises :class:`~kinbi.errors.UnknownNameError`
listing the valid ones. A registry may name an entry-point group (``kinbi.tasks``,
``kinbi.arms``): the first lookup imports every entry point of that group, so that a user's
own installed package (``[project.entry-points."kinbi.tasks"] mine = "my_pkg.tasks"``)
brings its entries to the CLI and to every worker process without an edit to kinbi. An
entry point names a module, imported for its registrations (which go through the kind's own
``register_*`` function, with its checks).
"""

from __future__ import annotations

from collections.abc import Iterator
from importlib.metadata import entry_points
from types import ModuleType
from typing import Generic, TypeVar

from kinbi.errors import ConfigError, UnknownNameError

T = TypeVar("T")


class Registry(Generic[T]):
    """Named entries of one kind.

    Args:
        kind: what an entry is, in messages ("robot", "task").
        group: an entry-point group loaded on the first lookup, or None.
    """

    def __init__(self, kind: str, group: str | None = None):
        self.kind = kind
        self.group = group
        self._entries: dict[str, T] = {}
        self._plugins_loaded = group is None
        self._plugin_error: ConfigError | None = None

    def register(self, name: str, entry: T, *, overwrite: bool = False) -> T:
        """Add ``entry`` under ``name`` and return it."""
        if not isinstance(name, str) or not name:
            raise ConfigError(f"a {self.kind} needs a non-empty name, got {name!r}")
        if name in self._entries and not overwrite:
            raise ConfigError(f"{self.kind} {name!r} is already registered "
                              "(pass overwrite=True to replace it)")
        self._entries[name] = entry
        return entry

    def get(self, name: str) -> T:
        """The entry of ``name``; :class:`UnknownNameError` lists the valid names."""
        self.load_plugins()
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise UnknownNameError(self.kind, name, self._entries) from None

    def names(self) -> list[str]:
        """Every registered name, sorted."""
        self.load_plugins()
        return sorted(self._entries)

    def items(self) -> list[tuple[str, T]]:
        self.load_plugins()
        return sorted(self._entries.items())

    def __contains__(self, name: object) -> bool:
        self.load_plugins()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        self.load_plugins()
        return len(self._entries)

    def load_plugins(self) -> None:
        """Import the modules the entry points of ``group`` name, once. Every one is tried;
        if any fails (it does not import, or names something other than a module), the
        ConfigError naming all that failed is raised now and on every later lookup, so
        that a broken plugin is never mistaken for an unknown name."""
        if self._plugin_error is not None:
            raise self._plugin_error
        if self._plugins_loaded or self.group is None:  # no group: loaded from the start
            return
        self._plugins_loaded = True  # before loading: a plugin may look its registry up
        failed = []
        for point in entry_points(group=self.group):
            try:
                loaded = point.load()
            except Exception as e:  # noqa: BLE001 - whatever a plugin raises, say which
                failed.append(f"{point.name!r} ({point.value}) failed to load: {e}")
                continue
            if not isinstance(loaded, ModuleType):
                failed.append(f"{point.name!r} ({point.value}) names a "
                              f"{type(loaded).__name__}, not a module: name the module "
                              "that registers its entries")
        if failed:
            self._plugin_error = ConfigError(f"entry points of {self.group!r}: "
                                             + "; ".join(failed))
            raise self._plugin_error
