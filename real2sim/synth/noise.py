"""Sensor depth models for synthetic captures (all depths in metres, 0 = no measurement).

- structured_light: depth-dependent axial noise (σ = 0.0012 + 0.0019·(z − 0.4)², Nguyen et al. 2012
  for Kinect-class sensors), disparity quantisation (1/8 px sub-pixel, 50 mm baseline), dropout at
  depth edges and at grazing angles, random holes.
- tof: time-of-flight: flying pixels at depth edges (a mix of foreground and background depth),
  range noise growing with distance.
- stereo: a projected-dot IR pair matched with OpenCV semi-global block matching (as the paper's
  training depth); rendering of the pair lives in `synth.render`.
"""

from __future__ import annotations

import numpy as np

MODELS = ("none", "structured_light", "stereo", "tof")
STEREO_BASELINE = 0.05  # m, as an Intel RealSense D4xx


def _edges(depth: np.ndarray, jump: float = 0.02, width: int = 1) -> np.ndarray:
    """Pixels next to a depth discontinuity larger than `jump` × depth (or next to no-data)."""
    import cv2

    valid = depth > 0
    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    big = np.where(valid, depth, 0).astype(np.float32)
    dmax = cv2.dilate(big, kernel)
    dmin = -cv2.dilate(np.where(valid, -depth, -1e3).astype(np.float32), kernel)
    holes_near = cv2.dilate((~valid).astype(np.uint8), kernel) > 0
    return valid & ((dmax - dmin > jump * np.maximum(depth, 1e-3)) | holes_near)


def structured_light(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, normals=None, view_dirs=None,
                     edge_dropout: float = 0.6, grazing_deg: float = 78.0, max_holes: int = 4) -> np.ndarray:
    import cv2

    z = depth.astype(np.float64)
    valid = z > 0
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    noisy = z + rng.normal(0, 1, z.shape) * sigma
    fb = K[0, 0] * STEREO_BASELINE
    disparity = np.round(fb / np.maximum(noisy, 1e-3) * 8) / 8  # 1/8 px sub-pixel steps
    out = np.where(valid, fb / np.maximum(disparity, 1e-6), 0.0)
    drop = _edges(depth) & (rng.uniform(size=z.shape) < edge_dropout)
    if normals is not None and view_dirs is not None:
        v = view_dirs / np.linalg.norm(view_dirs, axis=-1, keepdims=True)
        cos = np.abs(np.sum(normals * v, axis=-1))
        drop |= valid & (cos < np.cos(np.radians(grazing_deg)))
    h, w = z.shape
    holes = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(0, max_holes + 1))):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(2, max(3, w // 40))), int(rng.integers(2, max(3, h // 40))))
        cv2.ellipse(holes, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    drop |= holes > 0
    return np.where(drop, 0.0, out).astype(np.float32)


def time_of_flight(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, normals=None, view_dirs=None,
                   flying: float = 0.8, sigma: float = 0.0015) -> np.ndarray:
    import cv2

    z = depth.astype(np.float64)
    valid = z > 0
    out = z + rng.normal(0, 1, z.shape) * sigma * (1 + z)
    edges = _edges(depth, width=1)
    kernel = np.ones((3, 3), np.uint8)
    fg = -cv2.dilate(np.where(valid, -z, -1e3).astype(np.float32), kernel)
    bg = cv2.dilate(np.where(valid, z, 0).astype(np.float32), kernel)
    mix = rng.uniform(size=z.shape)
    flying_px = edges & (rng.uniform(size=z.shape) < flying) & (bg > 0)
    out = np.where(flying_px, mix * fg + (1 - mix) * bg, out)
    return np.where(valid, out, 0.0).astype(np.float32)


def apply(model: str, depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, **kwargs) -> np.ndarray:
    """Apply a per-pixel depth model ("none", "structured_light", "tof") to exact depth (H, W) [m]."""
    if model == "none":
        return depth
    if model == "structured_light":
        return structured_light(depth, K, rng, **kwargs)
    if model == "tof":
        return time_of_flight(depth, K, rng, **kwargs)
    raise ValueError(f"unknown depth model {model!r} (expected one of {', '.join(MODELS)})")


def dot_pattern(width: int, height: int, rng: np.random.Generator, density: float = 0.12) -> np.ndarray:
    """(H, W) float in [0, 1]: a pseudo-random IR dot pattern, slightly blurred."""
    import cv2

    dots = (rng.uniform(size=(height, width)) < density).astype(np.float32)
    return np.clip(cv2.GaussianBlur(dots, (0, 0), 0.7) * 2.5, 0, 1)


def sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = image.shape
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * image[v0, u0] + a * (1 - b) * image[v0, u0 + 1]
            + (1 - a) * b * image[v0 + 1, u0] + a * b * image[v0 + 1, u0 + 1])


def stereo_match(left: np.ndarray, right: np.ndarray, focal: float, baseline: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Depth (H, W) [m] in the left camera from a rectified IR pair (floats in ~[0, 1.5]), OpenCV SGBM."""
    import cv2

    def to8(img):
        noisy = img + rng.normal(0, 0.01, img.shape)
        return np.clip(noisy / 1.5 * 255, 0, 255).astype(np.uint8)

    h, w = left.shape
    num_disp = int(np.ceil(min(256, max(64, w // 5)) / 16) * 16)
    block = 5
    sgbm = cv2.StereoSGBM.create(minDisparity=0, numDisparities=num_disp, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disparity = sgbm.compute(to8(left), to8(right)).astype(np.float32) / 16.0
    depth = np.where(disparity > 0.5, focal * baseline / np.maximum(disparity, 1e-6), 0.0)
    return depth.astype(np.float32)
