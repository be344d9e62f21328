"""MJCF export in MuJoCo Menagerie style: scene.xml includes objects/<name>.xml (or, with
single_file, holds every body itself).

Each objects/<name>.xml also loads on its own: its asset paths are relative to the objects/ folder
("../assets/<name>/…", which scene.xml's meshdir="assets" resolves to the same files) and its geoms
carry their contact settings themselves rather than through default classes, so that any number of
object files, a Menagerie robot and the scene compose without a repeated class name.
"""

from __future__ import annotations

import functools
import string
from pathlib import Path
from xml.sax.saxutils import escape as xml_escape

import numpy as np
from PIL import Image

from real2sim.export.obj import write_obj
from real2sim.geometry.attribute import numbers_text
from real2sim.geometry.sim3 import matrix_to_quat_wxyz
from real2sim.scene import Scene, SceneObject, template_path

VISUAL = 'contype="0" conaffinity="0" group="2"'
"""A visual geom: drawn in group 2, never in contact."""
COLLISION = 'group="3" condim="4" solref="0.004 1"'
"""A collision geom: group 3 (hidden by default), torsional friction, a stiff but stable contact."""
HOLDING_FRICTION = 'solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001"'
"""A joint's dry friction as a stiff constraint (MuJoCo's default lets a lid held by it creep shut at
about 4°/s; this one, under 0.1°/s)."""
ASSETS = "../assets"
"""Asset paths in object files: relative to objects/ (and, through meshdir="assets", to OUT/)."""
_f = functools.partial(numbers_text, digits=6)


def write_object_assets(out: Path, obj: SceneObject) -> None:
    """assets/<name>/: textured OBJ + MTL + PNG, <name>_collision_<i>.obj hulls and hypotheses/<h>.ply (body frame)."""
    folder = out / "assets" / obj.name
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(obj.visual.texture).save(folder / f"{obj.name}.png")
    write_obj(folder / f"{obj.name}.obj", obj.visual, f"{obj.name}_material", f"{obj.name}.png")
    for i, hull in enumerate(obj.hulls):
        hull.export(folder / f"{obj.name}_collision_{i}.obj")
    meshes = obj.hypothesis_meshes
    if meshes:
        (folder / "hypotheses").mkdir(exist_ok=True)
        for name, mesh in meshes.items():  # every completion candidate, body frame (for the preview)
            mesh.export(folder / "hypotheses" / f"{name}.ply")


def camera_xml(scene: Scene) -> str:
    """One fixed MuJoCo camera per capture view (MuJoCo cameras look along -z, y up)."""
    lines = []
    flip = np.diag([1.0, -1.0, -1.0])
    for cam in scene.cameras:
        R = cam.T_world_cam[:3, :3] @ flip
        fovy = np.degrees(2 * np.arctan(cam.height / 2 / cam.K[1, 1]))
        lines.append(
            f'    <camera name="view_{cam.im_id}" pos="{_f(cam.T_world_cam[:3, 3])}" '
            f'quat="{_f(matrix_to_quat_wxyz(R))}" fovy="{fovy:.4g}"/>'
        )
    return "".join(line + "\n" for line in lines)


def joint_xml(obj: SceneObject, T_parent_body: np.ndarray, indent: str) -> list[str]:
    """A jointed part's hinge or slide in its own body frame, at its observed value (ref: the body is
    placed where the part was seen, qpos0 = value) and with its range in the joint's own units."""
    joint = obj.joint
    if joint is None:
        return []
    T_body_parent = np.linalg.inv(T_parent_body)
    axis = T_body_parent[:3, :3] @ joint.axis
    pos = T_body_parent[:3, :3] @ joint.pos + T_body_parent[:3, 3]
    return [f'{indent}  <joint name="{obj.name}_joint" type="{joint.type}" axis="{_f(axis)}" pos="{_f(pos)}" '
            f'range="{_f(joint.range)}" ref="{joint.value:.6g}" damping="{joint.damping:.6g}" '
            f'armature="{joint.armature:.6g}" frictionloss="{joint.frictionloss:.6g}" {HOLDING_FRICTION}/>']


