"""Typed errors raised by kinbi.

Every error a user can trigger derives from :class:`KinbiError`, so a caller (and the CLI)
can catch kinbi's failures without catching programming bugs.
"""

from __future__ import annotations

from collections.abc import Iterable


class KinbiError(Exception):
    """Base class of all errors kinbi raises on bad input or missing resources."""


class UnknownNameError(KinbiError, KeyError):
    """A name (robot, backend, task, frame, ...) is not registered.

    The message lists the valid names.
    """

    def __init__(self, kind: str, name: str, valid: Iterable[str]):
        self.kind = kind
        self.name = name
        self.valid = sorted(valid)
        super().__init__(f"unknown {kind} {name!r}; valid: {', '.join(self.valid) or '(none)'}")

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return self.args[0]

    def __reduce__(self):
        """Pickled by its arguments, so that it crosses a process pool (a worker's unknown
        name reaches the driver as this error, not as a broken pool)."""
        return _unknown_name, (type(self), self.kind, self.name, self.valid)


def _unknown_name(cls: type[UnknownNameError], kind: str, name: str,
                  valid: list[str]) -> UnknownNameError:
    error = UnknownNameError.__new__(cls)
    UnknownNameError.__init__(error, kind, name, valid)
    return error


class RobotDataNotFoundError(KinbiError, FileNotFoundError):
    """example-robot-data (or a file it should contain) cannot be found."""


class FrameNotFoundError(UnknownNameError):
    """A URDF does not contain the requested frame; the message names the frames it has."""

    def __init__(self, name: str, valid: Iterable[str]):
        super().__init__("frame", name, valid)


class InvalidTargetError(KinbiError, ValueError):
    """A pose target or action is malformed: wrong shape, NaN/inf, or not a rotation."""


class ConfigError(KinbiError, ValueError):
    """A configuration value is out of its allowed range."""
