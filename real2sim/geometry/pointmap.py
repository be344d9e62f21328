"""Pointmaps from depth, object masking and the paper's normalisation (robust centre and scale)."""

from __future__ import annotations

import numpy as np

FLATNESS = 0.1
"""Points are one flat face when their thinnest spread is below this fraction of the next."""
PLATE_THICKNESS = (0.05, 0.008, 0.03)
"""A plate's thickness (a door, a lid, a drawer's front and its parent's walls): this fraction of its
longest side, within [0.008, 0.03] m (the reconstructor's plates and the joint stage's drawers)."""


def plate_thickness(longest_side: float) -> float:
    """A plate's thickness [m] (PLATE_THICKNESS) from its longest side [m]."""
    fraction, low, high = PLATE_THICKNESS
    return float(np.clip(fraction * longest_side, low, high))


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(spread (3,): standard deviations along the principal axes, ascending [m], axes (3, 3): those
    axes as columns) of (N, 3) points."""
    variance, axes = np.linalg.eigh(np.cov(np.asarray(points, float).T))
    return np.sqrt(np.clip(variance, 0.0, None)), axes


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pointmap of a depth image.

    Args:
        depth: (H, W) [m], 0 = no measurement.
        K: (3, 3) intrinsics.

    Returns:
        (H, W, 3) points in the camera frame (OpenCV) [m]; zero where depth is 0.
    """
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = depth.astype(np.float32)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1)


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) camera-frame points. Returns (N, 2) pixel coords (u, v) and (N,) depth."""
    z = points_cam[:, 2]
    safe = np.where(z > 1e-9, z, 1e-9)
    u = K[0, 0] * points_cam[:, 0] / safe + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / safe + K[1, 2]
    return np.stack([u, v], axis=1), z


def erode_mask(mask: np.ndarray, size: int = 3) -> np.ndarray:
    """Binary erosion with a size×size square (against depth bleeding at object edges)."""
    if size <= 1:
        return mask.copy()
    import cv2

    kernel = np.ones((size, size), np.uint8)
    return cv2.erode(mask.astype(np.uint8), kernel).astype(bool)


def touches_image_border(mask: np.ndarray, margin_px: int = 1) -> bool:
    """Whether the (H, W) mask reaches within margin_px of the image border: the frame cuts the object
    off there, and what lies beyond it nobody saw."""
    m = max(1, int(margin_px))
    return bool(mask[:m].any() or mask[-m:].any() or mask[:, :m].any() or mask[:, -m:].any())


def masked_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray,
                  erosion: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Object points P_obj = M·P (after mask erosion).

    Returns:
        (N, 3) camera-frame points [m] and (N, 2) their integer pixel coords (row, col).
    """
    eroded = erode_mask(mask, erosion)
    if eroded.sum() < 20:  # tiny masks: erosion would remove the object
        eroded = mask
    valid = eroded & (depth > 0)
    rows, cols = np.nonzero(valid)
    pts = backproject(depth, K)[rows, cols]
    return pts.astype(np.float64), np.stack([rows, cols], axis=1)


def remove_outliers(points: np.ndarray, k: int = 12, std_ratio: float = 2.0, depth_gap: float = 0.05) -> np.ndarray:
    """Boolean keep-mask: statistical outlier removal plus the largest depth cluster.

    Mixed pixels and background seen through mask errors sit behind the object; the largest
    cluster along the viewing depth (gaps > depth_gap [m] split clusters) is kept.
    """
    n = len(points)
    keep = np.ones(n, dtype=bool)
    if n < k + 2:
        return keep
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(points).query(points, k=k + 1)
    mean_d = dist[:, 1:].mean(axis=1)
    keep &= mean_d <= mean_d.mean() + std_ratio * mean_d.std()
    z = points[:, 2]
    order = np.argsort(z)
    gaps = np.nonzero(np.diff(z[order]) > depth_gap)[0]
    if len(gaps):
        bounds = np.concatenate([[0], gaps + 1, [n]])
        sizes = np.diff(bounds)
        best = int(np.argmax(sizes))
        cluster = np.zeros(n, dtype=bool)
        cluster[order[bounds[best] : bounds[best + 1]]] = True
        keep &= cluster
    return keep


