"""RealSense recordings (`.bag`, `.db3`) through pyrealsense2's playback.

Depth is reprojected into the colour camera (its intrinsics and the depth → colour extrinsics as the
recording stores them, nearest surface per pixel); lens distortion is ignored (RealSense colour
cameras record close to none).
"""

from __future__ import annotations

import collections
import contextlib
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from real2sim.errors import CaptureError
from real2sim.geometry.pointmap import backproject, project
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.frames import RawCapture, RawView, select_frames

RECORDING_SUFFIXES = (".bag", ".db3")


PLAYBACK_PATIENCE = 10.0
"""Seconds to wait for the next frame before taking the recording as ended."""
MAX_KEPT = 240
"""Framesets held in memory while a recording plays (every other one is let go when full)."""
STOPPED_SILENCE = 1.0
"""Seconds without a frame after the playback has stopped before the recording is taken as read."""
HELD_FRAMES = 32
"""Frames of one stream held while they wait for the other stream's frame of their time."""


def read_recording(path: Path, frames: tuple[int, ...], max_views: int, max_depth: float) -> RawCapture:
    """The selected frames of a RealSense recording (see sources.read_source), in one pass of its
    playback (a second pass need not deliver the same framesets)."""
    rs = _pyrealsense(path)
    kept: list[tuple[int, np.ndarray, np.ndarray]] = []
    stride, count = 1, 0
    with _Playback(rs, path) as playback:
        for colour, depth in playback.framesets():
            if count % stride == 0 and (not frames or count in frames):
                kept.append((count, colour, depth))
                if len(kept) > MAX_KEPT and not frames:
                    kept, stride = kept[::2], 2 * stride
            count += 1
    index = select_frames(path, count, frames, max_views)
    by_count = {entry[0]: entry for entry in kept}
    kept_numbers = np.array(sorted(by_count))
    nearest = sorted({int(kept_numbers[np.argmin(np.abs(kept_numbers - i))]) for i in index})  # a kept one each
    views: list[RawView] = []
    for number, rgb, raw in (by_count[n] for n in nearest):
        metres = raw.astype(np.float32) * playback.depth_unit
        metres[(metres <= 0) | (metres > max_depth)] = 0.0
        aligned = align_depth(metres, playback.K_depth, playback.K_colour, playback.T_colour_depth, rgb.shape[:2])
        views.append(RawView(f"{number:06d}", rgb, aligned, playback.K_colour, None, None, path, len(views)))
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


