"""Joints of parts: the record, the synthetic ground truth, estimation from shapes, opening the parent."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from real2sim.articulation import (
    drawer_body,
    estimate_joint,
    keep_outs,
    open_hulls,
    resolve_joints,
    swept_pieces,
    with_dynamics,
    world_mesh,
)
from real2sim.assets.physics import mass_properties
from real2sim.manifest import Joint, ManifestError
from real2sim.records import TexturedMesh
from real2sim.scene import Scene, SceneObject
from real2sim.synth.articulated import ASSEMBLIES


def _joint(**kw) -> Joint:
    base = dict(type="hinge", axis=np.array([0.0, 0.0, 1.0]), pos=np.array([0.1, 0.0, 0.0]), range=(0.0, 2.0),
                value=0.5, source="given")
    return Joint(**{**base, **kw})


def test_joint_motion_turns_about_its_axis_through_pos_and_slides_along_it():
    hinge = _joint()
    T = hinge.motion(np.pi / 2)
    np.testing.assert_allclose(T[:3, :3] @ [0.1, 0, 0.3] + T[:3, 3], [0.1, 0, 0.3], atol=1e-12)  # on the axis
    np.testing.assert_allclose(T[:3, :3] @ [0.2, 0, 0] + T[:3, 3], [0.1, 0.1, 0.0], atol=1e-12)
    slide = _joint(type="slide", axis=np.array([0.0, -2.0, 0.0]))
    np.testing.assert_allclose(slide.motion(0.3)[:3, 3], [0, -0.3, 0])


def test_joint_round_trips_and_bad_records_name_the_key(tmp_path):
    joint = _joint(confidence=0.7, kind="door", damping=0.1, armature=0.01, frictionloss=0.2)
    again = Joint.from_json("m.json", "objects[1].joint", joint.to_json())
    assert again.to_json() == joint.to_json()
    with pytest.raises(ManifestError, match=r"m.json: objects\[1\].joint.type"):
        Joint.from_json("m.json", "objects[1].joint", {**joint.to_json(), "type": "ball"})
    with pytest.raises(ManifestError, match="range must be"):
        Joint.from_json("m.json", "objects[1].joint", {**joint.to_json(), "range": [1, 0]})


def _intersection_volume(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    import manifold3d

    def m(mesh):
        return manifold3d.Manifold(manifold3d.Mesh(np.asarray(mesh.vertices, np.float32),
                                                   np.asarray(mesh.faces, np.uint32)))

    return float((m(a) ^ m(b)).volume())


@pytest.mark.parametrize("assembly", sorted(ASSEMBLIES))
def test_synthetic_parts_open_away_from_their_parent_over_the_whole_range(assembly):
    """The ground truth: a part moved anywhere in its range never enters its parent (a lid hinged the
    wrong way round swings down into its box), and `value` lies in the range."""
    rng = np.random.default_rng(4)
    parts = ASSEMBLIES[assembly](rng, 0.3)
    parent_mesh = parts[0].model.mesh.copy().apply_transform(parts[0].T_assembly_part)
    for part in parts[1:]:
        joint = part.joint
        lo, hi = joint["range"]
        assert lo <= joint["value"] <= hi
        spec = Joint(joint["type"], np.array(joint["axis"]), np.array(joint["pos"]), (lo, hi), joint["value"], "given")
        T_parent_part = np.linalg.inv(parts[0].T_assembly_part) @ part.T_assembly_part
        for q in np.linspace(lo, hi, 7):
            T = parts[0].T_assembly_part @ spec.motion(q - joint["value"]) @ T_parent_part
            moved = part.model.mesh.copy().apply_transform(T)
            assert _intersection_volume(moved, parent_mesh) < 0.02 * moved.volume, (part.name, q)


def _scene_object(name: str, mesh: trimesh.Trimesh, T_world_body: np.ndarray, parent: str | None) -> SceneObject:
    visual = TexturedMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), np.zeros((1, 2)),
                          np.zeros(mesh.faces.shape, int), np.zeros((2, 2, 3), np.uint8), 1.0)
    hulls = [mesh.convex_hull]
    return SceneObject(key=name, id=0, name=name, display_name=name, parent=parent, static=False,
                       T_world_body=T_world_body, visual=visual, hulls=hulls,
                       mass=mass_properties(mesh, 500.0, 0.8), joint_hint="auto")


def _assembly_scene(assembly: str, seed: int, yaw: float) -> tuple[Scene, list]:
    """The GT meshes of an assembly standing on z = 0, turned by yaw: shapes as a perfect reconstruction."""
    rng = np.random.default_rng(seed)
    parts = ASSEMBLIES[assembly](rng, float(rng.uniform(0.25, 0.4)))
    T_world = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    lowest = min(p.model.mesh.copy().apply_transform(p.T_assembly_part).bounds[0, 2] for p in parts)
    T_world[2, 3] = -lowest
    objects = []
    for part in parts:
        objects.append(_scene_object(part.name, part.model.mesh, T_world @ part.T_assembly_part,
                                     None if part.parent is None else parts[part.parent].name))
    scene = Scene("s", objects, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), 0.02, 0.8, [], np.eye(4))
    return scene, [(objects[i], p, T_world) for i, p in enumerate(parts) if p.parent is not None]


@pytest.mark.parametrize("assembly,seed", [("cabinet", 1), ("cabinet", 2), ("lidded_box", 3), ("lidded_box", 5)])
def test_joints_estimated_from_exact_shapes_match_the_ground_truth(assembly, seed):
    """Given the true shapes and poses, the estimate finds the type, the axis within 5°, a hinge's pivot
    within 1 cm and the value within 5° / 1 cm."""
    scene, parts = _assembly_scene(assembly, seed, yaw=0.6)
    parent = scene.objects[0]
    for obj, part, _ in parts:
        joint = estimate_joint(parent, obj)
        truth = part.joint
        assert joint.type == truth["type"], part.name
        T_world_parent = parent.T_world_body  # the ground truth's frame: the parent's model frame
        axis_truth = T_world_parent[:3, :3] @ np.array(truth["axis"])
        axis = T_world_parent[:3, :3] @ joint.axis
        assert np.degrees(np.arccos(np.clip(axis @ axis_truth, -1, 1))) < 5.0, part.name
        if joint.type == "hinge":
            pivot = T_world_parent[:3, :3] @ joint.pos + T_world_parent[:3, 3]
            pivot_truth = T_world_parent[:3, :3] @ np.array(truth["pos"]) + T_world_parent[:3, 3]
            offset = pivot_truth - pivot
            assert np.linalg.norm(offset - (offset @ axis) * axis) < 0.01, part.name
            assert abs(joint.value - truth["value"]) < np.radians(5), part.name
        else:
            assert abs(joint.value - truth["value"]) < 0.01, part.name


@pytest.mark.parametrize("seed", [1, 2])
def test_an_open_door_whose_hinged_end_was_not_seen_still_hinges_on_the_face(seed):
    """A door opened 80° / 56° whose 6 cm nearest the hinge were not reconstructed (occluded, or cut
    off at the parent's edge) is hinged on the parent's face: its pivot within 1 cm of the truth."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    scene, parts = _assembly_scene("cabinet", seed, yaw=0.6)
    parent = scene.objects[0]
    door, part, _ = next(p for p in parts if p[1].joint["type"] == "hinge")
    T_world_parent = parent.T_world_body
    axis = T_world_parent[:3, :3] @ np.array(part.joint["axis"])
    pivot_truth = T_world_parent[:3, :3] @ np.array(part.joint["pos"]) + T_world_parent[:3, 3]
    whole = world_mesh(door)
    across = whole.vertices.mean(axis=0) - pivot_truth
    across -= (across @ axis) * axis
    across /= np.linalg.norm(across)
    seen = from_manifold(to_manifold(whole).trim_by_plane(across.tolist(), float(pivot_truth @ across) + 0.06))
    door.visual, door.T_world_body = _scene_object("d", seen, np.eye(4), None).visual, np.eye(4)
    joint = estimate_joint(parent, door)
    assert joint.type == "hinge"
    pivot = T_world_parent[:3, :3] @ joint.pos + T_world_parent[:3, 3]
    offset = pivot_truth - pivot
    assert np.linalg.norm(offset - (offset @ axis) * axis) < 0.01
    assert abs(joint.value - part.joint["value"]) < np.radians(5)


def test_a_lid_over_a_box_seen_only_from_the_front_is_still_a_lid():
    """A box seen head-on is completed as a thin slab (its front wall): the lid's centre lies further
    beyond the slab's back than above its top, yet it is the lid, hinged about an edge of the top."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    scene, parts = _assembly_scene("lidded_box", 3, yaw=0.6)
    parent = scene.objects[0]
    lid, part, _ = parts[0]
    T_world_parent = parent.T_world_body
    whole = world_mesh(parent)
    front = -T_world_parent[:3, 1]  # the box's front: −y of its model frame
    outer = float((whole.vertices @ front).max())
    wall = from_manifold(to_manifold(whole).trim_by_plane(front.tolist(), outer - 0.015))
    assert np.ptp(wall.vertices @ front) < 0.016
    parent.visual, parent.T_world_body = _scene_object("p", wall, np.eye(4), None).visual, np.eye(4)
    joint = estimate_joint(parent, lid)
    assert joint.type == "hinge" and joint.kind == "lid"
    axis_truth = T_world_parent[:3, :3] @ np.array(part.joint["axis"])
    assert np.degrees(np.arccos(min(1.0, abs(float(joint.axis @ axis_truth))))) < 5.0


@pytest.mark.parametrize("seed", [1, 2])
def test_a_drawer_under_a_completion_turned_and_grown_over_it_still_slides_out(seed):
    """The cabinet's completion turned 12° off its walls and grown 4 cm forward over a drawer pulled
    out 6 cm, the drawer seen as its front alone: the box follows the walls and the front the views
    saw, and the drawer slides along the true axis (within 2°) by its value (within 1.5 cm)."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    scene, parts = _assembly_scene("cabinet", seed, yaw=0.4)
    parent = scene.objects[0]
    drawer, part = next((o, p) for o, p, _ in parts if p.joint["type"] == "slide")
    outward = parent.T_world_body[:3, :3] @ np.array(part.joint["axis"])
    truth = world_mesh(parent)
    seen_parent = _seen_from_front(truth, outward)
    centre = truth.bounds.mean(axis=0)
    turn = trimesh.transformations.rotation_matrix(np.radians(12), [0, 0, 1], centre)
    turned = truth.convex_hull.apply_transform(turn)
    grown = from_manifold(to_manifold(turned) + to_manifold(turned.copy().apply_translation(0.04 * outward)))
    parent.visual, parent.T_world_body = _scene_object("p", grown, np.eye(4), None).visual, np.eye(4)
    parent.observed = seen_parent
    pulled = world_mesh(drawer).apply_translation(outward * (0.06 - part.joint["value"]))
    front = _front_of(pulled, outward, 0.01)
    drawer.visual, drawer.T_world_body = _scene_object("d", front, np.eye(4), None).visual, np.eye(4)
    points, faces = trimesh.sample.sample_surface_even(front, 3000, seed=0)
    drawer.observed = points[front.face_normals[faces] @ outward > 0.9]
    joint = estimate_joint(parent, drawer)
    assert joint.type == "slide"
    assert np.degrees(np.arccos(min(1.0, float(joint.axis @ outward)))) < 2.0
    assert joint.value == pytest.approx(0.06, abs=0.015)


def _seen_from_front(mesh: trimesh.Trimesh, outward: np.ndarray, count: int = 20000) -> np.ndarray:
    """The surface points of `mesh` one camera in front, to the side and above sees (front, one side, top)."""
    side = np.cross([0.0, 0.0, 1.0], outward)
    points, faces = trimesh.sample.sample_surface_even(mesh, count, seed=0)
    return points[mesh.face_normals[faces] @ (outward + 0.6 * side + 0.5 * np.array([0.0, 0.0, 1.0])) > 0.3]


@pytest.mark.parametrize("turn_deg", [-12.0, 12.0, 24.0])
def test_the_parent_box_keeps_the_seen_walls_and_the_size_of_a_turned_completion(turn_deg):
    """A cabinet's completion turned off its walls: its box is turned back onto the walls the views
    saw (within 1°) and keeps the cabinet's size (within 1 cm), not the larger box of the turned
    completion in that yaw; a round parent has no walls to go by."""
    from real2sim.articulation import ParentBox, _seen_normals, _seen_wall_yaw

    scene, parts = _assembly_scene("cabinet", 1, yaw=0.4)
    parent = scene.objects[0]
    part = parts[0][1]
    outward = parent.T_world_body[:3, :3] @ np.array(part.joint["axis"])
    truth = world_mesh(parent)
    true_box = ParentBox.of(truth.vertices, truth)
    turn = trimesh.transformations.rotation_matrix(np.radians(turn_deg), [0, 0, 1], truth.bounds.mean(axis=0))
    turned = _scene_object("p", truth.copy().apply_transform(turn), np.eye(4), None)
    parent.visual, parent.T_world_body = turned.visual, np.eye(4)
    parent.observed = _seen_from_front(truth, outward)
    box = ParentBox.of_parent(parent)
    cosines = np.abs(box.axes[:2, :2].T @ true_box.axes[:2, :2])
    assert np.degrees(np.arccos(min(1.0, float(cosines.max(axis=1).min())))) < 1.0
    assert np.allclose(np.sort(box.half), np.sort(true_box.half), atol=0.01)
    cylinder = trimesh.creation.cylinder(radius=0.1, height=0.2, sections=256)
    assert _seen_wall_yaw(_seen_normals(_seen_from_front(cylinder, outward))) is None


def test_a_hinge_carried_onto_the_face_stops_at_its_edge():
    """Carried back along a part seen at 30° to the face, a pivot 10 cm out would land 22 cm beyond the
    parent's side: it stops FACE_MARGIN past the face's edge; one landing on the face is not clamped."""
    from real2sim.articulation import FACE_MARGIN, ParentBox, _onto_face

    box = ParentBox(np.zeros(3), np.eye(3), np.array([0.2, 0.15, 0.25]))
    normal, face_point = np.array([1.0, 0.0, 0.0]), np.array([0.2, 0.0, 0.0])
    beyond = _onto_face(np.array([0.3, 0.2, 0.1]), np.array([0.5, -np.sqrt(0.75), 0.0]), normal, face_point, box)
    np.testing.assert_allclose(beyond, [0.2, 0.15 + FACE_MARGIN, 0.1], atol=1e-12)
    on_face = _onto_face(np.array([0.3, 0.2, 0.1]), np.array([0.5, np.sqrt(0.75), 0.0]), normal, face_point, box)
    np.testing.assert_allclose(on_face, [0.2, 0.2 - 0.1 * np.sqrt(3), 0.1], atol=1e-12)


def test_resolve_takes_the_capture_joint_in_the_capture_frame_and_fixed_welds():
    scene, parts = _assembly_scene("lidded_box", 3, yaw=0.0)
    lid, part, _ = parts[0]
    T_world_capture = trimesh.transformations.rotation_matrix(0.3, [0, 0, 1])
    scene.T_world_capture = T_world_capture
    truth = part.joint  # parent model frame: into the capture frame through the parent's world pose
    T_capture_parent = np.linalg.inv(T_world_capture) @ scene.objects[0].T_world_body
    lid.joint_hint = {"type": "hinge", "axis": (T_capture_parent[:3, :3] @ truth["axis"]).tolist(),
                      "pos": (T_capture_parent[:3, :3] @ truth["pos"] + T_capture_parent[:3, 3]).tolist(),
                      "range": truth["range"]}
    resolve_joints(scene)
    assert lid.joint.source == "given" and lid.joint.frictionloss > 0
    np.testing.assert_allclose(lid.joint.axis, truth["axis"], atol=1e-9)
    np.testing.assert_allclose(lid.joint.pos, truth["pos"], atol=1e-9)
    assert abs(lid.joint.value - truth["value"]) < np.radians(3)  # no value given: the closed state found
    lid.joint_hint = "fixed"
    resolve_joints(scene)
    assert lid.joint is None


def test_friction_holds_an_open_lid_against_gravity_but_not_a_door():
    scene, parts = _assembly_scene("lidded_box", 3, yaw=0.0)
    lid, _, _ = parts[0]
    joint = with_dynamics(estimate_joint(scene.objects[0], lid), scene.objects[0], lid)
    r = 0.5 * np.ptp(lid.visual.vertices, axis=0).max()
    assert joint.frictionloss > lid.mass.mass * 9.81 * 0.5 * r  # ≥ the torque of the lid held level
    scene, parts = _assembly_scene("cabinet", 1, yaw=0.0)
    door = next(o for o, p, _ in parts if p.joint["type"] == "hinge")
    joint = with_dynamics(estimate_joint(scene.objects[0], door), scene.objects[0], door)
    assert joint.frictionloss == pytest.approx(0.02 * door.mass.mass * 9.81, rel=1e-3)  # vertical axis: no load


@pytest.mark.parametrize("assembly,seed", [("cabinet", 2), ("lidded_box", 3)])
def test_opened_hulls_leave_the_swept_space_free_and_keep_the_rest(assembly, seed):
    """The parent's hulls minus what its parts sweep through, no more: no piece reaches into a swept
    region, and what is left is the closed hull less its overlap with the regions (merging back
    adds at most a few percent)."""
    import manifold3d

    scene, parts = _assembly_scene(assembly, seed, yaw=0.3)
    parent = scene.objects[0]
    assert len(parent.hulls) == 1  # the closed carcass / box: its bays and inside filled
    resolve_joints(scene)
    regions = [r for o, _, _ in parts for r in keep_outs(o, swept_pieces(parent, o), 0.0)]
    opened, dropped = open_hulls(parent.hulls, regions)
    assert dropped == 0.0  # no budget
    assert opened and len(opened) <= 32
    closed = manifold3d.Manifold.hull_points(np.asarray(parent.hulls[0].vertices, np.float64))
    swept = manifold3d.Manifold.batch_boolean([r.solid() for r in regions], manifold3d.OpType.Add)
    for hull in opened:
        piece = manifold3d.Manifold.hull_points(np.asarray(hull.vertices, np.float64))
        assert (piece ^ swept).volume() < 1e-6
    left = closed.volume() - (closed ^ swept).volume()
    kept = sum(h.volume for h in opened)
    assert left - 0.01 * closed.volume() < kept < left + 0.06 * closed.volume()
    if assembly == "lidded_box":  # the lid swings above the box: the box keeps nearly all of itself
        assert kept > 0.97 * closed.volume()
    else:
        assert kept < 0.95 * closed.volume()  # the drawers' bays are open
    # a profile's hull budget holds: pieces the regions keep apart are dropped, the smallest first
    for budget in (4, 2):
        within, dropped = open_hulls(parent.hulls, regions, budget)
        assert 0 < len(within) <= budget
        assert all((manifold3d.Manifold.hull_points(np.asarray(h.vertices, np.float64)) ^ swept).volume() < 1e-6
                   for h in within)
        assert sum(h.volume for h in within) == pytest.approx((1 - dropped) * kept, rel=0.1)


def _front_of(mesh: trimesh.Trimesh, outward: np.ndarray, thickness: float) -> trimesh.Trimesh:
    """The slab of a closed mesh within `thickness` [m] of its outermost point along `outward`: a
    drawer as one view of its front reconstructs it."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    outer = float((mesh.vertices @ outward).max())
    return from_manifold(to_manifold(mesh).trim_by_plane(outward.tolist(), outer - thickness))


@pytest.mark.parametrize("seed", [1, 2])
def test_a_drawer_is_its_front_and_the_tray_behind_it(seed):
    """A drawer, whole or reconstructed as its front alone, is made its front and an open tray
    reaching back to the parent's back wall: as deep, wide and tall as the true drawer (within
    1.5 cm), hollow (it can hold things), one solid, inside the parent when closed; a door gets none."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    scene, parts = _assembly_scene("cabinet", seed, yaw=0.4)
    parent = scene.objects[0]
    resolve_joints(scene)
    assert all(drawer_body(parent, o) is None for o, p, _ in parts if p.joint["type"] == "hinge")
    drawers = [(o, p) for o, p, _ in parts if p.joint["type"] == "slide"]
    assert drawers
    for obj, part in drawers:
        truth = world_mesh(obj)
        outward = parent.T_world_body[:3, :3] @ np.array(part.joint["axis"])
        for seen in (truth, _front_of(truth, outward, 0.01)):
            obj.visual, obj.T_world_body = _scene_object("f", seen, np.eye(4), None).visual, np.eye(4)
            obj.observed = trimesh.sample.sample_surface_even(seen, 3000, seed=0)[0]  # what the views saw
            body = drawer_body(parent, obj)
            assert body is not None and len(body.walls) == 4, part.name
            solid = to_manifold(seen) ^ to_manifold(body.front)
            for piece in body.walls:
                solid = solid + to_manifold(piece)
            completed = from_manifold(solid)
            assert completed.is_volume and len(completed.split(only_watertight=True)) == 1  # one solid
            for direction in (outward, np.cross([0.0, 0.0, 1.0], outward), np.array([0.0, 0.0, 1.0])):
                assert np.ptp(completed.vertices @ direction) == pytest.approx(
                    np.ptp(truth.vertices @ direction), abs=0.015), part.name
            assert completed.volume < 0.6 * completed.convex_hull.volume  # a tray, not a block
            closed = completed.copy().apply_translation(-outward * part.joint["value"])
            assert _intersection_volume(closed, world_mesh(parent)) < 0.02 * completed.volume
        # a bar handle standing 3 cm out of the front (0.4 x its width, 0.3 x its height) is kept, and
        # is not taken for the front
        outer, across = float((seen.vertices @ outward).max()), np.cross([0.0, 0.0, 1.0], outward)
        handle = trimesh.creation.box([0.03, 0.4 * np.ptp(seen.vertices @ across), 0.3 * np.ptp(seen.vertices[:, 2])])
        handle.apply_transform(np.column_stack([np.append(outward, 0), np.append(across, 0),
                                                [0, 0, 1, 0], np.append(seen.bounds.mean(axis=0), 1)]))
        handle.apply_translation(outward * (outer + 0.015 - handle.vertices.mean(axis=0) @ outward))
        with_handle = from_manifold(to_manifold(seen) + to_manifold(handle))
        obj.visual = _scene_object("h", with_handle, np.eye(4), None).visual
        obj.observed = trimesh.sample.sample_surface_even(with_handle, 3000, seed=0)[0]
        held = drawer_body(parent, obj)
        assert held is not None and float((held.front.vertices @ outward).max()) > outer + 0.03
        for piece, same in zip(held.walls, body.walls):
            np.testing.assert_allclose(piece.bounds, same.bounds, atol=0.002)


