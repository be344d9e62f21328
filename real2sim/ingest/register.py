"""Register views that come without extrinsics: support plane, then FPFH + RANSAC, then coloured ICP.

Each view's support plane (segment.support_plane) fixes its up axis and height, so two views differ
by a turn about the vertical and a horizontal shift. Open3D's global registration (FPFH features,
RANSAC) on the points standing on the support finds that turn, snapped to a vertical axis; a sweep
of turns is the fallback when the features do not agree. Point-to-plane ICP and then coloured ICP
(Park et al. 2017) refine it on the objects and the support near them, and a last point-to-plane
ICP on the objects alone, held level (a turn about the vertical and a shift along the support),
finishes it. Every view is registered to the first; the first camera's frame is the capture frame.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from real2sim.config import RegisterConfig
from real2sim.errors import CaptureError

if TYPE_CHECKING:
    from real2sim.ingest.segment import Segmentation


@dataclasses.dataclass
class Registration:
    """Camera → capture-frame transforms of the views, the first view's identity.

    Attributes:
        T_world_cam: per view (4, 4) [m].
        fitness: per view, the fraction of its object points within `inlier_distance` of the first view's.
        rmse: per view, the RMS distance of those inliers [m].
        conflict: per view, the fraction of points of either view in the other's observed free space.
        method: per view, "features" (FPFH + RANSAC) or "sweep" (turns tried in turn) or "first".
    """

    T_world_cam: list[np.ndarray]
    fitness: list[float]
    rmse: list[float]
    conflict: list[float]
    method: list[str]


@dataclasses.dataclass
class ViewCloud:
    """A view's points standing on its support, in its support frame (z up, support at z = 0).

    Attributes:
        points: (N, 3) [m]; colours: (N, 3) in [0, 1]; labels: (N,) the object each point belongs to.
        support_points, support_colours: (M, 3) the support around the objects.
        T_support_cam: (4, 4) camera → support frame.
        depth: (H, W) the view's depth [m] and K (3, 3) its intrinsics: what it saw as free space.
    """

    points: np.ndarray
    colours: np.ndarray
    labels: np.ndarray
    support_points: np.ndarray
    support_colours: np.ndarray
    T_support_cam: np.ndarray
    depth: np.ndarray
    K: np.ndarray


CONFLICT_WINDOW = 5
"""A point contradicts the other view when it lies in front of all it measured in this many pixels
square around the point's projection. At one pixel, the objects' silhouettes seen from another side
(where a pixel of projection error lands a point on the background) put 10–22 % of a large object's
points in conflict at the true alignment of views 60–150° apart (`scenes/two_view.yaml`), and such
views were refused. An alignment that puts a whole surface in front of the other view's is still
caught."""

SUPPORT_MARGIN = 0.1
"""Registration also aligns the support this far around the objects [m] (it holds the views' tilt)."""


def view_cloud(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, segmentation: Segmentation,
               where: str) -> ViewCloud:
    """A view's registration cloud: its objects' points (segmentation.masks) and the support around
    them, in its support frame.

    Raises:
        CaptureError: too few object points to register the view.
    """
    from real2sim.geometry.pointmap import backproject
    from real2sim.geometry.sim3 import transform_points

    labels = np.full(depth.shape, -1)
    for i, mask in enumerate(segmentation.masks):
        labels[mask] = i
    chosen = (labels >= 0) & (depth > 0)
    pointmap = backproject(depth, K).astype(np.float64)
    points = pointmap[chosen]
    if len(points) < 50:
        raise CaptureError(f"{where}: too few object points ({len(points)}) to register this view")
    T_support_cam = support_frame(segmentation.plane, np.median(points, axis=0))
    objects = transform_points(T_support_cam, points)
    table = segmentation.support_pixels & (depth > 0)
    table_points = transform_points(T_support_cam, pointmap[table])
    lo, hi = objects[:, :2].min(axis=0) - SUPPORT_MARGIN, objects[:, :2].max(axis=0) + SUPPORT_MARGIN
    near = np.all((table_points[:, :2] >= lo) & (table_points[:, :2] <= hi), axis=1)
    return ViewCloud(objects, rgb[chosen] / 255.0, labels[chosen], table_points[near], rgb[table][near] / 255.0,
                     T_support_cam, depth, K)


def support_frame(plane: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """(4, 4) camera → support frame: z the plane normal, origin the foot of `anchor` (3,) on the plane."""
    normal = plane[:3]
    x = np.cross([0.0, 1.0, 0.0], normal)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], normal)
    x /= np.linalg.norm(x)
    y = np.cross(normal, x)
    R = np.stack([x, y, normal])
    origin = anchor - (anchor @ normal + plane[3]) * normal
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ origin
    return T


