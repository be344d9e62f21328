"""Object masks from depth and colour: the support plane, what stands on it, split into objects.

One view at a time (camera frame, OpenCV axes, metres):
1. the support plane: Open3D RANSAC planes among the valid points, refit by least squares; the
   support is the largest plane that faces up in the image (a table seen from above or from the
   side), or a parallel plane above it (a table above the floor); its extent is the largest
   image-connected region of its inliers;
2. object pixels: points between `min_height` and `max_height` above it whose foot lies over the
   support (inside the convex hull of its region);
3. objects: Open3D's DBSCAN on those points (a depth step separates objects that touch in the
   image); clusters that do not reach down to the support are merged into the nearest one that
   does, or dropped (a hand, an arm); clusters wider than `max_extent` are dropped (a person); a
   cluster is split where taking out its "bridge" pixels (low, the support's colour, nothing
   standing above them: the false surface a stereo camera spans over a textureless gap between
   two objects) leaves two or more clusters;
4. masks: each object's pixels, grown by colour over the pixels the depth could not decide (no
   depth, too near the support), also behind an object in front of it; a pixel two masks grow
   over goes to the one whose colour it matches best.

Where it fails: objects that touch in 3D and share a colour stay one object; flat objects (a plate,
a book) lower than about 2·min_height are missed or lose their base; stereo speckle that stands
above the support's plane beyond its edge can become a small object.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from real2sim.config import SegmentConfig
from real2sim.errors import CaptureError
from real2sim.geometry.pointmap import backproject
from real2sim.support import fit_plane

MIN_SUPPORT_SHARE = 0.05
"""The support holds at least this fraction of a view's points with depth."""


@dataclasses.dataclass
class Segmentation:
    """The objects found in one view.

    Attributes:
        masks: (H, W) bool visible mask per object, largest first.
        plane: (4,) support plane (a, b, c, d) in the camera frame: n·x + d = 0, n toward the camera.
        support_pixels: (H, W) bool inliers of the support plane.
        dropped: why each dropped cluster was dropped (for the report).
    """

    masks: list[np.ndarray]
    plane: np.ndarray
    support_pixels: np.ndarray
    dropped: list[str]


@dataclasses.dataclass
class Standing:
    """What stands on the support in one view.

    Attributes:
        points: (H, W, 3) camera-frame pointmap [m]; height: (H, W) above the support [m].
        plane: (4,) the support plane (camera frame, normal toward the camera).
        support_pixels: (H, W) bool, the support's inliers; above: (H, W) bool, the points standing on it.
        bridge: (H, W) bool, those of them that may be a false surface between two objects.
    """

    points: np.ndarray
    height: np.ndarray
    plane: np.ndarray
    support_pixels: np.ndarray
    above: np.ndarray
    bridge: np.ndarray


def standing_points(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, config: SegmentConfig,
                    where: str = "view") -> Standing:
    """The support plane of one RGB-D view and the points standing on it (steps 1 and 2 above).

    Args:
        rgb: (H, W, 3) uint8; depth: (H, W) [m], 0 = no measurement; K: (3, 3) [px].
        where: the view's file, for error messages.

    Raises:
        CaptureError: no support plane.
    """
    points = backproject(depth, K).astype(np.float64)
    valid = depth > 0
    plane = support_plane(points[valid], config, where)
    height = points @ plane[:3] + plane[3]
    support_pixels = _support_region(valid & (np.abs(height) < config.plane_threshold))
    above = valid & (height > config.min_height) & (height < config.max_height)
    above &= _over_support(points, plane, support_pixels, above)
    # a stereo camera bridges a textureless gap between objects with a false surface: low pixels of the
    # support's colour with nothing standing above them
    low = above & (height < config.base_height) & ~_below_object(points, height, above, config.base_height)
    bridge = _support_coloured(rgb, support_pixels, low)
    return Standing(points, height, plane, support_pixels, above, bridge)


