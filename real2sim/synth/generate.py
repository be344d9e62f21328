"""`real2sim synth`: sample scenes from a spec, settle them, render views, write a BOP dataset.

Output (BOP toolkit conventions): models/obj_XXXXXX.ply [mm, vertex colours], models/models_info.json,
camera.json, test/<scene:06d>/ (rgb, depth, mask, mask_visib, scene_camera/gt/gt_info.json,
capture.json with names, parents and joints), and synth.json (the spec, seed and counts).
Object ids are unique per dataset: scene s holds ids 100·s + 1, 100·s + 2, ...
Scene s is drawn from numpy's generator seeded with (seed, s), so it does not depend on the others.
"""

from __future__ import annotations

import colorsys
import dataclasses
import json
import time
from concurrent import futures
from pathlib import Path

import numpy as np

from real2sim.capture import write_bop_model, write_bop_scene
from real2sim.cluster import run_in_folder, write_files
from real2sim.errors import SpecError
from real2sim.outdir import Staging
from real2sim.processes import worker_pool
from real2sim.synth import library
from real2sim.synth.layout import Instance, ModelSource, make_layout
from real2sim.synth.render import Lighting, PosedObject, Support, look_at, render_view
from real2sim.synth.spec import SynthSpec

IDS_PER_SCENE = 100
DEPTH_SCALE = 0.1  # PNG value × 0.1 = mm (as YCB-V)


def _table_appearance(rng: np.random.Generator) -> library.Appearance:
    base = np.array(colorsys.hsv_to_rgb(rng.uniform(0.02, 0.14), rng.uniform(0.2, 0.6), rng.uniform(0.35, 0.8)))
    kind = rng.choice(["wood", "checker", "plain"])
    seed = int(rng.integers(1 << 30))
    if kind == "checker":
        return library.checker(np.stack([base, base * rng.uniform(0.6, 0.85)]), float(rng.uniform(0.03, 0.1)))
    if kind == "wood":
        axis = np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a), 0.0])

        def wood(p, n, f, b):
            rings = np.sin((p @ axis) * 260 + 3 * library._grain(p, 20.0, seed))
            return base[None] * (0.85 + 0.12 * rings[:, None])

        return wood
    return library.solid(base, grain=0.08, seed=seed)


def _camera(spec: SynthSpec, rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    az = np.radians(rng.uniform(*spec.views.azimuth_deg))
    el = np.radians(rng.uniform(*spec.views.elevation_deg))
    dist = rng.uniform(*spec.views.distance)
    eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, target + rng.normal(0, 0.01, 3))


def intrinsics(spec: SynthSpec) -> np.ndarray:
    im = spec.image
    return np.array([[im.fx, 0, im.width / 2], [0, im.fy, im.height / 2], [0, 0, 1.0]])


def _visible_fraction(view: dict, obj_ids: set[int]) -> float:
    """Visible over amodal pixels inside the image (not px_count_all: the views chosen stay those of
    earlier versions, so a seed's images do not change)."""
    vis = sum(int(i["mask_visib"].sum()) for i in view["instances"] if i["obj_id"] in obj_ids)
    amodal = sum(int(i["mask"].sum()) for i in view["instances"] if i["obj_id"] in obj_ids)
    return vis / amodal if amodal else 0.0


def render_scene(spec: SynthSpec, scene_id: int, seed: int, source: ModelSource | None = None,
                 max_view_tries: int = 8) -> tuple[list[dict], list[Instance]]:
    """One scene: its views (render_view dicts with im_id) and instances (with GT poses)."""
    rng = np.random.default_rng([seed, scene_id])
    source = source or ModelSource(spec)
    support = Support(float(rng.uniform(*spec.support_size)), _table_appearance(rng))
    instances = make_layout(spec, rng, source, support.size, IDS_PER_SCENE * scene_id + 1)
    posed = [PosedObject(i.obj_id, i.name, i.model.mesh, i.T_world_obj, appearance=i.model.appearance)
             for i in instances]
    main_ids = {i.obj_id for i in instances if i.role in ("main", "part")}
    main_points = np.vstack([i.model.mesh.bounds.mean(axis=0) @ i.T_world_obj[:3, :3].T + i.T_world_obj[:3, 3]
                             for i in instances if i.obj_id in main_ids])
    target = main_points.mean(axis=0)
    lighting = Lighting.random(rng)
    background = (np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0, 0.4), rng.uniform(0.1, 0.6))) * 255)
    K = intrinsics(spec)
    views: list[dict] = []
    cache: dict = {}
    for im_id in range(int(rng.integers(spec.views.count[0], spec.views.count[1] + 1))):
        best = None
        for _ in range(max_view_tries):
            view = render_view(posed, support, K, _camera(spec, rng, target), spec.image.width, spec.image.height,
                               rng=rng, lighting=lighting, noise=spec.depth_noise, background=background,
                               cache=cache)
            fraction = _visible_fraction(view, main_ids)
            if best is None or fraction > best[0]:
                best = (fraction, view)
            if fraction >= spec.views.min_main_visible:
                break
        if best is None:
            raise ValueError(f"max_view_tries must be at least 1, got {max_view_tries}")
        view = best[1]
        view["im_id"] = im_id
        views.append(view)
    return views, instances


