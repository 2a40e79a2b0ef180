"""kinbi: kinematics-first bimanual imitation learning on Pinocchio and MuJoCo."""

from kinbi.portable_math import apply as _portable_math

_portable_math()  # KINBI_PORTABLE_MATH=1: one kernel path on every CPU, before numpy and torch

from kinbi.errors import (  # noqa: E402 (after the pinning, which must come first)
    ConfigError,
    FrameNotFoundError,
    InvalidTargetError,
    KinbiError,
    RobotDataNotFoundError,
    UnknownNameError,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "FrameNotFoundError",
    "InvalidTargetError",
    "KinbiError",
    "RobotDataNotFoundError",
    "UnknownNameError",
    "__version__",
]
