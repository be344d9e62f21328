"""USD export: UsdPhysics rigid bodies, primitive or convex-hull colliders, mass, materials (metersPerUnit 1, Z up)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from real2sim.geometry.sim3 import frame_on_axis, matrix_to_quat_wxyz
from real2sim.scene import Scene, SceneObject, template_path


def _matrix(T: np.ndarray):
    from pxr import Gf

    return Gf.Matrix4d(np.asarray(T, dtype=float).T.tolist())  # USD uses row vectors


def _mesh(stage, path: str, vertices: np.ndarray, faces: np.ndarray):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(faces, dtype=np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr("none")
    lo, hi = np.min(vertices, axis=0), np.max(vertices, axis=0)
    mesh.CreateExtentAttr([tuple(map(float, lo)), tuple(map(float, hi))])
    return mesh


def _visual_material(stage, obj: SceneObject, looks: str):
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, f"{looks}/{obj.name}")
    shader = UsdShade.Shader.Define(stage, f"{looks}/{obj.name}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    reader = UsdShade.Shader.Define(stage, f"{looks}/{obj.name}/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex = UsdShade.Shader.Define(stage, f"{looks}/{obj.name}/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./assets/{obj.name}/{obj.name}.png")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def _physics_material(stage, path: str, friction: float):
    from pxr import UsdPhysics, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
    api.CreateStaticFrictionAttr(float(friction))
    api.CreateDynamicFrictionAttr(float(friction))
    api.CreateRestitutionAttr(0.0)
    return mat


LOOKS = "/World/Looks"
PHYSICS = "/World/PhysicsMaterials"  # apart from /World/Looks: no object name can collide with these


def _open_stage(out: Path, scene: Scene):
    """out/scene.usda from the template, with the Looks scope and the support box. Returns (path, stage)."""
    from pxr import Usd, UsdGeom

    path = out / "scene.usda"
    shutil.copyfile(template_path("usd", "scene.usda"), path)
    stage = Usd.Stage.Open(str(path))
    UsdGeom.Scope.Define(stage, LOOKS)
    _support(stage, scene)
    return path, stage


def _support(stage, scene: Scene) -> None:
    """/World/Support: the static support box [m] (a scaled 2 m cube) with its physics material."""
    from pxr import Gf, UsdGeom, UsdPhysics, UsdShade

    centre, half = scene.support_box()
    support = UsdGeom.Cube.Define(stage, "/World/Support")
    support.CreateSizeAttr(2.0)
    support.CreateExtentAttr([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)])
    support.AddTranslateOp().Set(Gf.Vec3d(*map(float, centre)))
    support.AddScaleOp().Set(Gf.Vec3f(*map(float, half)))
    support.CreateDisplayColorAttr([(0.42, 0.39, 0.35)])
    UsdPhysics.CollisionAPI.Apply(support.GetPrim())
    UsdGeom.Scope.Define(stage, PHYSICS)
    support_phys = _physics_material(stage, f"{PHYSICS}/support", scene.support_friction)
    UsdShade.MaterialBindingAPI.Apply(support.GetPrim()).Bind(
        support_phys, UsdShade.Tokens.weakerThanDescendants, "physics"
    )


def _object_prim(stage, obj: SceneObject) -> None:
    """/World/Objects/<name>: the body (pose, mass), its textured visual mesh and its colliders."""
    root = f"/World/Objects/{obj.name}"
    _body(stage, obj, root)
    _visual(stage, obj, root)
    _colliders(stage, obj, root)


def _body(stage, obj: SceneObject, root: str) -> None:
    """The object's Xform at T_world_body [m], a rigid body unless static, with mass [kg], centre of mass
    [m] and principal inertia [kg m^2]."""
    from pxr import Gf, UsdGeom, UsdPhysics

    xform = UsdGeom.Xform.Define(stage, root)
    xform.AddTransformOp().Set(_matrix(obj.T_world_body))
    prim = xform.GetPrim()
    if not obj.static:
        UsdPhysics.RigidBodyAPI.Apply(prim)
    mass = UsdPhysics.MassAPI.Apply(prim)
    mass.CreateMassAttr(float(obj.mass.mass))
    mass.CreateCenterOfMassAttr(Gf.Vec3f(*map(float, obj.mass.com)))
    moments, axes = obj.mass.principal()
    mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*map(float, moments)))
    q = matrix_to_quat_wxyz(axes)
    mass.CreatePrincipalAxesAttr(Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def _visual(stage, obj: SceneObject, root: str) -> None:
    """<root>/visual: the visual mesh with face-varying UVs (st), bound to its textured material."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    vis = obj.visual
    visual = _mesh(stage, f"{root}/visual", vis.vertices, vis.faces)
    st = UsdGeom.PrimvarsAPI(visual).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                   UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(vis.uvs, dtype=np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(np.asarray(vis.uv_faces, dtype=np.int32).ravel()))
    UsdShade.MaterialBindingAPI.Apply(visual.GetPrim()).Bind(_visual_material(stage, obj, LOOKS))


