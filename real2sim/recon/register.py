"""Pose refinement of a completed shape against the observations (for generative backends).

A generated shape comes with a Sim(3) guess. `refine` searches rotations around it (the 24
rotations of the cube, applied in the object frame, so a pose that is wrong by a quarter or half
turn, or by a flip, is recovered), runs trimmed point-to-plane ICP from each start (observed
points → posed surface), then a short search over the scale, and scores every result like the
geometric reconstructor does: the paper's alignment score plus the fraction of the surface in
observed free space or below the support, times the object size. `rest` then turns the result
onto the face it can rest on nearest to its registered orientation, as the support holds the real
object: a generated shape registered a few degrees off would otherwise tip over in the twin.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import trimesh

from real2sim.geometry.sim3 import Sim3
from real2sim.recon.select import FreeSpace, trimmed_distance

SCALES = (0.8, 0.9, 1.1, 1.25)
"""Scale factors tried around the best rigid result."""


def cube_rotations() -> np.ndarray:
    """(24, 3, 3) the proper rotations of the cube (signed axis permutations with det +1)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            R = np.zeros((3, 3))
            R[range(3), perm] = signs
            if np.linalg.det(R) > 0:
                out.append(R)
    return np.stack(out)


@dataclasses.dataclass
class Registration:
    T_world_obj: Sim3
    score: float
    """alignment + free_space_weight · violation · size [m]; lower is better."""
    alignment: float
    """Trimmed mean observed-point → surface distance [m]."""
    violation: float
    """Fraction of surface samples in observed free space or below the support."""


class Scorer:
    """Scores posed surface samples against the observed points and free space."""

    def __init__(self, points_world: np.ndarray, free_space: FreeSpace, trim: float, free_space_weight: float,
                 support_tolerance: float = 0.01):
        self.points = points_world
        self.free_space = free_space
        self.trim = trim
        self.weight = free_space_weight
        self.support_tolerance = support_tolerance
        self.size = max(float(np.linalg.norm(np.ptp(points_world, axis=0))), 0.01)

    def __call__(self, surface_world: np.ndarray) -> tuple[float, float, float]:
        alignment = trimmed_distance(self.points, surface_world, self.trim)
        bad = (self.free_space.margin(surface_world) > 0) | (surface_world[:, 2] < -self.support_tolerance)
        violation = float(bad.mean())
        return alignment + self.weight * violation * self.size, alignment, violation


def _icp(points: np.ndarray, surface: np.ndarray, normals: np.ndarray, size: float) -> np.ndarray:
    """(4, 4) rigid transform moving the posed surface onto the observed points (point-to-plane)."""
    import open3d as o3d

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(surface))
    tgt.normals = o3d.utility.Vector3dVector(normals)
    T = np.eye(4)
    for distance in (0.15 * size, 0.06 * size, 0.03 * size):
        T = o3d.pipelines.registration.registration_icp(
            src, tgt, distance, T, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=15)).transformation
    return np.linalg.inv(T)  # ICP moved the points onto the surface; move the surface instead


def refine(mesh: trimesh.Trimesh, T_init: Sim3, scorer: Scorer, samples: int = 1500,
           rotations: np.ndarray | None = None) -> Registration:
    """Best registration of `mesh` (canonical frame) to the observations, starting from `T_init`."""
    surface, faces = trimesh.sample.sample_surface_even(mesh, samples, seed=0)
    if len(surface) < 10:
        surface, faces = mesh.vertices, None
        normals = mesh.vertex_normals
    else:
        normals = mesh.face_normals[faces]
    rng = np.random.default_rng(0)
    points = scorer.points
    if len(points) > 2000:
        points = points[rng.choice(len(points), 2000, replace=False)]
    rotations = cube_rotations() if rotations is None else rotations

    def posed(T: Sim3) -> tuple[np.ndarray, np.ndarray]:
        return T.apply(surface), normals @ T.R.T

    def evaluate(T: Sim3) -> Registration:
        score, alignment, violation = scorer(posed(T)[0])
        return Registration(T, score, alignment, violation)

    def icp_from(T: Sim3) -> Sim3:
        world, world_normals = posed(T)
        delta = Sim3.from_matrix(_icp(points, world, world_normals, scorer.size))
        return delta.compose(T)

    best = evaluate(T_init)
    for g in rotations:
        start = Sim3(T_init.R @ g, T_init.t, T_init.s)
        candidate = evaluate(icp_from(start))
        if candidate.score < best.score:
            best = candidate
    rigid = best
    for factor in SCALES:
        T = Sim3(rigid.T_world_obj.R, rigid.T_world_obj.t, rigid.T_world_obj.s * factor)
        candidate = evaluate(icp_from(T))
        if candidate.score < best.score:
            best = candidate
    return best



