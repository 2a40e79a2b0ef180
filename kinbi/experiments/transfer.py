"""Across arms and controllers (no thesis counterpart; issue 20): policies trained on Panda
``lift`` demonstrations collected with the ``osc`` tracker, rolled out unchanged on other
arm types, on a mixed rig, and with the ``ik`` tracker.

Policies act in TCP space (pose targets, or the thesis's delta action around the TCP), and
the registered arms share the Panda's hand, TCP convention and home TCP poses in the world
(:mod:`kinbi.robots.home`), so a checkpoint runs on any rig without a change; what differs
is the kinematics and dynamics below the TCP that the tracker hides. The measure is each
setup's success rate against the Panda's (``panda``: the invariance study's ``lift``
evaluation, the same cache step).

Presets:

* ``ci``: ``actionflow`` of the invariance study's ``ci`` model, 2 episodes per setup.
* ``cpu``: the invariance study's ``cpu`` models (same cells, so the same cache steps:
  ``--out`` shared with it trains nothing new), 100 episodes on the Panda, 50 on each other
  setup: 1-2 min of rollouts per model and setup for ActionFlow and noIPA on the loaded
  2-core machine (measured: 66-110 s), more for a policy whose episodes time out.
* ``thesis``: the invariance study's ``thesis`` models (seeds 0-4, best 3), 100 episodes per
  setup.

``transfer_ik`` (:func:`plan_ik`) is the reverse direction: the same cells trained on
``lift`` demonstrations collected with the ``ik`` tracker, rolled out with ``ik`` (their
training rig) and with ``osc``; same presets and budgets (``cpu``: a new dataset and models,
about 1 h of one core for ActionFlow and noIPA).
"""

from __future__ import annotations

from dataclasses import replace

import kinbi.experiments.invariance as invariance
from kinbi.experiments.plan import EvalSetup, Plan
from kinbi.robots.cross_arm import cross_arm_rigs

NAME = "transfer"
TASK = invariance.TASK
PANDA = invariance.LIFT
"""The training rig (Panda, osc): the invariance study's ``lift`` evaluation."""
ARMS = cross_arm_rigs()
"""The cross-arm set (the catalogue's notes): the registered arm types other than the
Panda's that carry its hand, and a mixed rig (``ur5``, ``xarm7``, ``z1``, ``panda+ur5``)."""
SETUPS = (*(EvalSetup(a, arm=a) for a in ARMS), EvalSetup("ik", backend="ik"))
"""Every setup besides :data:`PANDA`: each arm with ``osc``, and the Panda with ``ik``."""
CPU_EPISODES = 50
NAME_IK = "transfer_ik"
IK = EvalSetup("ik")
"""The reverse direction's training rig (Panda, ik; the plan's backend)."""
OSC = EvalSetup("osc", backend="osc")


def plan(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The transfer study at ``preset``: the invariance study's models and datasets,
    evaluated on :data:`PANDA` and :data:`SETUPS` (``transforms`` are not used)."""
    base = invariance.plan(preset)
    cells = tuple(c for c in base.cells if not c.variant)
    setups = tuple(s.with_episodes(CPU_EPISODES) for s in SETUPS) if preset == "cpu" \
        else SETUPS
    episodes = base.eval_episodes
    arms = ", ".join(s.label for s in SETUPS)
    return Plan(NAME, preset, f"the invariance study's {preset} models on {TASK} (Panda, "
                f"osc), rolled out on {arms}; {episodes} episodes on the Panda, "
                f"{setups[0].episodes or episodes} per other setup",
                base.collect, cells, (PANDA, *setups), episodes, keep_seeds=base.keep_seeds,
                train=base.train)


def plan_ik(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The reverse direction at ``preset``: the invariance study's cells trained on data
    collected with the ``ik`` tracker, evaluated with ``ik`` and with ``osc``."""
    base = plan(preset)
    osc = OSC.with_episodes(CPU_EPISODES) if preset == "cpu" else OSC
    return replace(base, study=NAME_IK, backend="ik", evals=(IK, osc),
                   description=f"the invariance study's {preset} cells trained on {TASK} "
                   f"data collected with ik (Panda), rolled out with ik and osc; "
                   f"{base.eval_episodes} episodes with ik, {osc.episodes or base.eval_episodes}"
                   " with osc")
