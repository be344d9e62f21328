"""Read and write captures (docs/ARCHITECTURE.md, README "Capture format"): BOP scene folders and label-image captures.

The BOP layer: every conversion between BOP millimetres and metres, object-instance keys, split and
scene discovery and the GT models happen here and nowhere else.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
from pathlib import Path

import numpy as np

from real2sim.errors import CaptureError, Real2SimError
from real2sim.jsonfile import read_json

SATURATED_DEPTH = 65535
PNG_LEVEL = 1  # zlib level of written PNGs: fast; level 6 is ~4x slower for ~15% smaller files
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


@dataclasses.dataclass
class View:
    """One RGB-D view.

    Attributes:
        im_id: the capture's image id.
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 [m]; 0 where there is no measurement.
        K: (3, 3) intrinsics [px].
        T_world_cam: (4, 4) camera→world (the capture's frame) or None for a lone view.
        masks: object key → (H, W) bool visible mask.
        mask_files: object key → the file the mask came from (for error messages).
    """

    im_id: int
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray | None
    masks: dict[str, np.ndarray]
    mask_files: dict[str, Path]
    depth_file: Path | None = None


@dataclasses.dataclass(frozen=True)
class ObjectInfo:
    """What the capture says about one object or part (capture.json)."""

    key: str
    id: int
    name: str
    """Display name (capture.json `name`, or obj_<id>)."""
    safe_name: str = ""
    """Sanitised name, unique in the capture (case-insensitively): files, MJCF, USD prims, report keys."""
    density: float | None = None
    friction: float | None = None
    mass: float | None = None
    static: bool = False
    parent: str | None = None
    joint: dict | str | None = None


@dataclasses.dataclass
class Capture:
    root: Path
    name: str
    views: list[View]
    objects: dict[str, ObjectInfo]
    skipped: dict[str, tuple[str, str]] = dataclasses.field(default_factory=dict)
    """Objects of the capture that no view shows with valid depth: key → (safe name, reason)."""

    @property
    def multi_view(self) -> bool:
        return len(self.views) > 1


MAX_NAME_LENGTH = 48
RESERVED_NAMES = frozenset({"support", "world", "floor", "ground"})
"""Names the exporters use themselves (MJCF geoms/bodies, USD prims)."""


def sanitize_name(name: str) -> str:
    """A name safe for files, XML and USD prims: [A-Za-z0-9_], not starting with a digit, at most
    MAX_NAME_LENGTH characters (a longer one keeps its start and gets a stable 8-digit hash of the whole)."""
    clean = re.sub(r"[^A-Za-z0-9_]", "_", name.strip()) or "object"
    if clean[0].isdigit():
        clean = "_" + clean
    if len(clean) > MAX_NAME_LENGTH:
        clean = clean[: MAX_NAME_LENGTH - 9] + "_" + hashlib.sha1(name.encode()).hexdigest()[:8]
    return clean


def unique_names(names: list[str]) -> list[str]:
    """sanitize_name of each, made unique case-insensitively (case-insensitive file systems) and
    distinct from RESERVED_NAMES by a _2, _3, ... suffix."""
    taken = {n.lower() for n in RESERVED_NAMES}
    out = []
    for name in names:
        base = sanitize_name(name)
        candidate, i = base, 1
        while candidate.lower() in taken:
            i += 1
            suffix = f"_{i}"
            candidate = base[: MAX_NAME_LENGTH - len(suffix)] + suffix
        taken.add(candidate.lower())
        out.append(candidate)
    return out


# ---------------------------------------------------------------------------- value checks
# Every value read from a capture's JSON files is checked here for type, finiteness and range,
# before any work, with a message naming the file, the key and the value.


def json_number(path: Path, where: str, value: object, low: float | None = None, high: float | None = None) -> float:
    """A finite JSON number (not a bool or a string) within [low, high] (either bound optional)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaptureError(f"{path}: {where} must be a number, got {_short(value)}")
    try:
        number = float(value)
    except OverflowError:  # a JSON integer beyond float range
        number = math.inf
    if not math.isfinite(number):
        raise CaptureError(f"{path}: {where} must be a finite number, got {_short(value)}")
    if low is not None and number < low:
        raise CaptureError(f"{path}: {where} must be ≥ {low:g}, got {_short(value)}")
    if high is not None and number > high:
        raise CaptureError(f"{path}: {where} must be ≤ {high:g}, got {_short(value)}")
    return number


def json_numbers(path: Path, where: str, value: object, count: int) -> np.ndarray:
    """A list of `count` finite JSON numbers."""
    if isinstance(value, (list, tuple)) and value and all(isinstance(row, (list, tuple)) for row in value):
        value = [v for row in value for v in row]  # a nested matrix, e.g. [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise CaptureError(f"{path}: {where} must be a list of {count} numbers, got {_short(value)}")
    return np.array([json_number(path, f"{where}[{i}]", v) for i, v in enumerate(value)], dtype=float)


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _image_id(path: Path, key: str) -> int:
    """A BOP image id key ("0", "000000" and " 12" are integers; "a", "-1" and "1.5" are not)."""
    text = str(key).strip()
    if not (text.isascii() and text.isdigit()) or len(text) > 18:
        raise CaptureError(f"{path}: image id {_short(key)} is not a non-negative integer")
    return int(text)


def by_image_id(path: Path, mapping: object) -> dict[int, object]:
    """A BOP per-image mapping (scene_camera.json, scene_gt.json) keyed by integer image id."""
    if not isinstance(mapping, dict):
        raise CaptureError(f"{path}: expected {{\"<im_id>\": ...}}, got {type(mapping).__name__}")
    out: dict[int, object] = {}
    for key, value in mapping.items():
        im_id = _image_id(path, key)
        if im_id in out:
            raise CaptureError(f"{path}: image id {im_id} appears twice (keys {key!r} and another)")
        out[im_id] = value
    return out


def read_json_file(path: Path) -> object:
    if not path.is_file():
        raise CaptureError(f"{path}: file not found")
    return read_json(path, CaptureError)


COLOUR_MODES = ("RGB", "RGBA", "RGBX", "L", "LA", "P", "PA", "CMYK", "YCbCr", "1")


def read_image(path: Path, kind: str = "raw") -> np.ndarray:
    """An image as an array: kind 'raw' keeps the stored values (depth, labels), 'colour' is (H, W, 3)
    uint8 RGB (grey, alpha, palette and CMYK converted), 'mask' resolves a palette to grey levels."""
    from PIL import Image

    if not path.is_file():
        if path.is_dir():
            raise CaptureError(f"{path}: is a folder, not an image")
        if os.path.lexists(path):
            raise CaptureError(f"{path}: a link to nothing (or a loop of links), not an image")
        raise CaptureError(f"{path}: file not found")
    try:
        with Image.open(path) as im:
            im.load()
            if kind == "colour":
                if im.mode not in COLOUR_MODES:
                    raise CaptureError(f"{path}: colour must be an 8-bit image (RGB, grey, palette), "
                                       f"got mode {im.mode}")
                return np.array(im.convert("RGB"))
            if kind == "mask" and im.mode in ("P", "PA", "LA"):
                return np.array(im.convert("L"))
            return np.array(im)
    except CaptureError:
        raise
    except Exception as exc:  # PIL raises many types for corrupt files
        raise CaptureError(f"{path}: unreadable image ({type(exc).__name__})") from None


def _find_image(folder: Path, im_id: int) -> Path:
    """folder/<im_id:06d>.<png|jpg|...>: exactly one of them."""
    stem = f"{im_id:06d}"
    found = [folder / f"{stem}{suffix}" for suffix in IMAGE_SUFFIXES if os.path.lexists(folder / f"{stem}{suffix}")]
    if len(found) > 1:
        raise CaptureError(f"{found[0]}: {' and '.join(p.name for p in found)} both exist for image {im_id}; keep one")
    if not found:
        raise CaptureError(f"{folder / (stem + '.png')}: file not found")
    return found[0]


MAX_PIXELS = 1e6  # intrinsics [px]
MIN_DEPTH_SCALE, MAX_DEPTH_SCALE = 1e-6, 1e4  # [mm per depth unit]
MAX_DISTANCE = 1e3  # camera positions [m]


def check_intrinsics(path: Path, where: str, K: np.ndarray) -> np.ndarray:
    """K (3, 3) [px] when it is an upper-triangular camera matrix with plausible focal lengths."""
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CaptureError(f"{path}: {where}: focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6) or abs(K[1, 0]) > 1e-9:
        raise CaptureError(f"{path}: {where} must be [fx, s, cx, 0, fy, cy, 0, 0, 1], got {K.ravel().tolist()}")
    if np.abs(K[:2]).max() > MAX_PIXELS or min(K[0, 0], K[1, 1]) < 1.0:
        raise CaptureError(f"{path}: {where} entries must lie within 1-{MAX_PIXELS:g} px (focal lengths) "
                           f"and ±{MAX_PIXELS:g} px, got {K[:2].ravel().tolist()}")
    return K


def check_rotation(path: Path, where: str, R: np.ndarray) -> np.ndarray:
    """R (3, 3) made exactly orthonormal, when it is a rotation to 1e-3."""
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
        raise CaptureError(f"{path}: {where} is not a rotation matrix (R Rᵀ ≠ I or det ≤ 0)")
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _parse_camera(path: Path, im_id: int, entry: object) -> tuple[np.ndarray, float, np.ndarray | None]:
    """(K (3, 3) [px], depth_scale [mm per unit], T_world_cam (4, 4) [m] or None) of one view."""
    if not isinstance(entry, dict) or "cam_K" not in entry:
        raise CaptureError(f"{path}: view {im_id} has no intrinsics (cam_K)")
    K = check_intrinsics(path, f"view {im_id}: cam_K",
                         json_numbers(path, f"view {im_id}: cam_K", entry["cam_K"], 9).reshape(3, 3))
    depth_scale = json_number(path, f"view {im_id}: depth_scale", entry.get("depth_scale", 1.0), low=MIN_DEPTH_SCALE,
                          high=MAX_DEPTH_SCALE)
    has_R, has_t = "cam_R_w2c" in entry, "cam_t_w2c" in entry
    if has_R != has_t:
        raise CaptureError(f"{path}: view {im_id}: cam_R_w2c and cam_t_w2c come together "
                           f"(only {'cam_R_w2c' if has_R else 'cam_t_w2c'} given)")
    T_world_cam = None
    if has_R:
        R = json_numbers(path, f"view {im_id}: cam_R_w2c", entry["cam_R_w2c"], 9).reshape(3, 3)
        t = json_numbers(path, f"view {im_id}: cam_t_w2c", entry["cam_t_w2c"], 3) / 1000.0
        if np.abs(t).max() > MAX_DISTANCE:
            raise CaptureError(f"{path}: view {im_id}: cam_t_w2c must lie within ±{MAX_DISTANCE * 1000:g} mm, "
                               f"got {(t * 1000).tolist()}")
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = check_rotation(path, f"view {im_id}: cam_R_w2c", R)
        T_cam_world[:3, 3] = t
        T_world_cam = np.linalg.inv(T_cam_world)
    return K, depth_scale, T_world_cam


def read_depth(path: Path, depth_scale: float, max_depth: float, depth_8bit_mm: float | None = None) -> np.ndarray:
    """Depth [m] of a 16-bit (value × depth_scale = mm), float (same) or, when depth_8bit_mm says what a
    unit is, 8-bit image; 0 where there is no measurement (0, saturated, non-finite, beyond max_depth)."""
    raw = read_image(path)
    if raw.ndim != 2:
        raise CaptureError(f"{path}: depth must be a single-channel image, got shape {raw.shape}")
    if raw.dtype in (np.uint8, np.bool_):
        if depth_8bit_mm is None:
            raise CaptureError(f"{path}: 8-bit depth image (depth must be 16-bit or float; if 8-bit is meant, "
                               "say what one unit is with --capture-options.depth-8bit-mm MM)")
        mm = raw.astype(np.float32) * depth_8bit_mm
        invalid = (raw == 0) | (raw == 255)
    elif np.issubdtype(raw.dtype, np.integer):
        mm = raw.astype(np.float32) * depth_scale
        invalid = (raw <= 0) | (raw >= SATURATED_DEPTH)
    elif np.issubdtype(raw.dtype, np.floating):
        mm = np.nan_to_num(raw.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0) * depth_scale
        invalid = ~np.isfinite(raw) | (raw <= 0)
    else:
        raise CaptureError(f"{path}: depth must be a 16-bit or float image, got {raw.dtype}")
    depth = mm / 1000.0
    invalid |= depth > max_depth
    depth[invalid] = 0.0
    return depth


def binary_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    mask = read_image(path, "mask")
    if mask.ndim == 3:
        mask = mask[..., 0]
    if mask.shape != shape:
        raise CaptureError(f"{path}: mask size {mask.shape[1]}x{mask.shape[0]} != rgb size {shape[1]}x{shape[0]}")
    return mask > 0


def read_mesh(path: Path, error: type[Real2SimError] = CaptureError):
    """The trimesh.Trimesh of a mesh file (anything trimesh reads; a scene's meshes merged), unprocessed;
    `error` naming the file when it cannot be read or holds no triangle."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:
        raise error(f"{path}: unreadable mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise error(f"{path}: no triangles")
    return mesh


def read_capture_json(root: Path) -> dict:
    """A capture's capture.json ({} when it has none), its top level checked; the objects' fields are
    checked by `load_capture`."""
    path = Path(root) / "capture.json"
    if not os.path.lexists(path):  # a dangling link is reported by read_json_file, not taken as absent
        return {}
    data = read_json_file(path)
    if not isinstance(data, dict) or not isinstance(data.get("objects", {}), dict):
        raise CaptureError(f"{path}: expected {{\"objects\": {{\"<obj_id>\": {{...}}}}}}")
    return data


def read_scene_camera(root: Path) -> dict[int, dict]:
    """scene_camera.json of a capture, keyed by integer image id (BOP ids: "000000" is image 0)."""
    path = Path(root) / "scene_camera.json"
    cameras = by_image_id(path, read_json_file(path))
    if not cameras:
        raise CaptureError(f"{path}: no views")
    return cameras  # type: ignore[return-value]


def load_capture(root: Path, max_depth: float = 5.0, im_ids: list[int] | None = None,
                 depth_8bit_mm: float | None = None, allow_empty: bool = False) -> Capture:
    """Read a capture directory (a BOP scene folder or a label-image capture).

    Args:
        max_depth: depths beyond this are no measurement [m].
        im_ids: read only these views (default: all), e.g. one image of a BOP test scene.
        depth_8bit_mm: accept 8-bit depth images, one unit being this many millimetres.
        allow_empty: views that show no object with valid depth give a Capture without objects
            instead of an error (training reads BOP scenes one view at a time).

    Raises:
        CaptureError: naming the file, the key and the value at fault.
    """
    root = Path(root)
    if not root.is_dir():
        raise CaptureError(f"{root}: capture directory not found")
    camera_path = root / "scene_camera.json"
    cameras = read_scene_camera(root)
    bop = (root / "mask_visib").is_dir()
    if not bop and not (root / "labels").is_dir():
        raise CaptureError(f"{root}: no masks (expected mask_visib/ with scene_gt.json, or labels/); "
                           f"`real2sim segment {root}` finds the objects from the depth and writes them")
    scene_gt = by_image_id(root / "scene_gt.json", read_json_file(root / "scene_gt.json")) if bop else {}
    meta = read_capture_json(root).get("objects", {})

    views: list[View] = []
    seen_keys: dict[str, int] = {}
    for im_id in _selected_ids(camera_path, cameras, im_ids):
        K, T_world_cam, rgb, depth, depth_path = read_view_images(root, im_id, cameras[im_id], max_depth,
                                                                   depth_8bit_mm)
        if bop:
            masks, mask_files = read_bop_masks(root, im_id, scene_gt.get(im_id), rgb.shape[:2], seen_keys)
        else:
            masks, mask_files = _label_masks(root, im_id, rgb.shape[:2], seen_keys)
        views.append(View(im_id, rgb, depth, K, T_world_cam, masks, mask_files, depth_path))

    _check_extrinsics(camera_path, views)
    objects = _object_infos(root / "capture.json", meta, seen_keys)
    skipped = _check_objects(root, views, objects, allow_empty)
    return Capture(root=root, name=root.name, views=views, objects=objects, skipped=skipped)


def _selected_ids(camera_path: Path, cameras: dict[int, dict], im_ids: list[int] | None) -> list[int]:
    """The image ids to read, sorted: all of scene_camera.json, or im_ids (each must be one of them)."""
    available = sorted(cameras)
    if im_ids is not None:
        missing = sorted(set(im_ids) - set(available))
        if missing:
            raise CaptureError(f"{camera_path}: no view {missing[0]}")
        available = sorted(im_ids)
    return available


def read_view_images(root: Path, im_id: int, entry: object, max_depth: float, depth_8bit_mm: float | None
                      ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, Path]:
    """The camera and the images of one view.

    Returns:
        K (3, 3) [px], T_world_cam (4, 4) [m] or None, rgb (H, W, 3) uint8, depth (H, W) float32 [m]
        and the depth image's path.
    """
    K, depth_scale, T_world_cam = _parse_camera(root / "scene_camera.json", im_id, entry)
    rgb_path = _find_image(root / "rgb", im_id)
    rgb = np.ascontiguousarray(read_image(rgb_path, "colour"))
    shape = rgb.shape[:2]
    depth_path = _find_image(root / "depth", im_id)
    depth = read_depth(depth_path, depth_scale, max_depth, depth_8bit_mm)
    if depth.shape != shape:
        raise CaptureError(
            f"{depth_path}: depth size {depth.shape[1]}x{depth.shape[0]} != rgb size {shape[1]}x{shape[0]}"
        )
    return K, T_world_cam, rgb, depth, depth_path


def read_bop_masks(root: Path, im_id: int, instances: object, shape: tuple[int, int],
               seen_keys: dict[str, int]) -> tuple[dict[str, np.ndarray], dict[str, Path]]:
    """The (H, W) bool visible masks of one view of a BOP scene (mask_visib/<im_id>_<gt_idx>.png).

    Args:
        instances: the view's scene_gt.json entry (a list of instances with obj_id).
        seen_keys: object key → obj_id of every object seen so far; updated.

    Returns:
        object key → mask, and object key → its mask file.
    """
    if not isinstance(instances, list):
        raise CaptureError(f"{root / 'scene_gt.json'}: no list of instances for image {im_id}")
    masks: dict[str, np.ndarray] = {}
    mask_files: dict[str, Path] = {}
    per_obj_count: dict[int, int] = {}
    for gt_idx, inst in enumerate(instances):
        obj_id = inst.get("obj_id") if isinstance(inst, dict) else None
        if isinstance(obj_id, float) and obj_id.is_integer():  # 5.0, as some converters write it
            obj_id = int(obj_id)
        if isinstance(obj_id, bool) or not isinstance(obj_id, int) or obj_id < 0:
            raise CaptureError(f"{root / 'scene_gt.json'}: image {im_id} instance {gt_idx}: obj_id must be "
                               f"a non-negative integer, got {_short(obj_id)}")
        n = per_obj_count.get(obj_id, 0)
        per_obj_count[obj_id] = n + 1
        key = instance_key(obj_id, n)
        path = root / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png"
        masks[key] = binary_mask(path, shape)
        mask_files[key] = path
        seen_keys[key] = obj_id
    return masks, mask_files


def _label_masks(root: Path, im_id: int, shape: tuple[int, int],
                 seen_keys: dict[str, int]) -> tuple[dict[str, np.ndarray], dict[str, Path]]:
    """The (H, W) bool masks of one view of a label-image capture (labels/<im_id>: value = object id).

    Args:
        seen_keys: object key → obj_id of every object seen so far; updated.

    Returns:
        object key → mask, and object key → the label image.
    """
    path = _find_image(root / "labels", im_id)
    labels = read_image(path)
    if labels.ndim == 3:
        labels = labels[..., 0]
    if labels.dtype == np.bool_:  # a 1-bit label image: object 1
        labels = labels.astype(np.uint8)
    if labels.shape != shape:
        raise CaptureError(f"{path}: label size {labels.shape[1]}x{labels.shape[0]} "
                           f"!= rgb size {shape[1]}x{shape[0]}")
    if not np.issubdtype(labels.dtype, np.integer):
        raise CaptureError(f"{path}: labels must be an integer image (uint8/uint16; values ≤ 0 unlabelled), "
                           f"got {labels.dtype}")
    masks: dict[str, np.ndarray] = {}
    mask_files: dict[str, Path] = {}
    for value in np.unique(labels):
        if value <= 0:
            continue
        key = str(int(value))
        masks[key] = labels == value
        mask_files[key] = path
        seen_keys[key] = int(value)
    return masks, mask_files


def _check_extrinsics(camera_path: Path, views: list[View]) -> None:
    """Several views must each have extrinsics (a lone view may lack them)."""
    if len(views) > 1:
        for view in views:
            if view.T_world_cam is None:
                raise CaptureError(
                    f"{camera_path}: {len(views)} views but view {view.im_id} has no extrinsics (cam_R_w2c, cam_t_w2c)"
                )


def _object_infos(path: Path, meta: dict, seen_keys: dict[str, int]) -> dict[str, ObjectInfo]:
    """One checked ObjectInfo per object seen in the masks, from its capture.json entry.

    Every entry of capture.json is checked, also those of objects these views do not show.
    """
    entries = {}
    for key, info in meta.items():
        if not OBJECT_KEY.fullmatch(str(key)):
            raise CaptureError(f"{path}: objects key {_short(key)} is not an object id (an obj_id such as \"3\", "
                               "or \"3_1\" for its second instance)")
        entries[key] = _object_fields(path, f"objects.{key}", info)
    fields = []
    for key, obj_id in sorted(seen_keys.items(), key=lambda kv: (kv[1], kv[0])):
        entry = dict(entries.get(key, entries.get(str(obj_id), {})))
        name = entry.pop("name", None) or f"obj_{obj_id}"
        if "_" in key and key not in meta:
            name = f"{name}_{key.split('_')[1]}"
        fields.append(dict(key=key, id=obj_id, name=name, **entry))
    safe = unique_names([f["name"] for f in fields])
    return {f["key"]: ObjectInfo(safe_name=n, **f) for f, n in zip(fields, safe)}


OBJECT_KEY = re.compile(r"(0|[1-9][0-9]{0,17})(_[1-9][0-9]{0,5})?")
PHYSICAL_RANGES = {"density": (1e-2, 1e5), "friction": (1e-4, 10.0), "mass": (1e-6, 1e4)}
"""capture.json hints: [kg/m^3] (aerogel to twice osmium), sliding friction coefficient, [kg]."""
JOINT_TYPES = ("slide", "hinge", "fixed")


def _object_fields(path: Path, where: str, info: object) -> dict:
    """The checked ObjectInfo fields of one capture.json entry (name only when given)."""
    if not isinstance(info, dict):
        raise CaptureError(f"{path}: {where} must be an object, got {_short(info)}")
    out: dict = {}
    name = info.get("name")
    if name is not None:
        if not isinstance(name, str) or not any(c.isprintable() and not c.isspace() for c in name):
            raise CaptureError(f"{path}: {where}.name must be a string with a visible character, got {_short(name)}")
        out["name"] = name.strip()
    static = info.get("static", False)
    if not isinstance(static, bool):
        raise CaptureError(f"{path}: {where}.static must be true or false, got {_short(static)}")
    out["static"] = static
    parent = info.get("parent")
    if parent is not None and (isinstance(parent, bool) or not isinstance(parent, (str, int))):
        raise CaptureError(f"{path}: {where}.parent must be an object id, got {_short(parent)}")
    out["parent"] = None if parent is None else str(parent)
    out["joint"] = _joint(path, f"{where}.joint", info.get("joint"))
    for field, (low, high) in PHYSICAL_RANGES.items():
        value = info.get(field)
        out[field] = None if value is None else json_number(path, f"{where}.{field}", value, low, high)
    return out


def _joint(path: Path, where: str, joint: object) -> dict | str | None:
    """A joint hint: "fixed" / "auto", or {type, axis (3), pos (3) [m], range (2), value} (each optional)."""
    if joint is None or joint in ("fixed", "auto"):
        return joint
    if not isinstance(joint, dict):
        raise CaptureError(f"{path}: {where} must be \"fixed\", \"auto\" or an object, got {_short(joint)}")
    if "type" in joint and joint["type"] not in JOINT_TYPES:
        raise CaptureError(f"{path}: {where}.type must be one of {', '.join(JOINT_TYPES)}, got {_short(joint['type'])}")
    for field, count in (("axis", 3), ("pos", 3), ("range", 2)):
        if field in joint:
            json_numbers(path, f"{where}.{field}", joint[field], count)
    if "axis" in joint and not np.linalg.norm(joint["axis"]) > 0:
        raise CaptureError(f"{path}: {where}.axis must not be zero")
    if "range" in joint and not joint["range"][0] < joint["range"][1]:
        raise CaptureError(f"{path}: {where}.range must be [low, high] with low < high (a part that cannot move "
                           f"is \"fixed\"), got {joint['range']}")
    if "value" in joint:
        json_number(path, f"{where}.value", joint["value"])
        if "range" in joint and not joint["range"][0] <= joint["value"] <= joint["range"][1]:
            raise CaptureError(f"{path}: {where}.value must lie in its range {joint['range']}, got {joint['value']}")
    return joint


def _check_objects(root: Path, views: list[View], objects: dict[str, ObjectInfo],
                   allow_empty: bool = False) -> dict[str, tuple[str, str]]:
    """Drop (and return) objects no view shows with valid depth; the rest must be consistent.

    BOP datasets list fully occluded instances too, so one unseen object is reported, not fatal.
    """
    if not objects and not allow_empty:
        raise CaptureError(f"{root}: no labelled objects in any mask")
    path = root / "capture.json"
    for key, info in objects.items():
        if info.parent == key:
            raise CaptureError(f"{path}: objects.{key}.parent is the object itself")
        if info.parent is not None and info.parent not in objects:
            raise CaptureError(f"{path}: objects.{key}.parent {info.parent!r} is not an object of the capture")
    for key, info in objects.items():
        chain, node = [key], info.parent
        while node is not None:
            if node in chain:
                cycle = " → ".join(chain[chain.index(node):] + [node])
                raise CaptureError(f"{path}: objects.{key}.parent: the parents form a cycle ({cycle})")
            chain.append(node)
            node = objects[node].parent
    skipped = {}
    for key, info in list(objects.items()):
        files = [v.mask_files[key] for v in views if key in v.masks]
        if not any(v.masks[key].any() for v in views if key in v.masks):
            skipped[key] = (info.safe_name, f"{files[0]}: empty mask for object {key}")
        elif not any((v.masks[key] & (v.depth > 0)).any() for v in views if key in v.masks):
            skipped[key] = (info.safe_name, f"{files[0]}: mask of object {key} has no valid depth")
    if len(skipped) == len(objects) and objects and not allow_empty:
        raise CaptureError(next(iter(skipped.values()))[1] + " (no object is visible with valid depth)")
    for key in skipped:
        del objects[key]
    return skipped


def instance_key(obj_id: int, occurrence: int) -> str:
    """Object key of an image's `occurrence`-th (0-based) instance of obj_id: "3", then "3_1", "3_2" …"""
    return str(obj_id) if occurrence == 0 else f"{obj_id}_{occurrence}"


@dataclasses.dataclass(frozen=True)
class GroundTruthInstance:
    """One GT instance of an image (scene_gt.json + scene_gt_info.json; evaluation and training only).

    Attributes:
        obj_id: the model's id; key: the object key `load_capture` gives its mask ("3", "3_1").
        T_cam_obj: (4, 4) model → camera [m].
        visib_fract: visible fraction of its amodal mask; px_count_all: its amodal pixels (None
            when scene_gt_info.json lacks them).
    """

    obj_id: int
    key: str
    T_cam_obj: np.ndarray
    visib_fract: float | None = None
    px_count_all: int | None = None


def load_ground_truth(scene_dir: Path) -> dict[int, list[GroundTruthInstance]]:
    """BOP ground truth of a scene folder (for evaluation and training, never for building).

    Returns:
        im_id → its instances in gt_idx order.

    Raises:
        CaptureError: scene_gt.json missing or malformed.
    """
    scene_dir = Path(scene_dir)
    gt = read_json_file(scene_dir / "scene_gt.json")
    info = read_json_file(scene_dir / "scene_gt_info.json") if (scene_dir / "scene_gt_info.json").is_file() else {}
    if not isinstance(gt, dict):
        raise CaptureError(f"{scene_dir / 'scene_gt.json'}: expected {{im_id: [instances]}}")
    out: dict[int, list[GroundTruthInstance]] = {}
    for im_id, instances in gt.items():
        rows, counts = [], {}  # type: list[GroundTruthInstance], dict[int, int]
        for gt_idx, inst in enumerate(instances):
            try:
                T = np.eye(4)
                T[:3, :3] = np.asarray(inst["cam_R_m2c"], float).reshape(3, 3)
                T[:3, 3] = np.asarray(inst["cam_t_m2c"], float).reshape(3) / 1000.0
                obj_id = int(inst["obj_id"])
            except (KeyError, TypeError, ValueError):
                raise CaptureError(f"{scene_dir / 'scene_gt.json'}: image {im_id} instance {gt_idx} "
                                   "is malformed") from None
            extra = info.get(im_id, []) if isinstance(info, dict) else []
            extra = extra[gt_idx] if gt_idx < len(extra) else {}
            counts[obj_id] = counts.get(obj_id, 0) + 1
            rows.append(GroundTruthInstance(obj_id, instance_key(obj_id, counts[obj_id] - 1), T,
                                            extra.get("visib_fract"), extra.get("px_count_all")))
        out[int(im_id)] = rows
    return out


# ---------------------------------------------------------------------------- datasets (eval, training)


def is_capture(path: Path) -> bool:
    """Whether path is a capture folder (it has a scene_camera.json)."""
    return (Path(path) / "scene_camera.json").is_file()


def capture_folders(paths: list[Path]) -> list[Path]:
    """The captures that paths name: each a capture folder, or a folder of capture folders (a BOP
    split, e.g. test/), in natural order.

    Raises:
        CaptureError: a path that is neither.
    """
    found: list[Path] = []
    for path in map(Path, paths):
        if is_capture(path):
            found.append(path)
            continue
        if not path.is_dir():
            raise CaptureError(f"{path}: capture directory not found")
        inside = sorted((d for d in path.iterdir() if d.is_dir() and is_capture(d)), key=lambda d: natural_key(d.name))
        if not inside:
            raise CaptureError(f"{path}: neither a capture (no scene_camera.json) nor a folder of captures")
        found += inside
    return found


def natural_key(name: str) -> list:
    """Sort key: "frame_2" before "frame_10"."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def find_split(dataset: Path, split: str | None = None) -> Path:
    """The folder of scene folders: DATASET/<split> when given, else the first DATASET/test* folder."""
    dataset = Path(dataset)
    if not dataset.is_dir():
        raise CaptureError(f"{dataset}: dataset directory not found")
    if split:
        if not (dataset / split).is_dir():
            raise CaptureError(f"{dataset / split}: split folder not found")
        return dataset / split
    for candidate in sorted(dataset.iterdir()):
        if candidate.is_dir() and candidate.name.startswith("test"):
            return candidate
    raise CaptureError(f"{dataset}: no test*/ split folder of BOP scenes")


def list_scenes(split_dir: Path, only: tuple[str, ...] = (), limit: int | None = None) -> list[Path]:
    """Scene folders (with scene_gt.json) of a split, sorted; `only` picks scenes by name ("1" or "000001")."""
    scenes = sorted(p for p in split_dir.iterdir() if p.is_dir() and (p / "scene_gt.json").is_file())
    if only:
        wanted = {s.zfill(6) for s in only}
        scenes = [p for p in scenes if p.name in wanted or p.name.lstrip("0") in only]
    if not scenes:
        raise CaptureError(f"{split_dir}: no scene folders with scene_gt.json"
                           + (f" among {list(only)}" if only else ""))
    return scenes[:limit] if limit else scenes


class GroundTruthModels:
    """GT models of a BOP dataset (models/obj_XXXXXX.ply in mm → metres), with their diameters [m].

    Args:
        need_info: require models/models_info.json (the diameters) now, so that bad input fails
            before any work.
    """

    def __init__(self, dataset: Path, need_info: bool = True):
        self.folder = Path(dataset) / "models"
        self._info_path = self.folder / "models_info.json"
        self._info: dict | None = None
        self._meshes: dict[int, object] = {}
        if need_info:
            self._read_info()

    def _read_info(self) -> dict:
        if self._info is None:
            if not self._info_path.is_file():
                raise CaptureError(f"{self._info_path}: file not found (the GT models are needed for scoring)")
            info = read_json_file(self._info_path)
            if not isinstance(info, dict):
                raise CaptureError(f"{self._info_path}: expected {{obj_id: {{diameter: mm, ...}}}}")
            self._info = info
        return self._info

    def mesh(self, obj_id: int):
        """The trimesh.Trimesh of obj_id in metres (loaded once; copy before changing it)."""
        import trimesh

        if obj_id not in self._meshes:
            path = self.folder / f"obj_{obj_id:06d}.ply"
            if not path.is_file():
                raise CaptureError(f"{path}: GT model not found")
            self._meshes[obj_id] = trimesh.load(path, force="mesh", process=False).apply_scale(0.001)
        return self._meshes[obj_id]

    def bbox_centre(self, obj_id: int) -> np.ndarray:
        """(3,) centre of the model's bounding box from models_info.json (min_*, size_*) [m], model frame."""
        entry = self._read_info().get(str(obj_id))
        if not isinstance(entry, dict):
            raise CaptureError(f"{self._info_path}: no entry for object {obj_id}")
        where = str(obj_id)
        lo = [json_number(self._info_path, f"{where}.min_{a}", entry.get(f"min_{a}")) for a in "xyz"]
        size = [json_number(self._info_path, f"{where}.size_{a}", entry.get(f"size_{a}"), low=0.0) for a in "xyz"]
        return (np.array(lo) + np.array(size) / 2) / 1000.0

    def diameter(self, obj_id: int) -> float:
        """The model's diameter from models_info.json [m]."""
        entry = self._read_info().get(str(obj_id))
        if not isinstance(entry, dict) or "diameter" not in entry:
            raise CaptureError(f"{self._info_path}: no diameter for object {obj_id}")
        return json_number(self._info_path, f"{obj_id}.diameter", entry["diameter"], low=0.0) / 1000.0


# ---------------------------------------------------------------------------- writing (synth)


def write_bop_scene(
    scene_dir: Path,
    views: list[dict],
    objects: dict[int, dict] | None = None,
    depth_scale: float = 0.1,
) -> None:
    """Write a BOP scene folder.

    Args:
        scene_dir: target folder (created).
        views: per view a dict with im_id, rgb (H, W, 3) uint8, depth (H, W) [m], K (3, 3),
            T_world_cam (4, 4) or None, and instances: list of dicts with obj_id, mask_visib and
            mask (amodal) (H, W) bool, optionally px_count_all (the amodal pixels the image border cuts
            off included), T_cam_obj (4, 4, metres; None or absent: no pose is written).
        objects: obj_id → capture.json fields (name, density, parent, ...).
        depth_scale: PNG value × depth_scale = millimetres.
    """
    scene_dir = Path(scene_dir)
    amodal = any("mask" in inst for view in views for inst in view["instances"])
    for sub in ("rgb", "depth", "mask_visib") + (("mask",) if amodal else ()):
        (scene_dir / sub).mkdir(parents=True, exist_ok=True)
    cameras: dict[str, dict] = {}
    gts: dict[str, list] = {}
    gt_infos: dict[str, list] = {}
    for view in views:
        im_id = int(view["im_id"])
        _write_view_images(scene_dir, im_id, view, depth_scale)
        cameras[str(im_id)] = _camera_entry(view, depth_scale)
        gts[str(im_id)], gt_infos[str(im_id)] = [], []
        for gt_idx, inst in enumerate(view["instances"]):
            gt, gt_info = _write_instance(scene_dir, im_id, gt_idx, inst, view["depth"])
            gts[str(im_id)].append(gt)
            gt_infos[str(im_id)].append(gt_info)
    (scene_dir / "scene_camera.json").write_text(json.dumps(cameras, indent=2))
    (scene_dir / "scene_gt.json").write_text(json.dumps(gts, indent=2))
    (scene_dir / "scene_gt_info.json").write_text(json.dumps(gt_infos, indent=2))
    if objects:
        (scene_dir / "capture.json").write_text(
            json.dumps({"objects": {str(k): v for k, v in objects.items()}}, indent=2)
        )


def _write_view_images(scene_dir: Path, im_id: int, view: dict, depth_scale: float) -> None:
    """rgb/<im_id>.png and depth/<im_id>.png (uint16, value × depth_scale = mm) of one view."""
    from PIL import Image

    Image.fromarray(view["rgb"]).save(scene_dir / "rgb" / f"{im_id:06d}.png", compress_level=PNG_LEVEL)
    depth_png = np.round(np.asarray(view["depth"]) * 1000.0 / depth_scale)
    depth_png = np.clip(depth_png, 0, SATURATED_DEPTH - 1).astype(np.uint16)
    Image.fromarray(depth_png).save(scene_dir / "depth" / f"{im_id:06d}.png", compress_level=PNG_LEVEL)


def _camera_entry(view: dict, depth_scale: float) -> dict:
    """The scene_camera.json entry of one view: cam_K [px], depth_scale and, with extrinsics, the
    world → camera cam_R_w2c and cam_t_w2c [mm]."""
    cam = {"cam_K": np.asarray(view["K"]).reshape(-1).tolist(), "depth_scale": depth_scale}
    if view.get("T_world_cam") is not None:
        T_cam_world = np.linalg.inv(view["T_world_cam"])
        cam["cam_R_w2c"] = T_cam_world[:3, :3].reshape(-1).tolist()
        cam["cam_t_w2c"] = (T_cam_world[:3, 3] * 1000.0).tolist()
    return cam


def _write_instance(scene_dir: Path, im_id: int, gt_idx: int, inst: dict, depth) -> tuple[dict, dict]:
    """Write the visible and amodal masks of one instance of a view; return its scene_gt.json entry
    (cam_R_m2c, cam_t_m2c [mm], obj_id) and its scene_gt_info.json entry (boxes [px], pixel counts).

    Args:
        depth: the view's (H, W) depth [m] (0 = no measurement).
    """
    from PIL import Image

    visib = np.asarray(inst["mask_visib"], dtype=bool)
    Image.fromarray(visib.astype(np.uint8) * 255).save(
        scene_dir / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png", compress_level=PNG_LEVEL)
    gt: dict = {"obj_id": int(inst["obj_id"])}
    if inst.get("T_cam_obj") is not None:  # an imported capture knows no poses
        T = np.asarray(inst["T_cam_obj"])
        gt = {"cam_R_m2c": T[:3, :3].reshape(-1).tolist(), "cam_t_m2c": (T[:3, 3] * 1000.0).tolist(), **gt}
    n_vis = int(visib.sum())
    visible = {"bbox_visib": _bbox(visib), "px_count_valid": int((visib & (np.asarray(depth) > 0)).sum()),
               "px_count_visib": n_vis}
    if "mask" not in inst:  # a real capture knows no amodal mask
        return gt, visible
    amodal = np.asarray(inst["mask"], dtype=bool)
    Image.fromarray(amodal.astype(np.uint8) * 255).save(
        scene_dir / "mask" / f"{im_id:06d}_{gt_idx:06d}.png", compress_level=PNG_LEVEL)
    n_all = max(int(inst.get("px_count_all") or 0), int(amodal.sum()))  # beyond the image border too (BOP)
    gt_info = {"bbox_obj": _bbox(amodal), "bbox_visib": visible["bbox_visib"], "px_count_all": n_all,
               "px_count_valid": visible["px_count_valid"], "px_count_visib": n_vis,
               "visib_fract": float(n_vis / n_all) if n_all else 0.0}
    return gt, gt_info


def write_bop_model(models_dir: Path, obj_id: int, mesh, vertex_colours: np.ndarray | None = None) -> dict:
    """Write models/obj_XXXXXX.ply of a trimesh.Trimesh in metres (BOP stores millimetres).

    Returns:
        its models_info.json entry [mm]: diameter (largest vertex distance), min_*, size_*.
    """
    import trimesh
    from scipy.spatial.distance import pdist

    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    mesh_mm = mesh.copy()
    mesh_mm.apply_scale(1000.0)
    if vertex_colours is not None:
        mesh_mm.visual = trimesh.visual.ColorVisuals(mesh_mm, vertex_colors=vertex_colours)
    mesh_mm.export(models_dir / f"obj_{obj_id:06d}.ply")
    lo, size = mesh_mm.bounds[0], mesh_mm.extents
    return {"diameter": float(pdist(mesh_mm.convex_hull.vertices).max()), "min_x": float(lo[0]), "min_y": float(lo[1]),
            "min_z": float(lo[2]), "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2])}


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