def segment_view(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, config: SegmentConfig,
                 where: str = "view") -> Segmentation:
    """Segment the objects standing on the support in one RGB-D view (arguments as `standing_points`).

    Raises:
        CaptureError: no support plane.
    """
    standing = standing_points(rgb, depth, K, config, where)
    labels, dropped = _clusters(standing, config)
    masks = [labels == i for i in range(labels.max() + 1)]
    if config.refine:
        height = standing.height
        undecided = (depth <= 0) | ((height > -config.plane_threshold) & (height < config.base_height))
        grown, likeness = _refine(rgb, depth, undecided, standing.support_pixels, masks)
        masks = _one_owner(grown, masks, likeness)
    masks.sort(key=lambda m: -int(m.sum()))
    return Segmentation(masks, standing.plane, standing.support_pixels, dropped)


def support_plane(points: np.ndarray, config: SegmentConfig, where: str) -> np.ndarray:
    """(4,) the support plane of (N, 3) camera-frame points, oriented toward the camera."""
    import open3d as o3d

    o3d.utility.random.seed(0)
    rng = np.random.default_rng(0)
    sample = points[rng.permutation(len(points))[:60000]]
    candidates = []
    remaining = sample
    for _ in range(5):
        if len(remaining) < 500:
            break
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(remaining))
        _, inliers = cloud.segment_plane(config.plane_threshold, 3, 500, probability=0.9999)
        normal, offset = fit_plane(remaining[inliers])  # RANSAC's own model rests on three points
        plane = np.append(normal, offset)
        if plane[3] < 0:  # toward the camera at the origin: n·0 + d > 0
            plane = -plane
        candidates.append((plane, len(inliers)))
        keep = np.ones(len(remaining), bool)
        keep[inliers] = False
        remaining = remaining[keep]
    # Facing up in the image: the normal's image-down component (camera y) is not positive. A wall
    # facing a camera that looks down at a table has a normal pointing down in the image.
    upward = [(p, n) for p, n in candidates if p[1] <= 0.2 and n >= MIN_SUPPORT_SHARE * len(sample)]
    if not upward:
        raise CaptureError(f"{where}: no support plane found (no plane facing up in the image holds "
                           f"{MIN_SUPPORT_SHARE:.0%} of the points with depth)")
    best, count = max(upward, key=lambda c: c[1])
    for p, n in upward:  # a table above the floor: parallel, nearer the camera, large enough
        if n >= 0.15 * count and p[:3] @ best[:3] > np.cos(np.radians(10)) and p[3] < best[3] - 0.1:
            best, count = p, n
    return best


