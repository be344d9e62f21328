"""RecGen inputs: object crops (RGB, mask, normalised pointmap), occupancy targets and poses.

The same `view_inputs` serves training (from a BOP / `real2sim synth` dataset, with GT) and
inference (from `Observation`s). Frames: canonical x_can ∈ [-0.5, 0.5]³; normalised camera frame
x_norm = (x_cam − c_obj) / s_obj with the paper's robust centre and scale of the masked pointmap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from real2sim.capture import (
    GroundTruthModels,
    find_split,
    list_scenes,
    load_capture,
    load_ground_truth,
    read_scene_camera,
)
from real2sim.geometry.pointmap import backproject, erode_mask, normalise_pointmap


def square_crop(mask: np.ndarray, padding: float) -> tuple[int, int, int]:
    """(row0, col0, side) of a square around the mask's bounding box, `padding` × its larger side."""
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    side = int(np.ceil(max(r1 - r0, c1 - c0) * padding)) + 2
    return int((r0 + r1) / 2 - side / 2), int((c0 + c1) / 2 - side / 2), side


def _crop(image: np.ndarray, r0: int, c0: int, side: int, size: int, nearest: bool) -> np.ndarray:
    """Crop (zero outside the image) and resize to size × size."""
    import cv2

    h, w = image.shape[:2]
    out = np.zeros((side, side) + image.shape[2:], image.dtype)
    rs, cs = max(r0, 0), max(c0, 0)
    re, ce = min(r0 + side, h), min(c0 + side, w)
    if re > rs and ce > cs:
        out[rs - r0:re - r0, cs - c0:ce - c0] = image[rs:re, cs:ce]
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return cv2.resize(out, (size, size), interpolation=interp)


def view_inputs(rgb, depth, K, mask, size: int, padding: float = 1.5) -> dict | None:
    """One view's network inputs, or None when too few valid masked points.

    Returns:
        {"rgb" (3, S, S) float32 [0, 1], "mask" (1, S, S), "pointmap" (3, S, S) normalised
        (0 outside the eroded mask), "centre" (3,) [m], "scale" [m]}.
    """
    eroded = erode_mask(mask, 3)
    if eroded.sum() < 20:
        eroded = mask
    valid = eroded & (depth > 0)
    if valid.sum() < 20:
        return None
    points = backproject(depth, K)
    _, centre, scale = normalise_pointmap(points[valid])
    pointmap = np.where(valid[..., None], (points - centre) / scale, 0.0).astype(np.float32)
    r0, c0, side = square_crop(mask, padding)
    return {
        "rgb": _crop(rgb, r0, c0, side, size, False).astype(np.float32).transpose(2, 0, 1) / 255.0,
        "mask": _crop(mask.astype(np.uint8), r0, c0, side, size, True)[None].astype(np.float32),
        "pointmap": _crop(pointmap, r0, c0, side, size, True).transpose(2, 0, 1),
        "centre": centre.astype(np.float32),
        "scale": np.float32(scale),
    }


def canonical_frame(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """Centre (bbox) and extent (largest side) [m] mapping the model into [-0.5, 0.5]³."""
    return mesh.bounds.mean(axis=0), float(mesh.extents.max())


def voxel_centres(resolution: int) -> np.ndarray:
    """(R, R, R, 3) float32 voxel centres of the canonical cube [-0.5, 0.5]³."""
    ticks = (np.arange(resolution) + 0.5) / resolution - 0.5
    return np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).astype(np.float32)


def occupancy_grid(mesh: trimesh.Trimesh, resolution: int) -> np.ndarray:
    """(R, R, R) float32 soft occupancy of the canonicalised mesh: clip(1 − d/v, 0, 1) at each voxel
    centre, with d its signed distance to the surface (negative inside) and v the voxel side.

    The 0.5 level lies half a voxel outside the surface, so a part thinner than a voxel (a plate, a
    door) still occupies a layer of voxels; `backend.occupancy_mesh` extracts a higher level where
    the shape allows it, which brings the surface back to within ~0.1 voxel.
    """
    import open3d as o3d

    centre, extent = canonical_frame(mesh)
    v = (np.asarray(mesh.vertices) - centre) / extent
    scene = o3d.t.geometry.RaycastingScene()
    # open3d's stubs make Tensor's dtype and device required (they default to the array's, CPU)
    vertices = o3d.core.Tensor(v.astype(np.float32))  # type: ignore[call-overload]
    scene.add_triangles(vertices, o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))  # type: ignore[call-overload]
    grid = o3d.core.Tensor(voxel_centres(resolution).reshape(-1, 3))  # type: ignore[call-overload]
    signed = scene.compute_signed_distance(grid).numpy()
    occ = np.clip(1.0 - signed * resolution, 0.0, 1.0)
    return occ.reshape(resolution, resolution, resolution).astype(np.float32)


def colour_grid(mesh: trimesh.Trimesh, resolution: int) -> np.ndarray:
    """(3, R, R, R) uint8 colour of the surface point nearest to each voxel centre (the stage-2
    appearance target), from the mesh's vertex colours (grey when it has none)."""
    import open3d as o3d

    centre, extent = canonical_frame(mesh)
    v = (np.asarray(mesh.vertices) - centre) / extent
    faces = np.asarray(mesh.faces)
    colours = getattr(mesh.visual, "vertex_colors", None)
    if colours is None or len(colours) != len(v):
        colours = np.full((len(v), 4), 160, np.uint8)
    scene = o3d.t.geometry.RaycastingScene()
    # open3d's stubs make Tensor's dtype and device required (they default to the array's, CPU)
    vertices = o3d.core.Tensor(v.astype(np.float32))  # type: ignore[call-overload]
    scene.add_triangles(vertices, o3d.core.Tensor(faces.astype(np.uint32)))  # type: ignore[call-overload]
    grid = o3d.core.Tensor(voxel_centres(resolution).reshape(-1, 3))  # type: ignore[call-overload]
    hit = scene.compute_closest_points(grid)
    tri = faces[hit["primitive_ids"].numpy().astype(np.int64)]
    uv = hit["primitive_uvs"].numpy()
    bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    rgb = np.einsum("nk,nkc->nc", bary, np.asarray(colours, np.float32)[tri][..., :3])
    return np.clip(rgb, 0, 255).astype(np.uint8).T.reshape(3, resolution, resolution, resolution)


