"""kinbi: kinematics-first bimanual imitation learning on Pinocchio and MuJoCo."""

from kinbi.errors import (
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
