"""Read and write captures (DESIGN §4): BOP scene folders and label-image captures.

Every unit conversion from BOP millimetres to metres happens here and nowhere else.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from real2sim.errors import CaptureError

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
    density: float | None = None
    friction: float | None = None
    static: bool = False
    parent: str | None = None
    joint: dict | None = None


@dataclasses.dataclass
class Capture:
    root: Path
    name: str
    views: list[View]
    objects: dict[str, ObjectInfo]
    skipped: dict[str, tuple[str, str]] = dataclasses.field(default_factory=dict)
    """Objects of the capture that no view shows with valid depth: key → (name, reason)."""

    @property
    def multi_view(self) -> bool:
        return len(self.views) > 1


def sanitize_name(name: str) -> str:
    """A name safe for files, XML and USD prims: [A-Za-z0-9_], not starting with a digit."""
    clean = re.sub(r"[^A-Za-z0-9_]", "_", name.strip()) or "object"
    if clean[0].isdigit():
        clean = "_" + clean
    return clean


def _read_json(path: Path) -> object:
    if not path.is_file():
        raise CaptureError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{path}: not readable JSON ({exc})") from None


def _read_image(path: Path) -> np.ndarray:
    from PIL import Image

    if not path.is_file():
        raise CaptureError(f"{path}: file not found")
    try:
        with Image.open(path) as im:
            im.load()
            return np.array(im)
    except Exception as exc:  # PIL raises many types for corrupt files
        raise CaptureError(f"{path}: unreadable image ({type(exc).__name__})") from None


def _find_image(folder: Path, im_id: int) -> Path:
    stem = f"{im_id:06d}"
    for suffix in IMAGE_SUFFIXES:
        path = folder / f"{stem}{suffix}"
        if path.is_file():
            return path
    raise CaptureError(f"{folder / (stem + '.png')}: file not found")


def _parse_camera(path: Path, im_id: str, entry: object) -> tuple[np.ndarray, float, np.ndarray | None]:
    if not isinstance(entry, dict) or "cam_K" not in entry:
        raise CaptureError(f"{path}: view {im_id} has no intrinsics (cam_K)")
    try:
        K = np.asarray(entry["cam_K"], dtype=float).reshape(3, 3)
        depth_scale = float(entry.get("depth_scale", 1.0))
    except (TypeError, ValueError):
        raise CaptureError(f"{path}: view {im_id}: cam_K must be 9 numbers") from None
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CaptureError(f"{path}: view {im_id}: focal lengths in cam_K must be positive")
    if depth_scale <= 0:
        raise CaptureError(f"{path}: view {im_id}: depth_scale must be positive, got {depth_scale}")
    T_world_cam = None
    if "cam_R_w2c" in entry and "cam_t_w2c" in entry:
        try:
            R = np.asarray(entry["cam_R_w2c"], dtype=float).reshape(3, 3)
            t = np.asarray(entry["cam_t_w2c"], dtype=float).reshape(3) / 1000.0
        except (TypeError, ValueError):
            raise CaptureError(f"{path}: view {im_id}: cam_R_w2c / cam_t_w2c must be 9 / 3 numbers") from None
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = R
        T_cam_world[:3, 3] = t
        T_world_cam = np.linalg.inv(T_cam_world)
    return K, depth_scale, T_world_cam


def _read_depth(path: Path, depth_scale: float, max_depth: float) -> np.ndarray:
    raw = _read_image(path)
    if raw.ndim != 2:
        raise CaptureError(f"{path}: depth must be a single-channel image, got shape {raw.shape}")
    if not np.issubdtype(raw.dtype, np.integer):
        raise CaptureError(f"{path}: depth must be an integer image (uint16), got {raw.dtype}")
    depth = raw.astype(np.float32) * (depth_scale / 1000.0)
    invalid = (raw == 0) | (raw >= SATURATED_DEPTH) | (depth > max_depth)
    depth[invalid] = 0.0
    return depth


def _binary_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    mask = _read_image(path)
    if mask.ndim == 3:
        mask = mask[..., 0]
    if mask.shape != shape:
        raise CaptureError(f"{path}: mask size {mask.shape[1]}x{mask.shape[0]} != rgb size {shape[1]}x{shape[0]}")
    return mask > 0


def _read_capture_json(root: Path) -> dict:
    path = root / "capture.json"
    if not path.exists():
        return {}
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("objects", {}), dict):
        raise CaptureError(f"{path}: expected {{\"objects\": {{\"<obj_id>\": {{...}}}}}}")
    return data


def im_ids_in(cameras: dict) -> list[int]:
    """Sorted integer image ids of a scene_camera.json mapping (ValueError if one is not an integer)."""
    return sorted(int(k) for k in cameras)


def load_capture(root: Path, max_depth: float = 5.0, im_ids: list[int] | None = None) -> Capture:
    """Read a capture directory (a BOP scene folder or a label-image capture).

    Args:
        im_ids: read only these views (default: all), e.g. one image of a BOP test scene.

    Raises:
        CaptureError: naming the file and the problem.
    """
    root = Path(root)
    if not root.is_dir():
        raise CaptureError(f"{root}: capture directory not found")
    camera_path = root / "scene_camera.json"
    cameras = _read_json(camera_path)
    if not isinstance(cameras, dict) or not cameras:
        raise CaptureError(f"{camera_path}: no views")
    bop = (root / "mask_visib").is_dir()
    if not bop and not (root / "labels").is_dir():
        raise CaptureError(f"{root}: no masks (expected mask_visib/ with scene_gt.json, or labels/)")
    scene_gt = _read_json(root / "scene_gt.json") if bop else {}
    meta = _read_capture_json(root).get("objects", {})

    try:
        requested, im_ids = im_ids, im_ids_in(cameras)
        if requested is not None:
            missing = sorted(set(requested) - set(im_ids))
            if missing:
                raise CaptureError(f"{camera_path}: no view {missing[0]}")
            im_ids = sorted(requested)
    except ValueError:
        raise CaptureError(f"{camera_path}: image ids must be integers") from None
    views: list[View] = []
    seen_keys: dict[str, int] = {}
    for im_id in im_ids:
        K, depth_scale, T_world_cam = _parse_camera(camera_path, str(im_id), cameras[str(im_id)])
        rgb_path = _find_image(root / "rgb", im_id)
        rgb = _read_image(rgb_path)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        rgb = np.ascontiguousarray(rgb[..., :3]).astype(np.uint8)
        shape = rgb.shape[:2]
        depth_path = _find_image(root / "depth", im_id)
        depth = _read_depth(depth_path, depth_scale, max_depth)
        if depth.shape != shape:
            raise CaptureError(
                f"{depth_path}: depth size {depth.shape[1]}x{depth.shape[0]} != rgb size {shape[1]}x{shape[0]}"
            )
        masks: dict[str, np.ndarray] = {}
        mask_files: dict[str, Path] = {}
        if bop:
            instances = scene_gt.get(str(im_id)) if isinstance(scene_gt, dict) else None
            if not isinstance(instances, list):
                raise CaptureError(f"{root / 'scene_gt.json'}: no entry for image {im_id}")
            per_obj_count: dict[int, int] = {}
            for gt_idx, inst in enumerate(instances):
                try:
                    obj_id = int(inst["obj_id"])
                except (KeyError, TypeError, ValueError):
                    raise CaptureError(f"{root / 'scene_gt.json'}: image {im_id} instance {gt_idx} has no obj_id") from None
                n = per_obj_count.get(obj_id, 0)
                per_obj_count[obj_id] = n + 1
                key = str(obj_id) if n == 0 else f"{obj_id}_{n}"
                path = root / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png"
                masks[key] = _binary_mask(path, shape)
                mask_files[key] = path
                seen_keys[key] = obj_id
        else:
            path = _find_image(root / "labels", im_id)
            labels = _read_image(path)
            if labels.ndim == 3:
                labels = labels[..., 0]
            if labels.shape != shape:
                raise CaptureError(f"{path}: label size {labels.shape[1]}x{labels.shape[0]} != rgb size {shape[1]}x{shape[0]}")
            for value in np.unique(labels):
                if value == 0:
                    continue
                key = str(int(value))
                masks[key] = labels == value
                mask_files[key] = path
                seen_keys[key] = int(value)
        views.append(View(im_id, rgb, depth, K, T_world_cam, masks, mask_files, depth_path))

    if len(views) > 1:
        for view in views:
            if view.T_world_cam is None:
                raise CaptureError(
                    f"{camera_path}: {len(views)} views but view {view.im_id} has no extrinsics (cam_R_w2c, cam_t_w2c)"
                )
    objects: dict[str, ObjectInfo] = {}
    for key, obj_id in sorted(seen_keys.items(), key=lambda kv: (kv[1], kv[0])):
        info = meta.get(key, meta.get(str(obj_id), {}))
        if not isinstance(info, dict):
            raise CaptureError(f"{root / 'capture.json'}: objects.{key} must be an object")
        name = str(info.get("name") or f"obj_{obj_id}")
        if "_" in key and key not in meta:
            name = f"{name}_{key.split('_')[1]}"
        parent = info.get("parent")
        objects[key] = ObjectInfo(
            key=key,
            id=obj_id,
            name=name,
            density=_positive(info, "density", root),
            friction=_positive(info, "friction", root),
            static=bool(info.get("static", False)),
            parent=str(parent) if parent is not None else None,
            joint=info.get("joint"),
        )
    skipped = _check_objects(root, views, objects)
    return Capture(root=root, name=root.name, views=views, objects=objects, skipped=skipped)


def _positive(info: dict, field: str, root: Path) -> float | None:
    if info.get(field) is None:
        return None
    try:
        value = float(info[field])
    except (TypeError, ValueError):
        value = -1.0
    if value <= 0:
        raise CaptureError(f"{root / 'capture.json'}: {field} must be a positive number, got {info[field]!r}")
    return value


def _check_objects(root: Path, views: list[View], objects: dict[str, ObjectInfo]) -> dict[str, tuple[str, str]]:
    """Drop (and return) objects no view shows with valid depth; the rest must be consistent.

    BOP datasets list fully occluded instances too, so one unseen object is reported, not fatal.
    """
    if not objects:
        raise CaptureError(f"{root}: no labelled objects in any mask")
    skipped = {}
    for key, info in list(objects.items()):
        files = [v.mask_files[key] for v in views if key in v.masks]
        if not any(v.masks[key].any() for v in views if key in v.masks):
            skipped[key] = (info.name, f"{files[0]}: empty mask for object {key}")
        elif not any((v.masks[key] & (v.depth > 0)).any() for v in views if key in v.masks):
            skipped[key] = (info.name, f"{files[0]}: mask of object {key} has no valid depth")
    if len(skipped) == len(objects):
        raise CaptureError(next(iter(skipped.values()))[1] + " (no object is visible with valid depth)")
    for key, info in objects.items():
        if info.parent is not None and info.parent not in objects:
            raise CaptureError(
                f"{root / 'capture.json'}: objects.{key}.parent {info.parent!r} is not an object of the capture"
            )
    for key in skipped:
        del objects[key]
    return skipped


def load_ground_truth(scene_dir: Path) -> dict[int, list[dict]]:
    """BOP ground truth of a scene folder (for evaluation, never for building).

    Returns:
        im_id → per gt_idx {obj_id, T_cam_obj (4, 4) metres, visib_fract, px_count_all (None when
        scene_gt_info.json lacks them)}.

    Raises:
        CaptureError: scene_gt.json missing or malformed.
    """
    scene_dir = Path(scene_dir)
    gt = _read_json(scene_dir / "scene_gt.json")
    info = _read_json(scene_dir / "scene_gt_info.json") if (scene_dir / "scene_gt_info.json").is_file() else {}
    if not isinstance(gt, dict):
        raise CaptureError(f"{scene_dir / 'scene_gt.json'}: expected {{im_id: [instances]}}")
    out: dict[int, list[dict]] = {}
    for im_id, instances in gt.items():
        rows = []
        for gt_idx, inst in enumerate(instances):
            try:
                T = np.eye(4)
                T[:3, :3] = np.asarray(inst["cam_R_m2c"], float).reshape(3, 3)
                T[:3, 3] = np.asarray(inst["cam_t_m2c"], float).reshape(3) / 1000.0
                obj_id = int(inst["obj_id"])
            except (KeyError, TypeError, ValueError):
                raise CaptureError(f"{scene_dir / 'scene_gt.json'}: image {im_id} instance {gt_idx} is malformed") from None
            extra = info.get(im_id, []) if isinstance(info, dict) else []
            extra = extra[gt_idx] if gt_idx < len(extra) else {}
            rows.append({"obj_id": obj_id, "T_cam_obj": T, "visib_fract": extra.get("visib_fract"),
                         "px_count_all": extra.get("px_count_all")})
        out[int(im_id)] = rows
    return out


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
            mask (amodal) (H, W) bool, T_cam_obj (4, 4, metres).
        objects: obj_id → capture.json fields (name, density, parent, ...).
        depth_scale: PNG value × depth_scale = millimetres.
    """
    from PIL import Image

    scene_dir = Path(scene_dir)
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene_dir / sub).mkdir(parents=True, exist_ok=True)
    cameras, gts, gt_infos = {}, {}, {}
    for view in views:
        im_id = int(view["im_id"])
        Image.fromarray(view["rgb"]).save(scene_dir / "rgb" / f"{im_id:06d}.png", compress_level=PNG_LEVEL)
        depth_png = np.round(np.asarray(view["depth"]) * 1000.0 / depth_scale)
        depth_png = np.clip(depth_png, 0, SATURATED_DEPTH - 1).astype(np.uint16)
        Image.fromarray(depth_png).save(scene_dir / "depth" / f"{im_id:06d}.png", compress_level=PNG_LEVEL)
        cam = {"cam_K": np.asarray(view["K"]).reshape(-1).tolist(), "depth_scale": depth_scale}
        if view.get("T_world_cam") is not None:
            T_cam_world = np.linalg.inv(view["T_world_cam"])
            cam["cam_R_w2c"] = T_cam_world[:3, :3].reshape(-1).tolist()
            cam["cam_t_w2c"] = (T_cam_world[:3, 3] * 1000.0).tolist()
        cameras[str(im_id)] = cam
        gts[str(im_id)], gt_infos[str(im_id)] = [], []
        for gt_idx, inst in enumerate(view["instances"]):
            visib = np.asarray(inst["mask_visib"], dtype=bool)
            amodal = np.asarray(inst.get("mask", visib), dtype=bool)
            Image.fromarray(visib.astype(np.uint8) * 255).save(scene_dir / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png", compress_level=PNG_LEVEL)
            Image.fromarray(amodal.astype(np.uint8) * 255).save(scene_dir / "mask" / f"{im_id:06d}_{gt_idx:06d}.png", compress_level=PNG_LEVEL)
            T = np.asarray(inst["T_cam_obj"])
            gts[str(im_id)].append(
                {
                    "cam_R_m2c": T[:3, :3].reshape(-1).tolist(),
                    "cam_t_m2c": (T[:3, 3] * 1000.0).tolist(),
                    "obj_id": int(inst["obj_id"]),
                }
            )
            n_all, n_vis = int(amodal.sum()), int(visib.sum())
            gt_infos[str(im_id)].append(
                {
                    "bbox_obj": _bbox(amodal),
                    "bbox_visib": _bbox(visib),
                    "px_count_all": n_all,
                    "px_count_valid": int((visib & (np.asarray(view["depth"]) > 0)).sum()),
                    "px_count_visib": n_vis,
                    "visib_fract": float(n_vis / n_all) if n_all else 0.0,
                }
            )
    (scene_dir / "scene_camera.json").write_text(json.dumps(cameras, indent=2))
    (scene_dir / "scene_gt.json").write_text(json.dumps(gts, indent=2))
    (scene_dir / "scene_gt_info.json").write_text(json.dumps(gt_infos, indent=2))
    if objects:
        (scene_dir / "capture.json").write_text(
            json.dumps({"objects": {str(k): v for k, v in objects.items()}}, indent=2)
        )


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
