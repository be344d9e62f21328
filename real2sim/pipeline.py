"""The only orchestrator: per object and part, caching, parallelism, failure isolation, atomic output."""

from __future__ import annotations

import concurrent.futures as futures
import contextlib
import dataclasses
import functools
import multiprocessing
import os
import re
import shutil
import time
import traceback
from pathlib import Path

import numpy as np

from real2sim.assets.cache import Cache, default_cache_dir, digest
from real2sim.capture import Capture, ObjectInfo, load_capture, sanitize_name
from real2sim.config import BuildConfig
from real2sim.errors import BuildError, Real2SimError
from real2sim.manifest import CameraRecord, Manifest, ObjectRecord, ObjectReport, Report
from real2sim.mujoco_setup import load_mujoco
from real2sim.outdir import Staging, check_output, file_digests, write_json
from real2sim.processes import init_pool_worker, worker_pool
from real2sim.records import BodyStability, Observation, StabilityResult
from real2sim.scene import CameraView, Scene, SceneObject

# v2: hypothesis meshes kept; v3: generated appearance; v4: new geometric hypotheses; v5: mirror_far, 0.04
# thinness weight; v6: watertight stitches slits
RECON_CACHE_VERSION = "recon-v6"
PART_RECON_VERSION = "part-v2"  # v2: parts seen flat are plates (objects keep their cache entries)


@dataclasses.dataclass
class ObjectResult:
    key: str
    ok: bool
    error: str = ""
    obj: SceneObject | None = None
    timings: dict = dataclasses.field(default_factory=dict)


def observations_for(capture: Capture, key: str, T_world_capture: np.ndarray) -> list[Observation]:
    """The views in which object `key` is visible, with world-frame extrinsics."""
    obs = []
    for view in capture.views:
        mask = view.masks.get(key)
        if mask is None or not (mask & (view.depth > 0)).any():
            continue
        occluders = np.zeros_like(mask)
        for other, m in view.masks.items():
            if other != key:
                occluders |= m
        T_capture_cam = view.T_world_cam if view.T_world_cam is not None else np.eye(4)
        obs.append(Observation(view.im_id, view.rgb, view.depth, view.K, T_world_capture @ T_capture_cam, mask,
                               occluders))
    return obs


def _obs_digest(observations: list[Observation]) -> str:
    parts = []
    for o in observations:
        parts += [o.im_id, o.rgb, o.depth, o.K, np.round(o.T_world_cam, 9), o.mask]
    return digest(*parts)


@functools.cache
def _files_content_digest(files: tuple[tuple[str, int, int], ...]) -> str:
    """Digest of files' contents, computed once per (path, mtime_ns, size) version of each."""
    return digest(*[Path(name).read_bytes() for name, _, _ in files])


def _weights_digest(config: BuildConfig) -> str:
    """Digest of the learned reconstructor's weights (a retrained checkpoint at the same path is a
    different reconstructor); '' for reconstructors without weights."""
    if config.reconstructor != "recgen":
        return ""
    from real2sim.recgen.backend import WEIGHTS

    path = Path(config.recon.checkpoint or WEIGHTS)
    files = [f for f in (path, path.with_name("config.json")) if f.is_file()]
    return _files_content_digest(tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files))


def object_cache_key(observations: list[Observation], config: BuildConfig, part: bool = False) -> str:
    """Cache key of an object's reconstruction + texture: its observations, whether it is a part, the
    reconstruction config, the visual mesh's face budget and texture size, and the reconstructor's
    weights (collision settings have their own cache: changing them redoes collision only)."""
    return digest(RECON_CACHE_VERSION, _obs_digest(observations), PART_RECON_VERSION if part else False,
                  config.reconstructor, _weights_digest(config),
                  dataclasses.asdict(config.recon), config.assets.target_faces, config.assets.texture_size)


class StageClock:
    """Times named stages [s] into `timings`, announcing each to a progress callback."""

    def __init__(self, announce=None):
        self.timings: dict[str, float] = {}
        self.announce = announce
        self.started = time.perf_counter()

    @contextlib.contextmanager
    def stage(self, name: str, label: str | None = None):
        if self.announce is not None:
            self.announce(label or name)
        t = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t

    def total(self) -> float:
        return time.perf_counter() - self.started


