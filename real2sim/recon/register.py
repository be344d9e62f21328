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

from real2sim.geometry.sim3 import Sim3, frame_on_axis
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


def _surface(mesh: trimesh.Trimesh, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), normals (N, 3)) spread evenly over `mesh`; its vertices when it is too small."""
    surface, faces = trimesh.sample.sample_surface_even(mesh, samples, seed=0)
    if len(surface) < 10:
        return np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    return surface, mesh.face_normals[faces]


def refine(mesh: trimesh.Trimesh, T_init: Sim3, scorer: Scorer, samples: int = 1500,
           rotations: np.ndarray | None = None) -> Registration:
    """Best registration of `mesh` (canonical frame) to the observations, starting from `T_init`."""
    surface, normals = _surface(mesh, samples)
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
    """(3, 3) the smallest rotation taking unit vector a onto unit vector b (a half turn about an axis
    perpendicular to both when they are opposite)."""
    from scipy.spatial.transform import Rotation

    axis = np.cross(a, b)
    angle = float(np.arctan2(np.linalg.norm(axis), a @ b))
    if np.linalg.norm(axis) < 1e-12:
        if angle < 1e-6:
            return np.eye(3)
        axis = frame_on_axis(a)[:, 1]
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def _inside_centre(world_mesh: trimesh.Trimesh) -> np.ndarray:
    """(3,) the mesh's centre of mass [m] when it is a volume strictly inside its convex hull, else the
    hull's own (trimesh's stable poses redraw the centre until it lies inside: forever, otherwise)."""
    hull = world_mesh.convex_hull
    if world_mesh.is_volume:
        centre = np.asarray(world_mesh.center_mass)
        if np.all(np.einsum("ij,ij->i", centre - hull.triangles_center, hull.face_normals) < 0):
            return centre
    return np.asarray(hull.center_mass)


def rest_rotation(world_mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    """(Q (3, 3), centre of mass (3,) [m], tilt [deg]): the smallest turn about the centre of mass that
    puts `world_mesh` (z up) on a face of its convex hull it rests on (its centre of mass above the
    face: trimesh's stable poses, those with a basin of at least MIN_REST_BASIN), the nearest such
    face to the way it points now; no turn for a flat or degenerate hull."""
    from trimesh.poses import compute_stable_poses

    down = np.array([0.0, 0.0, -1.0])
    try:
        centre = _inside_centre(world_mesh)
        transforms, basins = compute_stable_poses(world_mesh, center_mass=centre, n_samples=1)
    except (ValueError, IndexError, np.linalg.LinAlgError):  # a hull with no volume
        return np.eye(3), np.asarray(world_mesh.centroid), 0.0
    if len(transforms) == 0:
        return np.eye(3), centre, 0.0
    if (np.asarray(basins) >= MIN_REST_BASIN).any():
        transforms = [T for T, basin in zip(transforms, basins) if basin >= MIN_REST_BASIN]
    faces_down = np.array([T[:3, :3].T @ down for T in transforms])  # each pose's lowest face normal, now
    nearest = faces_down[int(np.argmax(faces_down @ down))]
    tilt = float(np.degrees(np.arccos(np.clip(nearest @ down, -1.0, 1.0))))
    return _rotation_between(nearest, down), centre, tilt


def _slide_onto(T: Sim3, surface: np.ndarray, normals: np.ndarray, points: np.ndarray, trim: float,
                iterations: int = 10) -> Sim3:
    """T moved horizontally so the posed `surface` ((N, 3) canonical samples, their `normals`) meets the
    observed `points` ((M, 3) world [m]): point-to-plane least squares over the horizontal shift alone,
    the `trim` fraction of largest distances dropped (as the alignment score), a few times over."""
    from scipy.spatial import cKDTree

    for _ in range(iterations):
        world, world_normals = T.apply(surface), normals @ T.R.T
        distance, nearest = cKDTree(world).query(points)
        keep = distance <= np.quantile(distance, 1.0 - trim)
        n = world_normals[nearest[keep]]
        residual = np.einsum("ij,ij->i", points[keep] - world[nearest[keep]], n)
        A = n[:, :2].T @ n[:, :2]
        if np.linalg.cond(A) > 1e6:  # no wall faces sideways: nothing says where to slide
            break
        shift = np.linalg.solve(A, n[:, :2].T @ residual)
        T = Sim3(T.R, T.t + np.array([shift[0], shift[1], 0.0]), T.s)  # the height is the support's
        if np.linalg.norm(shift) < 1e-5:
            break
    return T


def rest(mesh: trimesh.Trimesh, registration: Registration, scorer: Scorer, samples: int = 1500) -> Registration:
    """`registration` of `mesh` (canonical frame) turned onto its nearest resting face (`rest_rotation`),
    slid horizontally back onto the observed points, and lowered or raised onto the support (its
    lowest point at z = 0, where the build rests it), rescored with `samples` surface points. However
    far the turn: a shape that would tip over in the twin does, and the score says how far that is
    from the views."""
    T = registration.T_world_obj
    surface, normals = _surface(mesh, samples)
    Q, centre, tilt = rest_rotation(mesh.copy().apply_transform(T.as_matrix()))
    if tilt >= 0.05:
        T = Sim3(Q @ T.R, Q @ (T.t - centre) + centre, T.s)
        T = _slide_onto(T, surface, normals, scorer.points, scorer.trim)
    lowest = float(T.apply(np.asarray(mesh.vertices))[:, 2].min())
    T = Sim3(T.R, T.t - np.array([0.0, 0.0, lowest]), T.s)
    score, alignment, violation = scorer(T.apply(surface))
    return Registration(T, score, alignment, violation)
