"""Locate example-robot-data and turn one URDF into the text both engines read.

example-robot-data 6.x ships data files only (under its install prefix's
``share/example-robot-data/robots``) and no Python loader, so the folder is found through
the installed distribution's file list. :func:`prepare_urdf` rewrites a URDF once:

* ``package://`` and relative mesh paths become absolute paths;
* ``<visual>`` elements are dropped (MuJoCo cannot read the ``.dae`` visual meshes; the STL
  collision meshes are rendered instead);
* fixed joints that share a link's name are renamed ``<name>_fixed`` (Pinocchio would
  otherwise hold two frames of one name);
* a ``<mujoco><compiler fusestatic="false" .../></mujoco>`` block keeps fixed links as bodies
  so that end-effector frames survive in MuJoCo.

The same prepared text is then parsed by Pinocchio (:func:`pinocchio.buildModelFromXML`) and
by MuJoCo (:meth:`mujoco.MjSpec.from_string`), so the two models come from one description.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from kinbi.errors import KinbiError, RobotDataNotFoundError

ROBOTS_SUBDIR = Path("share") / "example-robot-data" / "robots"
PACKAGE_PREFIX = "package://"
MESH_EXTENSIONS_MUJOCO = (".stl", ".obj", ".msh")


class UrdfError(KinbiError, ValueError):
    """A URDF cannot be parsed or refers to meshes that cannot be used."""


@functools.cache
def robots_dir() -> Path:
    """Return example-robot-data's ``robots`` folder.

    Looks, in order, at ``$KINBI_ROBOTS_DIR``, the installed ``example-robot-data``
    distribution's file list, and the usual install prefixes of this interpreter.
    """
    override = os.environ.get("KINBI_ROBOTS_DIR")
    if override:
        path = Path(override)
        if not path.is_dir():
            raise RobotDataNotFoundError(f"KINBI_ROBOTS_DIR={override!r} is not a directory")
        return path
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        for file in dist.files or ():
            parts = Path(file).parts
            if "robots" in parts and "example-robot-data" in parts:
                i = parts.index("robots")
                candidates.append(Path(str(dist.locate_file(Path(*parts[: i + 1])))))
                break
    for prefix in (sys.prefix, Path(sys.prefix) / "lib" / f"python{sys.version_info.major}."
                   f"{sys.version_info.minor}" / "site-packages" / "cmeel.prefix"):
        candidates.append(Path(prefix) / ROBOTS_SUBDIR)
    for path in candidates:
        if path.is_dir():
            return path.resolve()
    raise RobotDataNotFoundError(
        "example-robot-data's robots folder was not found; install it with "
        "`pip install example-robot-data` or set KINBI_ROBOTS_DIR"
    )


def resolve_mesh_path(uri: str, urdf_dir: Path) -> Path:
    """Map a URDF mesh reference to an absolute path.

    ``package://example-robot-data/robots/X`` and ``package://X_description/...`` resolve
    inside :func:`robots_dir`; other relative paths resolve against the URDF's folder.
    """
    if uri.startswith(PACKAGE_PREFIX):
        rest = uri[len(PACKAGE_PREFIX):]
        head = "example-robot-data/robots/"
        if rest.startswith(head):
            return robots_dir() / rest[len(head):]
        return robots_dir() / rest
    if uri.startswith("file://"):
        return Path(uri[len("file://"):])
    path = Path(uri)
    return path if path.is_absolute() else (urdf_dir / path)


def _usable_collision_mesh(path: Path) -> Path:
    """Return a mesh file MuJoCo can read for ``path`` (a sibling STL for a ``.dae``)."""
    if path.suffix.lower() in MESH_EXTENSIONS_MUJOCO:
        return path
    for ext in (".stl", ".STL"):
        sibling = path.with_suffix(ext)
        if sibling.is_file():
            return sibling
    raise UrdfError(f"collision mesh {path} has a format MuJoCo cannot read and no STL beside it")


@dataclass(frozen=True)
class PreparedUrdf:
    """A URDF rewritten so that Pinocchio and MuJoCo both read it unchanged.

    Attributes:
        xml: the rewritten URDF text.
        source: the file it came from.
        link_names: every ``<link>`` name, in file order.
        joint_names: every ``<joint>`` name, in file order (fixed joints included).
    """

    xml: str
    source: Path
    link_names: tuple[str, ...]
    joint_names: tuple[str, ...]


def prepare_urdf(path: str | Path) -> PreparedUrdf:
    """Read a URDF and rewrite it for both engines (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise RobotDataNotFoundError(f"URDF {path} does not exist")
    return _prepare_cached(path.resolve())


@functools.cache
def _prepare_cached(path: Path) -> PreparedUrdf:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise UrdfError(f"{path} is not valid XML: {exc}") from exc
    if root.tag != "robot":
        raise UrdfError(f"{path} is not a URDF (root element <{root.tag}>, expected <robot>)")
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    for mesh in root.iter("mesh"):
        resolved = _usable_collision_mesh(resolve_mesh_path(mesh.get("filename", ""), path.parent))
        if not resolved.is_file():
            raise RobotDataNotFoundError(f"{path.name}: mesh {resolved} does not exist")
        mesh.set("filename", str(resolved))
    # A fixed joint named like a link gives Pinocchio two frames of one name; rename it.
    links = {link.get("name") for link in root.findall("link")}
    for joint in root.findall("joint"):
        if joint.get("type") == "fixed" and joint.get("name") in links:
            joint.set("name", f"{joint.get('name')}_fixed")
    for old in root.findall("mujoco"):
        root.remove(old)
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(extension, "compiler", fusestatic="false", discardvisual="false",
                  strippath="false", balanceinertia="false", angle="radian")
    return PreparedUrdf(
        xml=ET.tostring(root, encoding="unicode"),
        source=path,
        link_names=tuple(link.get("name", "") for link in root.findall("link")),
        joint_names=tuple(joint.get("name", "") for joint in root.findall("joint")),
    )
