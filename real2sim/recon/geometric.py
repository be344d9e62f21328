"""The CPU reconstructor: amodal completion by geometric hypotheses, carved by free space.

Per object: the masked, eroded, outlier-free pointmaps of every view are fused in the world frame
(z up, support at z = 0). Completions are proposed as signed-distance functions (negative inside;
`real2sim.recon.hypotheses`): extrusion of the visible surface to the support, mirror completions
about planes placed where free space allows, solids of revolution about upright or lying axes,
fitted primitives (box, cylinder, superquadric), and the vote of the best three. Each is carved
by what the object cannot occupy (observed free space, neighbours' visible bodies), meshed by
marching cubes, and scored by the paper's trimmed alignment score (also where the build will rest
it: a completion that stops short of the support is lowered onto it) plus a free-space-violation
term, a thin-shell prior and a per-hypothesis prior calibrated on third-party shapes.
"""

from __future__ import annotations

import functools

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from real2sim.config import ReconConfig
from real2sim.errors import ReconstructionError
from real2sim.geometry.pointmap import (
    FLATNESS,
    fill_missing_depth,
    masked_points,
    plate_thickness,
    principal_axes,
    remove_outliers,
    silhouette_points,
)
from real2sim.geometry.sim3 import Sim3, transform_points
from real2sim.recon.base import Hypothesis, Observation, Reconstruction, Reconstructor
from real2sim.recon.hypotheses import PART_PRIOR, PRIOR, candidate_sdfs, footprint_rectangle, hull_sdf
from real2sim.recon.select import FreeSpace, alignment_score, surface_samples, thinness, trimmed_distance

MIN_POINTS = 30


