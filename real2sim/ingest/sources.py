"""Read captures as sensors and lab scripts write them (README "Importing a capture").

Detected from what the folder holds:
- a BOP scene folder without masks: `scene_camera.json`, `rgb/`, `depth/`;
- a plain RGB-D folder: `color/` (or `colour/`, `rgb/`, `image/`, `images/`) and `depth/` image pairs
  and an intrinsics file (`intrinsics.json`, `camera.json`, `camera_intrinsic.json`, `intrinsic.json`
  or `cam_K.txt`), as Open3D's RGBD sequences, pyrealsense2 capture scripts and many lab scripts write;
  optionally `masks/` (SAM / SAM 2 style: `masks/<frame>/<object>.png` binary masks, or
  `masks/<frame>.png` id images) and `poses.json` ({"<frame>": 4×4 camera → world, metres});
- a RealSense recording, `.bag` or `.db3` (needs `pyrealsense2`; realsense.py).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from real2sim.capture import (
    IMAGE_SUFFIXES,
    MAX_DISTANCE,
    binary_mask,
    by_image_id,
    check_intrinsics,
    check_rotation,
    json_number,
    json_numbers,
    natural_key,
    read_bop_masks,
    read_depth,
    read_image,
    read_json_file,
    read_scene_camera,
    read_view_images,
)
from real2sim.errors import CaptureError
from real2sim.ingest.frames import RawCapture, RawView, select_frames
from real2sim.ingest.realsense import RECORDING_SUFFIXES, read_recording

COLOUR_FOLDERS = ("color", "colour", "rgb", "image", "images")
INTRINSICS_FILES = ("intrinsics.json", "camera.json", "camera_intrinsic.json", "intrinsic.json", "cam_K.txt")
DEPTH_SUFFIXES = (*IMAGE_SUFFIXES, ".npy")
DEFAULT_DEPTH_UNIT = 0.001
"""Metres per depth unit when the intrinsics file does not say: RealSense's z16 and Open3D's default."""


def read_source(source: Path, frames: tuple[int, ...] = (), max_views: int = 4, max_depth: float = 5.0) -> RawCapture:
    """Read the views of a capture folder or recording.

    Args:
        frames: indices of the frames to use, in file order (default: `max_views` evenly spaced).
        max_views: frames to take from a longer sequence when `frames` is empty.
        max_depth: depths beyond this are no measurement [m].

    Raises:
        CaptureError: naming the file or folder at fault.
    """
    source = Path(source)
    if source.is_file() and source.suffix.lower() in RECORDING_SUFFIXES:
        return read_recording(source, frames, max_views, max_depth)
    if not source.is_dir():
        raise CaptureError(f"{source}: capture not found (a folder of RGB-D frames or a RealSense .bag / .db3)")
    if (source / "scene_camera.json").is_file():
        return _read_bop(source, frames, max_views, max_depth)
    colour = next((source / n for n in COLOUR_FOLDERS if (source / n).is_dir()), None)
    if colour is None or not (source / "depth").is_dir():
        raise CaptureError(f"{source}: not a capture: expected scene_camera.json with rgb/ and depth/ (BOP), "
                           f"{'/ '.join(COLOUR_FOLDERS[:3])}/ and depth/ with {INTRINSICS_FILES[0]}, or a .bag")
    return _read_rgbd_folder(source, colour, frames, max_views, max_depth)


def _read_bop(root: Path, frames: tuple[int, ...], max_views: int, max_depth: float) -> RawCapture:
    """A BOP scene folder; its masks (mask_visib/ + scene_gt.json) when it has them."""
    cameras = read_scene_camera(root)
    scene_gt = None
    if (root / "mask_visib").is_dir() and (root / "scene_gt.json").is_file():
        scene_gt = by_image_id(root / "scene_gt.json", read_json_file(root / "scene_gt.json"))
    ids = sorted(cameras)
    views = []
    for index in select_frames(root / "scene_camera.json", len(ids), frames, max_views):
        im_id = ids[index]
        K, T_world_cam, rgb, depth, depth_path = read_view_images(root, im_id, cameras[im_id], max_depth, None)
        masks = None
        if scene_gt is not None:
            masks, _ = read_bop_masks(root, im_id, scene_gt.get(im_id), rgb.shape[:2], {})
        views.append(RawView(f"{im_id:06d}", rgb, depth, K, T_world_cam, masks, depth_path, im_id))
    return RawCapture(root, "bop", views, len(ids))


# ---------------------------------------------------------------------------- plain RGB-D folders


def _by_name(path: Path) -> list:
    return natural_key(path.name)


def _frame_key(stem: str) -> str:
    """A frame's name without the stream words that recording scripts put in it ("Color_123" → "123")."""
    key = re.sub(r"(?i)(colou?r|rgb|depth|image|frame)", "", stem).strip("_-. ")
    return key or stem


