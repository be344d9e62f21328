"""`real2sim import` and `real2sim segment`: a capture as a sensor wrote it → a BOP capture.

Read the frames (sources.py) → find each view's support and objects (segment.py) → register views
without extrinsics (register.py) → one identity per object across views, by the overlap of their
footprints on the support → write a BOP scene folder (rgb/, depth/, mask_visib/, scene_camera.json,
scene_gt.json without poses, capture.json), with `segmentation/<view>.png` pictures of the masks and
`import.json` (what was found, how well the views registered), atomically.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from real2sim.capture import read_capture_json, read_scene_camera, write_bop_scene
from real2sim.config import ImportConfig, SegmentCommandConfig, SegmentConfig
from real2sim.errors import CaptureError, OutputError
from real2sim.geometry.pointmap import backproject
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.frames import RawCapture, RawView
from real2sim.ingest.register import Registration, ViewCloud, register_views, support_frame
from real2sim.ingest.segment import Segmentation, segment_view
from real2sim.ingest.sources import read_source
from real2sim.outdir import Staging, write_json

FOOTPRINT_CELL = 0.005
"""Grid of the footprint overlap that gives one identity per object across views [m]."""
MIN_FOOTPRINT_IOU = 0.25
"""Two views' objects whose footprints on the support overlap less than this are different objects."""
DEPTH_SCALE = 0.1
"""Depth PNG unit of the written capture [mm] (up to 6.5 m; 1 mm when --max-depth is beyond)."""

SUPPORT_MARGIN = 0.1
"""Registration also aligns the support this far around the objects [m] (it holds the views' tilt)."""

Log = Callable[[str], None]


@dataclasses.dataclass
class ImportResult:
    """What `import_capture` wrote and found."""

    out: Path
    views: int
    objects: int
    masks: str
    """"given" (the source's masks) or "segmented" (from the depth)."""
    registration: Registration | None
    report: dict


def import_capture(config: ImportConfig, log: Log = lambda _: None) -> ImportResult:
    """Read `config.source`, segment and register what it lacks, and write a BOP capture at `config.out`.

    Raises:
        CaptureError: bad input, no support, nothing found, a view that does not register.
        OutputError: `config.out` exists and is not empty, or is the source or inside it.
    """
    config.check()
    out = _check_out(Path(config.out), Path(config.source))
    raw = read_source(config.source, tuple(config.frames), config.max_views, config.max_depth)
    log(f"read {len(raw.views)} of {raw.frame_count} frames ({raw.kind}) from {raw.source}")
    given_masks = all(view.masks is not None for view in raw.views)
    unregistered = len(raw.views) > 1 and any(view.T_world_cam is None for view in raw.views)
    segmentations: list[Segmentation | None] = [None] * len(raw.views)
    if not given_masks or unregistered:  # the support plane (registration) or the masks (segmentation)
        segmentations = [_segment(view, config.segment, log) for view in raw.views]
    registration = None
    if unregistered:
        log(f"registering {len(raw.views)} views (support plane, FPFH + RANSAC, ICP)")
        registration = _register(raw, segmentations, config)  # type: ignore[arg-type]
        for view, T in zip(raw.views, registration.T_world_cam, strict=True):
            view.T_world_cam = T
    if given_masks:
        per_view, objects = _given_objects(raw)
    else:
        per_view = _identify(raw.views, segmentations)  # type: ignore[arg-type]
        objects = {obj_id: {"name": f"object_{obj_id}"} for obj_id in sorted({k for v in per_view for k in v})}
    if not objects:
        raise CaptureError(f"{raw.source}: no objects found standing on the support in any view "
                           "(give masks in masks/, see the README)")
    report = _report(raw, segmentations, registration, per_view, objects, given_masks)
    with Staging(out) as staging:
        _write(staging.path, raw, per_view, objects, segmentations, report, config.max_depth)
        staging.commit()
    log(f"wrote {out}: {len(raw.views)} views, {len(objects)} objects "
        f"({'given masks' if given_masks else 'masks from the depth'}); pictures in {out / 'segmentation'}")
    return ImportResult(out, len(raw.views), len(objects), "given" if given_masks else "segmented",
                        registration, report)


