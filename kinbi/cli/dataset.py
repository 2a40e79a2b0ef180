"""``kinbi dataset``: inspect, verify, extract, export and import datasets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from kinbi.cli.base import EXIT_FAILED, write_json


@dataclass(frozen=True)
class DatasetInfo:
    """Episodes, steps, failures, keys and env args of a dataset."""

    file: tyro.conf.Positional[Path]
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.data.replay import info

        r = info(self.file)
        a = r["env_args"]
        print(f"{r['file']}: task {a['task']} ({a['backend']}, {a['arm']}), "
              f"{r['episodes']} episodes, {r['steps']} steps (mean {r['mean_length']:.1f}), "
              f"{r['failures']} failed of {r['tried']} tried")
        print(f"  kinbi {a['kinbi_version']}, MuJoCo {a['mujoco_version']}; masks "
              + ", ".join(f"{k} {n}" for k, n in r["masks"].items()))
        print(f"  per demo: {', '.join(r['datasets'])}; obs: {', '.join(r['obs_keys'])}")
        for reason, count in r["failure_reasons"].items():
            print(f"  {count} x {reason}")
        write_json(self.json, r)
        return 0


@dataclass(frozen=True)
class DatasetVerify:
    """Replay every stored state and action; fail on any mismatch above 1e-12."""

    file: tyro.conf.Positional[Path]

    def run(self) -> int:
        from kinbi.data.replay import TOLERANCE, verify

        checks = verify(self.file)
        bad = [c for c in checks if not c.ok()]
        for c in bad:
            if max(c.obs_error, c.state_error) > TOLERANCE:
                print(f"{self.file}: {c.name}: observation error {c.obs_error:.3g}, state "
                      f"error {c.state_error:.3g} (tolerance {TOLERANCE:g})")
            for problem in c.problems:
                print(f"{self.file}: {c.name}: {problem}")
        demos = [c for c in checks if c.name != "file"]
        steps = sum(c.steps for c in demos)
        worst = max((max(c.obs_error, c.state_error) for c in demos), default=0.0)
        print(f"{self.file}: {sum(c.ok() for c in demos)} of {len(demos)} demos replay "
              f"exactly ({steps} steps, largest difference {worst:.3g})"
              + ("; the file's index disagrees with its demos" if any(
                  c.name == "file" for c in bad) else ""))
        return EXIT_FAILED if bad else 0


@dataclass(frozen=True)
class DatasetExtract:
    """Compute another observation set (poses or images) from stored states into a new file."""

    file: tyro.conf.Positional[Path]
    out: Path
    view: str = "poses"
    """poses (per-step SE(3) of every observed pose) or images (offscreen RGB)"""
    camera: str = "overview"
    size: int = 84
    """image height and width [px]"""
    overwrite: bool = False
    """replace an existing --out (atomically, after the new file is complete)"""
    FILE_OUTPUTS = ("out",)

    def run(self) -> int:
        from kinbi.data.extract import extract

        n = extract(self.file, self.out, self.view, camera=self.camera, size=self.size,
                    overwrite=self.overwrite)
        print(f"{self.out}: {n} demos with the {self.view} view")
        return 0


@dataclass(frozen=True)
class DatasetExport:
    """Write a dataset as a LeRobotDataset v3.0 directory (parquet, mp4 with --images)."""

    file: tyro.conf.Positional[Path]
    out: Path
    """the new dataset directory"""
    format: str = "lerobot"
    """lerobot (LeRobotDataset v3.0)"""
    images: bool = False
    """also videos: the file's obs/<camera>_image frames, else rendered from its states"""
    camera: str = "overview"
    size: int = 84
    """rendered image height and width [px]"""
    data_file_size_mb: float = 100.0
    """start the next parquet file beyond this size [MB]"""
    video_file_size_mb: float = 200.0
    """start the next mp4 file beyond this size [MB]"""
    overwrite: bool = False
    """replace an existing --out directory (once the new one is complete)"""

    def run(self) -> int:
        from kinbi.data.lerobot import export

        r = export(self.file, self.out, format=self.format, images=self.images,
                   camera=self.camera, size=self.size, overwrite=self.overwrite,
                   data_file_size_mb=self.data_file_size_mb,
                   video_file_size_mb=self.video_file_size_mb)
        print(f"{r.out}: LeRobot v3.0, {r.episodes} episodes, {r.frames} frames in "
              f"{r.data_files} data file(s)"
              + (f", {r.video_files} video file(s)" if r.video_files else "")
              + f" ({r.seconds:.1f} s)")
        return 0


@dataclass(frozen=True)
class DatasetImport:
    """Read a LeRobot v3.0 export of kinbi data back into a kinbi dataset (no states)."""

    directory: tyro.conf.Positional[Path]
    task: str
    out: Path
    backend: str = "osc"
    """recorded in env_args when the export has no meta/kinbi.json"""
    arm: str = "panda"
    """recorded in env_args when the export has no meta/kinbi.json"""
    overwrite: bool = False
    """replace an existing --out (atomically, after the new file is complete)"""
    FILE_OUTPUTS = ("out",)

    def run(self) -> int:
        from kinbi.data.lerobot_import import import_lerobot

        r = import_lerobot(self.directory, self.task, self.out, overwrite=self.overwrite,
                           backend=self.backend, arm=self.arm)
        print(f"{r.out}: {r.episodes} demos, {r.frames} steps from {self.directory} "
              "(no states: trains vector policies, cannot be replayed)")
        return 0