def _primitive_collider(stage, path: str, primitive: dict):
    """A fitted box, cylinder or sphere as USD's own gprim (PhysX collides it analytically).

    primitive: {"kind", "size" (MuJoCo sizes: half extents | radius, half height | radius) [m],
    "T_body_geom" (4, 4)}.
    """
    from pxr import Gf, UsdGeom

    kind, size = primitive["kind"], [float(v) for v in primitive["size"]]
    if kind == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(2.0)
        half = (1.0, 1.0, 1.0)
    elif kind == "cylinder":
        geom = UsdGeom.Cylinder.Define(stage, path)
        geom.CreateRadiusAttr(size[0])
        geom.CreateHeightAttr(2.0 * size[1])
        geom.CreateAxisAttr(UsdGeom.Tokens.z)
        half = (size[0], size[0], size[1])
    elif kind == "sphere":
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(size[0])
        half = (size[0],) * 3
    else:
        raise ValueError(f"unknown collision primitive {kind!r}")
    geom.CreateExtentAttr([tuple(-v for v in half), half])
    geom.AddTransformOp().Set(_matrix(np.asarray(primitive["T_body_geom"], float)))
    if kind == "box":
        geom.AddScaleOp().Set(Gf.Vec3f(*size))
    return geom


def _colliders(stage, obj: SceneObject, root: str) -> None:
    """<root>/collision/: the fitted primitive (`primitive`: a Cube, Cylinder or Sphere) or one
    convex-hull mesh collider per hull (`hull_<i>`), guide purpose, with the object's physics
    material (its friction)."""
    from pxr import UsdGeom, UsdPhysics, UsdShade

    phys_mat = _physics_material(stage, f"{PHYSICS}/{obj.name}", obj.mass.friction)
    UsdGeom.Scope.Define(stage, f"{root}/collision")
    primitive = obj.collision.get("primitive")
    if primitive:
        colliders = [_primitive_collider(stage, f"{root}/collision/primitive", primitive)]
    else:
        colliders = [_mesh(stage, f"{root}/collision/hull_{i}", hull.vertices, hull.faces)
                     for i, hull in enumerate(obj.hulls)]
    for geom in colliders:
        geom.CreatePurposeAttr(UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
        if not primitive:
            UsdPhysics.MeshCollisionAPI.Apply(geom.GetPrim()).CreateApproximationAttr(
                UsdPhysics.Tokens.convexHull)
        UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(
            phys_mat, UsdShade.Tokens.weakerThanDescendants, "physics"
        )


def _weld(stage, obj: SceneObject, parent: SceneObject) -> None:
    """/World/Joints/weld_<name>: a fixed joint holding obj where it was reconstructed relative to parent."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics

    UsdGeom.Scope.Define(stage, "/World/Joints")
    # a welded part (one parent each: the part's name keeps joint names unique): a fixed joint
    # holding it where it was reconstructed relative to its parent
    joint = UsdPhysics.FixedJoint.Define(stage, f"/World/Joints/weld_{obj.name}")
    joint.CreateBody0Rel().SetTargets([Sdf.Path(f"/World/Objects/{parent.name}")])
    joint.CreateBody1Rel().SetTargets([Sdf.Path(f"/World/Objects/{obj.name}")])
    T = np.linalg.inv(parent.T_world_body) @ obj.T_world_body
    q = matrix_to_quat_wxyz(T[:3, :3])
    joint.CreateLocalPos0Attr(Gf.Vec3f(*map(float, T[:3, 3])))
    joint.CreateLocalRot0Attr(Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3])))
    joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
    joint.CreateLocalRot1Attr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))


def _quat(R: np.ndarray):
    from pxr import Gf

    q = matrix_to_quat_wxyz(R)
    return Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _moving_joint(stage, obj: SceneObject, parent: SceneObject) -> None:
    """/World/Joints/<name>: a PhysicsRevoluteJoint or PhysicsPrismaticJoint along X of a frame on the
    joint axis. Body 1's frame is the one it has in the closed state, so the joint's position where the
    part was seen is its value and the limits are the range [deg | m]; a damping-only drive."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics

    joint = obj.joint
    assert joint is not None
    UsdGeom.Scope.Define(stage, "/World/Joints")
    T_frame = np.eye(4)  # the joint frame in the parent's body frame
    T_frame[:3, :3] = frame_on_axis(joint.axis)  # a USD joint's axis token is X
    T_frame[:3, 3] = joint.pos
    T_parent_part = np.linalg.inv(parent.T_world_body) @ obj.T_world_body
    T_part_frame = np.linalg.inv(joint.motion(-joint.value) @ T_parent_part) @ T_frame
    path = f"/World/Joints/{obj.name}_joint"
    if joint.type == "hinge":
        prim = UsdPhysics.RevoluteJoint.Define(stage, path)
        low, high = (float(np.degrees(v)) for v in joint.range)
        drive, damping = "angular", joint.damping * np.pi / 180  # USD angular drives: per degree
    else:
        prim = UsdPhysics.PrismaticJoint.Define(stage, path)
        low, high = (float(v) for v in joint.range)
        drive, damping = "linear", joint.damping
    prim.CreateAxisAttr(UsdPhysics.Tokens.x)
    prim.CreateLowerLimitAttr(low)
    prim.CreateUpperLimitAttr(high)
    prim.CreateBody0Rel().SetTargets([Sdf.Path(f"/World/Objects/{parent.name}")])
    prim.CreateBody1Rel().SetTargets([Sdf.Path(f"/World/Objects/{obj.name}")])
    prim.CreateLocalPos0Attr(Gf.Vec3f(*map(float, T_frame[:3, 3])))
    prim.CreateLocalRot0Attr(_quat(T_frame[:3, :3]))
    prim.CreateLocalPos1Attr(Gf.Vec3f(*map(float, T_part_frame[:3, 3])))
    prim.CreateLocalRot1Attr(_quat(T_part_frame[:3, :3]))
    driven = UsdPhysics.DriveAPI.Apply(prim.GetPrim(), drive)
    driven.CreateStiffnessAttr(0.0)
    driven.CreateDampingAttr(float(damping))


def _articulation(stage, scene: Scene) -> None:
    """PhysicsArticulationRootAPI on every free object with jointed parts; the parts of one object do not
    collide with each other (joints already keep a part and its parent apart)."""
    from pxr import Sdf, UsdPhysics

    for root in scene.roots():
        members = scene.subtree(root)
        if not any(m.joint is not None for m in members):
            continue
        if not root.static:  # a static root's parts move on plain joints to a static body
            UsdPhysics.ArticulationRootAPI.Apply(stage.GetPrimAtPath(f"/World/Objects/{root.name}"))
        for i, a in enumerate(members):
            others = [Sdf.Path(f"/World/Objects/{b.name}") for b in members[i + 1:]]
            if others:
                pairs = UsdPhysics.FilteredPairsAPI.Apply(stage.GetPrimAtPath(f"/World/Objects/{a.name}"))
                pairs.CreateFilteredPairsRel().SetTargets(others)


def write_usd(out: Path, scene: Scene) -> Path:
    """Write scene.usda (assets must already be in out/assets). Returns its path."""
    from pxr import UsdGeom

    path, stage = _open_stage(out, scene)
    UsdGeom.Scope.Define(stage, "/World/Objects")
    for obj in scene.objects:
        _object_prim(stage, obj)
    for obj in scene.objects:
        parent = scene.parent_of(obj)
        if parent is None:
            continue
        if obj.joint is None:
            _weld(stage, obj, parent)
        else:
            _moving_joint(stage, obj, parent)
    _articulation(stage, scene)
    stage.GetRootLayer().Save()
    return path


def validate_usd(path: Path) -> list[str]:
    """Messages of every registered usd-core validator (UsdPhysics checkers included); [] = clean."""
    from pxr import Usd, UsdValidation

    stage = Usd.Stage.Open(str(path))
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    errors = context.Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]