def segment_capture(config: SegmentCommandConfig, log: Log = lambda _: None) -> ImportResult:
    """Segment a BOP capture without masks in place: only new files are added to it (mask_visib/,
    scene_gt.json, scene_gt_info.json, segmentation/, import.json and capture.json when it has none).

    Raises:
        CaptureError: not a BOP capture, it already has masks, or several views without extrinsics.
        OutputError: the capture folder is not writable.
    """
    config.check()
    root = Path(config.capture)
    if not (root / "scene_camera.json").is_file():
        raise CaptureError(f"{root}: not a BOP capture (no scene_camera.json); for a folder of RGB-D frames "
                           f"use `real2sim import {root} --out CAPTURE`")
    existing = [name for name in ("mask_visib", "labels", "scene_gt.json", "scene_gt_info.json", "segmentation",
                                  "import.json") if os.path.lexists(root / name)]
    if existing:
        raise CaptureError(f"{root / existing[0]}: the capture already has masks or a segmentation; "
                           "remove it to segment again (nothing was changed)")
    cameras = read_scene_camera(root)
    if len(cameras) > 1 and any(not isinstance(c, dict) or "cam_R_w2c" not in c for c in cameras.values()):
        raise CaptureError(f"{root / 'scene_camera.json'}: several views without extrinsics; "
                           f"`real2sim import {root} --out CAPTURE` registers them into a new capture")
    staging_root = root.parent / f".{root.name}.segment-{os.getpid()}"
    try:
        result = import_capture(ImportConfig(source=root, out=staging_root, frames=(), max_views=1 << 30,
                                             max_depth=config.max_depth, segment=config.segment), log)
        added = ["mask_visib", "scene_gt.json", "scene_gt_info.json", "segmentation", "import.json"]
        if not (root / "capture.json").exists():
            added.append("capture.json")
        for name in added:
            os.replace(staging_root / name, root / name)
    except PermissionError as exc:
        raise OutputError(f"{root}: cannot add the masks ({exc.strerror})") from None
    finally:
        shutil.rmtree(staging_root, ignore_errors=True)
    result.out = root
    log(f"added masks of {result.objects} objects to {root}; pictures in {root / 'segmentation'}")
    return result


def _given_objects(raw: RawCapture) -> tuple[list[dict[int, np.ndarray]], dict[int, dict]]:
    """Object id → mask per view, and id → capture.json entry, of masks the source gave. A BOP
    source keeps its object ids and its capture.json entries; named masks are numbered in name order
    and keep their names."""
    names = sorted({name for view in raw.views for name in view.masks or {}})
    numbered = all(name.isdigit() for name in names)
    ids = {name: int(name) if numbered else i + 1 for i, name in enumerate(names)}
    meta = read_capture_json(raw.source).get("objects", {}) if raw.kind == "bop" else {}
    objects = {ids[name]: meta.get(name) or {"name": f"object_{name}" if numbered else name} for name in names}
    per_view = [{ids[name]: mask for name, mask in (view.masks or {}).items()} for view in raw.views]
    return per_view, objects


def _check_out(out: Path, source: Path) -> Path:
    out = Path(os.path.abspath(out))
    src = Path(os.path.abspath(source))
    if out == src or src in out.parents or out in src.parents:
        raise OutputError(f"{out}: is the source, inside it or holds it; choose another --out "
                          "(the source is never changed)")
    if os.path.lexists(out) and (not out.is_dir() or out.is_symlink() or any(out.iterdir())):
        raise OutputError(f"{out}: exists and is not empty; choose another --out (nothing is replaced)")
    return out


