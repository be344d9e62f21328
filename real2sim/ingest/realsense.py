"""RealSense recordings (`.bag`, `.db3`) through pyrealsense2's playback.

Depth is reprojected into the colour camera (its intrinsics and the depth → colour extrinsics as the
recording stores them, nearest surface per pixel); lens distortion is ignored (RealSense colour
cameras record close to none).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from real2sim.errors import CaptureError
from real2sim.geometry.pointmap import backproject, project
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.frames import RawCapture, RawView, select_frames

RECORDING_SUFFIXES = (".bag", ".db3")


PLAYBACK_PATIENCE = 10.0
"""Seconds to wait for the next frameset before taking the recording as ended."""
MAX_KEPT = 240
"""Framesets held in memory while a recording plays (every other one is let go when full)."""


def read_recording(path: Path, frames: tuple[int, ...], max_views: int, max_depth: float) -> RawCapture:
    """The selected frames of a RealSense recording (see sources.read_source), in one pass of its
    playback (a second pass need not deliver the same framesets)."""
    rs = _pyrealsense(path)
    kept: list[tuple] = []
    stride, count = 1, 0
    for colour, depth, depth_unit in _framesets(rs, path):
        if count % stride == 0 and (not frames or count in frames):
            raw = np.asanyarray(depth.get_data()).copy()  # uint16 while held: a float copy is twice the size
            kept.append((count, _colour_image(rs, path, colour), raw, depth_unit, _intrinsics(colour),
                         _intrinsics(depth), _extrinsics(path, depth.profile.get_extrinsics_to(colour.profile))))
            if len(kept) > MAX_KEPT and not frames:
                kept, stride = kept[::2], 2 * stride
        count += 1
    index = select_frames(path, count, frames, max_views)
    by_count = {entry[0]: entry for entry in kept}
    kept_numbers = np.array(sorted(by_count))
    nearest = sorted({int(kept_numbers[np.argmin(np.abs(kept_numbers - i))]) for i in index})  # a kept one each
    views: list[RawView] = []
    for number, rgb, raw, depth_unit, K_colour, K_depth, T_colour_depth in (by_count[n] for n in nearest):
        metres = raw.astype(np.float32) * depth_unit
        metres[(metres <= 0) | (metres > max_depth)] = 0.0
        aligned = align_depth(metres, K_depth, K_colour, T_colour_depth, rgb.shape[:2])
        views.append(RawView(f"{number:06d}", rgb, aligned, K_colour, None, None, path, len(views)))
    return RawCapture(path, "realsense-recording", views, count)


def align_depth(depth: np.ndarray, K_depth: np.ndarray, K_colour: np.ndarray, T_colour_depth: np.ndarray,
                shape: tuple[int, int]) -> np.ndarray:
    """(H, W) depth [m] seen from the colour camera: each depth pixel moved into it, nearest one kept.

    Args:
        depth: (h, w) [m] in the depth camera, 0 = none; K_depth, K_colour: (3, 3) [px];
        T_colour_depth: (4, 4) depth camera → colour camera [m]; shape: the colour image's (H, W).
    """
    valid = depth > 0
    points = transform_points(T_colour_depth, backproject(depth, K_depth)[valid].astype(np.float64))
    uv, z = project(points, K_colour)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    out = np.full(shape, np.inf, np.float32)
    np.minimum.at(out, (v[inside], u[inside]), z[inside].astype(np.float32))
    # a colour camera of finer pixels than the depth camera leaves gaps between the moved pixels:
    # a gap takes the nearest surface around it (3×3), as librealsense's align does with its footprints
    import cv2

    filled = cv2.erode(out, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    gaps = ~np.isfinite(out) & np.isfinite(filled)
    out[gaps] = filled[gaps]
    out[~np.isfinite(out)] = 0.0
    return out


def _pyrealsense(path: Path):
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise CaptureError(f"{path}: reading RealSense recordings needs pyrealsense2 "
                           "(pip install real2sim[realsense])") from None
    return rs


def _framesets(rs, path: Path):
    """(colour frame, depth frame, metres per depth unit) of each frameset holding both, in order."""
    pipeline, config = rs.pipeline(), rs.config()
    try:
        config.enable_device_from_file(str(path), repeat_playback=False)
        profile = pipeline.start(config)
    except RuntimeError as exc:
        raise CaptureError(f"{path}: not a readable RealSense recording ({exc})") from None
    try:
        playback = profile.get_device().as_playback()
        playback.set_real_time(False)
        depth_unit = profile.get_device().first_depth_sensor().get_depth_scale()
        waited = 0.0
        while True:
            ok, frames = pipeline.try_wait_for_frames(500)
            if not ok:  # the end of the recording, or a busy machine slow to the next frameset
                waited += 0.5
                if playback.current_status() == rs.playback_status.stopped or waited >= PLAYBACK_PATIENCE:
                    return
                continue
            waited = 0.0
            colour, depth = frames.get_color_frame(), frames.get_depth_frame()
            if colour and depth:
                yield colour, depth, depth_unit
    except RuntimeError as exc:
        raise CaptureError(f"{path}: the recording has no depth or no colour stream ({exc})") from None
    finally:
        pipeline.stop()


def _colour_image(rs, path: Path, frame) -> np.ndarray:
    image = np.asanyarray(frame.get_data())
    fmt = frame.profile.format()
    if fmt == rs.format.rgb8:
        return image.copy()
    if fmt == rs.format.bgr8:
        return image[..., ::-1].copy()
    if fmt in (rs.format.rgba8, rs.format.bgra8):
        return (image[..., :3] if fmt == rs.format.rgba8 else image[..., 2::-1]).copy()
    raise CaptureError(f"{path}: colour stream format {fmt} is not supported (record rgb8 or bgr8)")


def _intrinsics(frame) -> np.ndarray:
    intr = frame.profile.as_video_stream_profile().intrinsics
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def _extrinsics(path: Path, extr) -> np.ndarray:
    """(4, 4) depth camera → colour camera of the recording."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(extr.rotation, float).reshape(3, 3).T  # librealsense stores it column-major
    T[:3, 3] = extr.translation
    if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-3):
        raise CaptureError(f"{path}: the depth-to-colour extrinsics of the recording are not a rotation "
                           f"({np.round(T[:3, :3], 3).tolist()})")
    return T
