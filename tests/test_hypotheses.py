"""Completion hypotheses: symmetry where the views allow it, the silhouette's rim, neighbours' bodies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from real2sim.geometry.pointmap import silhouette_points
from real2sim.recon.base import Observation
from real2sim.recon.hypotheses import candidate_sdfs, hull_sdf, lying_axis, nearest_mirror
from real2sim.recon.select import FreeSpace


class SlabFreeSpace:
    """Stand-in free space: everything nearer the camera than y = front (and above the support) was
    seen through; behind it nothing is known."""

    def __init__(self, front: float):
        self.front = front

    def margin(self, points):
        return np.where(points[:, 1] < self.front - 0.002, 0.01, -1.0)


def box_visible_faces(size=(0.06, 0.04, 0.08), n=4000, seed=0):
    """Points on the front (y = 0) and top faces of a box [0, sx] × [0, sy] × [0, sz]: what a camera
    in front of and above it sees."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    front = np.column_stack([rng.uniform(0, sx, n), np.zeros(n), rng.uniform(0, sz, n)])
    top = np.column_stack([rng.uniform(0, sx, n), rng.uniform(0, sy, n), np.full(n, sz)])
    return np.concatenate([front, top])


def test_mirror_plane_sits_where_free_space_allows_not_at_the_far_edge():
    points = box_visible_faces()
    view = np.array([0.0, 1.0, 0.0])  # camera at -y looking along +y
    mirrored = nearest_mirror(points, view, SlabFreeSpace(front=0.0))
    completed = np.concatenate([points, mirrored])
    depth = np.ptp(completed[:, 1])
    # the true depth is 4 cm; reflecting about the far visible edge (the old rule) doubles it
    assert abs(depth - 0.04) < 0.006, depth
    assert completed[:, 1].min() > -0.003  # nothing reflected into the seen-through space in front


def test_mirror_is_refused_when_every_offset_puts_points_in_free_space():
    points = box_visible_faces()

    class AllFree:
        def margin(self, p):
            return np.full(len(p), 0.01)

    assert nearest_mirror(points, np.array([0.0, 1.0, 0.0]), AllFree()) is None


def test_lying_axis_found_for_a_cylinder_on_its_side_and_not_for_a_standing_box():
    rng = np.random.default_rng(1)
    radius, length = 0.03, 0.15
    angle = rng.uniform(-0.2, np.pi + 0.2, 5000)  # upper-front part of the surface
    t = rng.uniform(-length / 2, length / 2, 5000)
    axis = np.array([np.cos(0.5), np.sin(0.5), 0.0])
    side = np.array([-axis[1], axis[0], 0.0])
    points = (t[:, None] * axis + (radius * np.cos(angle))[:, None] * side
              + np.column_stack([np.zeros(5000), np.zeros(5000), radius + radius * np.sin(angle)]))
    found = lying_axis(points)
    assert found is not None
    origin, direction, r = found
    assert abs(abs(direction @ axis) - 1.0) < 1e-3
    assert abs(r - radius) < 0.1 * radius and abs(origin[2] - radius) < 0.1 * radius
    assert lying_axis(box_visible_faces()) is None


def test_capped_hull_sdf_stays_within_a_millimetre_of_the_exact_hull():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(20000, 3))
    points *= 0.05 / np.linalg.norm(points, axis=1, keepdims=True)
    exact = ConvexHull(points)
    sdf, (lo, hi) = hull_sdf(points)
    x = rng.uniform(-0.06, 0.06, (5000, 3))
    reference = (x @ exact.equations[:, :3].T + exact.equations[:, 3]).max(axis=1)
    assert np.abs(sdf(x) - reference).max() < 1e-3
    assert np.all(lo >= -0.0501) and np.all(hi <= 0.0501)