MIN_REST_BASIN = 0.02
"""`rest` skips resting faces whose basin (trimesh's probability that a random drop ends on the face)
is below this: a face the centre of mass is barely over, which the smallest push tips off."""


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector a onto unit vector b."""
    from scipy.spatial.transform import Rotation

    axis = np.cross(a, b)
    angle = float(np.arctan2(np.linalg.norm(axis), a @ b))
    if np.linalg.norm(axis) < 1e-12:
        if angle < 1e-6:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def rest_rotation(world_mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    """(Q (3, 3), centre of mass (3,) [m], tilt [deg]): the smallest turn about the centre of mass that
    puts `world_mesh` (z up) on a face of its convex hull it rests on (its centre of mass above the
    face: trimesh's stable poses, those with a basin of at least MIN_REST_BASIN), the nearest such
    face to the way it points now."""
    from trimesh.poses import compute_stable_poses

    centre = world_mesh.center_mass if world_mesh.is_watertight else world_mesh.centroid
    down = np.array([0.0, 0.0, -1.0])
    transforms, basins = compute_stable_poses(world_mesh, center_mass=centre, n_samples=1)
    if len(transforms) == 0:
        return np.eye(3), centre, 0.0
    if (np.asarray(basins) >= MIN_REST_BASIN).any():
        transforms = [T for T, basin in zip(transforms, basins) if basin >= MIN_REST_BASIN]
    faces_down = np.array([T[:3, :3].T @ down for T in transforms])  # each pose's lowest face normal, now
    nearest = faces_down[int(np.argmax(faces_down @ down))]
    tilt = float(np.degrees(np.arccos(np.clip(nearest @ down, -1.0, 1.0))))
    return _rotation_between(nearest, down), centre, tilt


def _slide_onto(T: Sim3, surface: np.ndarray, points: np.ndarray, trim: float, iterations: int = 5) -> Sim3:
    """T moved horizontally so the posed `surface` (canonical samples) meets the observed `points`: the
    trimmed mean horizontal offset of each point to its nearest surface sample, a few times over."""
    from scipy.spatial import cKDTree

    for _ in range(iterations):
        world = T.apply(surface)
        distance, nearest = cKDTree(world).query(points)
        keep = distance <= np.quantile(distance, trim)
        offset = (points[keep] - world[nearest[keep]]).mean(axis=0)
        offset[2] = 0.0  # the height is the support's
        T = Sim3(T.R, T.t + offset, T.s)
    return T


def rest(mesh: trimesh.Trimesh, registration: Registration, scorer: Scorer, samples: int = 1500) -> Registration:
    """`registration` turned onto its nearest resting face (`rest_rotation`) and slid back onto the
    observed points, rescored; the registration itself when it already rests. However far the turn:
    a shape that would tip over in the twin does, and the score says how far that is from the views."""
    T = registration.T_world_obj
    Q, centre, tilt = rest_rotation(mesh.copy().apply_transform(T.as_matrix()))
    if tilt < 0.05:
        return registration
    surface, _ = trimesh.sample.sample_surface_even(mesh, samples, seed=0)
    if len(surface) < 10:
        surface = np.asarray(mesh.vertices)
    turned = Sim3(Q @ T.R, Q @ (T.t - centre) + centre, T.s)
    turned = _slide_onto(turned, surface, scorer.points, scorer.trim)
    score, alignment, violation = scorer(turned.apply(surface))
    return Registration(turned, score, alignment, violation)