def fuse_points(observations: list[Observation], erosion: int,
                silhouette_rim: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame object points of all views (with silhouette_rim, the guessed points include the
    mask's free outline: see `silhouette_points`).

    Returns:
        measured (N, 3) points [m], guessed (M, 3) points behind masked pixels without depth [m],
        and the (2,) unit xy viewing direction (camera → object, weighted over views).
    """
    clouds, guesses, dirs = [], [], []
    for obs in observations:
        pts_cam, pixels = masked_points(obs.depth, obs.K, obs.mask, erosion)
        if len(pts_cam) == 0:
            continue
        keep = remove_outliers(pts_cam)
        pts_cam, pixels = pts_cam[keep], pixels[keep]
        filled = fill_missing_depth(obs.depth, obs.K, obs.mask, pixels, pts_cam[:, 2], erosion)
        if silhouette_rim:
            rim = silhouette_points(obs.mask, obs.occluders, obs.K, pixels, pts_cam[:, 2])
            filled = np.concatenate([filled, rim]) if len(filled) else rim
        pts = transform_points(obs.T_world_cam, pts_cam)
        above = pts[:, 2] > 0.003  # drop support pixels bleeding into the mask
        pts = pts[above]
        if len(pts) == 0:
            continue
        clouds.append(pts)
        if len(filled):
            filled = transform_points(obs.T_world_cam, filled)
            guesses.append(filled[filled[:, 2] > 0.003])
        ray = pts.mean(axis=0) - obs.T_world_cam[:3, 3]
        dirs.append(ray[:2] / (np.linalg.norm(ray[:2]) + 1e-12) * len(pts))
    if not clouds:
        raise ReconstructionError("no valid depth inside the object's mask")
    points = np.concatenate(clouds)
    if len(points) < MIN_POINTS:
        raise ReconstructionError(f"only {len(points)} valid object points (need {MIN_POINTS})")
    guessed = np.concatenate(guesses) if guesses else np.zeros((0, 3))
    view_dir = np.sum(dirs, axis=0)
    view_dir /= np.linalg.norm(view_dir) + 1e-12
    return points, guessed, view_dir


# ------------------------------------------------------------------------------ meshing


def mesh_sdf(sdf, bounds, cells: int, free_space: FreeSpace | None) -> tuple[trimesh.Trimesh, float, float]:
    """Marching cubes of sdf on a grid over bounds, carved by free space, clipped at z = 0.

    Returns:
        the largest closed component, the fraction of the uncarved solid lying in free space, and the
        fraction seen through only past the object's outline (`FreeSpace.silhouette_tolerance`).
    """
    from skimage.measure import marching_cubes

    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    step = float(np.max(hi - lo)) / cells
    lo = lo - 2 * step
    lo[2] = -1.5 * step  # no sample exactly on the z = 0 clip plane
    hi = hi + 2 * step
    shape = np.maximum(np.ceil((hi - lo) / step).astype(int) + 1, 4)
    axes = [lo[i] + step * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = np.maximum(sdf(grid), -grid[:, 2])
    inside = values < 0
    violation = outline = 0.0
    if free_space is not None and inside.any():
        margin, ordinary, carve = free_space.margins(grid[inside])
        seen_through = ordinary > 0
        violation = float(np.mean(seen_through))
        outline = float(np.mean((margin > 0) & ~seen_through))
        carved = values.copy()
        carved[inside] = np.maximum(values[inside], carve)
        values = carved
    volume = values.reshape(shape)
    volume[[0, -1], :, :] = volume[:, [0, -1], :] = volume[:, :, [0, -1]] = step  # closed surface
    if not (volume < 0).any():
        raise ReconstructionError("completion carved away entirely by observed free space")
    verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(step,) * 3)
    mesh = trimesh.Trimesh(verts + lo, faces[:, ::-1], process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda m: len(m.faces))
    if mesh.volume < 0:
        mesh.invert()
    return mesh, violation, outline


def median_sdf(candidates: list) -> tuple:
    """The voxel vote of several hypotheses: the (n // 2)-th smallest of their n SDFs (the median
    for odd n) is negative exactly where more than half of them are inside. Returns
    (sdf, (lo, hi)) over the union of their bounds."""
    k = len(candidates) // 2

    def sdf(x):
        return np.partition(np.stack([c[0](x) for c in candidates]), k, axis=0)[k]

    lo = np.min([c[1][0] for c in candidates], axis=0)
    hi = np.max([c[1][1] for c in candidates], axis=0)
    return sdf, (lo, hi)


def canonicalise(mesh_world: trimesh.Trimesh, yaw: float) -> tuple[trimesh.Trimesh, Sim3]:
    """Centre and scale a world mesh into [-0.5, 0.5]^3 (z up, x along yaw).

    Returns:
        canonical mesh and T_world_obj (canonical → world).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local = mesh_world.vertices @ R  # R^T v
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre_local = (lo + hi) / 2.0
    scale = float(np.max(hi - lo))
    T = Sim3(R, R @ centre_local, scale)
    canonical = trimesh.Trimesh((local - centre_local) / scale, mesh_world.faces.copy(), process=False)
    return canonical, T


def camera_poses(observations: list[Observation], T_world_obj: Sim3) -> dict[int, Sim3]:
    """im_id → Sim(3) canonical → camera of each view."""
    poses = {}
    for obs in observations:
        T_cam_world = np.linalg.inv(obs.T_world_cam)
        poses[obs.im_id] = Sim3(T_cam_world[:3, :3], T_cam_world[:3, 3], 1.0).compose(T_world_obj)
    return poses


def plate_sdf(points: np.ndarray, view_dir: np.ndarray):
    """A part seen as one flat face, completed as a plate: the face (the points' fitted plane, as the
    depth noise would otherwise thicken it; its outline completed to a rectangle where it is one's,
    `rectangle_outline`) pushed back, away from the camera, by `plate_thickness`; None when the points
    are not flat (geometry.pointmap.FLATNESS)."""
    spread, vectors = principal_axes(points)
    if not spread[0] < FLATNESS * spread[1]:
        return None
    normal = vectors[:, 0]
    if abs(normal[2]) > 0.7:  # a lid seen from above: its thickness goes down
        normal = normal if normal[2] < 0 else -normal
    elif normal[:2] @ view_dir < 0:  # a door seen from the front: its thickness goes away from the camera
        normal = -normal
    thickness = plate_thickness(float(np.ptp(points @ vectors[:, 2])))
    centre = points.mean(axis=0)
    face = points - np.outer((points - centre) @ normal, normal)
    in_plane = vectors[:, 1:]
    corners = rectangle_outline((face - centre) @ in_plane)
    if corners is not None:
        face = centre + corners @ in_plane.T
    return hull_sdf(np.concatenate([face, face + normal * thickness]))


SIDE_COVERAGE = 0.6
"""A plate's seen outline is completed to its bounding rectangle when it runs along at least this
fraction of two adjacent sides of the rectangle (a corner of it was seen)."""


def rectangle_outline(points_2d: np.ndarray, tolerance: float = 0.004) -> np.ndarray | None:
    """(4, 2) corners of the rectangle around (N, 2) in-plane points [m] when their outline is a
    rectangle's, whole or with a corner or a side unseen (a door seen edge-on shows two of its edges,
    whose hull is a triangle: half the door): the outline runs along two adjacent sides of the
    rectangle (SIDE_COVERAGE), turned to the hull edge that makes it do so best. None when it does not
    (a round lid, half a disc, an octagon) or already fills the rectangle."""
    try:
        hull_of_points = ConvexHull(points_2d)
    except QhullError:  # the points on a line
        return None
    hull = points_2d[hull_of_points.vertices]
    following = np.roll(np.arange(len(hull)), -1)
    lengths = np.linalg.norm(hull[following] - hull, axis=1)
    best: tuple[float, np.ndarray, float, np.ndarray] | None = None  # (corner coverage, R, area, corners)
    for edge in np.flatnonzero(lengths > 1e-9):
        u = (hull[following[edge]] - hull[edge]) / lengths[edge]
        R = np.array([u, [-u[1], u[0]]])  # rows: the rectangle's axes
        local = hull @ R.T
        lo, hi = local.min(axis=0), local.max(axis=0)
        tol = max(tolerance, 0.02 * float(np.linalg.norm(hi - lo)))
        on_side = np.column_stack([local - lo, hi - local]) < tol  # sides x = lo, y = lo, x = hi, y = hi
        along = np.array([lengths[on_side[:, k] & on_side[following, k]].sum() for k in range(4)])
        covered = along / np.maximum(np.tile((hi - lo)[::-1], 2), 1e-9)  # x-sides are as long as y spans
        shared = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])  # of sides k, k + 1
        reached = [float(np.linalg.norm(local - c, axis=1).min()) < 2 * tol for c in shared]  # the corner seen
        corner = max(min(covered[k], covered[(k + 1) % 4]) if reached[k] else 0.0 for k in range(4))
        if best is None or corner > best[0] + 1e-9:
            best = (corner, R, float(np.prod(hi - lo)), shared)
    if best is None:
        return None
    corner, R, area, corners = best
    if corner < SIDE_COVERAGE or hull_of_points.volume > 0.97 * area:
        return None
    return corners @ R


