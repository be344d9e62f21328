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

from real2sim.capture import natural_key, read_capture_json, read_scene_camera, write_bop_scene
from real2sim.config import ImportConfig, RegisterConfig, SegmentCommandConfig, SegmentConfig
from real2sim.errors import CaptureError, OutputError
from real2sim.geometry.pointmap import backproject
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.frames import RawCapture, RawView
from real2sim.ingest.register import Registration, register_views, support_frame, view_cloud
from real2sim.ingest.segment import Segmentation, segment_view, standing_points
from real2sim.ingest.sources import read_source
from real2sim.outdir import Staging, check_output, check_writable, write_json

FOOTPRINT_CELL = 0.005
"""Grid of the footprint overlap that gives one identity per object across views [m]."""
MIN_FOOTPRINT_IOU = 0.25
"""Two views' objects whose footprints on the support overlap less than this are different objects."""
DEPTH_SCALE = 0.1
"""Depth PNG unit of the written capture [mm] (up to 6.5 m; 1 mm when --max-depth is beyond)."""

Log = Callable[[str], None]


@dataclasses.dataclass
class ImportResult:
    """What `import_capture` / `segment_capture` wrote and found."""

    out: Path
    views: int
    objects: int
    masks: str
    """"given" (the source's masks) or "segmented" (from the depth)."""
    registration: Registration | None
    report: dict


@dataclasses.dataclass
class _Found:
    """A source read, segmented, registered and its objects identified across views."""

    raw: RawCapture
    per_view: list[dict[int, np.ndarray]]
    """Per view: object id → visible mask."""
    objects: dict[int, dict]
    """Object id → its capture.json entry."""
    segmentations: list[Segmentation | None]
    registration: Registration | None
    given_masks: bool

    def result(self, out: Path, report: dict) -> ImportResult:
        return ImportResult(out, len(self.raw.views), len(self.objects), "given" if self.given_masks else "segmented",
                            self.registration, report)


def import_capture(config: ImportConfig, log: Log = lambda _: None) -> ImportResult:
    """Read `config.source`, segment and register what it lacks, and write a BOP capture at `config.out`.

    Raises:
        CaptureError: bad input, no support, nothing found, a view that does not register.
        OutputError: `config.out` exists and is not empty, is the source or inside it, or is not writable.
    """
    config.check()
    out = _check_out(Path(config.out), Path(config.source))
    found = _find(config.source, tuple(config.frames), config.max_views, config.max_depth, config.segment,
                  config.register, log)
    report = _report(found)
    with Staging(out) as staging:
        _write(staging.path, found, report, config.max_depth)
        staging.commit()
    log(f"wrote {out}: {len(found.raw.views)} views, {len(found.objects)} objects "
        f"({'given masks' if found.given_masks else 'masks from the depth'}); pictures in {out / 'segmentation'}")
    return found.result(out, report)


SEGMENT_ADDS = ("mask_visib", "scene_gt.json", "scene_gt_info.json", "segmentation", "import.json")
"""What `segment` adds to a capture (and capture.json when it has none)."""


def segment_capture(config: SegmentCommandConfig, log: Log = lambda _: None) -> ImportResult:
    """Segment a BOP capture without masks in place: only new files are added to it (SEGMENT_ADDS, and
    capture.json when it has none); on any error nothing is.

    Raises:
        CaptureError: not a BOP capture, it already has masks, or several views without extrinsics.
        OutputError: the capture folder is not writable.
    """
    config.check()
    root = Path(config.capture).resolve()  # `segment .` names its folder
    if not (root / "scene_camera.json").is_file():
        raise CaptureError(f"{root}: not a BOP capture (no scene_camera.json); for a folder of RGB-D frames "
                           f"use `real2sim import {root} --out CAPTURE`")
    existing = [name for name in ("labels", *SEGMENT_ADDS) if os.path.lexists(root / name)]
    if existing:
        raise CaptureError(f"{root / existing[0]}: the capture already has masks or a segmentation; "
                           "remove it to segment again (nothing was changed)")
    cameras = read_scene_camera(root)
    if len(cameras) > 1 and any(not isinstance(c, dict) or "cam_R_w2c" not in c for c in cameras.values()):
        raise CaptureError(f"{root / 'scene_camera.json'}: several views without extrinsics; "
                           f"`real2sim import {root} --out CAPTURE` registers them into a new capture")
    found = _find(root, (), len(cameras), config.max_depth, config.segment, RegisterConfig(), log)
    report = _report(found)
    adds = list(SEGMENT_ADDS)
    if os.path.lexists(root / "capture.json"):
        log(f"{root / 'capture.json'} kept as it is: check that its entries match the objects found "
            f"({', '.join(map(str, found.objects))}; see {root / 'segmentation'})")
    else:
        adds.append("capture.json")
    check_writable(root)
    with Staging(root.parent / f"{root.name}.segment") as scratch:  # never committed: removed when done
        _write(scratch.path, found, report, config.max_depth)
        _add_files(scratch.path, root, adds)
    log(f"added the masks of {len(found.objects)} objects to {root}; pictures in {root / 'segmentation'}")
    return found.result(root, report)