def normalised_pose(T_cam_obj: np.ndarray, mesh: trimesh.Trimesh, centre_obs: np.ndarray, scale_obs: float):
    """GT (R, t, s) mapping canonical → normalised camera frame."""
    c_m, e_m = canonical_frame(mesh)
    R = T_cam_obj[:3, :3]
    t = (R @ c_m + T_cam_obj[:3, 3] - centre_obs) / scale_obs
    return R, t, e_m / scale_obs


def build_dataset(root: Path, cfg, max_occlusion: float = 0.7, min_pixels: int = 100, seed: int = 0,
                  progress=None) -> dict[str, torch.Tensor]:
    """Training tensors from every scene of a BOP dataset: per (scene, object) up to 2 views.

    The views are read (one at a time) by `load_capture`, the reader `real2sim build` uses, so that the network
    trains on the inputs it sees at inference (depth in metres, saturated and too-far depth masked).

    Returns dict of tensors: occupancy (N, 1, R, R, R) soft, colour (N, 3, R, R, R) uint8,
    rgb/mask/pointmap (N, 2, C, S, S),
    pose_raw (N, 2, 10) un-normalised, view_valid (N, 2) bool.
    """
    rng = np.random.default_rng(seed)
    models = GroundTruthModels(root, need_info=False)
    grids: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    samples = []
    scenes = list_scenes(find_split(root))
    for n_scene, scene in enumerate(scenes):
        per_object = _scene_views(scene, models, cfg, rng, max_occlusion, min_pixels, grids)
        for obj_id, views in per_object.items():
            samples.append((*grids[obj_id], views[:2]))
        if progress:
            progress(n_scene + 1, len(scenes))
    if not samples:
        raise ValueError(f"{root}: no usable training samples")
    return _stack_samples(samples, cfg)


def _scene_views(scene, models: GroundTruthModels, cfg, rng: np.random.Generator, max_occlusion: float,
                 min_pixels: int, grids: dict[int, tuple[np.ndarray, np.ndarray]]) -> dict[int, list[tuple]]:
    """Per object id, the usable views of one scene in view order: (`view_inputs` dict, raw pose (10,)).

    A view is usable when the object is occluded less than `max_occlusion`, has `min_pixels` mask
    pixels and enough masked depth; the crop padding is drawn from `rng` (uniform in [1.2, 2.0]).
    `grids` caches each object's (occupancy (R, R, R), colour (3, R, R, R)) grids; filled here.
    """
    from real2sim.recgen.pose import encode_pose

    gt = load_ground_truth(scene)
    per_object: dict[int, list] = {}
    for im_id in sorted(read_scene_camera(scene)):
        if not gt.get(im_id):
            continue
        # one view at a time: a BOP scene may hold a thousand images
        view = load_capture(scene, im_ids=[im_id], allow_empty=True).views[0]
        for row in gt[im_id]:
            if row.visib_fract is not None and 1 - row.visib_fract >= max_occlusion:
                continue
            mask = view.masks.get(row.key)
            if mask is None or mask.sum() < min_pixels:
                continue
            inputs = view_inputs(view.rgb, view.depth, view.K, mask, cfg.crop, padding=float(rng.uniform(1.2, 2.0)))
            if inputs is None:
                continue
            obj_id = row.obj_id
            mesh = models.mesh(obj_id)
            if obj_id not in grids:
                grids[obj_id] = (occupancy_grid(mesh, cfg.resolution), colour_grid(mesh, cfg.resolution))
            R, t, s = normalised_pose(row.T_cam_obj, mesh, inputs["centre"], float(inputs["scale"]))
            pose = encode_pose(torch.tensor(R, dtype=torch.float32), torch.tensor(t, dtype=torch.float32),
                               torch.tensor(s, dtype=torch.float32))
            per_object.setdefault(obj_id, []).append((inputs, pose))
    return per_object


def _stack_samples(samples: list[tuple], cfg) -> dict[str, torch.Tensor]:
    """The dataset tensors (see `build_dataset`) of (occupancy, colour, up to 2 views) samples; an
    absent second view stays zero, with view_valid False."""
    N, S = len(samples), cfg.crop
    out = {
        "occupancy": torch.zeros(N, 1, cfg.resolution, cfg.resolution, cfg.resolution),
        "colour": torch.zeros(N, 3, cfg.resolution, cfg.resolution, cfg.resolution, dtype=torch.uint8),
        "rgb": torch.zeros(N, 2, 3, S, S), "mask": torch.zeros(N, 2, 1, S, S), "pointmap": torch.zeros(N, 2, 3, S, S),
        "pose_raw": torch.zeros(N, 2, 10), "view_valid": torch.zeros(N, 2, dtype=torch.bool),
    }
    for i, (occ, colour, views) in enumerate(samples):
        out["occupancy"][i, 0] = torch.from_numpy(occ)
        out["colour"][i] = torch.from_numpy(colour)
        for v, (inputs, pose) in enumerate(views):
            for key in ("rgb", "mask", "pointmap"):
                out[key][i, v] = torch.from_numpy(inputs[key])
            out["pose_raw"][i, v] = pose
            out["view_valid"][i, v] = True
    return out