def test_silhouette_points_lie_on_the_free_outline_only():
    h, w = 120, 160
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    rows, cols = np.mgrid[:h, :w]
    mask = (rows - 60) ** 2 + (cols - 80) ** 2 < 30**2
    occluders = np.zeros_like(mask)
    occluders[:, 108:] = True  # another object touches the disc's right edge
    mask &= ~occluders
    inner = (rows - 60) ** 2 + (cols - 80) ** 2 < 24**2  # depth only well inside the outline
    valid = np.argwhere(inner)
    rim = silhouette_points(mask, occluders, K, valid, np.full(len(valid), 0.5))
    assert len(rim) > 100
    u = rim[:, 0] * K[0, 0] / rim[:, 2] + K[0, 2]
    v = rim[:, 1] * K[1, 1] / rim[:, 2] + K[1, 2]
    radius = np.hypot(u - 80, v - 60)
    assert radius.min() > 27.5 and radius.max() < 30.5  # on the outline, beyond the measured points
    assert u.max() < 108 - 2  # none where the neighbour hides the edge
    assert np.allclose(rim[:, 2], 0.5)


def test_free_space_counts_a_neighbours_body_as_taken():
    h, w = 60, 80
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    depth = np.full((h, w), 1.0, np.float32)
    occluders = np.zeros((h, w), bool)
    occluders[20:40, 30:50] = True  # a neighbour whose front surface is at 0.6 m
    depth[occluders] = 0.6
    obs = Observation(0, np.zeros((h, w, 3), np.uint8), depth, K, np.eye(4), np.zeros((h, w), bool), occluders)
    fs = FreeSpace([obs], tolerance=0.005, neighbour_shell=0.01)
    on_axis = np.array([[0.0, 0.0, z] for z in (0.5, 0.603, 0.609, 0.7)])
    margin = fs.margin(on_axis)
    assert margin[0] > 0  # in front of the neighbour: seen through
    assert margin[1] > 0 and margin[2] > 0  # just behind its surface: its own body
    assert margin[3] <= 0  # far behind it: unknown, may be this object


def test_past_the_outline_the_background_depth_counts_without_the_surface_tolerance():
    """A completion that pokes a few millimetres past the object's outline in front of the table (the
    extrusion under a ball's belly) was hidden by the 8 mm tolerance meant for the object's own
    surface; past the outline the camera saw the background, so a smaller tolerance holds there."""
    h, w = 60, 80
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    depth = np.full((h, w), 1.0, np.float32)  # the table, 1 m away
    mask = np.zeros((h, w), bool)
    mask[20:40, 20:40] = True  # the object, its front at 0.9 m
    depth[mask] = 0.9
    obs = Observation(0, np.zeros((h, w, 3), np.uint8), depth, K, np.eye(4), mask, np.zeros((h, w), bool))

    def at(u, v, z):  # the camera-frame point (= world here) seen at pixel (u, v), depth z
        return [(u - 40) / 100.0 * z, (v - 30) / 100.0 * z, z]

    points = np.array([at(10, 30, 0.996), at(30, 30, 0.896), at(41, 30, 0.996)])
    loose = FreeSpace([obs], tolerance=0.008).margin(points)
    strict = FreeSpace([obs], tolerance=0.008, silhouette_tolerance=0.002).margin(points)
    assert (loose < 0).all()  # 4 mm in front of what was measured: within the tolerance everywhere
    assert strict[0] > 0  # 4 mm in front of the table, past the outline: seen through
    assert strict[1] < 0  # on the object's own surface: the surface tolerance still holds
    assert strict[2] < 0  # within 2 px of the outline: mask edges are not trusted to the pixel