def register_views(clouds: list[ViewCloud], config: RegisterConfig,
                   names: list[str] | None = None) -> Registration:
    """Register every view's cloud to the first's.

    Raises:
        CaptureError: a view whose best alignment has too little overlap or contradicts what the
            first view saw (naming the view and the figures).
    """
    names = names or [str(i) for i in range(len(clouds))]
    target = clouds[0]
    out = Registration([np.eye(4)], [1.0], [0.0], [0.0], ["first"])
    T_cam0_support0 = np.linalg.inv(target.T_support_cam)
    for name, source in zip(names[1:], clouds[1:], strict=True):
        fit = _align(source, target, config)
        if fit.fitness < config.min_fitness or fit.conflict > config.max_conflict:
            raise CaptureError(
                f"view {name}: could not be registered to view {names[0]} (best alignment: {fit.fitness:.0%} of "
                f"its points matched, need {config.min_fitness:.0%}; {fit.conflict:.0%} seen through by the other "
                f"view, at most {config.max_conflict:.0%}); give the views' extrinsics (poses.json, or cam_R_w2c "
                "and cam_t_w2c in scene_camera.json)")
        out.T_world_cam.append(T_cam0_support0 @ fit.T @ source.T_support_cam)
        out.fitness.append(fit.fitness)
        out.rmse.append(fit.rmse)
        out.conflict.append(fit.conflict)
        out.method.append(fit.method)
    return out


@dataclasses.dataclass
class _Fit:
    T: np.ndarray
    """(4, 4) source support frame → target support frame."""
    fitness: float
    rmse: float
    conflict: float
    method: str

    @property
    def score(self) -> float:
        """Overlap, less contradiction; an alignment that overlaps nothing is no candidate."""
        return self.fitness - 4.0 * self.conflict if self.fitness > 0.05 else -np.inf


def _cloud(points: np.ndarray, colours: np.ndarray, voxel: float):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(colours)
    cloud = cloud.voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=30))
    cloud.orient_normals_towards_camera_location(np.array([0.0, 0.0, 10.0]))
    return cloud


def _yaw_only(T: np.ndarray) -> np.ndarray:
    """T with its rotation snapped to a turn about z and no vertical shift (both views' supports agree)."""
    yaw = np.arctan2(T[1, 0], T[0, 0])
    out = np.eye(4)
    out[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    out[:2, 3] = T[:2, 3]
    return out


def _align(source: ViewCloud, target: ViewCloud, config: RegisterConfig) -> _Fit:
    """The best alignment of source to target: FPFH + RANSAC candidates and a sweep of turns, each
    refined by ICP on coarse clouds; the three best refined again on the fine clouds with the support
    around the objects (which holds the tilt), with and without coloured ICP; scored by overlap and
    free-space conflict."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    coarse_voxel = 2 * config.voxel
    src, tgt = _cloud(source.points, source.colours, coarse_voxel), _cloud(target.points, target.colours, coarse_voxel)
    if len(src.points) < 30 or len(tgt.points) < 30:
        return _Fit(np.eye(4), 0.0, 0.0, 1.0, "features")
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * coarse_voxel, max_nn=100)
    src_fpfh = reg.compute_fpfh_feature(src, search)  # type: ignore[call-arg]  # indices is optional
    tgt_fpfh = reg.compute_fpfh_feature(tgt, search)  # type: ignore[call-arg]
    starts: list[tuple[np.ndarray, str]] = []
    o3d.utility.random.seed(0)
    for _ in range(3):
        result = reg.registration_ransac_based_on_feature_matching(
            src, tgt, src_fpfh, tgt_fpfh, False, 1.5 * coarse_voxel, reg.TransformationEstimationPointToPoint(False),
            3, [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(1.5 * coarse_voxel)],
            reg.RANSACConvergenceCriteria(100000, 0.999))
        starts.append((_yaw_only(np.asarray(result.transformation)), "features"))
    src_c, tgt_c = np.asarray(src.points).mean(axis=0), np.asarray(tgt.points).mean(axis=0)
    for yaw in np.radians(np.arange(0, 360, 20)):  # the sweep: each turn about the clouds' centroids
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:2, 3] = tgt_c[:2] - T[:2, :2] @ src_c[:2]
        starts.append((T, "sweep"))
    coarse = [_score(_icp(src, tgt, T, (4, 2), config), method, src, tgt, source, target, config)
              for T, method in starts]
    coarse.sort(key=lambda f: -f.score)
    src_fine, tgt_fine = _cloud(source.points, source.colours, config.voxel), _cloud(target.points, target.colours,
                                                                                     config.voxel)
    src_all, tgt_all = (_cloud(np.concatenate([c.points, c.support_points]),
                               np.concatenate([c.colours, c.support_colours]), config.voxel) for c in (source, target))
    refined = []
    for fit in coarse[:3]:
        T = _icp(src_all, tgt_all, fit.T, (2, 1), config)
        # coloured ICP only where it agrees better with both views (shading differs between views)
        for candidate in (T, _coloured_icp(src_all, tgt_all, T, config)):
            refined.append(_score(candidate, fit.method, src_fine, tgt_fine, source, target, config))
    best = max(refined, key=lambda f: f.score)
    return _score(_level_icp(src_fine, tgt_fine, best.T, config), best.method, src_fine, tgt_fine, source, target,
                  config)


def _icp(src, tgt, T: np.ndarray, scales: tuple[float, ...], config: RegisterConfig) -> np.ndarray:
    """Point-to-plane ICP from T at correspondence distances `scales` × inlier_distance, in turn."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    for scale in scales:
        T = np.asarray(reg.registration_icp(src, tgt, scale * config.inlier_distance, T,
                                            reg.TransformationEstimationPointToPlane(),
                                            reg.ICPConvergenceCriteria(max_iteration=30)).transformation)
    return T


def _level_icp(src, tgt, T: np.ndarray, config: RegisterConfig, scales: tuple[float, ...] = (2, 1, 0.5),
               iterations: int = 30) -> np.ndarray:
    """Point-to-plane ICP of the object points from T, turning only about the vertical and shifting
    only along the support (the views' support planes fix the rest), at correspondence distances
    `scales` × inlier_distance in turn; T itself when it runs off (over 5° or 3 cm).

    The full ICP before it aligns the support too, whose points outnumber the objects' and pull the
    turn up to 1.6° off the truth (on the orbit set); the objects alone, held level, come to within
    a third of a degree.
    """
    from scipy.spatial import cKDTree

    source, target = np.asarray(src.points), np.asarray(tgt.points)
    normals = np.asarray(tgt.normals)
    tree = cKDTree(target)
    start = _yaw_only(T)
    out = start.copy()
    for scale in scales:
        for _ in range(iterations):
            moved = source @ out[:3, :3].T + out[:3, 3]
            distance, index = tree.query(moved, distance_upper_bound=scale * config.inlier_distance)
            near = np.isfinite(distance)
            if near.sum() < 10:
                return T
            p, q, n = moved[near], target[index[near]], normals[index[near]]
            # residual (p - q)·n, linear in (turn about z, x shift, y shift)
            jacobian = np.column_stack([p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0], n[:, 0], n[:, 1]])
            step = np.linalg.lstsq(jacobian, -((p - q) * n).sum(axis=1), rcond=None)[0]
            turn = np.eye(4)
            turn[:2, :2] = [[np.cos(step[0]), -np.sin(step[0])], [np.sin(step[0]), np.cos(step[0])]]
            turn[:2, 3] = step[1:]
            out = turn @ out
            if np.abs(step).max() < 1e-7:
                break
    change = np.linalg.inv(start) @ out
    if abs(np.arctan2(change[1, 0], change[0, 0])) > np.radians(5) or np.linalg.norm(change[:2, 3]) > 0.03:
        return T
    return out


