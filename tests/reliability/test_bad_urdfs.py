"""`kinbi robots check --urdf` on URDFs that are not arms: one line each, no C++ log."""

from __future__ import annotations

import pytest

from kinbi.cli import main

LIMIT = '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
URDFS = {
    "a joint's child link missing": (
        f'<robot name="r"><link name="a"/><joint name="j1" type="revolute"><parent link="a"/>'
        f'<child link="ghost"/>{LIMIT}</joint></robot>', "child link [ghost] of joint [j1]"),
    "a joint cycle": (
        f'<robot name="r"><link name="a"/><link name="b"/><joint name="j1" type="revolute">'
        f'<parent link="a"/><child link="b"/>{LIMIT}</joint><joint name="j2" '
        f'type="revolute"><parent link="b"/><child link="a"/>{LIMIT}</joint></robot>',
        "No root link found"),
    "no joint": ('<robot name="r"><link name="a"/></robot>', "no movable joint"),
}


@pytest.mark.parametrize("case", sorted(URDFS))
def test_urdfs_that_are_not_arms_are_one_line_errors(tmp_path, capfd, case):
    text, message = URDFS[case]
    path = tmp_path / "r.urdf"
    path.write_text(text)
    assert main(["robots", "check", "--urdf", str(path), "--ee", "a"]) == 2
    err = capfd.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and "Traceback" not in err, err
