"""The README's pictures: one frame of every task's expert, and the strip at the top.

Each task's waypoint expert runs episode 0 (osc, two Pandas); the frame at ``moment`` (a
share of the episode's length, 1.0 = its last step) is rendered with kinbi's offscreen
renderer (:class:`kinbi.sim.render.OffscreenRenderer`, OSMesa on a machine without a display)
from a free camera aimed at the task's workspace, 640 x 480, and stored downscaled to
320 x 240 as JPEG (about 15 KB). The camera is given in the task's frame and moved with its
global transform, so ``lift_rotated`` is seen as ``lift`` is. The strip is three frames of
``pick_place`` (pick, hand over, place) side by side, 960 x 240. ``--viewer PNG`` also
stores a ``kinbi view --screenshot`` (1280 x 720 PNG, ~300 KB) as a 960 x 540 JPEG (~45 KB).

    MUJOCO_GL=osmesa python docs/img/make_gallery.py [--tasks lift quad_insert] [--out docs/img]
    kinbi view --checkpoint pretrained:actionflow-lift --seed 100000 --screenshot /tmp/v.png \
        --screenshot-step 30
    python docs/img/make_gallery.py --viewer /tmp/v.png --tasks   # only the screenshot

Writes ``OUT/tasks/<task>.jpg`` and ``OUT/kinbi.jpg`` (and ``OUT/viewer-policy.jpg``);
episodes are deterministic, so a rerun gives the same pictures.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from kinbi.sim.render import OffscreenRenderer  # noqa: E402
from kinbi.tasks import list_tasks, make_task  # noqa: E402
from kinbi.tasks.expert import WaypointExpert  # noqa: E402

RENDER = (640, 480)
"""Rendered frame width, height [px] (downscaled by 2: smooth edges without MSAA settings)."""
STORED = (320, 240)
"""Stored picture width, height [px]."""
VIEWER = (960, 540)
"""Stored viewer screenshot width, height [px]."""
JPEG = {"quality": 85, "optimize": True}


@dataclass(frozen=True)
class Shot:
    """Where to look and when.

    Attributes:
        moment: share of the expert episode's length at which the frame is taken (0, 1].
        lookat: the point looked at, in the task's frame [m].
        distance: camera distance from ``lookat`` [m].
        elevation: camera elevation [deg] (negative: from above).
        at_hands: look at the midpoint of the two TCPs at ``moment`` (plus ``lookat``)
            instead, for tasks whose action happens between the hands.
    """

    moment: float
    lookat: tuple[float, float, float] = (-0.05, 0.0, 0.2)
    distance: float = 1.6
    elevation: float = -35.0
    at_hands: bool = False


SHOTS = {
    "lift": Shot(1.0, (0.0, 0.0, 0.15), 1.3),
    "lift_rotated": Shot(1.0, (0.0, 0.0, 0.15), 1.3),
    "peg_in_hole": Shot(1.0, (0.0, 0.0, -0.05), 1.0, -25.0, at_hands=True),
    "quad_insert": Shot(0.85, (0.0, 0.0, -0.05), 0.9, -40.0, at_hands=True),
    "handover_simple": Shot(0.65, (0.0, 0.0, -0.05), 1.1, -30.0, at_hands=True),
    "handover": Shot(0.8, (0.0, 0.0, -0.05), 1.1, -30.0, at_hands=True),
    "pick_place": Shot(0.5),
    "transport": Shot(0.8, (0.0, 0.0, 0.1), 1.6, -45.0),
    "place_ball": Shot(0.8, (0.0, 0.0, 0.15), 1.4),
    "hinged_bin": Shot(0.65, (0.0, 0.0, 0.15), 1.4),
}
"""Per task; a task not listed (a user's own) gets ``Shot(0.7)``."""

STRIP = ("pick_place", (0.25, 0.5, 0.97))
"""The top picture: this task's frames at these moments."""


def camera(env, shot: Shot) -> mujoco.MjvCamera:
    """A free camera looking at ``shot.lookat`` (or the TCPs' midpoint) from the table's
    front (+x), both moved by the env's global transform."""
    T = env.config.global_transform
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    if shot.at_hands:
        hands = np.mean([p.translation for p in env.tcp_poses().values()], axis=0)
        cam.lookat[:] = hands + T.rotation @ np.array(shot.lookat)
    else:
        cam.lookat[:] = T.act(np.array(shot.lookat))
    yaw = math.degrees(math.atan2(T.rotation[1, 0], T.rotation[0, 0]))
    cam.azimuth = 180.0 + yaw
    cam.distance, cam.elevation = shot.distance, shot.elevation
    return cam


def frames(task: str, shot: Shot, moments: tuple[float, ...]) -> list[Image.Image]:
    """The expert's episode 0 of ``task`` rendered at each of ``moments``, STORED size."""
    env = make_task(task)
    expert = WaypointExpert(env)
    episode = expert.rollout(0)
    if not episode.success:
        raise SystemExit(f"{task}: the expert failed episode 0 ({episode.reason})")
    wanted = {max(1, round(m * episode.length)) for m in moments}
    taken: dict[int, Image.Image] = {}
    for step, _ in enumerate(expert.steps(0), start=1):  # the same episode again
        if step in wanted:
            renderer = OffscreenRenderer(RENDER[1], RENDER[0], camera=camera(env, shot))
            rgb = renderer.render(env.model, env.data)
            renderer.close()
            taken[step] = Image.fromarray(rgb).resize(STORED, Image.LANCZOS)
    return [taken[max(1, round(m * episode.length))] for m in moments]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=None,
                        help="only these tasks' pictures, no strip (default: every task and "
                             "the strip)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--viewer", type=Path, default=None,
                        help="a kinbi view --screenshot PNG to store as viewer-policy.jpg")
    args = parser.parse_args()
    (args.out / "tasks").mkdir(parents=True, exist_ok=True)
    saved = []
    if args.viewer is not None:
        screenshot = Image.open(args.viewer).convert("RGB").resize(VIEWER, Image.LANCZOS)
        saved.append((screenshot, args.out / "viewer-policy.jpg"))
    for task in list_tasks() if args.tasks is None else args.tasks:
        shot = SHOTS.get(task, Shot(0.7))
        saved.append((frames(task, shot, (shot.moment,))[0], args.out / "tasks" / f"{task}.jpg"))
    if args.tasks is None:
        task, moments = STRIP
        strip = Image.new("RGB", (STORED[0] * len(moments), STORED[1]))
        for k, im in enumerate(frames(task, SHOTS[task], moments)):
            strip.paste(im, (k * STORED[0], 0))
        saved.append((strip, args.out / "kinbi.jpg"))
    for image, path in saved:
        image.save(path, **JPEG)
        print(f"{path}: {image.width} x {image.height}, {path.stat().st_size / 1e3:.0f} KB")


if __name__ == "__main__":
    main()