def test_a_completion_growing_past_the_outline_is_carved_and_counted():
    """A slab a few millimetres in front of the background, beside the object's silhouette (the
    extrusion under a ball's belly, seen from the side), is carved away and counted as
    `outline` violation, not as ordinary free space; a completion inside the silhouette is neither."""
    from real2sim.recon.geometric import mesh_sdf

    h, w = 60, 80
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    depth = np.full((h, w), 1.0, np.float32)  # the background, 1 m away (camera frame = world here)
    mask = np.zeros((h, w), bool)
    mask[20:40, 20:40] = True
    depth[mask] = 0.9
    obs = Observation(0, np.zeros((h, w, 3), np.uint8), depth, K, np.eye(4), mask, np.zeros((h, w), bool))
    free_space = FreeSpace([obs], tolerance=0.008, silhouette_tolerance=0.004)

    def frustum_box(u0, u1, v0, v1, z0, z1):  # the solid seen through pixels [u0, u1) x [v0, v1) between depths
        corners = [((u - 40) / 100.0 * z, (v - 30) / 100.0 * z, z)
                   for u in (u0, u1) for v in (v0, v1) for z in (z0, z1)]
        return hull_sdf(np.array(corners))

    body_sdf, body_bounds = frustum_box(21, 39, 21, 39, 0.9, 0.995)  # its back hidden behind its front
    slab_sdf, slab_bounds = frustum_box(39, 55, 21, 39, 0.9935, 0.9955)  # 4.5-6.5 mm in front of the background

    def body_and_slab(x):
        return np.minimum(body_sdf(x), slab_sdf(x))

    both_bounds = (np.minimum(body_bounds[0], slab_bounds[0]), np.maximum(body_bounds[1], slab_bounds[1]))
    body, body_violation, body_outline = mesh_sdf(body_sdf, body_bounds, 40, free_space)
    carved, violation, outline = mesh_sdf(body_and_slab, both_bounds, 40, free_space)
    assert body_violation == 0.0 and body_outline == 0.0
    assert violation < 0.01  # within the 8 mm that holds on the object's own surface
    assert outline > 0.02
    assert carved.bounds[1][0] < body.bounds[1][0] + 0.03  # the slab is gone past the 2 px margin
    kept, _, loose = mesh_sdf(body_and_slab, both_bounds, 40, FreeSpace([obs], tolerance=0.008))
    assert loose == 0.0 and kept.bounds[1][0] > body.bounds[1][0] + 0.1  # without it the slab stays


def test_tapered_mirror_stands_on_a_footprint_narrower_than_the_extrusion():
    """`mirror_tapered` reaches the support on a footprint half as wide as the mirror's floor
    projection (a round base), where `mirror` extrudes all of it down: a ball seen from above."""
    radius = 0.04
    rng = np.random.default_rng(0)
    up = rng.normal(size=(4000, 3))
    up[:, 2] = np.abs(up[:, 2])
    upper_half = up / np.linalg.norm(up, axis=1, keepdims=True) * radius + [0.0, 0.0, radius]
    cands = candidate_sdfs(upper_half, np.array([0.0, 1.0]), SlabFreeSpace(front=-radius))
    assert {"mirror", "mirror_free", "mirror_tapered"} <= set(cands)
    under_the_side = np.array([[0.8 * radius, 0.0, 0.001]])  # on the support, under the ball's widest circle
    under_the_centre = np.array([[0.0, 0.0, 0.001]])
    mirror, tapered, free = (cands[name][0] for name in ("mirror", "mirror_tapered", "mirror_free"))
    assert mirror(under_the_side)[0] < 0 < tapered(under_the_side)[0]
    assert tapered(under_the_centre)[0] < 0  # it does stand on the support
    assert free(under_the_centre)[0] > 0  # the floating one does not