def _pair_frames(colour_dir: Path, depth_dir: Path) -> list[tuple[str, Path, Path]]:
    """(frame name, colour file, depth file) of each frame, matched by name, else by order."""
    colour = sorted((p for p in colour_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_by_name)
    depth = sorted((p for p in depth_dir.iterdir() if p.suffix.lower() in DEPTH_SUFFIXES), key=_by_name)
    if not colour:
        raise CaptureError(f"{colour_dir}: no colour images ({', '.join(IMAGE_SUFFIXES)})")
    if not depth:
        raise CaptureError(f"{depth_dir}: no depth images (16-bit PNG, float TIFF or .npy)")
    by_key = {_frame_key(p.stem): p for p in depth}
    if all(_frame_key(p.stem) in by_key for p in colour):
        return [(p.stem, p, by_key[_frame_key(p.stem)]) for p in colour]
    if len(colour) == len(depth):  # names do not match (timestamps of two streams): pair in order
        return [(c.stem, c, d) for c, d in zip(colour, depth, strict=True)]
    missing = next(p for p in colour if _frame_key(p.stem) not in by_key)
    raise CaptureError(f"{missing}: no depth image of this frame in {depth_dir} (and {len(colour)} colour "
                       f"vs {len(depth)} depth images, so they cannot be paired in order)")


def read_intrinsics(path: Path) -> tuple[np.ndarray, float, tuple[int, int] | None]:
    """K (3, 3) [px], metres per depth unit and (width, height) [px] (None when not given) of an
    intrinsics file.

    JSON with fx, fy, cx, cy (or ppx, ppy as pyrealsense2 names them), or K / camera_matrix /
    cam_K (3×3), or Open3D's PinholeCameraIntrinsic (intrinsic_matrix, column-major); optional
    depth_scale: metres per unit when below 1 (RealSense: 0.001), units per metre from 10 up (Open3D:
    1000); `depth_unit_m` says metres per unit without ambiguity. cam_K.txt: three rows of three numbers.
    """
    if path.suffix == ".txt":
        try:
            values = np.loadtxt(path, dtype=float).reshape(-1)
        except ValueError:
            raise CaptureError(f"{path}: expected three rows of three numbers (fx 0 cx / 0 fy cy / 0 0 1)") from None
        if values.size != 9 or not np.all(np.isfinite(values)):
            raise CaptureError(f"{path}: expected 9 finite numbers (a 3×3 camera matrix), got {values.size}")
        return check_intrinsics(path, "camera matrix", values.reshape(3, 3)), DEFAULT_DEPTH_UNIT, None
    data = read_json_file(path)
    if isinstance(data, dict) and isinstance(data.get("color"), dict):  # {"color": {...}, "depth": {...}}
        data = {**data["color"], **{k: v for k, v in data.items() if k not in ("color", "depth")}}
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: expected a JSON object with fx, fy, cx, cy")
    K = _camera_matrix(path, data)
    size = None
    if "width" in data and "height" in data:
        size = (int(json_number(path, "width", data["width"], low=1)), int(json_number(path, "height", data["height"],
                                                                                       low=1)))
    return check_intrinsics(path, "intrinsics", K), _depth_unit(path, data), size


def _camera_matrix(path: Path, data: dict) -> np.ndarray:
    for key in ("K", "camera_matrix", "cam_K"):
        if key in data:
            return json_numbers(path, key, data[key], 9).reshape(3, 3)
    if "intrinsic_matrix" in data:  # Open3D's PinholeCameraIntrinsic JSON is column-major
        return json_numbers(path, "intrinsic_matrix", data["intrinsic_matrix"], 9).reshape(3, 3).T
    names = {"fx": ("fx",), "fy": ("fy",), "cx": ("cx", "ppx"), "cy": ("cy", "ppy")}
    values = {}
    for name, aliases in names.items():
        found = [a for a in aliases if a in data]
        if not found:
            raise CaptureError(f"{path}: no {name} (expected fx, fy, cx, cy, or K as a 3×3 matrix)")
        values[name] = json_number(path, found[0], data[found[0]])
    return np.array([[values["fx"], 0.0, values["cx"]], [0.0, values["fy"], values["cy"]], [0.0, 0.0, 1.0]])


def _depth_unit(path: Path, data: dict) -> float:
    if "depth_unit_m" in data:
        return json_number(path, "depth_unit_m", data["depth_unit_m"], low=1e-7, high=1.0)
    if "depth_scale" not in data:
        return DEFAULT_DEPTH_UNIT
    scale = json_number(path, "depth_scale", data["depth_scale"], low=1e-7, high=1e7)
    if scale < 1.0:
        return scale  # RealSense: metres per unit
    if scale >= 10.0:
        return 1.0 / scale  # Open3D: units per metre
    raise CaptureError(f"{path}: depth_scale {scale:g} is ambiguous (below 1: metres per unit, as RealSense; "
                       "10 and up: units per metre, as Open3D); give depth_unit_m instead")


def _read_depth_file(path: Path, unit: float, max_depth: float) -> np.ndarray:
    """Depth [m] of an integer image (× unit metres), a float image or .npy (metres)."""
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (ValueError, OSError):
            raise CaptureError(f"{path}: unreadable .npy depth") from None
        if raw.ndim != 2 or not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
            raise CaptureError(f"{path}: depth must be a 2-D integer or float array, got {raw.dtype} {raw.shape}")
        metres = raw.astype(np.float32) * (unit if np.issubdtype(raw.dtype, np.integer) else 1.0)
        metres[~np.isfinite(metres) | (metres <= 0) | (metres > max_depth)] = 0.0
        return metres
    mode = _image_mode(path)  # from the header: the pixels are read once, by read_depth
    if mode in ("RGB", "RGBA", "RGBX", "P", "CMYK", "YCbCr", "LA", "PA"):
        raise CaptureError(f"{path}: depth must be a single-channel image (16-bit, float or .npy), got mode "
                           f"{mode}: a colourised depth picture, not the measurement")
    return read_depth(path, 1000.0 if mode == "F" else unit * 1000.0, max_depth)  # float images are metres


def _image_mode(path: Path) -> str:
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.mode
    except (OSError, ValueError):
        return ""  # read_depth names the problem


def _read_rgbd_folder(root: Path, colour_dir: Path, frames: tuple[int, ...], max_views: int,
                      max_depth: float) -> RawCapture:
    intrinsics = next((root / n for n in INTRINSICS_FILES if (root / n).is_file()), None)
    if intrinsics is None:
        raise CaptureError(f"{root}: no intrinsics file (one of {', '.join(INTRINSICS_FILES)}: fx, fy, cx, cy "
                           "and depth_scale)")
    K, unit, size = read_intrinsics(intrinsics)
    pairs = _pair_frames(colour_dir, root / "depth")
    poses = _read_poses(root / "poses.json", [name for name, _, _ in pairs])
    views: list[RawView] = []
    for im_id, index in enumerate(select_frames(colour_dir, len(pairs), frames, max_views)):
        name, colour_path, depth_path = pairs[index]
        rgb = read_image(colour_path, "colour")
        if size is not None and (rgb.shape[1], rgb.shape[0]) != size:
            raise CaptureError(f"{colour_path}: image size {rgb.shape[1]}x{rgb.shape[0]} != the {size[0]}x{size[1]} "
                               f"of {intrinsics.name} (intrinsics of another resolution)")
        if views and rgb.shape != views[0].rgb.shape:
            raise CaptureError(f"{colour_path}: image size {rgb.shape[1]}x{rgb.shape[0]} differs from the first "
                               f"frame's {views[0].rgb.shape[1]}x{views[0].rgb.shape[0]} (one intrinsics file)")
        depth = _read_depth_file(depth_path, unit, max_depth)
        if depth.shape != rgb.shape[:2]:
            raise CaptureError(f"{depth_path}: depth size {depth.shape[1]}x{depth.shape[0]} != colour size "
                               f"{rgb.shape[1]}x{rgb.shape[0]} (the depth must be aligned to the colour camera)")
        masks = _read_masks(root / "masks", name, rgb.shape[:2])
        views.append(RawView(name, rgb, depth, K, poses.get(name), masks, depth_path, im_id))
    return RawCapture(root, "rgbd-folder", views, len(pairs))


def _read_poses(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    """poses.json: frame name → (4, 4) camera → world [m] ({} when there is no file)."""
    if not path.is_file():
        return {}
    data = read_json_file(path)
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: expected {{\"<frame>\": 4×4 camera-to-world matrix}}")
    poses = {}
    for name, value in data.items():
        T = json_numbers(path, str(name), value, 16).reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1]):
            raise CaptureError(f"{path}: {name}: the last row of a 4×4 pose must be 0 0 0 1")
        if np.abs(T[:3, 3]).max() > MAX_DISTANCE:
            raise CaptureError(f"{path}: {name}: translation must lie within ±{MAX_DISTANCE:g} m (metres, not mm), "
                               f"got {T[:3, 3].tolist()}")
        T[:3, :3] = check_rotation(path, f"{name}: the rotation", T[:3, :3])
        poses[str(name)] = T
    missing = [n for n in names if n not in poses]
    if poses and missing:
        raise CaptureError(f"{path}: no pose for frame {missing[0]} (give every frame a pose, or none)")
    return poses


def _read_masks(folder: Path, frame: str, shape: tuple[int, int]) -> dict[str, np.ndarray] | None:
    """A frame's masks: masks/<frame>/<object>.png (binary, one per object) or masks/<frame>.png (an id
    image: each value > 0, or each colour but black, an object); None when there are none."""
    if not folder.is_dir():
        return None
    per_object = folder / frame
    if per_object.is_dir():
        return {path.stem: binary_mask(path, shape)
                for path in sorted(p for p in per_object.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)}
    id_image = next((folder / f"{frame}{s}" for s in IMAGE_SUFFIXES if (folder / f"{frame}{s}").is_file()), None)
    if id_image is None:
        raise CaptureError(f"{folder}: no masks for frame {frame} (expected {folder / frame}/<object>.png "
                           f"or {folder / frame}.png)")
    ids = read_image(id_image)  # a palette image (SAM 2, DAVIS) keeps its indices
    if ids.ndim == 3 and ids.shape[2] == 2:  # grey + alpha
        ids = ids[..., 0]
    if ids.shape[:2] != shape:
        raise CaptureError(f"{id_image}: mask size {ids.shape[1]}x{ids.shape[0]} != colour size {shape[1]}x{shape[0]}")
    if ids.ndim == 3:  # colour-coded: an object per colour, named by it, so the same in every frame
        rgb = ids[..., :3].astype(np.int64)
        code = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
        return {f"{int(c):06x}": code == c for c in np.unique(code) if c > 0}
    return {str(int(v)): ids == v for v in np.unique(ids) if v > 0}
