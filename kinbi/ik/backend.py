"""The tracker-backend base: what turns TCP targets into arm torques, and its IK residual.

:class:`~kinbi.ik.tracker.PoseTracker` owns one backend; the two built in are
:class:`~kinbi.ik.osc.OperationalSpaceController` (``osc``) and
:class:`~kinbi.ik.diffik.DiffIKBackend` (``ik``). Both implement this base, which lives apart
from the tracker so that a backend never imports the tracker that builds it.
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import numpy as np


class TrackerBackend(abc.ABC):
    """Turns TCP targets into arm torques. One instance controls both arms."""

    name: str

    @abc.abstractmethod
    def reset(self, q: np.ndarray) -> None:
        """Forget internal state; the arms are at configuration q (nq,)."""

    @abc.abstractmethod
    def set_targets(self, p_des: np.ndarray, R_des: np.ndarray, q: np.ndarray,
                    v: np.ndarray) -> IKResidual | None:
        """Store targets, positions (2, 3) and rotations (2, 3, 3), at state q (nq,), v (nv,)."""

    @abc.abstractmethod
    def torques(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Arm torques (n_left + n_right,) [N m] at state q (nq,), v (nv,)."""

    def get_state(self) -> np.ndarray:
        """Internal state that carries over between control steps (empty by default)."""
        return np.zeros(0)

    def set_state(self, state: np.ndarray) -> None:  # noqa: B027 (stateless by default)
        """Restore :meth:`get_state`."""


class IKResidual(NamedTuple):
    """How far the IK solution is from the targets after the solver's iterations.

    Attributes:
        position: per arm (left, right) position residual [m], shape (2,).
        rotation: per arm rotation residual [rad], shape (2,).
        reached: per arm, both residuals within the backend's tolerance, shape (2,).
    """

    position: np.ndarray
    rotation: np.ndarray
    reached: np.ndarray