def _body_xml(obj: SceneObject, scene: Scene | None, T_parent: np.ndarray | None,
              indent: str) -> tuple[list[str], list[str]]:
    """(asset lines, body lines) of obj and, nested in it, its parts (on their joints, or welded)."""
    n = obj.name
    T = obj.T_world_body if T_parent is None else np.linalg.inv(T_parent) @ obj.T_world_body
    I = obj.mass.inertia
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    fr = obj.mass.friction
    assets = [
        f'    <texture name="{n}" type="2d" file="{ASSETS}/{n}/{n}.png"/>',
        f'    <material name="{n}" texture="{n}" specular="0.2" shininess="0.2"/>',
        f'    <mesh name="{n}_visual" file="{ASSETS}/{n}/{n}.obj"/>',
    ]
    geoms = [f'{indent}  <geom name="{n}_visual" type="mesh" {VISUAL} mesh="{n}_visual" material="{n}"/>']
    primitive = obj.collision.get("primitive")
    if primitive:  # a box, cylinder or sphere as MuJoCo's own geom (its mesh form is the hull file)
        T_geom = np.asarray(primitive["T_body_geom"], float)
        geoms.append(
            f'{indent}  <geom name="{n}_collision_0" type="{primitive["kind"]}" {COLLISION} '
            f'size="{_f(primitive["size"])}" pos="{_f(T_geom[:3, 3])}" '
            f'quat="{_f(matrix_to_quat_wxyz(T_geom[:3, :3]))}" '
            f'friction="{fr:.4g} 0.005 0.0001"/>'
        )
    for i in range(0 if primitive else len(obj.hulls)):
        assets.append(f'    <mesh name="{n}_collision_{i}" file="{ASSETS}/{n}/{n}_collision_{i}.obj"/>')
        geoms.append(
            f'{indent}  <geom name="{n}_collision_{i}" type="mesh" {COLLISION} mesh="{n}_collision_{i}" '
            f'friction="{fr:.4g} 0.005 0.0001"/>'
        )
    if T_parent is not None:
        joint = joint_xml(obj, T, indent)
    else:
        joint = [] if obj.static else [f'{indent}  <freejoint name="{n}_free"/>']
    body = [
        f'{indent}<body name="{n}" pos="{_f(T[:3, 3])}" quat="{_f(matrix_to_quat_wxyz(T[:3, :3]))}">',
        *joint,
        f'{indent}  <inertial pos="{_f(obj.mass.com)}" mass="{obj.mass.mass:.6g}" fullinertia="{_f(full)}"/>',
        *geoms,
    ]
    for child in scene.children(obj) if scene is not None else []:
        child_assets, child_body = _body_xml(child, scene, obj.T_world_body, indent + "  ")
        assets += child_assets
        body += child_body
    body.append(f"{indent}</body>")
    return assets, body


def _object_sections(obj: SceneObject, scene: Scene | None) -> list[str]:
    """The object's <asset>, <worldbody> and (with parts) <contact> sections, its parts nested in its
    body. The bodies of one articulated object never touch each other: they meet through joints."""
    assets, body = _body_xml(obj, scene, None, "    ")
    sections = ["  <asset>", *assets, "  </asset>", "  <worldbody>", *body, "  </worldbody>"]
    members = scene.subtree(obj) if scene is not None else [obj]
    pairs = [(a.name, b.name) for i, a in enumerate(members) for b in members[i + 1:]]
    if len(members) > 1 and any(m.joint is not None for m in members):
        sections += ["  <contact>", *[f'    <exclude body1="{a}" body2="{b}"/>' for a, b in pairs], "  </contact>"]
    return sections


def object_xml(obj: SceneObject, scene: Scene | None = None) -> str:
    """objects/<name>.xml: the object's assets and body, loadable on its own or included by scene.xml."""
    return "\n".join([f'<mujoco model="{obj.name}">', '  <compiler angle="radian" autolimits="true"/>',
                      *_object_sections(obj, scene), "</mujoco>", ""])


def scene_xml(scene: Scene, single_file: bool = False) -> str:
    """scene.xml: options, lights, ground plane, support, cameras and the objects (included from
    objects/<name>.xml, or written in place with single_file)."""
    centre, half = scene.support_box()
    if single_file:
        includes = "".join(line + "\n" for o in scene.roots() for line in _object_sections(o, scene))
    else:
        includes = "".join(f'  <include file="objects/{o.name}.xml"/>\n' for o in scene.roots())
    template = string.Template(template_path("mjcf", "scene.xml").read_text())
    return template.substitute(
        model=xml_escape(scene.display_name or scene.name, {'"': "&quot;"}),
        support_type="plane" if scene.support_plane else "box",
        # a plane (MJX): its top face at z = 0, infinite for contacts, drawn with the box's extent
        support_pos=_f([centre[0], centre[1], 0.0] if scene.support_plane else centre),
        support_size=_f([half[0], half[1], 0.05] if scene.support_plane else half),
        support_friction=f"{scene.support_friction:.4g}",
        floor_z=_f([centre[2] - half[2]]),
        cameras=camera_xml(scene),
        includes=includes,
    )


def write_mjcf(out: Path, scene: Scene, single_file: bool = False) -> Path:
    """Write scene.xml and objects/*.xml (assets must already be in out/assets). Returns scene.xml."""
    (out / "objects").mkdir(parents=True, exist_ok=True)
    for obj in scene.roots():
        (out / "objects" / f"{obj.name}.xml").write_text(object_xml(obj, scene))
    path = out / "scene.xml"
    path.write_text(scene_xml(scene, single_file))
    return path
