"""Pose refinement of a completed shape against the observations (for generative backends).

A generated shape comes with a Sim(3) guess. `refine` searches rotations around it (the 24
rotations of the cube, applied in the object frame, so a pose that is wrong by a quarter or half
turn, or by a flip, is recovered), runs trimmed point-to-plane ICP from each start (observed
points → posed surface), then a short search over the scale, and scores every result like the
geometric reconstructor does: the paper's alignment score plus the fraction of the surface in
observed free space or below the support, times the object size.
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

