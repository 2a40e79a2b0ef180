import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from kinbi.errors import RobotDataNotFoundError
from kinbi.robots.urdf import UrdfError, prepare_urdf, resolve_mesh_path, robots_dir


def test_robots_dir_holds_the_registered_arms():
    root = robots_dir()
    assert (root / "panda_description" / "urdf" / "panda.urdf").is_file()
    assert (root / "z1_description" / "urdf" / "z1.urdf").is_file()


def test_package_uris_resolve_inside_robots_dir():
    path = resolve_mesh_path(
        "package://example-robot-data/robots/panda_description/meshes/collision/link0.stl",
        Path("/nowhere"))
    assert path == robots_dir() / "panda_description/meshes/collision/link0.stl"
    assert path.is_file()
    assert resolve_mesh_path("meshes/a.stl", Path("/x/urdf")) == Path("/x/urdf/meshes/a.stl")


def test_prepared_urdf_has_absolute_stl_meshes_and_no_visuals():
    prepared = prepare_urdf(robots_dir() / "panda_description/urdf/panda.urdf")
    root = ET.fromstring(prepared.xml)
    assert not list(root.iter("visual"))
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(Path(m).is_absolute() and Path(m).is_file() for m in meshes)
    assert all(m.lower().endswith(".stl") for m in meshes)
    compiler = root.find("mujoco/compiler")
    assert compiler is not None and compiler.get("fusestatic") == "false"
    assert "panda_hand_tcp" in prepared.link_names


def test_fixed_joint_named_like_a_link_is_renamed():
    prepared = prepare_urdf(robots_dir() / "z1_description/urdf/z1.urdf")
    assert "gripperStator_fixed" in prepared.joint_names
    assert "gripperStator" in prepared.link_names


def test_missing_and_corrupt_files_raise_typed_errors(tmp_path):
    with pytest.raises(RobotDataNotFoundError):
        prepare_urdf(tmp_path / "absent.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(UrdfError, match="not valid XML"):
        prepare_urdf(bad)
    other = tmp_path / "other.urdf"
    other.write_text("<mujoco/>")
    with pytest.raises(UrdfError, match="not a URDF"):
        prepare_urdf(other)
    missing_mesh = tmp_path / "mesh.urdf"
    missing_mesh.write_text("<robot name='r'><link name='a'><collision><geometry>"
                            "<mesh filename='nothere.stl'/></geometry></collision></link></robot>")
    with pytest.raises(RobotDataNotFoundError, match="nothere.stl"):
        prepare_urdf(missing_mesh)