def _capture_json(instances: list[Instance]) -> dict[int, dict]:
    out = {}
    by_id = {inst.obj_id: inst for inst in instances}
    for inst in instances:
        entry: dict[str, object] = {"name": inst.name, "family": inst.model.family, "role": inst.role}
        if inst.parent is not None:
            entry["parent"] = str(inst.parent)
            entry["joint"] = _joint_in_capture_frame(inst.joint, by_id[inst.parent].T_world_obj)
        out[inst.obj_id] = entry
    return out


def _joint_in_capture_frame(joint: dict | None, T_world_parent: np.ndarray) -> dict | None:
    """A joint's axis and pos moved from the parent's model frame into the capture frame (the frame of
    the cameras' cam_R_w2c / cam_t_w2c: the synthetic world), as capture.json takes them."""
    if joint is None:
        return None
    R, t = T_world_parent[:3, :3], T_world_parent[:3, 3]
    return {**joint, "axis": (R @ np.asarray(joint["axis"], float)).round(9).tolist(),
            "pos": (R @ np.asarray(joint["pos"], float) + t).round(9).tolist()}


def write_models(models_dir: Path, instances: list[Instance]) -> dict[str, dict]:
    """models/obj_XXXXXX.ply of every instance; returns their models_info.json entries [mm]."""
    return {str(inst.obj_id): write_bop_model(models_dir, inst.obj_id, inst.model.mesh, inst.model.vertex_colours())
            for inst in instances}


def _scene_job(root: Path, spec: SynthSpec, scene_id: int, seed: int) -> dict:
    t = time.perf_counter()
    views, instances = render_scene(spec, scene_id, seed)
    render_s = time.perf_counter() - t
    write_bop_scene(root / "test" / f"{scene_id:06d}", views, _capture_json(instances), depth_scale=DEPTH_SCALE)
    infos = write_models(root / "models", instances)
    return {"scene_id": scene_id, "views": len(views), "objects": len(instances), "models_info": infos,
            "render_s": render_s, "total_s": time.perf_counter() - t}


def generate(spec: SynthSpec, out: Path, scenes: int, seed: int = 0, workers: int = 1, overwrite: bool = False,
             progress=None, executor=None) -> dict:
    """Write `scenes` scenes (ids 1..scenes) as a BOP dataset at out, atomically.

    Args:
        workers: scenes rendered in parallel (forked processes), unless `executor` (a
            cluster.Cluster) renders each as a task. The dataset is the same either way.
        progress: optional callable(done_scenes, total_scenes, views_so_far).

    Returns:
        summary dict (also written to out/synth.json).

    Raises:
        SpecError: out exists and overwrite is False, or scenes < 1.
    """
    out = Path(out)
    if scenes < 1:
        raise SpecError(f"--scenes must be at least 1, got {scenes}")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SpecError(f"{out}: exists and is not empty (pass --overwrite to replace it)")
    t0 = time.perf_counter()
    with Staging(out, force=overwrite) as staging:  # atomic: the dataset appears complete or not at all
        tmp = staging.path
        results = _render_scenes(spec, tmp, scenes, seed, workers, executor, progress)
        results.sort(key=lambda r: r["scene_id"])
        infos = {}
        for r in results:
            infos.update(r["models_info"])
        (tmp / "models" / "models_info.json").write_text(json.dumps(infos, indent=2))
        K = intrinsics(spec)
        (tmp / "camera.json").write_text(json.dumps({
            "cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1], "depth_scale": DEPTH_SCALE,
            "width": spec.image.width, "height": spec.image.height}, indent=2))
        elapsed = time.perf_counter() - t0
        n_views = sum(r["views"] for r in results)
        summary = {"spec": dataclasses.asdict(spec), "seed": seed, "scenes": scenes, "views": n_views,
                   "objects": sum(r["objects"] for r in results), "seconds": elapsed,
                   "views_per_second": n_views / elapsed,
                   "workers": "ray" if executor is not None else workers}
        (tmp / "synth.json").write_text(json.dumps(summary, indent=2))
        staging.commit()
    return summary


def _render_scenes(spec: SynthSpec, tmp: Path, scenes: int, seed: int, workers: int, executor, progress) -> list[dict]:
    """Scenes 1..scenes written under tmp (here, in forked workers, or as tasks of `executor`,
    whose files are written here); each scene's summary."""
    results: list[dict] = []
    ids = list(range(1, scenes + 1))

    def done(result: dict) -> None:
        results.append(result)
        if progress:
            progress(len(results), scenes, sum(r["views"] for r in results))

    if executor is not None:
        spec_ref = executor.put(spec)
        pending = [executor.submit(run_in_folder, _scene_job, spec_ref, scene_id, seed) for scene_id in ids]
        try:
            while pending:
                finished, pending = executor.wait(pending, 0.5)
                for handle in finished:
                    result, files = executor.get(handle)
                    write_files(tmp, files)  # the task wrote them on its node
                    done(result)
        except BaseException:
            executor.cancel(pending)
            raise
    elif workers <= 1 or scenes == 1:
        for scene_id in ids:
            done(_scene_job(tmp, spec, scene_id, seed))
    else:
        with worker_pool(workers) as pool:  # workers die with this process, killed on Ctrl-C
            pending = [pool.submit(_scene_job, tmp, spec, scene_id, seed) for scene_id in ids]
            for fut in futures.as_completed(pending):
                done(fut.result())
    return results