def build_object(key: str, info: ObjectInfo, observations: list[Observation], config: BuildConfig,
                 cache_root: str | None, events=None, recon_key: str | None = None) -> ObjectResult:
    """Reconstruct → watertight → texture → collision → mass for one object. Never raises."""
    clock = StageClock(None if events is None else (lambda name: events.put((key, name))))
    cache = Cache(Path(cache_root) if cache_root else None)
    try:
        recon, textured = _reconstruct_and_texture(observations, config, cache, info.parent is not None,
                                                   recon_key or object_cache_key(observations, config,
                                                                                 info.parent is not None), clock)
        obj = _simulation_object(key, info, observations, recon, textured, config, cache, clock)
        if events is not None:
            events.put((key, "done"))
        return ObjectResult(key, True, obj=obj, timings=clock.timings)
    except Real2SimError as exc:
        return ObjectResult(key, False, error=str(exc), timings=clock.timings)
    except Exception as exc:  # isolate: one object never sinks the scene
        tb = traceback.format_exc(limit=3).strip().splitlines()[-1]
        return ObjectResult(key, False, error=f"{type(exc).__name__}: {exc} ({tb})", timings=clock.timings)


def _reconstruct_and_texture(observations: list[Observation], config: BuildConfig, cache: Cache, part: bool,
                             recon_key: str, clock: StageClock):
    """(Reconstruction, TexturedMesh) of one object, from the cache when it holds them."""
    from real2sim.assets.texture import bake_texture
    from real2sim.assets.watertight import make_watertight
    from real2sim.recon.registry import get_reconstructor

    with clock.stage("reconstruct"):
        cached = cache.get("object", recon_key)
        if cached is not None:
            return cached
        recon = get_reconstructor(config.reconstructor, config.recon).reconstruct(observations, part=part)
    with clock.stage("watertight"):
        world_mesh = make_watertight(recon.world_mesh(), config.assets.target_faces)
    with clock.stage("texture"):
        unseen = recon.appearance_at if recon.appearance is not None else None
        textured = bake_texture(world_mesh, np.linalg.inv(recon.T_world_body()), observations,
                                config.assets.texture_size, unseen)
    cache.put("object", recon_key, (recon, textured))
    return recon, textured