def _segment(view: RawView, config: SegmentConfig, log: Log) -> Segmentation:
    where = str(view.depth_file or view.name)
    segmentation = segment_view(view.rgb, view.depth, view.K, config, where=where)
    found = len(view.masks) if view.masks is not None else len(segmentation.masks)
    log(f"view {view.name}: {found} objects" + (" (given masks)" if view.masks is not None else " on the support")
        + (f"; dropped {len(segmentation.dropped)} clusters" if segmentation.dropped else ""))
    return segmentation


def _object_masks(view: RawView, segmentation: Segmentation) -> list[np.ndarray]:
    return list(view.masks.values()) if view.masks is not None else segmentation.masks


def _register(raw: RawCapture, segmentations: list[Segmentation], config: ImportConfig) -> Registration:
    clouds = []
    for view, segmentation in zip(raw.views, segmentations, strict=True):
        labels = np.full(view.depth.shape, -1)
        for i, mask in enumerate(_object_masks(view, segmentation)):
            labels[mask] = i
        chosen = (labels >= 0) & (view.depth > 0)
        points = backproject(view.depth, view.K)[chosen].astype(np.float64)
        if len(points) < 50:
            raise CaptureError(f"{view.depth_file or view.name}: too few object points to register this view")
        T_support_cam = support_frame(segmentation.plane, np.median(points, axis=0))
        objects = transform_points(T_support_cam, points)
        table = segmentation.support_pixels & (view.depth > 0)
        table_points = transform_points(T_support_cam, backproject(view.depth, view.K)[table].astype(np.float64))
        lo, hi = objects[:, :2].min(axis=0) - SUPPORT_MARGIN, objects[:, :2].max(axis=0) + SUPPORT_MARGIN
        near = np.all((table_points[:, :2] >= lo) & (table_points[:, :2] <= hi), axis=1)
        clouds.append(ViewCloud(objects, view.rgb[chosen] / 255.0, labels[chosen], table_points[near],
                                view.rgb[table][near] / 255.0, T_support_cam, view.depth, view.K))
    return register_views(clouds, config.register, [view.name for view in raw.views])


def _footprint(view: RawView, mask: np.ndarray, T_support_world: np.ndarray) -> set[tuple[int, int]]:
    """The cells of the support grid under an object's convex footprint (its points seen from above)."""
    import cv2

    points = backproject(view.depth, view.K)[mask & (view.depth > 0)].astype(np.float64)
    if len(points) < 3:
        return set()
    T = T_support_world @ (view.T_world_cam if view.T_world_cam is not None else np.eye(4))
    xy = np.floor(transform_points(T, points)[:, :2] / FOOTPRINT_CELL).astype(np.int64)
    lo = xy.min(axis=0)
    hull = cv2.convexHull((xy - lo).astype(np.int32))
    grid = np.zeros(tuple((xy - lo).max(axis=0)[::-1] + 1), np.uint8)
    cv2.fillConvexPoly(grid, hull, 1)
    rows, cols = np.nonzero(grid)
    return {(int(c + lo[0]), int(r + lo[1])) for r, c in zip(rows, cols, strict=True)}


def _identify(views: list[RawView], segmentations: list[Segmentation]) -> list[dict[int, np.ndarray]]:
    """Object id → mask per view: one id for the masks of different views whose footprints on the
    support overlap (IoU ≥ MIN_FOOTPRINT_IOU), matched one to one (Hungarian)."""
    from scipy.optimize import linear_sum_assignment

    first = views[0].T_world_cam if views[0].T_world_cam is not None else np.eye(4)
    T_support_world = support_frame(segmentations[0].plane, np.zeros(3)) @ np.linalg.inv(first)
    known: dict[int, set] = {}
    out = []
    for view, segmentation in zip(views, segmentations, strict=True):
        prints = [_footprint(view, mask, T_support_world) for mask in segmentation.masks]
        ids = list(known)
        iou = np.array([[len(p & known[i]) / max(len(p | known[i]), 1) for i in ids] for p in prints]).reshape(
            len(prints), len(ids))
        assigned: dict[int, int] = {}
        if iou.size:
            for row, col in zip(*linear_sum_assignment(-iou), strict=True):
                if iou[row, col] >= MIN_FOOTPRINT_IOU:
                    assigned[int(row)] = ids[col]
        view_masks = {}
        for row, mask in enumerate(segmentation.masks):
            obj_id = assigned.get(row, max(known, default=0) + 1)
            known[obj_id] = known.get(obj_id, set()) | prints[row]
            view_masks[obj_id] = mask
        out.append(view_masks)
    return out