def _find(source: Path, frames: tuple[int, ...], max_views: int, max_depth: float, segment: SegmentConfig,
          register: RegisterConfig, log: Log) -> _Found:
    raw = read_source(source, frames, max_views, max_depth)
    log(f"read {len(raw.views)} of {raw.frame_count} frames ({raw.kind}) from {raw.source}")
    posed = [view.T_world_cam is not None for view in raw.views]
    if len(raw.views) > 1 and any(posed) and not all(posed):
        missing = raw.views[posed.index(False)]
        raise CaptureError(f"{raw.source}: frame {missing.name} has no pose but others have; give every frame "
                           "a pose or none (then the views are registered)")
    given_masks = all(view.masks is not None for view in raw.views)
    unregistered = len(raw.views) > 1 and not all(posed)
    segmentations: list[Segmentation | None] = [None] * len(raw.views)
    if not given_masks or unregistered:  # the masks (segmentation) or the support (registration)
        segmentations = [_segment(view, segment, log) for view in raw.views]
    registration = None
    if unregistered:
        log(f"registering {len(raw.views)} views (support plane, FPFH + RANSAC, ICP)")
        registration = _register(raw, segmentations, register)  # type: ignore[arg-type]
        for view, T in zip(raw.views, registration.T_world_cam, strict=True):
            view.T_world_cam = T
    if given_masks:
        per_view, objects = _given_objects(raw)
    else:
        per_view = _identify(raw.views, segmentations)  # type: ignore[arg-type]
        objects = {obj_id: {"name": f"object_{obj_id}"} for obj_id in sorted({k for v in per_view for k in v})}
    if not objects:
        raise CaptureError(f"{raw.source}: no objects found standing on the support in any view (see the "
                           "README: where segmentation fails, give masks)")
    return _Found(raw, per_view, objects, segmentations, registration, given_masks)


def _add_files(scratch: Path, root: Path, names: list[str]) -> None:
    """Copy scratch/<name> (files, or folders of files) into root without replacing anything: each
    file is created exclusively; on any error what was added is removed again."""
    added: list[Path] = []
    try:
        for name in names:
            source, target = scratch / name, root / name
            if source.is_dir():
                target.mkdir()  # claims the name: an error if it appeared meanwhile
                added.append(target)
                for item in sorted(source.iterdir()):
                    _copy_new(item, target / item.name)
            else:
                _copy_new(source, target)
                added.append(target)
    except OSError as exc:
        for path in reversed(added):
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        raise OutputError(f"{root}: cannot add {exc.filename or 'the masks'} ({exc.strerror or exc}); "
                          "nothing was changed") from None


def _copy_new(source: Path, target: Path) -> None:
    with open(source, "rb") as src, open(target, "xb") as dst:
        shutil.copyfileobj(src, dst)


def _given_objects(raw: RawCapture) -> tuple[list[dict[int, np.ndarray]], dict[int, dict]]:
    """Object id → mask per view, and id → capture.json entry, of masks the source gave (empty ones
    dropped). A BOP source whose objects each appear once keeps its object ids and capture.json entries;
    otherwise (named masks, a repeated object) the masks are numbered in name order and keep their names."""
    masks = [{name: m for name, m in (view.masks or {}).items() if m.any()} for view in raw.views]
    names = sorted({name for view_masks in masks for name in view_masks}, key=natural_key)
    numbered = all(name.isdigit() for name in names)
    ids = {name: int(name) if numbered else i + 1 for i, name in enumerate(names)}
    meta = read_capture_json(raw.source).get("objects", {}) if raw.kind == "bop" else {}
    objects = {ids[name]: meta.get(name) or {"name": f"object_{name}" if name.isdigit() else name}
               for name in names}
    return [{ids[name]: m for name, m in view_masks.items()} for view_masks in masks], objects


