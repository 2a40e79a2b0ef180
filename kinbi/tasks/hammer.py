"""The hammer of the handover, transport, pick-place and hinged-bin tasks (thesis A.3-A.8).

Hammer frame: origin at the handle's centre, +x along the handle toward the head. The
handle is a square-section box of ``thickness`` and ``length``; the head is a box across
its +x end, as thick as the handle so that the hammer lies flat. Sizes are per-episode
parameters (``TaskDef.sample_params``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.tasks.objects import ContactSpec, add_box, add_free_body

HEAD_LENGTH = 0.04
"""Head extent along the handle [m]."""
HEAD_WIDTH = 0.09
"""Head extent across the handle [m]."""


@dataclass(frozen=True)
class HammerSpec:
    """Handle thickness and length [m] and the contacts of handle and head."""

    thickness: float = 0.035
    length: float = 0.18
    handle_contact: ContactSpec = ContactSpec(friction=(1.2, 0.01, 0.0001), solref=(0.004, 1.0),
                                              solimp=(0.95, 0.99, 0.001, 0.5, 2.0),
                                              density=350.0)
    head_contact: ContactSpec = ContactSpec(friction=(1.0, 0.005, 0.0001), density=700.0)

    def __post_init__(self) -> None:
        if not (0.01 <= self.thickness <= 0.07 and 0.05 <= self.length <= 0.4):
            raise ConfigError(f"hammer thickness/length out of range: {self}")

    def grasp_point(self, end: str, inset: float = 0.025) -> np.ndarray:
        """Point on the handle axis ``inset`` [m] from the head end or the free end."""
        if end not in ("head", "free"):
            raise ConfigError(f"hammer end must be 'head' or 'free', got {end!r}")
        x = self.length / 2 - inset
        return np.array([x if end == "head" else -x, 0.0, 0.0])


@dataclass(frozen=True)
class HammerSizes:
    """The per-episode hammer of a task: handle thickness and length drawn uniformly [m].

    The task's ``sample_params`` returns :meth:`sample` (the episode parameters are
    ``(thickness, length)``) and its ``build`` sizes the hammer with :meth:`hammer`.
    """

    length: tuple[float, float]
    thickness: tuple[float, float] = (0.03, 0.04)

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        """Draw ``(thickness, length)``, thickness first."""
        return (float(rng.uniform(*self.thickness)), float(rng.uniform(*self.length)))

    @staticmethod
    def hammer(params: tuple[float, ...], current: HammerSpec) -> HammerSpec:
        """The hammer of the episode parameters ``(thickness, length)``; ``current`` when
        there are none yet."""
        if not params:
            return current
        return HammerSpec(thickness=params[0], length=params[1])


def build_hammer(spec: mujoco.MjSpec, hammer: HammerSpec, name: str = "hammer") -> None:
    """A free hammer body ``name`` with geoms ``{name}_handle`` and ``{name}_head``."""
    body = add_free_body(spec, name)
    t, L = hammer.thickness / 2, hammer.length / 2
    add_box(body, f"{name}_handle", (L, t, t), (0, 0, 0), hammer.handle_contact,
            (0.55, 0.35, 0.2, 1.0))
    add_box(body, f"{name}_head", (HEAD_LENGTH / 2, HEAD_WIDTH / 2, t),
            (L + HEAD_LENGTH / 2, 0, 0), hammer.head_contact, (0.4, 0.4, 0.45, 1.0))


def hammer_geoms(model: mujoco.MjModel, name: str = "hammer") -> tuple[int, int]:
    return model.geom(f"{name}_handle").id, model.geom(f"{name}_head").id


def side_grasp(T_world_point: np.ndarray, handle_axis: np.ndarray, approach: np.ndarray,
               R_current: np.ndarray) -> pin.SE3:
    """TCP pose gripping the handle at ``T_world_point`` from the side.

    z (approach) along ``approach`` (horizontal, ⟂ handle), y (closing) vertical; of the two
    choices of y the one closer to ``R_current``.
    """
    z = approach / np.linalg.norm(approach)
    candidates = []
    for sign in (1.0, -1.0):
        y = np.array([0.0, 0.0, sign])
        candidates.append(np.column_stack([np.cross(y, z), y, z]))
    R = min(candidates, key=lambda C: np.linalg.norm(pin.log3(C.T @ R_current)))
    return pin.SE3(R, T_world_point)
