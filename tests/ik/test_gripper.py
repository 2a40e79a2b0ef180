import numpy as np
import pytest

from kinbi.errors import InvalidTargetError
from kinbi.ik.gripper import GRIPPER_RATE, GripperController
from kinbi.robots.spec import get_arm


@pytest.mark.parametrize("arm", ["panda", "z1"])
def test_rate_limit_and_mapping(arm):
    spec = get_arm(arm)
    g = GripperController(spec)
    assert g.joint_target() == pytest.approx(spec.gripper_open)
    steps = 0
    while g.command < 1.0:
        before = g.command
        g.update(1.0)
        assert g.command - before <= GRIPPER_RATE + 1e-12
        steps += 1
    assert steps == 10  # 2 / 0.2 control steps from open to closed
    assert g.joint_target() == pytest.approx(spec.gripper_closed)
    g.update(0.1)
    assert g.command == pytest.approx(0.8)
    assert g.state(spec.gripper_open) == pytest.approx(-1.0)
    assert g.state(spec.gripper_closed) == pytest.approx(1.0)


def test_nan_command_is_rejected():
    with pytest.raises(InvalidTargetError):
        GripperController(get_arm("panda")).update(np.nan)