def part_candidates(candidates: dict, points: np.ndarray, view_dir: np.ndarray) -> tuple[dict, dict]:
    """(candidates, fallback) of a part: a door or a drawer hangs on its parent, so no completion grows
    down to the support; one seen as a single flat face is a plate (the rest its fallback)."""
    floating = {name: c for name, c in candidates.items() if name.endswith("_free")} or candidates
    plate = plate_sdf(points, view_dir)
    return ({"plate": plate}, floating) if plate else (floating, {})


class GeometricReconstructor(Reconstructor):
    """Amodal completion on the CPU, no learned weights (see the module docstring)."""

    name = "geometric"

    def __init__(self, config: ReconConfig):
        self.config = config

    def reconstruct(self, observations: list[Observation], part: bool = False,
                    static: bool = False) -> Reconstruction:
        cfg = self.config
        points, guessed, view_dir = fuse_points(observations, cfg.erosion, cfg.silhouette_rim)
        support = np.concatenate([points, guessed])
        size = float(np.linalg.norm(np.percentile(support, 98, axis=0) - np.percentile(support, 2, axis=0)))
        size = max(size, 0.01)
        # parts carve and choose as the part track was developed (PART_PRIOR): a thinner or fatter door
        # completion changes its joint's type
        free_space = FreeSpace(observations, cfg.free_space_tolerance, silhouette_tolerance=cfg.silhouette_tolerance,
                               carve_tolerance=None if part else cfg.carve_tolerance)
        candidates = self._candidates(support, view_dir, free_space)
        candidates, fallback = part_candidates(candidates, points, view_dir) if part else (candidates, {})
        scored: list[tuple[Hypothesis, trimesh.Trimesh]] = []
        rests = not (part or static)  # a part hangs on its parent, a static object stays: nothing lowers them
        score = functools.partial(self._score, points=points, view_dir=view_dir, size=size, free_space=free_space,
                                  rests=rests, priors=PART_PRIOR if part else PRIOR)
        for name, (sdf, bounds) in candidates.items():
            scored += score(name, sdf, bounds)
        for name, (sdf, bounds) in fallback.items() if not scored else ():  # the plate did not mesh
            scored += score(name, sdf, bounds)
        if not scored:
            raise ReconstructionError("every completion hypothesis failed")
        if cfg.fuse_top >= 3 and len(scored) >= 3:
            top = [h.name for h, _ in sorted(scored, key=lambda hm: hm[0].score)[:cfg.fuse_top]]
            fused_sdf, fused_bounds = median_sdf([{**fallback, **candidates}[n] for n in top])
            scored += score("fused", fused_sdf, fused_bounds)
        best, best_mesh = min(scored, key=lambda hm: hm[0].score)
        _, _, yaw = footprint_rectangle(best_mesh.vertices[:, :2])
        canonical, T_world_obj = canonicalise(best_mesh, yaw)
        poses = camera_poses(observations, T_world_obj)
        return Reconstruction(canonical, T_world_obj, poses, [h for h, _ in scored], best.name, points,
                              {h.name: m for h, m in scored})

    def _score(self, name, sdf, bounds, points, view_dir, size, free_space, *,
               rests: bool, priors: dict[str, float]) -> list[tuple[Hypothesis, trimesh.Trimesh]]:
        """The hypothesis meshed, carved and scored ([] when nothing of it survives); with rests, also
        where the build will rest it on the support."""
        cfg = self.config
        try:
            mesh, violation, outline = mesh_sdf(sdf, bounds, cfg.grid_cells, free_space)
        except ReconstructionError:
            return []
        if len(mesh.faces) < 8 or mesh.volume <= 0:
            return []
        surface = surface_samples(mesh)
        align = trimmed_distance(points, surface, cfg.trim)
        gap = float(mesh.bounds[0][2]) if rests else 0.0  # the build lowers the object this far, onto the support
        if gap > 0:  # the worse of the two fits: the rested one alone rewards any drop, as the hull of a
            # noisy top lies above its points
            align = max(align, trimmed_distance(points + np.array([0.0, 0.0, gap]), surface, cfg.trim))
        thin = thinness(mesh.vertices, view_dir)
        score = align + (cfg.free_space_weight * violation + cfg.silhouette_weight * outline
                         + cfg.completeness_weight * thin + priors.get(name, 0.0)) * size
        return [(Hypothesis(name, float(score), align, violation, thin, float(mesh.volume), outline), mesh)]

    def _candidates(self, points, view_dir, free_space):
        return candidate_sdfs(points, view_dir, free_space)


class NaiveHullReconstructor(GeometricReconstructor):
    """Baseline: the convex hull of the visible masked points, nothing completed or carved."""

    name = "naive"

    def reconstruct(self, observations: list[Observation], part: bool = False,
                    static: bool = False) -> Reconstruction:
        points, _, _ = fuse_points(observations, self.config.erosion)
        try:
            mesh = trimesh.convex.convex_hull(points)
        except Exception as exc:
            raise ReconstructionError(f"convex hull of the visible points failed: {exc}") from None
        align = alignment_score(points, mesh, self.config.trim)
        canonical, T_world_obj = canonicalise(mesh, 0.0)
        poses = camera_poses(observations, T_world_obj)
        hyp = Hypothesis("visible_hull", align, align, 0.0, 0.0, float(mesh.volume))
        return Reconstruction(canonical, T_world_obj, poses, [hyp], hyp.name, points, {hyp.name: mesh})
