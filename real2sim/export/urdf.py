"""URDF export (PyBullet, ROS, yourdfpy): urdf/<name>.urdf per object and urdf/support.urdf.

An object's link frame is its body frame in manifest.json, so a client places it at the manifest's
`T_world_body` (URDF carries no world pose). Visual: the textured OBJ (its MTL names the texture).
Collision: the fitted primitive as URDF's own box / cylinder / sphere, else one <collision> per hull
file. Parts welded to an object are child links on fixed joints; the support is a fixed box link
whose frame is the world frame. Mesh paths are relative to urdf/ ("../assets/…").
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from real2sim.geometry.attribute import numbers_text
from real2sim.scene import Scene, SceneObject

ASSETS = "../assets"


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    """<origin xyz rpy> of a (4, 4) transform (URDF rpy: fixed-axis roll, pitch, yaw)."""
    rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    ET.SubElement(parent, "origin", xyz=numbers_text(T[:3, 3]), rpy=numbers_text(rpy))


def _primitive_geometry(parent: ET.Element, primitive: dict) -> None:
    kind, size = primitive["kind"], np.asarray(primitive["size"], float)  # MuJoCo sizes: half extents
    if kind == "box":
        ET.SubElement(parent, "box", size=numbers_text(2 * size))
    elif kind == "cylinder":
        ET.SubElement(parent, "cylinder", radius=numbers_text(size[:1]), length=numbers_text(2 * size[1:2]))
    else:
        ET.SubElement(parent, "sphere", radius=numbers_text(size[:1]))


def _link(robot: ET.Element, obj: SceneObject) -> None:
    n = obj.name
    link = ET.SubElement(robot, "link", name=n)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=numbers_text(obj.mass.com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{obj.mass.mass:.9g}")
    I = obj.mass.inertia
    ET.SubElement(inertial, "inertia", ixx=f"{I[0, 0]:.9g}", ixy=f"{I[0, 1]:.9g}", ixz=f"{I[0, 2]:.9g}",
                  iyy=f"{I[1, 1]:.9g}", iyz=f"{I[1, 2]:.9g}", izz=f"{I[2, 2]:.9g}")
    visual = ET.SubElement(link, "visual", name=f"{n}_visual")
    ET.SubElement(ET.SubElement(visual, "geometry"), "mesh", filename=f"{ASSETS}/{n}/{n}.obj")
    primitive = obj.collision.get("primitive")
    if primitive:
        collision = ET.SubElement(link, "collision", name=f"{n}_collision_0")
        _origin(collision, np.asarray(primitive["T_body_geom"], float))
        _primitive_geometry(ET.SubElement(collision, "geometry"), primitive)
    else:
        for i in range(len(obj.hulls)):
            collision = ET.SubElement(link, "collision", name=f"{n}_collision_{i}")
            ET.SubElement(ET.SubElement(collision, "geometry"), "mesh",
                          filename=f"{ASSETS}/{n}/{n}_collision_{i}.obj")
    contact = ET.SubElement(link, "contact")  # PyBullet's friction extension
    ET.SubElement(contact, "lateral_friction", value=f"{obj.mass.friction:.6g}")


def _add_subtree(robot: ET.Element, scene: Scene, obj: SceneObject) -> None:
    _link(robot, obj)
    for child in scene.children(obj):
        _add_subtree(robot, scene, child)
        joint = ET.SubElement(robot, "joint", name=f"{child.name}_weld", type="fixed")
        ET.SubElement(joint, "parent", link=obj.name)
        ET.SubElement(joint, "child", link=child.name)
        _origin(joint, np.linalg.inv(obj.T_world_body) @ child.T_world_body)


def object_urdf(scene: Scene, root: SceneObject) -> str:
    """The URDF of a root object and the parts welded to it."""
    robot = ET.Element("robot", name=root.name)
    _add_subtree(robot, scene, root)
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode", xml_declaration=True) + "\n"


def support_urdf(scene: Scene) -> str:
    """The static support box; its link frame is the world frame (top face at z = 0)."""
    centre, half = scene.support_box()
    robot = ET.Element("robot", name="support")
    link = ET.SubElement(robot, "link", name="support")
    inertial = ET.SubElement(link, "inertial")  # fixed in the world: any mass; 0 is static in PyBullet
    ET.SubElement(inertial, "mass", value="0")
    ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
    for tag in ("visual", "collision"):
        element = ET.SubElement(link, tag, name=f"support_{tag}")
        ET.SubElement(element, "origin", xyz=numbers_text(centre), rpy="0 0 0")
        ET.SubElement(ET.SubElement(element, "geometry"), "box", size=numbers_text(2 * half))
    contact = ET.SubElement(link, "contact")
    ET.SubElement(contact, "lateral_friction", value=f"{scene.support_friction:.6g}")
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode", xml_declaration=True) + "\n"


def write_urdf(out: Path, scene: Scene) -> list[Path]:
    """urdf/<root name>.urdf per free or static object and urdf/support.urdf; returns their paths."""
    folder = out / "urdf"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for root in scene.roots():
        path = folder / f"{root.name}.urdf"
        path.write_text(object_urdf(scene, root))
        paths.append(path)
    (folder / "support.urdf").write_text(support_urdf(scene))
    return paths + [folder / "support.urdf"]
