"""Hypothesis scoring: the paper's alignment score plus observed-free-space violations."""

from __future__ import annotations

import numpy as np
import trimesh

from real2sim.geometry.pointmap import project
from real2sim.geometry.sim3 import transform_points
from real2sim.recon.base import Observation


def alignment_score(points: np.ndarray, mesh: trimesh.Trimesh, trim: float = 0.1, samples: int = 20000) -> float:
    """Trimmed mean (largest `trim` fraction dropped) of distances from observed points to the mesh.

    Args:
        points: (N, 3) observed points [m], same frame as the mesh.
        mesh: candidate surface.

    Returns:
        distance [m].
    """
    return trimmed_distance(points, surface_samples(mesh, samples), trim)


def surface_samples(mesh: trimesh.Trimesh, samples: int = 20000) -> np.ndarray:
    """(M, 3) evenly spread points of the mesh's surface (its vertices when it has too few faces)."""
    surface, _ = trimesh.sample.sample_surface_even(mesh, samples, seed=0) if len(mesh.faces) else (mesh.vertices, None)
    return mesh.vertices if len(surface) < 10 else surface


def trimmed_distance(points: np.ndarray, surface: np.ndarray, trim: float) -> float:
    """Trimmed mean (largest `trim` fraction dropped) of distances from points (N, 3) to their
    nearest surface sample (M, 3) [m]."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(surface).query(points)
    d = np.sort(d)
    keep = max(1, int(np.ceil(len(d) * (1.0 - trim))))
    return float(d[:keep].mean())


class FreeSpace:
    """What this object cannot occupy, from all views: a world point is free when some camera
    measured a surface farther away along its ray (by more than a tolerance), and taken when it
    lies just behind the measured surface of another labelled object (a `neighbour_shell` deep
    layer: that object's own body, not this one's).

    Inside and near the object's silhouette the depth is trusted only after a minimum filter and
    with `tolerance` (depth noise of the object's own surface, mixed pixels at its edges). Past the
    silhouette (`silhouette_px` beyond the mask, on no other object) a camera saw the background:
    there the raw depth counts, with `silhouette_tolerance`, so a completed point that lies more than
    that but less than `tolerance` in front of the background (an extrusion under the belly of a
    ball) is seen through too. None turns that off. The mirror planes of `hypotheses.nearest_mirror`
    are tested the same way.

    Carving (`margins`' third array) trusts the measured depth to `carve_tolerance`: a completion is
    cut back to within that distance of the seen surface (the inside of a bowl seen from above),
    while counting a hypothesis's violation keeps the looser `tolerance`."""

    def __init__(self, observations: list[Observation], tolerance: float, edge_px: int = 5,
                 neighbour_shell: float = 0.01, silhouette_tolerance: float | None = None,
                 silhouette_px: int = 2, carve_tolerance: float | None = None):
        import cv2

        self.tolerance = tolerance
        self.neighbour_shell = neighbour_shell
        self.silhouette_tolerance = silhouette_tolerance
        self.carve_tolerance = tolerance if carve_tolerance is None else carve_tolerance
        self.views = []
        kernel = np.ones((edge_px, edge_px), np.uint8)
        grow = np.ones((2 * silhouette_px + 1,) * 2, np.uint8)
        for obs in observations:
            # A minimum filter: near depth edges and holes (0) free space is not trusted.
            near_depth = cv2.erode(obs.depth.astype(np.float32), kernel)
            neighbour = cv2.erode(obs.occluders.astype(np.uint8), kernel).astype(bool)
            background = np.zeros(obs.depth.shape, bool)
            if silhouette_tolerance is not None:  # beyond the grown mask, on no labelled object
                background = ~cv2.dilate((obs.mask | obs.occluders).astype(np.uint8), grow).astype(bool)
            self.views.append((np.linalg.inv(obs.T_world_cam), obs.K, near_depth, obs.depth, neighbour, background))

    def margin(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) how far each point lies in front of the measured surface, minus the tolerance [m];
        positive = this object cannot be there (seen through, or just behind a neighbour's visible
        surface: then the tolerance), -1 where no view knows."""
        return self.margins(points_world)[0]

    def margins(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N,) arrays [m], in one pass over the views: `margin`; the same as if no silhouette_tolerance
        were set; and the carving margin, `margin` with `carve_tolerance` where `tolerance` applies to
        the measured surface (behind a neighbour's surface and past the outline it equals `margin`)."""
        with_outline = np.full(len(points_world), -1.0)
        without = np.full(len(points_world), -1.0)
        carve = np.full(len(points_world), -1.0)
        for T_cam_world, K, depth, raw_depth, neighbour, background in self.views:
            cam = transform_points(T_cam_world, points_world)
            uv, z = project(cam, K)
            h, w = depth.shape
            u = np.round(uv[:, 0]).astype(int)
            v = np.round(uv[:, 1]).astype(int)
            inside = (z > 0.01) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            measured = np.zeros(len(points_world))
            measured[inside] = depth[v[inside], u[inside]]
            known = inside & (measured > 0)
            m = np.where(known, measured - z - self.tolerance, -1.0)
            c = np.where(known, measured - z - self.carve_tolerance, -1.0)
            taken = known.copy()
            taken[inside] &= neighbour[v[inside], u[inside]]
            taken &= (z >= measured - self.tolerance) & (z <= measured + self.neighbour_shell)
            m[taken] = self.tolerance
            c[taken] = self.tolerance
            without = np.maximum(without, m)
            if self.silhouette_tolerance is not None:
                past_outline = inside.copy()
                past_outline[inside] = background[v[inside], u[inside]]
                raw = raw_depth[v[past_outline], u[past_outline]]
                m[past_outline] = np.where(raw > 0, raw - z[past_outline] - self.silhouette_tolerance, -1.0)
                c[past_outline] = m[past_outline]
            with_outline = np.maximum(with_outline, m)
            carve = np.maximum(carve, c)
        return with_outline, without, carve


def thinness(mesh_vertices: np.ndarray, view_dir_xy: np.ndarray) -> float:
    """0 when the shape is at least as deep (along the horizontal viewing direction) as it
    is wide, rising to 1 for a flat shell: a prior against completions that stop at the visible
    surface."""
    d = view_dir_xy / (np.linalg.norm(view_dir_xy) + 1e-12)
    across = np.array([-d[1], d[0]])
    xy = mesh_vertices[:, :2]
    depth = np.ptp(xy @ d)
    width = np.ptp(xy @ across)
    if width <= 1e-9:
        return 0.0
    return float(np.clip(1.0 - depth / width, 0.0, 1.0))
