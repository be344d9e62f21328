"""The support plane (RANSAC on unlabelled pixels) and the world frame it defines.

World frame: z up (the support normal, pointing toward the cameras), the support plane at z = 0,
origin below the centroid of all object points, x along the first view's image-right direction
projected onto the plane, y = z × x (away from the first camera).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from real2sim.capture import Capture
from real2sim.config import SupportConfig
from real2sim.errors import CaptureError
from real2sim.geometry.pointmap import backproject
from real2sim.geometry.sim3 import transform_points


@dataclasses.dataclass(frozen=True)
class Support:
    """The estimated support and world frame.

    Attributes:
        T_world_capture: (4, 4) capture frame (first camera for one view) → world.
        extent_min, extent_max: (2,) xy rectangle of the support box top [m], world frame.
        inlier_count: RANSAC inliers of the chosen plane.
        residual: median |distance| of inliers to the plane [m].
    """

    T_world_capture: np.ndarray
    extent_min: np.ndarray
    extent_max: np.ndarray
    inlier_count: int
    residual: float


def _capture_points(capture: Capture, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unlabelled points, object points (both in the capture frame), camera centres."""
    free, objects, centres = [], [], []
    for view in capture.views:
        T = view.T_world_cam if view.T_world_cam is not None else np.eye(4)
        pts = backproject(view.depth, view.K)
        labelled = np.zeros(view.depth.shape, dtype=bool)
        for mask in view.masks.values():
            labelled |= mask
        valid = view.depth > 0
        sub = np.zeros_like(valid)
        sub[::stride, ::stride] = True
        free.append(transform_points(T, pts[valid & ~labelled & sub]))
        objects.append(transform_points(T, pts[valid & labelled]))
        centres.append(T[:3, 3])
    return np.concatenate(free), np.concatenate(objects), np.array(centres)


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[2]
    return normal, -float(normal @ centroid)


def _ransac(points: np.ndarray, threshold: float, iterations: int, rng: np.random.Generator):
    best_count, best = 0, None
    n = len(points)
    idx = rng.integers(0, n, size=(iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    ok = lengths > 1e-9
    normals[ok] /= lengths[ok, None]
    sample = points[rng.integers(0, n, size=min(n, 4000))]
    for i in np.nonzero(ok)[0]:
        d = -normals[i] @ a[i]
        count = int((np.abs(sample @ normals[i] + d) < threshold).sum())
        if count > best_count:
            best_count, best = count, (normals[i], d)
    if best is None:
        return None
    normal, d = best
    inliers = np.abs(points @ normal + d) < threshold
    if inliers.sum() < 3:
        return None
    normal, d = fit_plane(points[inliers])  # least-squares refit on all inliers
    inliers = np.abs(points @ normal + d) < threshold
    return normal, d, inliers


def _depth_files(capture: Capture) -> str:
    """The depth image(s) a support-plane failure is about, for its message."""
    files = [str(v.depth_file or capture.root) for v in capture.views]
    return files[0] + (f" (and {len(files) - 1} more views)" if len(files) > 1 else "")


def estimate_support(capture: Capture, config: SupportConfig, seed: int = 0) -> Support:
    """RANSAC the support plane among unlabelled points near the objects and build the world frame.

    Raises:
        CaptureError: when no plane below the objects can be found.
    """
    rng = np.random.default_rng(seed)
    free, obj_pts, cam_centres = _capture_points(capture, stride=2)
    centroid = np.median(obj_pts, axis=0)
    radius = float(np.percentile(np.linalg.norm(obj_pts - centroid, axis=1), 99)) + 0.4
    near = free[np.linalg.norm(free - centroid, axis=1) < radius]
    if len(near) < 50:
        raise CaptureError(f"{_depth_files(capture)}: too few valid unlabelled depth points around the objects "
                           f"({len(near)}) to find the support plane")

    best = None
    remaining = near
    for _ in range(5):
        if len(remaining) < 50:
            break
        fit = _ransac(remaining, config.ransac_threshold, config.ransac_iterations, rng)
        if fit is None:
            break
        normal, d, inliers = fit
        if normal @ cam_centres.mean(axis=0) + d < 0:  # orient toward the cameras
            normal, d = -normal, -d
        signed = obj_pts @ normal + d
        below_ok = np.mean(signed > -0.015) > 0.95
        touches = np.percentile(signed, 1) < 0.05
        if below_ok and touches and (best is None or inliers.sum() > best[2].sum()):
            best = (normal, d, inliers, remaining[inliers])
        remaining = remaining[~inliers]
    if best is None:
        raise CaptureError(f"{_depth_files(capture)}: no support plane found below the objects "
                           "(RANSAC on unlabelled depth)")
    normal, d, inliers, plane_pts = best

    first = capture.views[0]
    T0 = first.T_world_cam if first.T_world_cam is not None else np.eye(4)
    x_axis = T0[:3, 0] - (T0[:3, 0] @ normal) * normal
    if np.linalg.norm(x_axis) < 1e-6:  # camera looking straight along the normal's ... sideways
        x_axis = T0[:3, 1] - (T0[:3, 1] @ normal) * normal
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    R_world_capture = np.stack([x_axis, y_axis, normal])  # rows: world axes in the capture frame
    origin = centroid - (centroid @ normal + d) * normal
    T = np.eye(4)
    T[:3, :3] = R_world_capture
    T[:3, 3] = -R_world_capture @ origin

    plane_world = transform_points(T, plane_pts)
    obj_world = transform_points(T, obj_pts)
    lo = np.minimum(np.percentile(plane_world[:, :2], 1, axis=0), obj_world[:, :2].min(axis=0)) - config.margin
    hi = np.maximum(np.percentile(plane_world[:, :2], 99, axis=0), obj_world[:, :2].max(axis=0)) + config.margin
    residual = float(np.median(np.abs(plane_pts @ normal + d)))
    return Support(T, lo, hi, int(len(plane_pts)), residual)
