"""One small registry type for kinbi's catalogues (arms, grippers, tasks, policies).

A :class:`Registry` maps a name to an entry. Entries registered twice are refused unless
``overwrite`` is given; an unknown name raises :class:`~kinbi.errors.UnknownNameError`
listing the valid ones. A registry may name an entry-point group (``kinbi.tasks``,
``kinbi.arms``): the first lookup imports every entry point of that group, so that a user's
own installed package (``[project.entry-points."kinbi.tasks"] mine = "my_pkg.tasks"``)
brings its entries to the CLI and to every worker process without an edit to kinbi. An
entry point names a module (imported for its registrations) or a callable (called once with
the registry).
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
        """Import the entry points of ``group`` once (a broken one raises ConfigError)."""
        if self._plugins_loaded or self.group is None:  # no group: loaded from the start
            return
        self._plugins_loaded = True  # before loading: a plugin may look its registry up
        for point in entry_points(group=self.group):
            try:
                loaded = point.load()
            except Exception as e:
                raise ConfigError(f"entry point {point.name!r} of {self.group!r} "
                                  f"({point.value}) failed to load: {e}") from e
            if not isinstance(loaded, ModuleType) and callable(loaded):
                loaded(self)
