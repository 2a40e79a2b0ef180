"""The poses of the last two control steps, interpolated to the time of a scene push.

After each control step (or a jump: reset, seek, a rebuilt scene) the body poses and both
TCP frames are captured as the newest keyframe. A push at wall time ``now`` shows

    alpha = clip((now - t_cur) / period, 0, 1),   pose = interp(prev, cur, alpha)

with ``t_cur`` the wall time of the newest capture and ``period = CONTROL_DT / speed``: the
display trails the simulation by one control step, smooth at any update rate. A jump makes
both keyframes the new state (no sweep through the old one).
"""

from __future__ import annotations

import time

import numpy as np

from kinbi.robots.rig import SIDES
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.timing import CONTROL_DT
from kinbi.tasks.base import BimanualTask
from kinbi.viewer.mirror import BodyPoses, SceneMirror


class Keyframes:
    """The last two captures of the bodies and TCP frames (see the module docstring).

    Attributes:
        t_cur: wall time [s] (``time.perf_counter``) the newest keyframe is shown in full.
    """

    def __init__(self) -> None:
        self._prev: BodyPoses | None = None
        self._cur: BodyPoses | None = None
        self._tcp_prev: BodyPoses | None = None
        self._tcp_cur: BodyPoses | None = None
        self.t_cur = 0.0

    def capture(self, mirror: SceneMirror, env: BimanualTask, jump: bool) -> None:
        """The state of ``env`` as the newest keyframe (``jump``: as both)."""
        cur = mirror.capture(env.data)
        tcp = env.tcp_poses()
        tcp_cur = BodyPoses(np.array([tcp[s].translation for s in SIDES]),
                            np.array([matrix_to_quat(tcp[s].rotation) for s in SIDES]))
        if jump or self._cur is None:
            self._prev, self._tcp_prev = cur, tcp_cur
        else:
            self._prev, self._tcp_prev = self._cur, self._tcp_cur
        self._cur, self._tcp_cur = cur, tcp_cur
        self.t_cur = time.perf_counter() - (CONTROL_DT if jump else 0.0)

    def hold(self) -> None:
        """Show the newest keyframe in full from now on (after a pause: no interpolation
        across it)."""
        self.t_cur = time.perf_counter() - CONTROL_DT

    def alpha(self, now: float, period: float) -> float:
        """How far [0, 1] a push at ``now`` is from the previous keyframe to the newest."""
        if period <= 0:
            return 1.0
        return float(np.clip((now - self.t_cur) / period, 0.0, 1.0))

    def at(self, alpha: float) -> tuple[BodyPoses, BodyPoses]:
        """(bodies, TCP frames (2 rows: left, right)) interpolated to ``alpha``."""
        prev, cur, tcp_prev, tcp_cur = self._prev, self._cur, self._tcp_prev, self._tcp_cur
        if prev is None or cur is None or tcp_prev is None or tcp_cur is None:
            raise RuntimeError("Keyframes.at: no keyframe captured yet")
        return prev.interpolate(cur, alpha), tcp_prev.interpolate(tcp_cur, alpha)