def _simulation_object(key: str, info: ObjectInfo, observations: list[Observation], recon, textured,
                       config: BuildConfig, cache: Cache, clock: StageClock) -> SceneObject:
    """The SceneObject of a reconstruction: its collision geometry and mass properties added."""
    import trimesh

    from real2sim.assets.collision import decompose, profile_for
    from real2sim.assets.physics import mass_properties

    body_mesh = trimesh.Trimesh(textured.vertices, textured.faces, process=False)
    assets = config.assets
    with clock.stage("collision"):
        profile = profile_for(assets.collision_profile, assets.max_hulls, assets.max_hull_vertices)
        collision = decompose(body_mesh, profile, assets.collision_fidelity, assets.coacd_timeout, cache,
                              recon.T_world_body()[:3, :3])
    with clock.stage("physics"):
        density = info.density or assets.density
        if info.mass is not None:  # a weighed object: its density follows from the reconstructed volume
            density = info.mass / body_mesh.volume
        mass = mass_properties(body_mesh, density, info.friction or assets.friction)
    T_body_world = np.linalg.inv(recon.T_world_body())
    return SceneObject(
        key=key, id=info.id, name=info.safe_name, display_name=info.name, parent=info.parent, static=info.static,
        T_world_body=recon.T_world_body(), visual=textured, hulls=collision.hulls, mass=mass,
        scale=recon.T_world_obj.s, reconstructor=config.reconstructor, selected_hypothesis=recon.selected,
        hypotheses=[h.to_json() for h in recon.hypotheses],
        hypothesis_meshes={name: m.copy().apply_transform(T_body_world) for name, m in recon.hypothesis_meshes.items()},
        collision={**collision.summary(), "profile": profile.name},
        collision_candidates={"cached": collision.cached, "tried": collision.candidates},
        texture_seen_fraction=textured.seen_fraction, views=[o.im_id for o in observations],
        joint_hint=info.joint,
        observed_points=int(len(recon.points_world)),
        observed=np.asarray(recon.points_world)[:: max(1, -(-len(recon.points_world) // 4000))].copy(),
    )


def _rest_on_support(scene: Scene) -> None:
    """Lower or raise each root object, with its welded parts, so its lowest hull point touches z = 0."""
    for root in scene.roots():
        if root.static:
            continue
        lowest = min(scene.hull_vertices_world(o)[:, 2].min() for o in scene.subtree(root))
        _move_subtree(scene, root, np.array([0.0, 0.0, -lowest]))


def _move_subtree(scene: Scene, root: SceneObject, offset: np.ndarray) -> None:
    """Translate a root and every part welded to it [m]."""
    for obj in scene.subtree(root):
        obj.T_world_body[:3, 3] += offset


def _articulate(scene: Scene, capture: Capture, config: BuildConfig, failures: dict[str, str]) -> None:
    """Resolve every part's joint, then cut each parent's collision hulls where its parts move (a
    drawer's bay stays free for the drawer), its mass properties from the opened shape. A part whose
    joint cannot be made is welded, a parent that cannot be opened keeps its hulls (both noted in
    failures under "<key> joint")."""
    import trimesh

    from real2sim.articulation import carve, keep_outs, open_hulls, resolve_joints, swept_pieces
    from real2sim.assets.collision import profile_for
    from real2sim.assets.physics import mass_properties

    for key, why in resolve_joints(scene, use_capture=config.joints == "capture").items():
        failures[f"{key} joint"] = why
    assets = config.assets
    max_hulls = profile_for(assets.collision_profile, assets.max_hulls, assets.max_hull_vertices).max_hulls
    margin = 0.5 * config.verify.max_penetration
    for parent in scene.objects:
        swept = {c.key: swept_pieces(parent, c) for c in scene.children(parent) if c.joint is not None}
        if not swept:
            continue
        children = [c for c in scene.children(parent) if c.key in swept]
        try:
            opened = open_hulls(parent.hulls, [r for c in children for r in keep_outs(c, swept[c.key], margin)],
                                max_hulls)
        except Exception as exc:  # a failed boolean keeps the closed hulls; the sweep check reports overlaps
            failures[f"{parent.key} joint"] = f"opening the collision hulls for its parts failed: {exc}"
            continue
        if not opened:
            continue  # the parts' sweep swallowed the parent: keep it whole, the sweep check reports it
        parent.hulls = opened
        parent.collision = {**parent.collision, "primitive": None, "hulls": len(opened), "opened_for_parts": True,
                            "max_vertices": max(len(h.vertices) for h in opened)}
        body_mesh = trimesh.Trimesh(parent.visual.vertices, parent.visual.faces, process=False)
        try:
            solid = carve(body_mesh, [p for pieces in swept.values() for p in pieces])
        except Exception:  # a failed boolean keeps the closed shape's mass
            continue
        if solid.volume > 0.05 * body_mesh.volume:
            weighed = capture.objects[parent.key].mass
            density = weighed / solid.volume if weighed is not None else parent.mass.density
            parent.mass = mass_properties(solid, density, parent.mass.friction)


def _run_objects(capture: Capture, config: BuildConfig, T_world_capture: np.ndarray, cache_root: str | None,
                 progress) -> list[ObjectResult]:
    jobs = {}
    for key, info in capture.objects.items():
        obs = observations_for(capture, key, T_world_capture)
        jobs[key] = (info, obs, object_cache_key(obs, config, info.parent is not None))
    results: dict[str, ObjectResult] = {}
    cache = Cache(Path(cache_root) if cache_root else None)
    # Cached objects take milliseconds: build them here, and only the rest in worker processes.
    inline = [k for k, (_, _, rk) in jobs.items() if cache.contains("object", rk)]
    remote = [k for k in jobs if k not in inline]
    workers = max(1, min(config.workers, len(remote), os.cpu_count() or 1))
    if config.reconstructor == "recgen":  # torch hangs in forked children once used; it uses all cores anyway
        workers = 1
    if workers == 1:
        inline, remote = list(jobs), []
    for key in inline:
        info, obs, rk = jobs[key]
        progress.start(key, info.name)
        results[key] = build_object(key, info, obs, config, cache_root, progress.queue, rk)
        progress.finish(key, results[key])
    if remote:
        queue = multiprocessing.get_context("fork").Queue()  # progress events; inherited by the forked workers
        with worker_pool(workers, _init_worker, (queue,)) as pool:
            pending = {pool.submit(_build_in_worker, key, *jobs[key][:2], config, cache_root, jobs[key][2]): key
                       for key in remote}
            for key in remote:
                progress.start(key, jobs[key][0].name)
            while pending:
                done, _ = futures.wait(pending, timeout=0.2, return_when=futures.FIRST_COMPLETED)
                progress.drain(queue)
                for fut in done:
                    key = pending.pop(fut)
                    try:
                        results[key] = fut.result()
                    except Exception as exc:  # a worker that died (segfault in native code)
                        results[key] = ObjectResult(key, False, error=f"worker crashed: {exc}")
                    progress.finish(key, results[key])
            progress.drain(queue)
        queue.close()
    return [results[k] for k in jobs]


_worker_events = None


def _init_worker(parent_pid: int, events) -> None:
    global _worker_events
    init_pool_worker(parent_pid)
    _worker_events = events


def _build_in_worker(key, info, observations, config, cache_root, recon_key) -> ObjectResult:
    return build_object(key, info, observations, config, cache_root, _worker_events, recon_key)


class _NoProgress:
    queue = None

    def start(self, key, name): ...

    def drain(self, queue): ...

    def finish(self, key, result): ...

    def stage(self, text): ...


def output_path(config: BuildConfig) -> Path:
    """Where the build goes (default out/<capture name>), checked before any work.

    Raises:
        OutputError: it holds files real2sim did not write (without --force), is the capture or
            contains it, or cannot be written.
    """
    out = Path(config.out) if config.out else Path("out") / Path(os.path.abspath(config.capture)).name
    return check_output(out, config.capture, config.force)


def build(config: BuildConfig, progress=None, capture: Capture | None = None) -> Report:
    """Build the digital twin of config.capture into config.out (atomically).

    Stages: read the capture → support plane → objects (in parallel) → scene → MJCF (objects MuJoCo
    refuses are dropped) → interpenetration → stability → USD → preview.png → manifest and report.

    Returns:
        the report (also written to OUT/report.json), with `out` set.

    Raises:
        CaptureError: bad input (nothing is written).
        OutputError: the output location cannot be used (nothing is touched).
        BuildError: no object could be built (nothing is written).
    """
    from real2sim.support import estimate_support

    progress = progress or _NoProgress()
    clock = StageClock(progress.stage)
    config.formats()  # a bad --format fails before any work
    out = output_path(config)
    with clock.stage("load_capture", "reading capture"):
        if capture is None:
            capture = load_capture(config.capture, config.capture_options.max_depth,
                                   depth_8bit_mm=config.capture_options.depth_8bit_mm)
    with clock.stage("support", "estimating support plane"):
        support = estimate_support(capture, config.support)
    cache_root = None if config.no_cache else str(config.cache_dir or default_cache_dir())
    with clock.stage("objects", "building objects"):
        results = _run_objects(capture, config, support.T_world_capture, cache_root, progress)
    built, failures = _built_objects(results, capture, config)
    scene = _scene(capture, support, built, config)
    with clock.stage("joints", "estimating joints"):
        _articulate(scene, capture, config, failures)
    _rest_on_support(scene)  # on the collision geometry as written: opening a parent may lift its base
    T_estimated = {o.name: o.T_world_body.copy() for o in built}
    scene_cache = Cache(Path(cache_root) if cache_root else None)

    with Staging(out, force=config.force) as staging:
        tmp = staging.path
        with clock.stage("assemble", "writing assets"):
            xml = _assemble_mjcf(tmp, scene, failures, out, scene_cache, config, progress)
        with clock.stage("verify", "simulating 2 s in MuJoCo"):
            scene_key = _files_digest(tmp)  # the written scene: keys the simulation and the render
            stability = _stability(xml, scene_key, scene, scene_cache, config)
        usd_issues = _write_other_formats(tmp, scene, config.formats(), clock)
        if config.preview_image:
            with clock.stage("preview", "rendering preview.png"):
                _preview_png(tmp, xml, scene_key, capture, scene_cache, failures)
        if "mjcf" not in config.formats():
            (tmp / "scene.xml").unlink()
            shutil.rmtree(tmp / "objects")
        clock.timings["total"] = clock.total()
        report = _report(capture, results, failures, stability, usd_issues, clock.timings, scene)
        write_json(tmp / "report.json", report.to_json())
        manifest = _manifest(capture, scene, support, T_estimated, config.formats())
        manifest = dataclasses.replace(manifest, files=file_digests(tmp))  # what a rebuild may replace
        write_json(tmp / "manifest.json", manifest.to_json())
        staging.commit()
    return dataclasses.replace(report, out=out)


def _built_objects(results: list[ObjectResult], capture: Capture, config: BuildConfig):
    """(the SceneObjects built, key → why each other object is missing); BuildError when none was."""
    built = [r.obj for r in results if r.obj is not None]
    failures = {r.key: r.error for r in results if not r.ok}
    failures.update({key: reason for key, (_, reason) in capture.skipped.items()})
    for obj in list(built):  # a part whose parent failed cannot be attached: report it too
        if obj.parent is not None and obj.parent in failures:
            failures[obj.key] = f"parent object {obj.parent} failed"
            built.remove(obj)
    if not built:
        detail = "; ".join(f"{k}: {v}" for k, v in failures.items())
        raise BuildError(f"{config.capture}: no object could be built ({detail})")
    return built, failures


def _scene(capture: Capture, support, built: list[SceneObject], config: BuildConfig) -> Scene:
    cameras = []
    for view in capture.views:
        T_capture_cam = view.T_world_cam if view.T_world_cam is not None else np.eye(4)
        h, w = view.depth.shape
        cameras.append(CameraView(view.im_id, view.K, w, h, support.T_world_capture @ T_capture_cam))
    return Scene(name=sanitize_name(capture.name), objects=built, support_min=support.extent_min,
                 support_max=support.extent_max, support_thickness=config.support.thickness,
                 support_plane=config.assets.collision_profile == "mjx",
                 support_friction=config.assets.friction, cameras=cameras, T_world_capture=support.T_world_capture,
                 display_name=capture.name)


def _assemble_mjcf(tmp: Path, scene: Scene, failures: dict[str, str], out: Path, scene_cache: Cache,
                   config: BuildConfig, progress) -> Path:
    """Object assets and scene.xml, with the free bodies moved apart where they interpenetrate."""
    from real2sim.export.mjcf import write_mjcf, write_object_assets
    from real2sim.verify import resolve_interpenetration

    for obj in scene.objects:
        write_object_assets(tmp, obj)
    xml = _loadable_mjcf(tmp, scene, failures, out, config.mjcf_single_file)
    progress.stage("resolving interpenetration")
    key = digest("offsets-v1", _files_digest(tmp), config.verify.max_penetration)
    offsets = scene_cache.get("verify", key)
    if offsets is None:
        offsets = resolve_interpenetration(xml, config.verify.max_penetration)
        scene_cache.put("verify", key, offsets)
    for root in scene.roots():
        if root.name in offsets:  # free bodies are the roots; their welded parts move with them
            _move_subtree(scene, root, offsets[root.name])
    return write_mjcf(tmp, scene, config.mjcf_single_file)


def _stability(xml: Path, scene_key: str, scene: Scene, scene_cache: Cache, config: BuildConfig) -> StabilityResult:
    """The 2 s settle of the written scene, per object: a static one is held (stable by construction),
    a welded part reports its root's numbers."""
    from real2sim.verify import check_stability, sweep_joints

    # MuJoCo is deterministic: the same written scene gives the same simulation
    key = digest("stability-v3", scene_key, dataclasses.asdict(config.verify))
    stability = scene_cache.get("verify", key)
    if stability is None:
        stability = dataclasses.replace(check_stability(xml, config.verify), joints=sweep_joints(xml, config.verify))
        scene_cache.put("verify", key, stability)
    bodies = dict(stability.bodies)
    for root in scene.roots():
        if root.static:
            bodies[root.name] = BodyStability(0.0, 0.0, 0.0, True)
    return dataclasses.replace(stability, bodies=bodies)


def _write_other_formats(tmp: Path, scene: Scene, formats: tuple[str, ...], clock: StageClock) -> list[str]:
    """scene.usda and urdf/ when asked for; returns the USD checker's messages."""
    usd_issues: list[str] = []
    if "usd" in formats:
        from real2sim.export.usd import validate_usd, write_usd

        with clock.stage("usd", "writing USD"):
            usd_issues = validate_usd(write_usd(tmp, scene))
    if "urdf" in formats:
        from real2sim.export.urdf import write_urdf

        with clock.stage("urdf", "writing URDF"):
            write_urdf(tmp, scene)
    return usd_issues


def _preview_png(tmp: Path, xml: Path, scene_key: str, capture: Capture, scene_cache: Cache,
                 failures: dict[str, str]) -> None:
    """preview.png: the twin rendered from the first view beside its photo (no GL: reported, not fatal)."""
    from real2sim.verify import render_preview

    first = capture.views[0]
    key = digest("preview-v2", scene_key, first.im_id, first.rgb)
    png = scene_cache.get("verify", key)
    if png is not None:
        (tmp / "preview.png").write_bytes(png)
        return
    try:
        render_preview(xml, tmp / "preview.png", f"view_{first.im_id}", first.rgb)
        scene_cache.put("verify", key, (tmp / "preview.png").read_bytes())
    except Exception as exc:  # no GL available: the build is still valid
        failures["preview.png"] = f"preview render failed: {exc}"


def _loadable_mjcf(tmp: Path, scene: Scene, failures: dict[str, str], out: Path, single_file: bool = False) -> Path:
    """Write the MJCF; an object whose assets or body MuJoCo refuses is dropped (reported), not the scene."""
    from real2sim.export.mjcf import write_mjcf

    mujoco = load_mujoco()

    for _ in range(len(scene.objects) + 1):
        xml = write_mjcf(tmp, scene, single_file)
        try:
            mujoco.MjModel.from_xml_path(str(xml))
            return xml
        except ValueError as exc:
            message = str(exc).splitlines()[0]
            element = re.search(r"Element name '([^']*)'", str(exc))  # a body (e.g. its inertia)
            culprits = [o for o in scene.objects
                        if re.search(rf"(?<![A-Za-z0-9_]){re.escape(o.name)}_(collision_\d+|visual|joint)\b", str(exc))
                        or (element is not None and element[1] == o.name)]
            if not culprits:
                raise BuildError(f"{out / 'scene.xml'}: MuJoCo cannot load the scene ({message})") from None
            for obj in culprits:
                for part in scene.subtree(obj):
                    if part in scene.objects:
                        failures[part.key] = f"MuJoCo rejected it: {message}"
                        scene.objects.remove(part)
                        shutil.rmtree(tmp / "assets" / part.name, ignore_errors=True)
                        (tmp / "objects" / f"{part.name}.xml").unlink(missing_ok=True)
            if not scene.objects:
                raise BuildError(f"{out / 'scene.xml'}: MuJoCo rejected every object ({message})") from None
    raise BuildError(f"{out / 'scene.xml'}: no loadable MJCF")


def _files_digest(root: Path) -> str:
    """Digest of the MJCF and asset files written so far (what MuJoCo will load), with MuJoCo's version."""
    mujoco = load_mujoco()
    parts: list = [mujoco.__version__]
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.suffix in (".xml", ".obj", ".png", ".mtl")):
        if path.name == "preview.png":
            continue
        parts += [path.relative_to(root).as_posix(), path.read_bytes()]
    return digest(*parts)


def _manifest(capture: Capture, scene: Scene, support, T_estimated: dict, formats) -> Manifest:
    views = {str(c.im_id): CameraRecord(c.T_world_cam, c.K, c.width, c.height) for c in scene.cameras}
    objects = [_object_record(obj, scene, T_estimated[obj.name]) for obj in scene.objects]
    return Manifest(capture=str(capture.root), formats=list(formats), T_world_capture=support.T_world_capture,
                    support={"min_xy": support.extent_min.tolist(), "max_xy": support.extent_max.tolist(),
                             "inliers": support.inlier_count, "residual": support.residual},
                    views=views, objects=objects)


def _object_record(obj: SceneObject, scene: Scene, T_estimated: np.ndarray) -> ObjectRecord:
    sim3_cam = {}
    for cam in scene.cameras:
        T_cam_body = np.linalg.inv(cam.T_world_cam) @ obj.T_world_body
        sim3_cam[str(cam.im_id)] = {"R": T_cam_body[:3, :3].tolist(), "t": T_cam_body[:3, 3].tolist(),
                                    "s": float(obj.scale)}
    folder = f"assets/{obj.name}"
    return ObjectRecord(
        id=obj.id, key=obj.key, name=obj.name, display_name=obj.display_name, parent=obj.parent,
        attachment=_attachment(obj, scene), joint_hint=obj.joint_hint, joint=obj.joint, static=obj.static,
        visual_mesh=f"{folder}/{obj.name}.obj",
        texture=f"{folder}/{obj.name}.png", T_world_body=obj.T_world_body.copy(), T_world_body_estimated=T_estimated,
        scale=float(obj.scale), sim3_cam=sim3_cam, mass=obj.mass.mass, inertia=obj.mass.inertia, com=obj.mass.com,
        density=obj.mass.density, friction=obj.mass.friction,
        hulls=[f"{folder}/{obj.name}_collision_{i}.obj" for i in range(len(obj.hulls))], collision=obj.collision,
        reconstructor=obj.reconstructor, selected_hypothesis=obj.selected_hypothesis,
        hypotheses=[{**h, "mesh": f"{folder}/hypotheses/{h['name']}.ply"} if h["name"] in obj.hypothesis_meshes else h
                    for h in obj.hypotheses],
        texture_seen_fraction=obj.texture_seen_fraction,
    )


def _attachment(obj: SceneObject, scene: Scene) -> str:
    if obj.static:
        return "static"
    if scene.parent_of(obj) is None:
        return "free"
    return "welded" if obj.joint is None else "jointed"


def _report(capture: Capture, results: list[ObjectResult], failures: dict[str, str], stability: StabilityResult,
            usd_issues: list[str], timings: dict[str, float], scene: Scene) -> Report:
    by_key = {o.key: o for o in scene.objects}
    per_object = {}
    for r in results:
        obj = by_key.get(r.key)
        fields: dict = {}
        if obj is not None:
            root, parent = scene.root_of(obj), scene.parent_of(obj)
            body = stability.bodies.get(obj.name, stability.bodies.get(root.name))  # welded: its root's
            if body is not None:
                fields = dataclasses.asdict(body)
            fields["static"] = root.static  # a part of a static object is held with it
            fields["welded_to"] = parent.name if parent is not None and obj.joint is None else None
            if obj.name in stability.joints:
                fields["joint_sweep"] = dataclasses.asdict(stability.joints[obj.name])
        if r.obj is not None:
            fields["collision"] = {**r.obj.collision, **r.obj.collision_candidates}
        name = obj.name if obj is not None else capture.objects[r.key].safe_name
        per_object[name] = ObjectReport(key=r.key, built=obj is not None, timings=r.timings,
                                        error=failures.get(r.key), **fields)
    for key, (name, reason) in capture.skipped.items():
        per_object[name] = ObjectReport(key=key, built=False, error=reason)
    return Report(stable=stability.stable, built=len(scene.objects),
                  failed=len([k for k in failures if k in capture.objects or k in capture.skipped]),
                  warnings=stability.warnings, initial_penetration=stability.initial_penetration, failures=failures,
                  usd_validation=usd_issues, objects=per_object, timings=timings,
                  joints_ok=all(j.collision_free and j.root_stable for j in stability.joints.values()))
