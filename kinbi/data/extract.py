"""Other observation sets computed from stored states, written to a new dataset file.

Datasets store states; any observation can be derived from them later (thesis section 7.2).
Two views ship with kinbi:

* ``poses``: every pose of :meth:`BimanualTask.poses` per step, ``obs/<name>_pose``
  (T, 7: position, wxyz quaternion) and ``obs/<name>_features`` (T, F) — the input of
  pose-based policies (ActionFlow);
* ``images``: RGB frames of a scene camera from MuJoCo's offscreen renderer,
  ``obs/<camera>_image`` (T, H, W, 3) uint8, gzip-compressed per frame (on CPU set
  ``MUJOCO_GL=osmesa``).

Everything else of the source (states, actions, action poses, rewards, attributes, masks)
is copied unchanged; the source file is never modified.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from kinbi.data.replay import env_for
from kinbi.data.store import DatasetError, demo_names, env_args, reading
from kinbi.errors import UnknownNameError
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.render import OffscreenRenderer
from kinbi.tasks.base import BimanualTask

VIEWS = ("poses", "images")


def pose_view(env: BimanualTask) -> dict[str, np.ndarray]:
    """The current poses as flat arrays: ``<name>_pose`` (7,), ``<name>_features`` (F,)."""
    out = {}
    for name, (T, features) in env.poses().items():
        out[f"{name}_pose"] = np.concatenate([T.translation, matrix_to_quat(T.rotation)])
        out[f"{name}_features"] = np.asarray(features, dtype=np.float64)
    return out


class ImageView:
    """RGB frames (H, W, 3) of ``camera`` from MuJoCo's offscreen renderer."""

    def __init__(self, camera: str = "overview", height: int = 84, width: int = 84):
        self.camera, self.height, self.width = camera, height, width
        self._renderer = OffscreenRenderer(height, width, camera, DatasetError)

    def __call__(self, env: BimanualTask) -> dict[str, np.ndarray]:
        # the renderer follows the scene, rebuilt when the geometry changes
        return {f"{self.camera}_image": self._renderer.render(env.model, env.data).copy()}

    def close(self) -> None:
        self._renderer.close()


def extract(src: str | Path, dst: str | Path, view: str, camera: str = "overview",
            size: int = 84, demos: list[str] | None = None, overwrite: bool = False) -> int:
    """Write ``dst``: the demos of ``src`` with the observations of ``view``; returns the
    number of demos written. ``dst`` is written to a temporary name and renamed at the end,
    so an interrupted extraction leaves no partial file; an existing ``dst`` is refused
    unless ``overwrite`` (and then replaced only once the new file is complete); a second
    extraction into the same ``dst`` while one runs is refused (OutputBusyError)."""
    from kinbi.outputs import OutputLock

    with OutputLock(Path(dst), "extraction output"):
        return _extract(src, dst, view, camera, size, demos, overwrite)


def _extract(src: str | Path, dst: str | Path, view: str, camera: str, size: int,
             demos: list[str] | None, overwrite: bool) -> int:
    from kinbi.outputs import OutputError, atomic_path, check_output, os_reason

    src, dst = Path(src), Path(dst)
    if view not in VIEWS:
        raise UnknownNameError("observation view", view, VIEWS)
    if dst.resolve() == src.resolve():
        raise DatasetError(f"{dst}: the output must be a new file, not the source")
    if view == "images":  # before OpenGL is asked for a 0-pixel canvas and blamed
        from kinbi.limits import check_count

        check_count("--size", size, 1, 4096)
    check_output(dst, overwrite, "extraction output")
    compute: Callable[[BimanualTask], dict[str, np.ndarray]]
    images = ImageView(camera, size, size) if view == "images" else None
    compute = images if images is not None else pose_view
    try:  # a unique temporary beside dst (through a link: beside its target), renamed
        with atomic_path(dst) as tmp, reading(src) as f, h5py.File(tmp, "w") as out:
            env = env_for(env_args(f), src)
            if images is not None and camera not in [env.model.camera(i).name
                                                     for i in range(env.model.ncam)]:
                raise UnknownNameError("camera", camera, [env.model.camera(i).name
                                                          for i in range(env.model.ncam)])
            for key, value in f["data"].attrs.items():
                out.require_group("data").attrs[key] = value
            out["data"].attrs["observation_view"] = view
            if "mask" in f:
                f.copy(f["mask"], out, name="mask")
            names = demo_names(f) if demos is None else demos
            for name in names:
                group = f["data"][name]
                g = out["data"].create_group(name)
                for key, value in group.attrs.items():
                    g.attrs[key] = value
                for key in group:
                    if key != "obs":
                        group.copy(group[key], g, name=key)
                frames: dict[str, list[np.ndarray]] = {}
                for state in group["states"][()]:
                    env.set_state(state)
                    for key, value in compute(env).items():
                        frames.setdefault(key, []).append(value)
                obs = g.create_group("obs")
                for key, values in frames.items():
                    array = np.stack(values)
                    if array.dtype == np.uint8:
                        obs.create_dataset(key, data=array, compression="gzip",
                                           chunks=(1, *array.shape[1:]))
                    else:
                        obs.create_dataset(key, data=array)
    except OSError as exc:  # the output's (reading()'s errors are DatasetErrors)
        raise OutputError(f"{dst}: cannot write ({os_reason(exc)}); nothing was written "
                          "there") from None
    finally:
        if images is not None:
            images.close()
    return len(names)