def _support_region(inliers: np.ndarray) -> np.ndarray:
    """(H, W) bool: the largest image-connected region of plane inliers (the table, not every
    surface at its height across the room)."""
    import cv2

    kernel = np.ones((7, 7), np.uint8)  # opened first: stereo speckle on the plane's extension is not the support
    closed = cv2.morphologyEx(cv2.morphologyEx(inliers.astype(np.uint8), cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE,
                              kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if count < 2:
        return inliers
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return inliers & (labels == largest)


def _over_support(points: np.ndarray, plane: np.ndarray, support_pixels: np.ndarray,
                  candidates: np.ndarray) -> np.ndarray:
    """(H, W) bool: candidate points whose foot on the plane lies inside the support's convex hull."""
    from scipy.spatial import ConvexHull, QhullError

    normal = plane[:3]
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    inside = np.zeros(support_pixels.shape, bool)
    support = points[support_pixels]
    try:
        hull = ConvexHull(np.stack([support @ u, support @ v], axis=1))
    except (QhullError, ValueError):  # fewer than 3 points, or all on a line
        return inside
    cand = points[candidates]
    feet = np.stack([cand @ u, cand @ v], axis=1)
    inside[candidates] = np.all(feet @ hull.equations[:, :2].T + hull.equations[:, 2] <= 1e-9, axis=1)
    return inside


def _dbscan(points: np.ndarray, eps: float, max_points: int = 20000) -> np.ndarray:
    """(N,) DBSCAN cluster label of each of (N, 3) points (−1: noise). Beyond max_points, DBSCAN runs
    on an even subset and every other point takes the label of its nearest subset point within eps."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    stride = int(np.ceil(len(points) / max_points))
    subset = points[::stride]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(subset))
    labels = np.asarray(cloud.cluster_dbscan(eps, max(3, 8 // stride)))
    if stride == 1:
        return labels
    distance, nearest = cKDTree(subset).query(points, k=1, distance_upper_bound=eps)
    found = np.isfinite(distance)
    out = np.full(len(points), -1)
    out[found] = labels[nearest[found]]
    return out


def _clusters(standing: Standing, config: SegmentConfig) -> tuple[np.ndarray, list[str]]:
    """(H, W) int object label (−1 = none), and why clusters were dropped."""
    from scipy.spatial import cKDTree

    rows, cols = np.nonzero(standing.above)
    labels_image = np.full(standing.above.shape, -1, int)
    dropped: list[str] = []
    if len(rows) == 0:
        return labels_image, dropped
    pts = standing.points[rows, cols]
    h = standing.height[rows, cols]
    bridge = standing.bridge[rows, cols]
    labels = _dbscan(pts, config.cluster_eps)
    standing_labels: list[int] = []
    floating: list[int] = []
    for label in range(labels.max() + 1):
        member = labels == label
        (standing_labels if h[member].min() < config.base_height else floating).append(label)
    on_support = np.isin(labels, standing_labels)
    support_labels = labels[on_support]
    tree = cKDTree(pts[on_support]) if on_support.any() else None
    for label in floating:  # a part of a standing object that the depth cut off, or an occluder
        member = labels == label
        if tree is not None:
            distance, nearest = tree.query(pts[member], k=1, distance_upper_bound=3 * config.cluster_eps)
        if tree is not None and np.isfinite(distance).any():
            labels[member] = support_labels[nearest[np.argmin(distance)]]
        else:
            labels[member] = -1
            if member.sum() >= config.min_pixels:
                dropped.append(f"a cluster of {member.sum()} px that does not reach the support (a hand, an arm)")
    out, small = 0, 0
    for label in standing_labels:
        for member in _split_bridged(labels == label, pts, bridge, config):
            extent = np.ptp(pts[member], axis=0).max() if member.any() else 0.0
            if member.sum() < config.min_pixels:
                small += 1
                continue
            if extent > config.max_extent:
                dropped.append(f"a cluster {extent:.2f} m wide (larger than max_extent {config.max_extent} m)")
                continue
            labels_image[rows[member], cols[member]] = out
            out += 1
    if small:
        dropped.append(f"{small} clusters smaller than min_pixels ({config.min_pixels} px)")
    return labels_image, dropped


def _split_bridged(member: np.ndarray, points: np.ndarray, bridge: np.ndarray,
                   config: SegmentConfig) -> list[np.ndarray]:
    """A cluster as two or more objects where taking out its possible bridge pixels leaves two or more
    clusters of at least min_pixels; else the cluster whole (a low object of the support's colour
    must not crumble)."""
    kept = member & ~bridge
    if kept.sum() == member.sum() or kept.sum() < 2 * config.min_pixels:
        return [member]
    index = np.nonzero(kept)[0]
    sub = _dbscan(points[index], config.cluster_eps)
    parts = []
    for label in range(sub.max() + 1):
        part = np.zeros_like(member)
        part[index[sub == label]] = True
        if part.sum() >= config.min_pixels:
            parts.append(part)
    return parts if len(parts) >= 2 else [member]


def _below_object(points: np.ndarray, height: np.ndarray, above: np.ndarray, high: float,
                  reach: int = 40) -> np.ndarray:
    """(H, W) bool: pixels with a point higher than `high` above the support within `reach` pixels
    above them in the image at a similar depth (≤ 5 cm): the foot of an object, not a bare gap."""
    z = points[..., 2]
    tall = above & (height > high)
    out = np.zeros(above.shape, bool)
    for k in range(1, reach + 1):
        near = tall[:-k] & (np.abs(z[:-k] - z[k:]) < 0.05)
        out[k:] |= near
    return out


def _support_coloured(rgb: np.ndarray, support: np.ndarray, candidates: np.ndarray,
                      tolerance: float = 12.0, reach: float = 20.0) -> np.ndarray:
    """(H, W) bool: candidate pixels with a support pixel of their colour nearby: within `tolerance`
    in CIELAB and `reach` pixels in the image, combined as one distance (the support's colour varies
    across a table, with its pattern and its lighting)."""
    import cv2
    from scipy.spatial import cKDTree

    out = np.zeros(support.shape, bool)
    if not support.any() or not candidates.any():
        return out
    lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB).astype(np.float32)

    def features(mask: np.ndarray) -> np.ndarray:
        rows, cols = np.nonzero(mask)
        return np.column_stack([lab[rows, cols], np.column_stack([rows, cols]) * (tolerance / reach)])

    distance, _ = cKDTree(features(support)).query(features(candidates), k=1)
    out[candidates] = distance < tolerance * np.sqrt(2.0)
    return out


def _one_owner(grown: list[np.ndarray], seeds: list[np.ndarray], likeness: list[np.ndarray]) -> list[np.ndarray]:
    """The grown masks with each pixel that several grew over given to the one it is most like
    (`likeness`: (H, W) per mask, lower is more alike, as `_refine` returns), not to the one whose
    seed is nearest (a bowl half hidden behind a bottle is nearer the bottle's pixels than its own):
    the nearest seed breaks ties."""
    import cv2

    if len(grown) < 2:
        return grown
    claims = np.sum(grown, axis=0)
    contested = claims > 1
    if not contested.any():
        return grown
    distance = np.stack([cv2.distanceTransform((~seed).astype(np.uint8), cv2.DIST_L2, 3) for seed in seeds])
    distance = np.stack(likeness) + 1e-6 * distance
    distance[~np.stack(grown)] = np.inf
    owner = np.argmin(distance, axis=0)
    return [mask & (~contested | (owner == i)) for i, mask in enumerate(grown)]


def _touching_in_front(mask: np.ndarray, others: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of other objects nearer the camera than mask's median depth, in the
    connected pieces of them that touch mask (its occluders)."""
    import cv2

    object_depth = depth[mask & (depth > 0)]
    if not object_depth.size:
        return np.zeros(mask.shape, bool)
    front = others & (depth > 0) & (depth < np.median(object_depth))
    if not front.any():
        return front
    count, labels = cv2.connectedComponents(front.astype(np.uint8), connectivity=8)
    rim = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    touching = np.unique(labels[rim & front])
    return np.isin(labels, touching[touching > 0])


def _islands_in_front(grown: np.ndarray, own: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pieces of `grown` apart from `own` (reached across an object in front) whose
    depth is mostly measured and nearer the camera than all of own's: what an object in front hides
    lies behind it, so these are not hidden parts of this object but its colour on something in
    front (the green stripes inside a bowl that half hides a green can)."""
    import cv2

    count, labels = cv2.connectedComponents(grown.astype(np.uint8), connectivity=8)
    measured = depth > 0
    if count < 3 or not (own & measured).any():  # background and own's piece: nothing apart
        return np.zeros(grown.shape, bool)
    nearest = np.percentile(depth[own & measured], 1)
    size = np.bincount(labels.ravel(), minlength=count)
    seen = np.bincount(labels[measured], minlength=count)
    nearer = np.bincount(labels[measured & (depth < nearest)], minlength=count)
    in_front = (seen > 0.5 * size) & (nearer > 0.5 * seen)
    in_front[0] = False
    in_front[np.unique(labels[own])] = False
    return in_front[labels]


def _refine(rgb: np.ndarray, depth: np.ndarray, undecided: np.ndarray, support: np.ndarray,
            masks: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each mask grown by colour over the pixels the depth could not decide (no depth, too near the
    support, cut off as a bridge) around it.

    An undecided pixel joins the object when its colour (CIELAB) is nearer to the object's own pixels
    than to the decided background around it (the support, points behind the object), and it is
    connected to the object, directly or across another object in front (an occluder splits a mask),
    and a piece reached across one does not lie in front of the object (`_islands_in_front`).

    Returns:
        the grown masks, and per mask its likeness (H, W): a candidate pixel's mean colour distance
        to the object over that to the background (below 1 where its colour is the object's), 0 on
        the mask, inf elsewhere.
    """
    import cv2

    lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB).astype(np.float32)
    rng = np.random.default_rng(0)
    others_all = np.zeros(depth.shape, bool)
    for m in masks:
        others_all |= m
    refined, likeness = [], []
    for mask in masks:
        like = np.full(mask.shape, np.inf, np.float32)
        like[mask] = 0.0
        likeness.append(like)
        ys, xs = np.nonzero(mask)
        pad = max(20, int(0.5 * max(np.ptp(ys), np.ptp(xs))))
        # what an object in front hides lies beyond it: the box spans the occluders the mask touches
        ys, xs = np.nonzero(mask | _touching_in_front(mask, others_all & ~mask, depth))
        y0, y1 = max(0, ys.min() - pad), min(mask.shape[0], ys.max() + pad + 1)
        x0, x1 = max(0, xs.min() - pad), min(mask.shape[1], xs.max() + pad + 1)
        box = (slice(y0, y1), slice(x0, x1))
        own, others = mask[box], (others_all & ~mask)[box]
        object_depth = depth[mask & (depth > 0)]
        behind = depth[box] > np.percentile(object_depth, 99) + 0.05
        # an object in front hides part of this one: what lies next to it may be this object too
        in_front = others & (depth[box] > 0) & (depth[box] < np.median(object_depth))
        near = cv2.distanceTransform((~(own | in_front)).astype(np.uint8), cv2.DIST_L2, 3) < 0.5 * pad
        background = ((support[box] | undecided[box]) & ~near | behind) & ~own & ~others
        candidates = undecided[box] & near & ~own & ~others & ~behind
        if not background.any() or not candidates.any():
            refined.append(mask)
            continue
        to_object, to_background = _colour_distances(lab[box], own, background, candidates, rng)
        like[box][candidates] = (to_object + 1e-3) / (to_background + 1e-3)
        joins = np.zeros(own.shape, bool)
        joins[candidates] = to_object < to_background
        joins = cv2.medianBlur((joins | own).astype(np.uint8), 5).astype(bool) & candidates  # no speckle; edges kept
        grown = own | joins
        count, labels = cv2.connectedComponents((grown | others).astype(np.uint8), connectivity=8)
        keep = np.isin(labels, np.unique(labels[own])) & ~_islands_in_front(grown, own, depth[box])
        out = mask.copy()
        out[box] = grown & keep
        refined.append(out)
    return refined, likeness


def _colour_distances(lab: np.ndarray, own: np.ndarray, background: np.ndarray, candidates: np.ndarray,
                      rng: np.random.Generator, samples: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Two (K,) arrays for the K candidate pixels of an (h, w, 3) CIELAB image: the mean distance to
    their 3 nearest colours among (up to `samples` of) the object's own pixels, and among the
    background's."""
    from scipy.spatial import cKDTree

    fg, bg = lab[own], lab[background]
    fg = fg[rng.permutation(len(fg))[:samples]]
    bg = bg[rng.permutation(len(bg))[:samples]]
    d_fg, _ = cKDTree(fg).query(lab[candidates], k=3)
    d_bg, _ = cKDTree(bg).query(lab[candidates], k=3)
    return d_fg.mean(axis=1), d_bg.mean(axis=1)