@pytest.mark.parametrize("seed", [1, 2])
def test_a_drawer_ends_at_the_back_wall_seen_inside_a_completion_twice_as_deep(seed):
    """A cabinet seen from the front, its inside seen through its open bays, and completed twice as
    deep as it is (as a mirror across the view can): each drawer's tray and travel end at the back
    wall seen inside, as deep as the true drawer and ¾ of it within 1.5 cm, and so do they at its
    outer back seen from behind. Seen from the front outside only, or with a plinth's recess 6 cm
    deep seen under it (a wall square to the slide, open to the floor), the completion's back stands."""
    from real2sim.assets.watertight import from_manifold, to_manifold

    scene, parts = _assembly_scene("cabinet", seed, yaw=0.4)
    parent = scene.objects[0]
    drawers = [(o, p) for o, p, _ in parts if p.joint["type"] == "slide"]
    outward = parent.T_world_body[:3, :3] @ np.array(drawers[0][1].joint["axis"])
    truth = world_mesh(parent)
    hull = truth.convex_hull
    deep = from_manifold(to_manifold(hull) + to_manifold(hull.copy().apply_translation(
        -np.ptp(truth.vertices @ outward) * outward)))
    parent.visual, parent.T_world_body = _scene_object("p", deep, np.eye(4), None).visual, np.eye(4)
    outside = _seen_from_front(hull, outward)
    across = np.cross([0.0, 0.0, 1.0], outward)
    u, z = np.meshgrid(np.arange(*np.percentile(outside @ across, [1, 99]), 0.005), np.arange(0.0, 0.05, 0.005))
    recess = (float((outside @ outward).max()) - 0.06) * outward + u.reshape(-1, 1) * across
    recess[:, 2] = z.ravel()
    behind = _seen_from_front(hull, -outward)  # its back, a side and the top: the back is where it was seen
    for observed, inside_seen in ((_seen_from_front(truth, outward), True), (outside, False),
                                  (np.concatenate([outside[outside[:, 2] > 0.05], recess]), False),
                                  (behind, True)):
        parent.observed = observed
        resolve_joints(scene)
        for obj, part in drawers:
            depth = np.ptp(world_mesh(obj).vertices @ outward)
            body = drawer_body(parent, obj)
            assert obj.joint.type == "slide" and body is not None, part.name
            tray = max(body.front.vertices @ outward) - min(min(w.vertices @ outward) for w in body.walls)
            if inside_seen:
                assert tray == pytest.approx(depth, abs=0.015), part.name
                assert obj.joint.range[1] == pytest.approx(part.joint["range"][1], abs=0.015), part.name
            else:
                assert tray > depth + 0.1, part.name