def _coloured_icp(src, tgt, T: np.ndarray, config: RegisterConfig) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    try:
        return np.asarray(reg.registration_colored_icp(
            src, tgt, config.inlier_distance, T, reg.TransformationEstimationForColoredICP(),
            reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30)).transformation)
    except RuntimeError:  # too few correspondences for the colour term: keep the geometric fit
        return T


def _score(T: np.ndarray, method: str, src, tgt, source: ViewCloud, target: ViewCloud, config: RegisterConfig) -> _Fit:
    import open3d as o3d

    result = o3d.pipelines.registration.evaluate_registration(src, tgt, config.inlier_distance, T)
    conflict = max(_seen_through(T, source, target, config), _seen_through(np.linalg.inv(T), target, source, config))
    return _Fit(T, float(result.fitness), float(result.inlier_rmse), conflict, method)


def _seen_through(T: np.ndarray, own: ViewCloud, other: ViewCloud, config: RegisterConfig, stride: int = 4) -> float:
    """The objects' median (weighted by size) fraction of points that, moved by T from their own
    support frame into the other's, land in front of everything the other camera measured around
    where they land (CONFLICT_WINDOW): where it saw through to something behind."""
    import cv2

    from real2sim.geometry.pointmap import project
    from real2sim.geometry.sim3 import transform_points

    points, labels = own.points[::stride], own.labels[::stride]
    in_cam = transform_points(np.linalg.inv(other.T_support_cam) @ T, points)
    uv, z = project(in_cam, other.K)
    h, w = other.depth.shape
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    holes_far = np.where(other.depth > 0, other.depth, np.inf).astype(np.float32)
    nearest = cv2.erode(holes_far, np.ones((CONFLICT_WINDOW, CONFLICT_WINDOW), np.uint8))
    measured = np.zeros(len(points))
    measured[inside] = np.where(np.isfinite(nearest), nearest, 0.0)[v[inside], u[inside]]
    seen = measured > 0
    if not seen.any():
        return 1.0  # moved out of what the other view measured altogether
    through = z < measured - config.free_space_margin
    fractions, weights = [], []
    for label in np.unique(labels[seen]):
        member = seen & (labels == label)
        fractions.append(through[member].mean())
        weights.append(member.sum())
    order = np.argsort(fractions)
    cumulative = np.cumsum(np.asarray(weights)[order])
    return float(np.asarray(fractions)[order][np.searchsorted(cumulative, cumulative[-1] / 2)])
