import numpy as np
import pytest
import trimesh

from real2sim.assets.cache import Cache
from real2sim.assets.collision import (
    MIN_HULL_VOLUME,
    PROFILES,
    _capped_piece,
    _hulls,
    _schedule,
    capped_hull,
    collision_fidelity,
    decompose,
    profile_for,
)
from real2sim.assets.drop_test import ball_rest_position, drop_test
from real2sim.assets.watertight import make_watertight


def _on_support(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    return mesh.apply_translation([0.0, 0.0, -mesh.bounds[0][2]])


def _l_shape() -> trimesh.Trimesh:
    a = trimesh.creation.box((0.1, 0.03, 0.03))
    b = trimesh.creation.box((0.03, 0.1, 0.03))
    a.apply_translation([0.035, 0, 0])
    b.apply_translation([0, 0.035, 0])
    return _on_support(make_watertight(trimesh.boolean.union([a, b], engine="manifold"), 2000))


def _cup() -> trimesh.Trimesh:
    outer = trimesh.creation.cylinder(radius=0.04, height=0.08, sections=48)
    inner = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48).apply_translation([0, 0, 0.01])
    return _on_support(make_watertight(trimesh.boolean.difference([outer, inner], engine="manifold"), 3000))


def test_a_box_becomes_one_native_box_in_the_mjcf(tmp_path):
    import types

    import mujoco

    from real2sim.assets.physics import mass_properties
    from real2sim.export.mjcf import _body_xml

    box = _on_support(trimesh.creation.box((0.08, 0.05, 0.12)))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.4, [0, 0, 1]))
    cache = Cache(tmp_path)
    result = decompose(box, PROFILES["default"], 0.9, 60, cache)
    assert result.method == "box" and result.primitive is not None
    assert result.fidelity > 0.99 and len(result.hulls) == 1 and result.max_vertices == 8
    np.testing.assert_allclose(sorted(2 * np.asarray(result.primitive.size)), [0.05, 0.08, 0.12], atol=1e-4)
    again = decompose(box, PROFILES["default"], 0.9, 60, cache)  # the cache keeps the primitive's pose and size
    assert again.cached and again.primitive.kind == "box"
    np.testing.assert_allclose(again.primitive.size, result.primitive.size, atol=1e-6)
    np.testing.assert_allclose(again.primitive.T_body_geom, result.primitive.T_body_geom, atol=1e-6)
    # The exporter writes it as MuJoCo's own box, where the hull file says it is.
    obj = types.SimpleNamespace(name="block", T_world_body=np.eye(4), static=False, hulls=result.hulls,
                                mass=mass_properties(box, 500.0, 0.8), collision=result.summary())
    _, body = _body_xml(obj, None, None, "    ")
    body = [line for line in body if "visual" not in line]
    model = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{''.join(body)}</worldbody></mujoco>")
    assert model.ngeom == 1 and model.geom_type[0] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(model.geom_size[0], result.primitive.size, atol=1e-6)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * model.geom_size[0]
    world = corners @ data.geom_xmat[0].reshape(3, 3).T + data.geom_xpos[0]
    np.testing.assert_allclose(np.sort(world, axis=0), np.sort(result.hulls[0].vertices, axis=0), atol=1e-5)


def test_a_can_becomes_a_cylinder_but_a_mesh_under_mjx():
    can = _on_support(trimesh.creation.cylinder(radius=0.033, height=0.1, sections=64))
    default = decompose(can, PROFILES["default"], 0.9, 60, Cache(None))
    assert default.method == "cylinder" and default.primitive.kind == "cylinder" and default.fidelity > 0.97
    np.testing.assert_allclose(default.primitive.size, [0.033, 0.05], rtol=0.02)
    mjx = decompose(can, PROFILES["mjx"], 0.9, 60, Cache(None))
    assert mjx.primitive is None and mjx.max_vertices <= PROFILES["mjx"].max_vertices and mjx.fidelity > 0.9


def test_concave_shapes_get_coacd_hulls_cached_within_budget(tmp_path):
    l_shape = _l_shape()
    cache = Cache(tmp_path)
    first = decompose(l_shape, PROFILES["default"], 0.9, 60, cache)
    second = decompose(l_shape, PROFILES["default"], 0.9, 60, cache)
    assert first.method == "coacd" and not first.cached and second.cached
    assert 2 <= len(first.hulls) <= 16 and first.max_vertices <= 64
    assert first.fidelity >= 0.9 > collision_fidelity(l_shape, [l_shape.convex_hull])
    assert [c["method"] for c in first.candidates][:2] == ["box", "convex_hull"]
    np.testing.assert_allclose(second.hulls[0].vertices, first.hulls[0].vertices, atol=1e-6)


def test_a_cup_keeps_its_cavity():
    cup = _cup()
    result = decompose(cup, PROFILES["default"], 0.9, 120, Cache(None))
    assert result.method == "coacd" and len(result.hulls) <= 16 and result.max_vertices <= 64
    cavity = np.array([[0.0, 0.0, 0.05]])  # inside the cup, above its floor
    assert not any(h.contains(cavity)[0] for h in result.hulls)
    assert result.fidelity > 0.7
    ball = ball_rest_position(result.hulls, None, drop_from=np.array([0.005, 0.0, 0.12]), radius=0.012)
    # on the floor (its top at z = 0.01: centre ≈ 0.022), not on the ground under it (0.012) nor the rim
    assert 0.017 < ball[2] < 0.03 and np.hypot(ball[0], ball[1]) < 0.03