def _check_out(out: Path, source: Path) -> Path:
    """The absolute --out when it is missing or an empty folder, not the source, inside it or holding
    it (links resolved), and writable."""
    if os.path.lexists(out) and (out.is_symlink() or not out.is_dir() or any(out.iterdir())):
        raise OutputError(f"{out}: exists and is not empty; choose another --out (nothing is replaced)")
    return check_output(out, source)


def _segment(view: RawView, config: SegmentConfig, log: Log) -> Segmentation:
    """The view's objects from its depth, or, when it has masks, only its support (for registration)."""
    where = str(view.depth_file or view.name)
    if view.masks is not None:
        standing = standing_points(view.rgb, view.depth, view.K, config, where=where)
        return Segmentation([m for m in view.masks.values() if m.any()], standing.plane, standing.support_pixels, [])
    segmentation = segment_view(view.rgb, view.depth, view.K, config, where=where)
    log(f"view {view.name}: {len(segmentation.masks)} objects on the support"
        + (f"; dropped {len(segmentation.dropped)} clusters" if segmentation.dropped else ""))
    return segmentation


def _register(raw: RawCapture, segmentations: list[Segmentation], config: RegisterConfig) -> Registration:
    clouds = [view_cloud(view.rgb, view.depth, view.K, segmentation, str(view.depth_file or view.name))
              for view, segmentation in zip(raw.views, segmentations, strict=True)]
    return register_views(clouds, config, [view.name for view in raw.views])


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


def _report(found: _Found) -> dict:
    raw, registration = found.raw, found.registration
    views = []
    for i, (view, segmentation, masks) in enumerate(zip(raw.views, found.segmentations, found.per_view, strict=True)):
        entry: dict = {"im_id": view.im_id, "frame": view.name, "depth_file": str(view.depth_file or ""),
                       "objects": sorted(masks)}
        if segmentation is not None:
            entry |= {"support_plane": segmentation.plane.tolist(), "dropped_clusters": segmentation.dropped}
        if registration is not None:
            entry["registration"] = {"fitness": registration.fitness[i], "rmse_m": registration.rmse[i],
                                     "conflict": registration.conflict[i], "method": registration.method[i]}
        views.append(entry)
    return {"source": str(raw.source), "kind": raw.kind, "frames_in_source": raw.frame_count,
            "masks": "given" if found.given_masks else "segmented", "registered": registration is not None,
            "objects": {str(k): v.get("name", f"obj_{k}") for k, v in found.objects.items()}, "views": views}


def _write(root: Path, found: _Found, report: dict, max_depth: float) -> None:
    """The BOP scene (views under their own image ids), the pictures and import.json into root."""
    multi = len(found.raw.views) > 1
    views = []
    for view, masks in zip(found.raw.views, found.per_view, strict=True):
        instances = [{"obj_id": obj_id, "mask_visib": mask} for obj_id, mask in sorted(masks.items())]
        views.append({"im_id": view.im_id, "rgb": view.rgb, "depth": view.depth, "K": view.K,
                      "T_world_cam": view.T_world_cam if multi else None, "instances": instances})
    depth_scale = DEPTH_SCALE if max_depth < 6.5 else 1.0  # 16 bits of 0.1 mm reach 6.5 m
    write_bop_scene(root, views, found.objects, depth_scale)
    pictures = root / "segmentation"
    pictures.mkdir()
    names = {obj_id: str(entry.get("name", f"obj_{obj_id}")) for obj_id, entry in found.objects.items()}
    for view, masks, segmentation in zip(found.raw.views, found.per_view, found.segmentations, strict=True):
        support = segmentation.support_pixels if segmentation is not None else np.zeros(view.depth.shape, bool)
        _picture(pictures / f"{view.im_id:06d}.png", view.rgb, masks, names, support)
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
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (255, 255, 255), 1)
        rows, cols = np.nonzero(mask)
        anchor = (int(cols.mean()) - 20, int(rows.mean()))
        for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            cv2.putText(image, names[obj_id], anchor, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, width, cv2.LINE_AA)
    Image.fromarray(image).save(path)