def _report(raw: RawCapture, segmentations: list[Segmentation | None], registration: Registration | None,
            per_view: list[dict[int, np.ndarray]], objects: dict[int, dict], given_masks: bool) -> dict:
    views = []
    for im_id, (view, segmentation, masks) in enumerate(zip(raw.views, segmentations, per_view, strict=True)):
        entry: dict = {"im_id": im_id, "frame": view.name, "depth_file": str(view.depth_file or ""),
                       "objects": sorted(masks)}
        if segmentation is not None:
            entry |= {"support_plane": segmentation.plane.tolist(), "dropped_clusters": segmentation.dropped}
        if registration is not None:
            entry["registration"] = {"fitness": registration.fitness[im_id], "rmse_m": registration.rmse[im_id],
                                     "conflict": registration.conflict[im_id], "method": registration.method[im_id]}
        views.append(entry)
    return {"source": str(raw.source), "kind": raw.kind, "frames_in_source": raw.frame_count,
            "masks": "given" if given_masks else "segmented", "registered": registration is not None,
            "objects": {str(k): v.get("name", f"obj_{k}") for k, v in objects.items()}, "views": views}


def _write(root: Path, raw: RawCapture, per_view: list[dict[int, np.ndarray]], objects: dict[int, dict],
           segmentations: list[Segmentation | None], report: dict, max_depth: float) -> None:
    multi = len(raw.views) > 1
    views = []
    for im_id, (view, masks) in enumerate(zip(raw.views, per_view, strict=True)):
        instances = [{"obj_id": obj_id, "mask_visib": mask} for obj_id, mask in sorted(masks.items())]
        views.append({"im_id": im_id, "rgb": view.rgb, "depth": view.depth, "K": view.K,
                      "T_world_cam": view.T_world_cam if multi else None, "instances": instances})
    depth_scale = DEPTH_SCALE if max_depth < 6.5 else 1.0  # 16 bits of 0.1 mm reach 6.5 m
    write_bop_scene(root, views, objects, depth_scale)
    pictures = root / "segmentation"
    pictures.mkdir()
    names = {obj_id: str(entry.get("name", f"obj_{obj_id}")) for obj_id, entry in objects.items()}
    for im_id, (view, masks, segmentation) in enumerate(zip(raw.views, per_view, segmentations, strict=True)):
        support = segmentation.support_pixels if segmentation is not None else np.zeros(view.depth.shape, bool)
        _picture(pictures / f"{im_id:06d}.png", view.rgb, masks, names, support)
    write_json(root / "import.json", report)


def _picture(path: Path, rgb: np.ndarray, masks: dict[int, np.ndarray], names: dict[int, str],
             support: np.ndarray) -> None:
    """The view with each mask tinted and outlined and labelled with its object's name, the support shaded."""
    import cv2
    from PIL import Image

    palette = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                        [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]], float)
    image = rgb.astype(float)
    image[support] = 0.7 * image[support] + 0.3 * np.array([40.0, 40.0, 160.0])
    for obj_id, mask in masks.items():
        image[mask] = 0.45 * image[mask] + 0.55 * palette[(obj_id - 1) % len(palette)]
    image = np.ascontiguousarray(image.clip(0, 255).astype(np.uint8))
    for obj_id, mask in masks.items():
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (255, 255, 255), 1)
        rows, cols = np.nonzero(mask)
        anchor = (int(cols.mean()) - 20, int(rows.mean()))
        for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            cv2.putText(image, names[obj_id], anchor, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, width, cv2.LINE_AA)
    Image.fromarray(image).save(path)
