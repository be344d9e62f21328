"""The frames a capture source gave (sources.py, realsense.py), before masks and registration."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from real2sim.errors import CaptureError


@dataclasses.dataclass
class RawView:
    """One RGB-D frame as read.

    Attributes:
        name: the frame's name (file stem), as the user's files call it.
        rgb: (H, W, 3) uint8; depth: (H, W) float32 [m], 0 = no measurement; K: (3, 3) [px].
        T_world_cam: (4, 4) camera → world [m], or None when the source has no poses.
        masks: object name → (H, W) bool visible mask, or None when the source has no masks.
        depth_file: where the depth came from (error messages).
    """

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray | None = None
    masks: dict[str, np.ndarray] | None = None
    depth_file: Path | None = None
    im_id: int = 0
    """The image id it is written under: a BOP source's own, else its place among the chosen frames."""


@dataclasses.dataclass
class RawCapture:
    source: Path
    kind: str
    """"bop", "rgbd-folder" or "realsense-recording"."""
    views: list[RawView]
    frame_count: int
    """Frames in the source (views is a selection of them)."""


def select_frames(where: Path, count: int, frames: tuple[int, ...], max_views: int) -> list[int]:
    """Indices of the frames to use: `frames` (each checked), or `max_views` evenly spaced."""
    if count == 0:
        raise CaptureError(f"{where}: no frames")
    if frames:
        bad = [f for f in frames if not 0 <= f < count]
        if bad:
            raise CaptureError(f"{where}: --frames {bad[0]} is out of range "
                               f"(the capture has {count} frames, 0-{count - 1})")
        return sorted(set(frames))
    if max_views < 1:
        raise CaptureError(f"{where}: --max-views must be ≥ 1, got {max_views}")
    if count <= max_views:
        return list(range(count))
    return sorted({int(round(i)) for i in np.linspace(0, count - 1, max_views)})
