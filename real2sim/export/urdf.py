"""URDF export (PyBullet, ROS, yourdfpy): urdf/<name>.urdf per object and urdf/support.urdf.

An object's link frame is its body frame in manifest.json, so a client places it at the manifest's
`T_world_body` (URDF carries no world pose). Visual: the textured OBJ (its MTL names the texture).
Collision: the fitted primitive as URDF's own box / cylinder / sphere, else one <collision> per hull
file. Parts welded to an object are child links on fixed joints; parts on a hinge or slide are child
links on revolute / prismatic joints with their limits, damping and friction. Such a link's frame
sits on its joint axis (manifest `joint.pos`), turned like the part's body frame in the closed state,
its visual, collision and inertial origins offset to the body; q = 0 is the closed state (URDF keeps
no initial joint position: set the joint to manifest `joint.value` for the state it was seen in).
The support is a fixed box link whose frame is the world frame. Mesh paths are relative to urdf/
("../assets/…").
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


def _link(robot: ET.Element, obj: SceneObject, offset: np.ndarray | None = None) -> None:
    """The object's link; `offset` (3,): the body frame's origin in the link frame [m] (jointed parts)."""
    n = obj.name
    d = np.zeros(3) if offset is None else np.asarray(offset, float)
    T_offset = np.eye(4)
    T_offset[:3, 3] = d
    link = ET.SubElement(robot, "link", name=n)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=numbers_text(obj.mass.com + d), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{obj.mass.mass:.9g}")
    I = obj.mass.inertia
    ET.SubElement(inertial, "inertia", ixx=f"{I[0, 0]:.9g}", ixy=f"{I[0, 1]:.9g}", ixz=f"{I[0, 2]:.9g}",
                  iyy=f"{I[1, 1]:.9g}", iyz=f"{I[1, 2]:.9g}", izz=f"{I[2, 2]:.9g}")
    visual = ET.SubElement(link, "visual", name=f"{n}_visual")
    if offset is not None:
        _origin(visual, T_offset)
    ET.SubElement(ET.SubElement(visual, "geometry"), "mesh", filename=f"{ASSETS}/{n}/{n}.obj")
    primitive = obj.collision.get("primitive")
    if primitive:
        collision = ET.SubElement(link, "collision", name=f"{n}_collision_0")
        _origin(collision, T_offset @ np.asarray(primitive["T_body_geom"], float))
        _primitive_geometry(ET.SubElement(collision, "geometry"), primitive)
    else:
        for i in range(len(obj.hulls)):
            collision = ET.SubElement(link, "collision", name=f"{n}_collision_{i}")
            if offset is not None:
                _origin(collision, T_offset)
            ET.SubElement(ET.SubElement(collision, "geometry"), "mesh",
                          filename=f"{ASSETS}/{n}/{n}_collision_{i}.obj")
    contact = ET.SubElement(link, "contact")  # PyBullet's friction extension
    ET.SubElement(contact, "lateral_friction", value=f"{obj.mass.friction:.6g}")


def _add_subtree(robot: ET.Element, scene: Scene, obj: SceneObject, offset: np.ndarray | None = None) -> None:
    _link(robot, obj, offset)
    for child in scene.children(obj):
        T_parent_child = np.linalg.inv(obj.T_world_body) @ child.T_world_body
        if offset is not None:  # this link's frame is offset from its body frame
            T_parent_child[:3, 3] += offset
        if child.joint is None:
            _add_subtree(robot, scene, child)
            joint = ET.SubElement(robot, "joint", name=f"{child.name}_weld", type="fixed")
            ET.SubElement(joint, "parent", link=obj.name)
            ET.SubElement(joint, "child", link=child.name)
            _origin(joint, T_parent_child)
            continue
        spec = child.joint
        T_closed = spec.motion(-spec.value) @ np.linalg.inv(obj.T_world_body) @ child.T_world_body
        T_frame = T_closed.copy()  # on the axis, turned like the closed body
        T_frame[:3, 3] = spec.pos
        if offset is not None:
            T_frame[:3, 3] += offset
        _add_subtree(robot, scene, child, T_closed[:3, :3].T @ (T_closed[:3, 3] - spec.pos))
        kind, limits = ("revolute", spec.range) if spec.type == "hinge" else ("prismatic", spec.range)
        joint = ET.SubElement(robot, "joint", name=f"{child.name}_joint", type=kind)
        ET.SubElement(joint, "parent", link=obj.name)
        ET.SubElement(joint, "child", link=child.name)
        _origin(joint, T_frame)
        ET.SubElement(joint, "axis", xyz=numbers_text(T_closed[:3, :3].T @ spec.axis))
        ET.SubElement(joint, "limit", lower=f"{limits[0]:.9g}", upper=f"{limits[1]:.9g}", effort="100", velocity="10")
        ET.SubElement(joint, "dynamics", damping=f"{spec.damping:.6g}", friction=f"{spec.frictionloss:.6g}")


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