def normalise_pointmap(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The paper's normalisation: robust centre (per-axis median) and scale (distance between
    the 5th and 95th percentile of point norms from that centre).

    Returns:
        normalised (N, 3) points, centre (3,) [m], scale [m].
    """
    centre = np.median(points, axis=0)
    norms = np.linalg.norm(points - centre, axis=1)
    lo, hi = np.percentile(norms, [5, 95])
    scale = float(max(hi - lo, 1e-6))
    return (points - centre) / scale, centre, scale


def fill_missing_depth(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, valid_pixels: np.ndarray,
                       valid_depth: np.ndarray, erosion: int = 3) -> np.ndarray:
    """Guess the surface behind mask pixels that have no depth (dark, shiny or grazing surfaces).

    A quadratic z(u, v) is fitted to the valid object depths and evaluated at the masked pixels
    without a measurement, clipped to the observed depth range.

    Args:
        valid_pixels: (N, 2) (row, col) of the kept measured object pixels.
        valid_depth: (N,) their depths [m].

    Returns:
        (M, 3) camera-frame points for the unmeasured mask pixels [m] (possibly empty).
    """
    eroded = erode_mask(mask, erosion)
    if eroded.sum() < 20:
        eroded = mask
    rows, cols = np.nonzero(eroded & (depth <= 0))
    if len(rows) == 0 or len(valid_depth) < 30:
        return np.zeros((0, 3))

    def design(r, c):
        r = r.astype(float)
        c = c.astype(float)
        return np.column_stack([np.ones_like(r), c, r, c * c, c * r, r * r])

    scale = float(max(depth.shape))
    A = design(valid_pixels[:, 0] / scale, valid_pixels[:, 1] / scale)
    coef, *_ = np.linalg.lstsq(A, valid_depth, rcond=None)
    z = design(rows / scale, cols / scale) @ coef
    lo, hi = np.percentile(valid_depth, [2, 98])
    return pixels_to_camera(rows, cols, np.clip(z, lo, hi), K)


def pixels_to_camera(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points (OpenCV) of pixels (row, col) at depths z (N,) [m]."""
    x = (cols - K[0, 2]) / K[0, 0] * z
    y = (rows - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def silhouette_points(mask: np.ndarray, occluders: np.ndarray, K: np.ndarray, valid_pixels: np.ndarray,
                      valid_depth: np.ndarray, margin: int = 2) -> np.ndarray:
    """Points on the object's outline where nothing hides it: the rim its own depth pixels miss.

    Depth is lost or eroded away at an object's silhouette (grazing rays, mixed pixels), so the
    measured points stop a few pixels short of it and a completion built on them comes out
    narrower than the object. Every pixel of the mask's outline that touches neither another
    labelled object nor the image border is back-projected at the depth of its nearest measured
    object pixel.

    Args:
        mask: (H, W) bool visible mask; occluders: (H, W) bool other objects' pixels.
        valid_pixels: (N, 2) (row, col) of the kept measured object pixels; valid_depth: (N,) [m].

    Returns:
        (M, 3) camera-frame points [m] (possibly empty).
    """
    import cv2
    from scipy.spatial import cKDTree

    if len(valid_depth) < 30:
        return np.zeros((0, 3))
    m8 = mask.astype(np.uint8)
    outline = m8.astype(bool) & ~cv2.erode(m8, np.ones((3, 3), np.uint8)).astype(bool)
    hidden_by = cv2.dilate(occluders.astype(np.uint8), np.ones((2 * margin + 3,) * 2, np.uint8)).astype(bool)
    outline &= ~hidden_by
    outline[:margin + 1, :] = outline[-margin - 1:, :] = False
    outline[:, :margin + 1] = outline[:, -margin - 1:] = False
    rows, cols = np.nonzero(outline)
    if len(rows) == 0:
        return np.zeros((0, 3))
    _, nearest = cKDTree(valid_pixels).query(np.column_stack([rows, cols]))
    return pixels_to_camera(rows, cols, valid_depth[nearest], K)