class _Playback:
    """A recording played through its playback device's own sensors, not through an rs.pipeline:
    the pipeline's syncer lets framesets go when the reader is not there to take them, even with
    real-time playback off (librealsense#1180, realsense-ros#2669), so a short recording could read
    as having no frames at all. Each sensor's frames come to a callback here, all of them and in
    order; a colour frame and a depth frame are paired by timestamp (the two sensors' threads can run
    several frames apart: each stream's frames wait for their partner, up to HELD_FRAMES of them).

    Attributes (once entered): depth_unit [m per unit]; K_colour, K_depth (3, 3) [px];
    T_colour_depth (4, 4) depth camera → colour camera [m].
    """

    def __init__(self, rs, path: Path):
        self.rs, self.path = rs, path
        self.sensors: list = []
        self.arrived: queue.Queue = queue.Queue(maxsize=16)  # the playback waits while it is full
        self.closing = threading.Event()

    def __enter__(self) -> _Playback:
        rs, path = self.rs, self.path
        try:
            self.device = rs.context().load_device(str(path))
        except RuntimeError as exc:
            raise CaptureError(f"{path}: not a readable RealSense recording ({exc})") from None
        try:
            self._open()
        except RuntimeError as exc:
            self.__exit__()
            raise CaptureError(f"{path}: the recording cannot be played ({exc})") from None
        return self

    def _open(self) -> None:
        rs, path = self.rs, self.path
        self.playback = self.device.as_playback()
        self.playback.set_real_time(False)
        profiles: dict = {}  # stream type → (sensor, profile)
        for sensor in self.device.query_sensors():
            for profile in sensor.get_stream_profiles():
                if profile.stream_type() in (rs.stream.depth, rs.stream.color):
                    profiles.setdefault(profile.stream_type(), (sensor, profile.as_video_stream_profile()))
        missing = [name for kind, name in ((rs.stream.depth, "depth"), (rs.stream.color, "colour"))
                   if kind not in profiles]
        if missing:
            raise CaptureError(f"{path}: the recording has no {' and no '.join(missing)} stream")
        depth_sensor, depth_profile = profiles[rs.stream.depth]
        colour_profile = profiles[rs.stream.color][1]
        self.colour_format = colour_profile.format()
        if self.colour_format not in (rs.format.rgb8, rs.format.bgr8, rs.format.rgba8, rs.format.bgra8):
            raise CaptureError(f"{path}: colour stream format {self.colour_format} is not supported "
                               "(record rgb8 or bgr8)")
        self.depth_unit = depth_sensor.as_depth_sensor().get_depth_scale()
        self.K_colour, self.K_depth = _intrinsics(colour_profile), _intrinsics(depth_profile)
        self.T_colour_depth = _extrinsics(path, depth_profile.get_extrinsics_to(colour_profile))
        fastest = max(depth_profile.fps(), colour_profile.fps(), 1)
        self.pairing_ms = 500.0 / fastest  # half a frame of the faster stream
        by_sensor: dict = {}
        for sensor, profile in profiles.values():
            by_sensor.setdefault(sensor, (sensor, []))[1].append(profile)
        for sensor, sensor_profiles in by_sensor.values():
            sensor.open(sensor_profiles)
            self.sensors.append(sensor)
        # paused while the sensors start: the first sensor started sets the file playing, and the
        # other's first frame came before its callback did (lost 1 time in 30 on a busy machine)
        self.playback.pause()
        for sensor in self.sensors:
            sensor.start(self._arrive)
        self.playback.resume()

    def _arrive(self, frame) -> None:
        """On the playback's thread: a copy of the frame's pixels, handed to the reader."""
        is_depth = frame.profile.stream_type() == self.rs.stream.depth
        pixels = np.asanyarray(frame.get_data()).copy()  # depth stays uint16 while held
        while not self.closing.is_set():
            try:
                self.arrived.put((is_depth, frame.get_timestamp(), pixels), timeout=0.1)
                return
            except queue.Full:
                continue

    def framesets(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(colour image (H, W, 3) uint8 RGB, depth (h, w) uint16 units) of each pair, in order."""
        held: dict[bool, collections.deque] = {True: collections.deque(maxlen=HELD_FRAMES),
                                               False: collections.deque(maxlen=HELD_FRAMES)}
        waited, seen, paired = 0.0, {True: 0, False: 0}, 0
        while True:
            try:
                is_depth, stamp, pixels = self.arrived.get(timeout=0.1)
            except queue.Empty:
                waited += 0.1
                stopped = self.playback.current_status() == self.rs.playback_status.stopped
                # the file read to its end, the sensors' threads may still be handing frames over
                # (late on a busy machine); a playback not yet begun reads as stopped too
                if (stopped and waited >= STOPPED_SILENCE) or waited >= PLAYBACK_PATIENCE:
                    break
                continue
            waited = 0.0
            seen[is_depth] += 1
            others = held[not is_depth]
            while others and others[0][0] < stamp - self.pairing_ms:  # too old for this or any later frame
                others.popleft()
            if others and others[0][0] <= stamp + self.pairing_ms:
                other = others.popleft()[1]
                depth, colour = (pixels, other) if is_depth else (other, pixels)
                paired += 1
                yield self._rgb(colour), depth
            else:
                held[is_depth].append((stamp, pixels))  # its partner has not come yet
        if not paired and seen[True] and seen[False]:
            raise CaptureError(f"{self.path}: {seen[False]} colour and {seen[True]} depth frames, but no two within "
                               f"{self.pairing_ms:.0f} ms of each other (streams recorded in different time domains?)")

    def _rgb(self, image: np.ndarray) -> np.ndarray:
        fmt, rs = self.colour_format, self.rs
        if fmt == rs.format.bgr8:
            return image[..., ::-1].copy()
        if fmt == rs.format.rgba8:
            return image[..., :3].copy()
        if fmt == rs.format.bgra8:
            return image[..., 2::-1].copy()
        return image

    def __exit__(self, *exc) -> None:
        self.closing.set()
        for sensor in self.sensors:
            with contextlib.suppress(RuntimeError):  # it had stopped with the playback's end
                sensor.stop()
            sensor.close()


def _intrinsics(profile) -> np.ndarray:
    intr = profile.intrinsics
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