def test_capped_hull_encloses_the_points_within_the_cap():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)  # 642 vertices
    capped = capped_hull(sphere.vertices, 32)
    assert len(capped.vertices) <= 32 and capped.is_volume
    margin = trimesh.proximity.signed_distance(capped, sphere.vertices)  # > 0 inside
    assert margin.min() > -1e-6
    assert capped.volume < 1.25 * sphere.volume


def test_a_thin_wall_piece_stays_a_wall():
    # A 30° arc of a cup wall, 2 mm thick: pulling its planes in by the object's 1 mm inset would
    # leave nothing; the piece's own inset keeps it a capped wall, not its bounding box.
    angles = np.linspace(0, np.pi / 6, 40)
    ring = [np.column_stack([r * np.cos(angles), r * np.sin(angles)]) for r in (0.040, 0.042)]
    xy = np.vstack(ring)
    points = np.vstack([np.column_stack([xy, np.full(len(xy), z)]) for z in (0.0, 0.08)])
    dense = trimesh.convex.convex_hull(points)
    capped = _capped_piece(dense, 32, 0.001)
    assert capped is not None and len(capped.vertices) <= 32
    assert 0.6 * dense.volume < capped.volume < 1.3 * dense.volume


def test_the_coacd_schedule_ends_at_the_budget():
    assert [b for _, b in _schedule(16)] == [4, 8, 16]
    assert [b for _, b in _schedule(12)] == [4, 8, 12]
    assert [b for _, b in _schedule(2)] == [2]


def test_profile_overrides():
    assert profile_for("physx").max_vertices == 255
    custom = profile_for("default", max_hulls=4, max_vertices=24)
    assert (custom.max_hulls, custom.max_vertices, custom.native_primitives) == (4, 24,
                                                                                 PROFILES["default"].native_primitives)


def test_drop_test_flags_a_collision_that_rests_differently():
    box = _on_support(trimesh.creation.box((0.06, 0.06, 0.06)))
    same = drop_test(box, [box], None, [box.convex_hull], np.eye(3))
    assert same["position_mm"] < 0.5 and not same["flagged"]
    deep = trimesh.creation.box((0.06, 0.06, 0.07)).apply_translation([0, 0, 0.03])  # 5 mm below the bottom
    worse = drop_test(box, [deep], None, [box.convex_hull], np.eye(3))
    assert 4 < worse["position_mm"] < 6 and worse["flagged"]


def test_sliver_hulls_are_dropped():
    cube = trimesh.creation.box((1.0, 1.0, 1.0))
    sliver = trimesh.creation.box((1.0, 1.0, 1e-7))
    hulls = _hulls([(cube.vertices, cube.faces), (sliver.vertices, sliver.faces)], np.zeros(3), 0.05)
    assert len(hulls) == 1 and hulls[0].volume > MIN_HULL_VOLUME


@pytest.mark.parametrize("profile", ["default", "physx", "mjx"])
def test_every_profile_respects_its_budget(profile):
    result = decompose(_l_shape(), PROFILES[profile], 0.95, 60, Cache(None))
    assert len(result.hulls) <= PROFILES[profile].max_hulls
    assert result.max_vertices <= PROFILES[profile].max_vertices


@pytest.mark.parametrize("kind,size", [("box", [0.02, 0.03, 0.05]), ("cylinder", [0.03, 0.04]), ("sphere", [0.025])])
def test_usd_primitive_colliders_sit_where_the_mujoco_geom_does(kind, size):
    """USD's Cube / Cylinder / Sphere collider of a fitted primitive (MuJoCo sizes, a turned and
    shifted geom frame) covers the same points as MuJoCo's geom: its extent's corners, mapped by
    USD's own transform, land on the geom's bounding box in the body frame."""
    from pxr import Usd, UsdGeom

    from real2sim.export.usd import _primitive_collider

    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    T[:3, 3] = [0.01, -0.02, 0.03]
    stage = Usd.Stage.CreateInMemory()
    geom = _primitive_collider(stage, "/collider", {"kind": kind, "size": size, "T_body_geom": T.tolist()})
    half = size if kind == "box" else [size[0], size[0], size[-1]] if kind == "cylinder" else [size[0]] * 3
    lo, hi = (np.array(c, float) for c in geom.GetExtentAttr().Get())
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    in_body = (corners @ np.array(UsdGeom.Xformable(geom).ComputeLocalToWorldTransform(0)))[:, :3]  # row vectors
    expected = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    np.testing.assert_allclose(in_body, expected @ T[:3, :3].T + T[:3, 3], atol=1e-6)
    if kind == "cylinder":
        assert UsdGeom.Cylinder(geom).GetAxisAttr().Get() == "Z"
        assert UsdGeom.Cylinder(geom).GetHeightAttr().Get() == pytest.approx(2 * size[1])
