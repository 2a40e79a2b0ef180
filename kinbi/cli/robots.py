"""``kinbi robots``: the registered arms and grippers, and the Pinocchio-vs-MuJoCo parity check."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from kinbi.cli.base import EXIT_FAILED, write_json
from kinbi.errors import KinbiError


@dataclass(frozen=True)
class RobotsList:
    """List the registered arms and grippers: the built-in ones and those an installed package
    adds through the kinbi.arms / kinbi.grippers entry points."""

    def run(self) -> int:
        from kinbi.robots.gripper import get_gripper, list_grippers
        from kinbi.robots.spec import get_arm, list_arms

        names = list_arms()
        width = max([8, *map(len, names)])
        for name in names:
            spec = get_arm(name)
            mount = spec.gripper_mount
            where = (f"{mount.gripper.name} on {mount.flange}" if mount is not None
                     else f"tcp on {spec.ee_parent}")
            if mount is not None and mount.spacer:
                where += f" (a {1000 * mount.spacer:.0f} mm spacer)"
            print(f"{name:{width}s} {len(spec.arm_joints)} joints, {where}: {spec.description}")
        for name in list_grippers():
            print(f"gripper {name}: {get_gripper(name).description} "
                  f"(mount on any arm: robots check --urdf PATH --ee FLANGE --gripper {name})")
        return 0


@dataclass(frozen=True)
class RobotsCheck:
    """Pinocchio-vs-MuJoCo parity: FK of every link, Jacobian vs finite differences, gravity."""

    name: tyro.conf.Positional[str | None] = None
    """registered arm name (or use --urdf and --ee)"""
    urdf: Path | None = None
    """any URDF (example-robot-data meshes are resolved)"""
    ee: str | None = None
    """end-effector frame of --urdf (with --gripper: the flange link the gripper is bolted
    to)"""
    gripper: str | None = None
    """mount this registered gripper (e.g. panda_hand) on --ee of --urdf"""
    spacer: float = 0.0
    """with --gripper: a cylindrical spacer this long [m] between flange and gripper"""
    all: bool = False
    """check every registered arm (composites with mounted grippers included)"""
    base_poses: int = 4
    configurations: int = 10
    seed: int = 0
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.robots.gripper import get_gripper
        from kinbi.robots.loader import spec_from_urdf
        from kinbi.robots.spec import get_arm, list_arms

        if self.all:
            if self.name is not None or self.urdf is not None:
                raise KinbiError("--all checks every registered arm; drop NAME / --urdf")
        elif (self.name is None) == (self.urdf is None):
            raise KinbiError("give either a registered arm NAME or --urdf PATH --ee FRAME "
                             "(or --all)")
        if self.gripper is not None and self.urdf is None:
            raise KinbiError("--gripper goes with --urdf PATH --ee FLANGE")
        if self.spacer and self.gripper is None:
            raise KinbiError("--spacer goes with --gripper")
        if self.base_poses < 1 or self.configurations < 1:
            raise KinbiError("--base-poses and --configurations must be >= 1")
        if self.urdf is not None:
            if self.ee is None:
                raise KinbiError("--urdf needs --ee FRAME (the end-effector frame)")
            spec = spec_from_urdf(self.urdf, self.ee)
            if self.gripper is not None:
                spec = spec.with_gripper(get_gripper(self.gripper), spacer=self.spacer)
            specs = [spec]
        elif self.all:
            specs = [get_arm(n) for n in list_arms()]
        else:
            assert self.name is not None  # NAME or --urdf, checked above
            specs = [get_arm(self.name)]
        reports = []
        for spec in specs:
            reports.append(self._check(spec))
        ok = all(r.ok for r in reports)
        write_json(self.json, reports[0].to_dict() if len(reports) == 1 else
                    {"ok": bool(ok), "arms": [r.to_dict() for r in reports]})
        return 0 if ok else EXIT_FAILED

    def _check(self, spec):
        from kinbi.robots.check import FK_TOL, GRAVITY_TOL, JACOBIAN_TOL, check_arm

        report = check_arm(spec, self.base_poses, self.configurations, self.seed)
        n = report.base_poses * report.configurations
        print(f"{spec.name}: {n} configurations x {report.links} links, random base poses")
        print(f"  FK (every link) max error      {report.fk_error:.2e}  (tol {FK_TOL:.0e})")
        print(f"  Jacobian vs finite differences {report.jacobian_fd_error:.2e}  "
              f"(tol {JACOBIAN_TOL:.0e})")
        print(f"  Jacobian Pinocchio vs MuJoCo   {report.jacobian_mujoco_error:.2e}")
        print(f"  gravity torque vs qfrc_bias    {report.gravity_error:.2e}  "
              f"(tol {GRAVITY_TOL:.0e})")
        print(f"  mass matrix vs mj_fullM        {report.mass_matrix_error:.2e}")
        print("  OK" if report.ok else "  FAILED")
        return report