def test_a_cavity_seen_from_above_is_carved_down_to_its_floor():
    """A completion filled over a cup's opening is carved back to within `carve_tolerance` of the
    floor the camera saw, not left `tolerance` (8 mm) above it: the inside of a bowl stays open."""
    from real2sim.recon.geometric import mesh_sdf

    h, w = 60, 80
    K = np.array([[1000.0, 0, 40], [0, 1000.0, 30], [0, 0, 1]])
    depth = np.full((h, w), 1.0, np.float32)  # the table, 1 m below the camera (camera frame = world)
    mask = np.zeros((h, w), bool)
    mask[15:45, 25:55] = True  # the cup's rim at 0.9 m ...
    depth[mask] = 0.9
    depth[20:40, 30:50] = 0.92  # ... and its floor, seen through the opening, 2 cm deeper
    obs = Observation(0, np.zeros((h, w, 3), np.uint8), depth, K, np.eye(4), mask, np.zeros((h, w), bool))
    corners = np.array([((u - 40) / 1000.0 * z, (v - 30) / 1000.0 * z, z)
                        for u in (25, 55) for v in (15, 45) for z in (0.9, 0.93)])
    solid, bounds = hull_sdf(corners)  # the cup completed as a filled block

    def depth_of_surface_over_the_floor(carve_tolerance):
        free_space = FreeSpace([obs], tolerance=0.008, carve_tolerance=carve_tolerance)
        mesh, violation, _ = mesh_sdf(solid, bounds, 48, free_space)
        hits, _, _ = mesh.ray.intersects_location([[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
        return float(hits[:, 2].min()), violation

    carved, violation = depth_of_surface_over_the_floor(0.002)
    loose, same_violation = depth_of_surface_over_the_floor(None)
    assert abs(carved - 0.918) < 0.0015, carved  # 2 mm above the floor, the grid's step aside
    assert abs(loose - 0.912) < 0.0015, loose
    assert violation == same_violation > 0  # the score's count does not change with the carving


def test_a_part_seen_as_one_noisy_face_is_a_plate_of_the_plate_thickness():
    """A door's face seen with ±3 mm depth noise becomes a plate as thick as PLATE_THICKNESS says
    (the noise does not thicken it), its face on the points' fitted plane, pushed away from the camera."""
    from real2sim.geometry.pointmap import PLATE_THICKNESS
    from real2sim.recon.geometric import mesh_sdf, plate_sdf

    rng = np.random.default_rng(0)
    u, z = rng.uniform(-0.15, 0.15, 4000), rng.uniform(0.05, 0.45, 4000)
    face = np.column_stack([u, 0.4 + rng.normal(0.0, 0.003, 4000), z])  # a door facing -y, seen from -y
    sdf, bounds = plate_sdf(face, np.array([0.0, 1.0]))
    mesh, _, _ = mesh_sdf(sdf, bounds, 56, None)
    fraction, low, high = PLATE_THICKNESS
    expected = float(np.clip(fraction * 0.4, low, high))
    assert np.ptp(mesh.vertices[:, 1]) == pytest.approx(expected, abs=0.002)
    assert mesh.vertices[:, 1].min() == pytest.approx(0.4, abs=0.002)


def test_a_plates_outline_is_completed_to_its_rectangle_only_when_it_is_a_rectangles():
    """A door seen edge-on shows two of its edges (hull: a triangle, half the door) and one with a
    corner hidden shows a cut rectangle: both are completed to the whole 0.3 x 0.2 m rectangle; a round
    lid (10 or 3 cm in radius, or half of one seen), an octagon, or a rectangle seen whole keeps its
    own outline."""
    from real2sim.recon.geometric import rectangle_outline

    rng = np.random.default_rng(0)
    turn = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    t = rng.uniform(0.0, 1.0, 300)
    edges = np.concatenate([np.column_stack([t * 0.3, np.zeros_like(t)]), np.column_stack([np.zeros_like(t), t * 0.2])])
    inside = rng.uniform(0.0, 1.0, (3000, 2)) * [0.3, 0.2]
    cut = inside[inside[:, 0] + inside[:, 1] < 0.4]  # the corner beyond x + y = 0.4 hidden
    for seen in (edges, cut):
        corners = rectangle_outline(seen @ turn.T + [0.5, -0.2])
        assert corners is not None
        sides = sorted(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1))
        np.testing.assert_allclose(sides, [0.2, 0.2, 0.3, 0.3], atol=0.003)
        assert ConvexHull(corners).volume == pytest.approx(0.06, rel=0.03)
    for radius, arc in ((0.1, 2 * np.pi), (0.03, 2 * np.pi), (0.1, np.pi)):  # lids: round, small, half seen
        angle = rng.uniform(0.0, arc, 2000)
        disc = radius * np.sqrt(rng.uniform(0.0, 1.0, 2000))[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        assert rectangle_outline(disc) is None, (radius, arc)
    octagon = 0.1 * np.array([[np.cos(a), np.sin(a)] for a in np.arange(8) * np.pi / 4 + np.pi / 8])
    assert rectangle_outline(octagon) is None
    assert rectangle_outline(inside) is None
