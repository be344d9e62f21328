"""The only orchestrator: per object and part, caching, parallelism, failure isolation, atomic output."""

from __future__ import annotations

import collections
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
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from real2sim.assets.cache import Cache, default_cache_dir, digest
from real2sim.capture import Capture, ObjectInfo, load_capture, sanitize_name
from real2sim.cluster import RETRIES, Cluster, run_in_folder, write_files
from real2sim.config import BuildConfig
from real2sim.errors import BuildError, CaptureError, OutputError, Real2SimError
from real2sim.geometry.pointmap import touches_image_border
from real2sim.manifest import CameraRecord, Manifest, ObjectRecord, ObjectReport, Report
from real2sim.mujoco_setup import load_mujoco
from real2sim.outdir import Staging, check_output, file_digests, is_unchanged_build, write_json
from real2sim.processes import init_pool_worker, worker_pool
from real2sim.records import BodyStability, Observation, StabilityResult
from real2sim.scene import CameraView, Scene, SceneObject
from real2sim.support import Support

# v2: hypothesis meshes kept; v3: generated appearance; v4: new geometric hypotheses; v5: mirror_far, 0.04
# thinness weight; v6: watertight stitches slits; v7: scored where it will rest, tapered mirrors; v8: free
# space past the outline (silhouette_tolerance, outline_violation); static objects keyed apart; v9: carved
# to 2 mm of the seen surface (carve_tolerance); v10: free objects on a flat 2 mm base (flat_base), RecGen's
# registered samples turned onto the face they rest on (register.rest)
RECON_CACHE_VERSION = "recon-v10"
PART_RECON_VERSION = "part-v6"  # v2: parts seen flat are plates (objects keep their cache entries); v3: parts
# keep their carving and priors while objects' change (PART_PRIOR); v4: a plate's seen face is its points'
# fitted plane; v5, v6: its outline completed to a rectangle (v6: where a corner and two sides were seen)
TEXTURE_VERSION = "texture-v2"  # v2: sized by the object's pixel density (texture_size_for)


@dataclasses.dataclass
class ObjectResult:
    key: str
    ok: bool
    error: str = ""
    obj: SceneObject | None = None
    timings: dict = dataclasses.field(default_factory=dict)
    span: tuple[float, float] = (0.0, 0.0)
    """When it started and ended [s since the epoch]: the capture's object stage is its objects' span."""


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
                               occluders, capture.objects[key].id if key in capture.objects else -1))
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
    different reconstructor) or of the imported predictions (predictions.json and the meshes it
    names); '' for reconstructors without either."""
    if config.reconstructor == "import" and config.recon.predictions is not None:
        from real2sim.recon.imported import prediction_files

        files = prediction_files(Path(config.recon.predictions))
    elif config.reconstructor == "recgen":
        from real2sim.recgen.backend import WEIGHTS

        path = Path(config.recon.checkpoint or WEIGHTS)
        files = [path, path.with_name("config.json")]
    else:
        return ""
    files = [f for f in files if f.is_file()]
    return _files_content_digest(tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files))


def _recon_options(config: BuildConfig) -> dict:
    """The reconstruction options in a cache key; an unset --recon.predictions is left out (the option
    came after the caches it would otherwise invalidate; set, its files are in _weights_digest too)."""
    options = dataclasses.asdict(config.recon)
    if options.get("predictions") is None:
        options.pop("predictions", None)
    return options


def object_cache_key(observations: list[Observation], config: BuildConfig, part: bool = False,
                     static: bool = False) -> str:
    """Cache key of an object's reconstruction + texture: its observations, whether it is a part or
    static, the reconstruction config, the visual mesh's face budget and texture size, and the
    reconstructor's weights (collision settings have their own cache: changing them redoes collision only)."""
    placement: tuple = ("static",) if static and not part else ()  # a part's static flag changes nothing
    if config.reconstructor == "import":  # imported predictions name the object by its id
        placement += ("obj_id", observations[0].obj_id if observations else -1)
    return digest(RECON_CACHE_VERSION, _obs_digest(observations), PART_RECON_VERSION if part else False,
                  config.reconstructor, _weights_digest(config),
                  _recon_options(config), config.assets.target_faces, config.assets.texture_size,
                  TEXTURE_VERSION, *placement)


class StageClock:
    """Times named stages [s] into `timings`, announcing each to a progress callback."""

    def __init__(self, announce=None):
        self.timings: dict[str, float] = {}
        self.announce = announce
        self.started = time.time()  # wall clock: the twin may be written on another node of a cluster

    @contextlib.contextmanager
    def stage(self, name: str, label: str | None = None):
        if self.announce is not None:
            self.announce(label or name)
        t = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t

    def total(self) -> float:
        return time.time() - self.started


def build_object(key: str, info: ObjectInfo, observations: list[Observation], config: BuildConfig,
                 cache_root: str | None, events=None, recon_key: str | None = None,
                 tag: str | None = None) -> ObjectResult:
    """Reconstruct → watertight → texture → collision → mass for one object. Never raises.

    events: a queue that gets (tag, stage) as each stage starts (tag: `key` unless given)."""
    tag = tag or key
    started = time.time()
    result = _build_object(key, info, observations, config, cache_root, events, recon_key, tag)
    return dataclasses.replace(result, span=(started, time.time()))


def _build_object(key: str, info: ObjectInfo, observations: list[Observation], config: BuildConfig,
                  cache_root: str | None, events, recon_key: str | None, tag: str) -> ObjectResult:
    clock = StageClock(None if events is None else (lambda name: events.put((tag, name))))
    cache = Cache(Path(cache_root) if cache_root else None)
    try:
        recon, textured = _reconstruct_and_texture(
            observations, config, cache, info,
            recon_key or object_cache_key(observations, config, info.parent is not None, info.static), clock)
        obj = _simulation_object(key, info, observations, recon, textured, config, cache, clock)
        if events is not None:
            events.put((tag, "done"))
        return ObjectResult(key, True, obj=obj, timings=clock.timings)
    except Real2SimError as exc:
        return ObjectResult(key, False, error=str(exc), timings=clock.timings)
    except Exception as exc:  # isolate: one object never sinks the scene
        tb = traceback.format_exc(limit=3).strip().splitlines()[-1]
        return ObjectResult(key, False, error=f"{type(exc).__name__}: {exc} ({tb})", timings=clock.timings)


def _reconstruct_and_texture(observations: list[Observation], config: BuildConfig, cache: Cache,
                             info: ObjectInfo, recon_key: str, clock: StageClock):
    """(Reconstruction, TexturedMesh) of one object, from the cache when it holds them."""
    from real2sim.assets.texture import bake_texture
    from real2sim.assets.watertight import flat_base, make_watertight
    from real2sim.recon.registry import get_reconstructor

    with clock.stage("reconstruct"):
        cached = cache.get("object", recon_key)
        if cached is not None:
            return cached
        recon = get_reconstructor(config.reconstructor, config.recon).reconstruct(
            observations, part=info.parent is not None, static=info.static)
    with clock.stage("watertight"):
        world_mesh = make_watertight(recon.world_mesh(), config.assets.target_faces)
        if info.parent is None and not info.static:  # it rests on the support
            world_mesh = flat_base(world_mesh)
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
        border_views=[o.im_id for o in observations if touches_image_border(o.mask)],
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
    """Resolve every part's joint, make each drawer its front and tray (_complete_drawers), then cut
    each parent's collision hulls where its parts move (a drawer's bay stays free for the drawer),
    its mass properties from the opened shape. A part whose joint cannot be made is welded, a parent
    that cannot be opened keeps its hulls (both noted in failures under "<key> joint"), a drawer
    that cannot be modelled keeps its shape ("<key> drawer")."""
    import trimesh

    from real2sim.articulation import carve, keep_outs, open_hulls, resolve_joints, swept_pieces
    from real2sim.assets.collision import profile_for
    from real2sim.assets.physics import mass_properties

    for key, why in resolve_joints(scene, use_capture=config.joints == "capture").items():
        failures[f"{key} joint"] = why
    assets = config.assets
    profile = profile_for(assets.collision_profile, assets.max_hulls, assets.max_hull_vertices)
    max_hulls = profile.max_hulls
    _complete_drawers(scene, capture, config, profile, failures)
    margin = 0.5 * config.verify.max_penetration
    for parent in scene.objects:
        swept = {c.key: swept_pieces(parent, c) for c in scene.children(parent) if c.joint is not None}
        if not swept:
            continue
        children = [c for c in scene.children(parent) if c.key in swept]
        try:
            regions = [r for c in children for r in keep_outs(c, swept[c.key], margin)]
            opened, dropped = open_hulls(parent.hulls, regions, max_hulls)
        except Exception as exc:  # a failed boolean keeps the closed hulls; the sweep check reports overlaps
            failures[f"{parent.key} joint"] = f"opening the collision hulls for its parts failed: {exc}"
            continue
        if not opened:
            continue  # the parts' sweep swallowed the parent: keep it whole, the sweep check reports it
        parent.hulls = opened
        parent.collision = {**parent.collision, "primitive": None, "hulls": len(opened), "opened_for_parts": True,
                            "max_vertices": max(len(h.vertices) for h in opened)}
        if dropped > 0:  # the smallest pieces of the cut, beyond the profile's hull budget
            parent.collision["dropped_for_budget"] = round(dropped, 4)
        body_mesh = trimesh.Trimesh(parent.visual.vertices, parent.visual.faces, process=False)
        try:
            solid = carve(body_mesh, [p for pieces in swept.values() for p in pieces])
        except Exception:  # a failed boolean keeps the closed shape's mass
            continue
        if solid.volume > 0.05 * body_mesh.volume:
            weighed = capture.objects[parent.key].mass
            density = weighed / solid.volume if weighed is not None else parent.mass.density
            parent.mass = mass_properties(solid, density, parent.mass.friction)


def _complete_drawers(scene: Scene, capture: Capture, config: BuildConfig, profile,
                      failures: dict[str, str]) -> None:
    """Make each drawer its seen front and the open tray behind it (articulation.drawer_body): a
    drawer that opens shows its body and holds what is put in it. Its visual mesh is re-made and
    re-textured from its views, its hulls are the front's and the tray's boxes, its mass and its
    joint's dynamics follow the new shape. A failure keeps the reconstruction (noted under
    "<key> drawer")."""
    from real2sim.articulation import drawer_body

    for part in scene.objects:
        parent = scene.parent_of(part)
        if parent is None or part.joint is None:
            continue
        try:
            body = drawer_body(parent, part)
            if body is None:
                continue
            if profile.max_hulls < 1 + len(body.walls):
                raise ValueError(f"its front and tray need {1 + len(body.walls)} hulls, the collision budget "
                                 f"is {profile.max_hulls}")
            shift = _as_drawer(part, parent, body, observations_for(capture, part.key, scene.T_world_capture),
                               config, profile, capture.objects[part.key].mass)
            for child in scene.children(part):  # their joints are in the drawer's frame, whose origin moved
                if child.joint is not None:
                    child.joint = dataclasses.replace(child.joint, pos=child.joint.pos - shift)
        except Exception as exc:  # one part's geometry never sinks the scene
            failures[f"{part.key} drawer"] = (f"modelling it as a front and a tray failed ({type(exc).__name__}: "
                                              f"{exc}); kept its reconstruction")


def _as_drawer(part: SceneObject, parent: SceneObject, body, observations: list[Observation], config: BuildConfig,
               profile, weighed: float | None) -> np.ndarray:
    """The part made the drawer `body` (articulation.DrawerBody, world frame): its front (the part
    within body.front, its largest piece) and its tray. Its visual (re-textured), hulls (the front's
    within the front box as one capped hull, the tray's boxes), mass (`weighed` [kg] when given),
    scale and joint dynamics follow; its body frame moves to the new shape's box centre (turned as
    before). Returns that move (3,) [m, old body frame]; the part is unchanged when it raises."""
    import trimesh

    from real2sim.articulation import with_dynamics, world_mesh
    from real2sim.assets.collision import capped_hull, collision_fidelity
    from real2sim.assets.physics import mass_properties
    from real2sim.assets.texture import bake_texture
    from real2sim.assets.watertight import from_manifold, to_manifold

    assert part.joint is not None  # a drawer slides
    solid, front_box = to_manifold(world_mesh(part)), to_manifold(body.front)
    if solid is None:
        raise ValueError("its mesh is not closed")
    solid = max((solid ^ front_box).decompose(), key=lambda piece: piece.volume())
    for piece in body.walls:
        solid = solid + to_manifold(piece)
    world = from_manifold(solid)
    if not world.is_volume or len(solid.decompose()) != 1:
        raise ValueError("its front and tray do not make one closed solid")
    T_world_old = part.T_world_body
    shift = np.eye(4)
    shift[:3, 3] = world.copy().apply_transform(np.linalg.inv(T_world_old)).bounds.mean(axis=0)
    T_new_world = np.linalg.inv(T_world_old @ shift)
    visual = bake_texture(world, T_new_world, observations, config.assets.texture_size)
    old_hulls = [to_manifold(h.copy().apply_transform(T_world_old)) for h in part.hulls]
    clipped = [from_manifold(h ^ front_box) for h in old_hulls if h is not None]
    points = [h.vertices for h in clipped if len(h.vertices)] or [body.front.vertices]
    hulls = [h.copy().apply_transform(T_new_world)
             for h in [capped_hull(np.concatenate(points), profile.max_vertices), *body.walls]]
    mesh = trimesh.Trimesh(visual.vertices, visual.faces, process=False)
    density = weighed / mesh.volume if weighed is not None else part.mass.density
    drawer = dataclasses.replace(part, T_world_body=T_world_old @ shift, visual=visual, hulls=hulls,
                                 mass=mass_properties(mesh, density, part.mass.friction))
    joint = with_dynamics(part.joint, parent, drawer)
    T_new_old = T_new_world @ T_world_old
    hypotheses = {name: m.copy().apply_transform(T_new_old) for name, m in part.hypothesis_meshes.items()}
    collision = {**part.collision, "method": "drawer", "primitive": None, "hulls": len(hulls),
                 "max_vertices": max(len(h.vertices) for h in hulls), "fidelity": collision_fidelity(mesh, hulls),
                 "drop_test": None, "drawer_tray": len(body.walls),
                 "message": "modelled as a drawer: its front's hull and its tray's boxes"}
    # all computed: the part changes at once or not at all
    part.T_world_body, part.visual, part.hulls, part.mass = drawer.T_world_body, visual, hulls, drawer.mass
    part.texture_seen_fraction, part.hypothesis_meshes, part.joint = visual.seen_fraction, hypotheses, joint
    part.scale = float(np.ptp(visual.vertices, axis=0).max())  # canonical mesh = visual / scale in [-0.5, 0.5]³
    part.collision = collision
    return shift[:3, 3]


@dataclasses.dataclass(eq=False)
class ObjectJob:
    """One object's reconstruction and assets (build_object's arguments); progress shows it as `tag`."""

    tag: str
    key: str
    info: ObjectInfo
    observations: list[Observation]
    recon_key: str
    config: BuildConfig
    cache_root: str | None

    def run(self, events=None) -> ObjectResult:
        return build_object(self.key, self.info, self.observations, self.config, self.cache_root, events,
                            self.recon_key, self.tag)

    def cached(self) -> bool:
        """Whether the cache holds its reconstruction (then it takes milliseconds: run it here)."""
        return Cache(Path(self.cache_root) if self.cache_root else None).contains("object", self.recon_key)


def object_jobs(capture: Capture, config: BuildConfig, T_world_capture: np.ndarray, cache_root: str | None,
                tag_prefix: str = "") -> list[ObjectJob]:
    jobs = []
    for key, info in capture.objects.items():
        obs = observations_for(capture, key, T_world_capture)
        jobs.append(ObjectJob(tag_prefix + key, key, info, obs, object_cache_key(obs, config, info.parent is not None,
                                                                          info.static),
                              config, cache_root))
    return jobs


def _run_job(job: ObjectJob, events=None) -> ObjectResult:
    """An object job in a worker: a pool worker's progress goes to the queue it inherited."""
    return job.run(events if events is not None else _worker_events)


class LocalPool:
    """Forked worker processes of this machine (they die with the build); the executor interface
    that Ray's cluster.Cluster shares: submit, wait, get, events, drain, cancel.

    A worker that dies (a segfault in native code) breaks the whole process pool and every job in
    it; the pool is started again and each of those jobs run again, up to cluster.RETRIES times,
    as Ray does with a lost worker.
    """

    events = None
    """What jobs are given to put progress into (pool workers use the queue they inherited)."""

    def __init__(self, workers: int):
        self.workers = workers
        self._work: dict = {}  # handle → (fn, args, attempt)
        self._moved: dict = {}  # handle of a job lost with a broken pool → the handle of its rerun

    def __enter__(self) -> LocalPool:
        self.queue = multiprocessing.get_context("fork").Queue()  # progress events; inherited by the workers
        self._start()
        return self

    def _start(self) -> None:
        self._stack = contextlib.ExitStack()
        self.pool = self._stack.enter_context(worker_pool(self.workers, _init_worker, (self.queue,)))

    def __exit__(self, *exc) -> None:
        self._stack.__exit__(*exc)  # an error inside kills the workers at once
        self.queue.close()

    def submit(self, fn, *args):
        return self._submit(fn, args, 1)

    def _submit(self, fn, args: tuple, attempt: int):
        try:
            handle = self.pool.submit(fn, *args)
        except futures.process.BrokenProcessPool:
            self._rerun_lost()
            handle = self.pool.submit(fn, *args)
        self._work[handle] = (fn, args, attempt)
        return handle

    def _rerun_lost(self) -> None:
        """Start a new pool and submit again every job the broken one lost."""
        self._stack.__exit__(None, None, None)
        self._start()
        for handle, (fn, args, attempt) in list(self._work.items()):
            if handle.done() and isinstance(handle.exception(), futures.process.BrokenProcessPool):
                del self._work[handle]
                if attempt <= RETRIES:
                    self._moved[handle] = self._submit(fn, args, attempt + 1)

    def wait(self, handles: list, timeout: float) -> tuple[list, list]:
        done, pending = futures.wait(handles, timeout=timeout, return_when=futures.FIRST_COMPLETED)
        return list(done), list(pending)

    def get(self, handle):
        """A finished job's value (waiting for its rerun if its worker died); BuildError when its
        worker died on every try."""
        while True:
            if handle in self._moved:
                handle = self._moved.pop(handle)
                continue
            try:
                value = handle.result()
            except futures.process.BrokenProcessPool as exc:
                if handle in self._work:  # not yet submitted again
                    self._rerun_lost()
                    if handle in self._moved:
                        continue
                self._work.pop(handle, None)
                raise BuildError(f"worker crashed ({RETRIES + 1} tries): {exc}") from None
            self._work.pop(handle, None)
            return value

    def drain(self):
        while not self.queue.empty():
            yield self.queue.get_nowait()

    def cancel(self, handles: list) -> None:
        for handle in handles:
            handle.cancel()


def _drive(executor, pending: dict, progress, on_done) -> None:
    """Wait for every handle in `pending` (handle → what it is), streaming progress events, and
    call on_done(what, value, error) for each as it finishes; on_done may add to pending."""
    try:
        while pending:
            done, _ = executor.wait(list(pending), 0.2)
            progress.events(executor.drain())
            for handle in done:
                what = pending.pop(handle)
                try:
                    value, error = executor.get(handle), ""
                except Real2SimError as exc:  # bad input, no object built, a worker that died
                    value, error = None, str(exc)
                except Exception as exc:  # a defect: named, and the other jobs go on
                    value, error = None, f"{type(exc).__name__}: {exc}"
                on_done(what, value, error)
        progress.events(executor.drain())
    except BaseException:
        executor.cancel(list(pending))
        raise


def fork_safe_workers(workers: int, reconstructors: Iterable[str]) -> int:
    """How many forked worker processes may build objects of these reconstructors: one for RecGen
    (torch hangs in forked children once used; it uses every core anyway)."""
    return 1 if "recgen" in reconstructors else workers


def run_objects(jobs: list[ObjectJob], progress, workers: int, executor=None) -> dict[str, ObjectResult]:
    """Every job's result by tag: cached objects here (they take milliseconds), the rest on
    `executor` (a Ray cluster), else in `workers` forked processes, else here."""
    results: dict[str, ObjectResult] = {}
    inline = [j for j in jobs if j.cached()]
    remote = [j for j in jobs if j not in inline]
    if executor is None:
        workers = max(1, min(fork_safe_workers(workers, [j.config.reconstructor for j in jobs]), len(remote),
                             os.cpu_count() or 1))
        if workers == 1:
            inline, remote = jobs, []
    for job in inline:
        progress.start(job.tag, job.info.name)
        results[job.tag] = job.run(progress.queue)
        progress.finish(job.tag, results[job.tag])
    if not remote:
        return results
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(LocalPool(workers))
        pending = {_submit_job(executor, job): job for job in remote}
        for job in remote:
            progress.start(job.tag, job.info.name)

        def done(job, result, error):
            results[job.tag] = result if result is not None else ObjectResult(job.key, False, error=error)
            progress.finish(job.tag, results[job.tag])

        _drive(executor, pending, progress, done)
    return results


def _submit_job(executor, job: ObjectJob):
    """An object's job on the executor: on a cluster, a RecGen object takes a GPU where there is one."""
    if not isinstance(executor, Cluster):
        return executor.submit(_run_job, job, executor.events)
    gpus = 1 if job.config.reconstructor == "recgen" and executor.resources().get("GPU", 0) >= 1 else 0
    return executor.submit(_run_job, job, executor.events, num_gpus=gpus)


_worker_events = None


def _init_worker(parent_pid: int, events) -> None:
    global _worker_events
    init_pool_worker(parent_pid)
    _worker_events = events


class _NoProgress:
    queue = None

    def start(self, key, name): ...

    def events(self, events): ...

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


@dataclasses.dataclass
class PreparedBuild:
    """A capture read, its support found and its objects' jobs listed: what remains is to run the
    jobs (run_objects) and write the twin (write_twin)."""

    config: BuildConfig
    out: Path
    capture: Capture
    support: Support
    cache_root: str | None
    clock: StageClock
    jobs: list[ObjectJob]
    inputs: str
    """build_inputs of a build of many captures (its report.json's `inputs`); "" for others."""


def prepare_build(config: BuildConfig, progress, capture: Capture | None = None, tag_prefix: str = "",
                  out: Path | None = None, inputs: str | None = None) -> PreparedBuild:
    """--out checked (unless given), then the capture read and its support plane estimated (see build)."""
    from real2sim.support import estimate_support

    clock = StageClock((progress or _NoProgress()).stage)
    config.formats()  # a bad --format fails before any work
    out = out or output_path(config)
    with clock.stage("load_capture", "reading capture"):
        if capture is None:
            capture = load_capture(config.capture, config.capture_options.max_depth,
                                   depth_8bit_mm=config.capture_options.depth_8bit_mm)
    with clock.stage("support", "estimating support plane"):
        support = estimate_support(capture, config.support)
    if config.reconstructor == "import" and config.recon.predictions is not None:
        from real2sim.recon.imported import predictions_folder

        folder = predictions_folder(config.recon.predictions, capture.name)
        config = dataclasses.replace(config, recon=dataclasses.replace(config.recon, predictions=folder))
    cache_root = None if config.no_cache else str(config.cache_dir or default_cache_dir())
    jobs = object_jobs(capture, config, support.T_world_capture, cache_root, tag_prefix)
    return PreparedBuild(config, out, capture, support, cache_root, clock, jobs, inputs or "")


def build(config: BuildConfig, progress=None, capture: Capture | None = None, executor=None) -> Report:
    """Build the digital twin of config.capture into config.out (atomically).

    Stages: read the capture → support plane → objects (in parallel: config.workers processes, or
    the tasks of `executor`, a cluster.Cluster) → scene → MJCF (objects MuJoCo refuses are dropped)
    → interpenetration → stability → USD → preview.png → manifest and report.

    Returns:
        the report (also written to OUT/report.json), with `out` set.

    Raises:
        CaptureError: bad input (nothing is written).
        OutputError: the output location cannot be used (nothing is touched).
        BuildError: no object could be built (nothing is written).
    """
    progress = progress or _NoProgress()
    prepared = prepare_build(config, progress, capture)
    with prepared.clock.stage("objects", "building objects"):
        results = run_objects(prepared.jobs, progress, config.workers, executor)
    with Staging(prepared.out, force=config.force) as staging:
        report = write_twin(staging.path, prepared, [results[j.tag] for j in prepared.jobs], progress)
        staging.commit()
    return dataclasses.replace(report, out=prepared.out)


def write_twin(folder: Path, prepared: PreparedBuild, results: list[ObjectResult], progress=None) -> Report:
    """The twin of built objects written into `folder` (the build's staging folder): joints, the
    scene resting on its support, MJCF, interpenetration, stability, USD, preview, manifest, report.

    Raises:
        BuildError: no object could be built, or MuJoCo loads none of them.
    """
    progress = progress or _NoProgress()
    config, capture, support, clock, out = (prepared.config, prepared.capture, prepared.support, prepared.clock,
                                            prepared.out)
    clock.announce = progress.stage
    built, failures = _built_objects(results, capture, config)
    scene = _scene(capture, support, built, config)
    with clock.stage("joints", "estimating joints"):
        _articulate(scene, capture, config, failures)
    _rest_on_support(scene)  # on the collision geometry as written: opening a parent may lift its base
    T_estimated = {o.name: o.T_world_body.copy() for o in built}
    scene_cache = Cache(Path(prepared.cache_root) if prepared.cache_root else None)
    with clock.stage("assemble", "writing assets"):
        xml = _assemble_mjcf(folder, scene, failures, out, scene_cache, config, progress)
    with clock.stage("verify", "simulating 2 s in MuJoCo"):
        scene_key = _files_digest(folder)  # the written scene: keys the simulation and the render
        stability = _stability(xml, scene_key, scene, scene_cache, config)
    usd_issues = _write_other_formats(folder, scene, config.formats(), clock)
    if config.preview_image:
        with clock.stage("preview", "rendering preview.png"):
            _preview_png(folder, xml, scene_key, capture, scene_cache, failures)
    if "mjcf" not in config.formats():
        (folder / "scene.xml").unlink()
        shutil.rmtree(folder / "objects")
    clock.timings["total"] = clock.total()
    report = dataclasses.replace(_report(capture, results, failures, stability, usd_issues, clock.timings, scene),
                                 inputs=prepared.inputs)
    write_json(folder / "report.json", report.to_json())
    manifest = _manifest(capture, scene, support, T_estimated, config.formats())
    manifest = dataclasses.replace(manifest, files=file_digests(folder))  # what a rebuild may replace
    write_json(folder / "manifest.json", manifest.to_json())
    return report


@dataclasses.dataclass
class CaptureOutcome:
    """How one capture of build_many went: status is "built", "current" (its twin was complete and
    up to date, so it was not rebuilt), "failed", "bad input" or "refused" (its twin folder would
    lose files); error says why."""

    capture: Path
    out: Path
    status: str
    report: Report | None = None
    error: str = ""


def build_many(config: BuildConfig, captures: list[Path], out_root: Path, progress=None,
               executor=None) -> list[CaptureOutcome]:
    """One twin per capture, under out_root/<capture name>/, each written atomically.

    The objects of all captures share the workers (`executor`: a cluster.Cluster; else
    config.workers forked processes), and a capture's twin is written, by a worker too, as soon as
    its objects are done. A capture that fails is reported and the others go on. A twin that is
    complete (its files as written) and current (build_inputs unchanged) is not rebuilt.
    """
    names = twin_names(captures)

    def prepare(capture: Path, name: str) -> PreparedBuild | CaptureOutcome:
        cfg = dataclasses.replace(config, capture=capture, out=out_root / name)
        out = Path(os.path.abspath(out_root / name))
        try:
            _check_apart(out, captures)
            inputs = build_inputs(cfg)
            if is_current(out, inputs):
                return CaptureOutcome(capture, out, "current", Report.load(out))
            check_output(out, capture, config.force)
            return prepare_build(cfg, progress, tag_prefix=f"{name}/", out=out, inputs=inputs)
        except CaptureError as exc:
            return CaptureOutcome(capture, out, "bad input", error=str(exc))
        except OutputError as exc:
            return CaptureOutcome(capture, out, "refused", error=str(exc))
        except Real2SimError as exc:
            return CaptureOutcome(capture, out, "failed", error=str(exc))
        except OSError as exc:
            return CaptureOutcome(capture, out, "failed", error=f"{exc.filename or capture}: {exc.strerror or exc}")
        except Exception as exc:  # a defect: named, and the other captures go on
            return CaptureOutcome(capture, out, "failed", error=f"{capture}: {type(exc).__name__}: {exc}")

    outcomes: dict[str, CaptureOutcome] = {}
    workers = fork_safe_workers(config.workers, [config.reconstructor])
    build_prepared(((name, functools.partial(prepare, capture, name)) for capture, name in zip(captures, names,
                                                                                                strict=True)),
                   outcomes, workers, progress, executor)
    return [outcomes[name] for name in names]


def build_prepared(builds: Iterable[tuple[str, Callable[[], PreparedBuild | CaptureOutcome]]],
                   outcomes: dict[str, CaptureOutcome], workers: int, progress=None, executor=None) -> None:
    """Build each (name, prepare) of builds into outcomes[name]: prepare() gives the PreparedBuild
    (or the CaptureOutcome of a capture that needs no build), its objects run on the workers
    (cached ones here), and its twin is written by a worker as soon as they are done: a twin
    ready to write goes before any object still waiting.

    Captures are prepared here a few at a time while the workers build the objects of earlier
    ones: at most 2 × workers + 1 (and MAX_CAPTURES_HELD) are held in memory, however many there
    are; serially, one.
    """
    progress = progress or _NoProgress()
    stagings: dict[str, Staging] = {}
    with contextlib.ExitStack() as stack:
        # on an interrupt: the workers stopped first (the local pool's exit), then no staged twin stays
        stack.callback(_remove_staged, stagings)
        if executor is None:
            workers = max(1, min(workers, os.cpu_count() or 1))
            executor = stack.enter_context(LocalPool(workers)) if workers > 1 else SerialExecutor()
        else:
            workers = max(1, int(executor.resources().get("CPU", 1)))
        _Scheduler(executor, workers, progress, outcomes, stagings).run(iter(builds))


def _remove_staged(stagings: dict[str, Staging]) -> None:
    for staging in stagings.values():
        staging.__exit__(None, None, None)


MAX_CAPTURES_HELD = 64
"""Captures read and waiting for their twin at any time, whatever the cluster's size."""


class _Scheduler:
    """build_prepared's bookkeeping: which captures are held, which jobs wait, which run."""

    def __init__(self, executor, workers: int, progress, outcomes: dict[str, CaptureOutcome],
                 stagings: dict[str, Staging]):
        self.executor, self.workers, self.progress, self.outcomes = executor, workers, progress, outcomes
        self.stagings = stagings  # twin folders being written on this machine (build_prepared removes them)
        serial = isinstance(executor, SerialExecutor)
        self.window = 1 if serial else min(2 * workers + 1, MAX_CAPTURES_HELD)
        self.prepared: dict[str, PreparedBuild] = {}
        self.results: dict[str, dict[str, ObjectResult]] = {}
        self.twins: collections.deque[str] = collections.deque()
        self.objects: collections.deque[tuple[str, ObjectJob]] = collections.deque()
        self.pending: dict = {}

    def run(self, todo) -> None:
        self.todo = todo
        try:
            self.refill()
            self.submit_ready()
            _drive(self.executor, self.pending, self.progress, self.done)
        except BaseException:  # Ctrl-C while preparing: what was submitted stops too
            self.executor.cancel(list(self.pending))
            raise

    def refill(self) -> None:
        """Prepare captures until `window` are held (cached objects are built right here)."""
        while len(self.prepared) < self.window:
            item = next(self.todo, None)
            if item is None:
                return
            name, prepare = item
            build = prepare()
            if isinstance(build, CaptureOutcome):
                self.outcomes[name] = build
                continue
            self.prepared[name], self.results[name] = build, {}
            for job in build.jobs:
                self.progress.start(job.tag, f"{name}/{job.info.name}")
                if job.cached():  # milliseconds: here, not on a worker
                    self.object_done(name, job, job.run(self.progress.queue), "")
                else:
                    self.objects.append((name, job))
            if not build.jobs:
                self.twins.append(name)  # fails at once: no object

    def submit_ready(self) -> None:
        """Keep `workers` jobs running, a twin ready to write before any waiting object."""
        while len(self.pending) < self.workers and (self.twins or self.objects):
            if self.twins:
                name = self.twins.popleft()
                self.pending[self.submit_twin(name)] = ("twin", name)
            else:
                name, job = self.objects.popleft()
                self.pending[_submit_job(self.executor, job)] = ("object", (name, job))

    def submit_twin(self, name: str):
        build = self.prepared[name]
        results = self.results.pop(name)  # the driver lets them go: the twin task has them
        spans = [r.span for r in results.values() if r.span != (0.0, 0.0)]
        if spans:
            build.clock.timings["objects"] = max(e for _, e in spans) - min(b for b, _ in spans)
        build.clock.announce = None  # the driver's progress display stays here
        ordered = [results[j.tag] for j in build.jobs]
        lean = dataclasses.replace(build, jobs=[])
        self.progress.stage(f"{name}: writing the twin")
        if isinstance(self.executor, Cluster):  # written on its node, its files returned
            return self.executor.submit(run_in_folder, write_twin, lean, ordered)
        staging = self.stagings[name] = Staging(build.out, force=build.config.force)  # this machine: in place
        return self.executor.submit(write_twin, staging.path, lean, ordered)

    def object_done(self, name: str, job: ObjectJob, value, error: str) -> None:
        result = value if value is not None else ObjectResult(job.key, False, error=error)
        self.results[name][job.tag] = result
        self.progress.finish(job.tag, result)
        if len(self.results[name]) == len(self.prepared[name].jobs):
            self.twins.append(name)

    def done(self, what, value, error) -> None:
        kind, item = what
        if kind == "object":
            name, job = item
            self.object_done(name, job, value, error)
        else:
            self.outcomes[item] = self.written(self.prepared.pop(item), self.stagings.pop(item, None), value, error)
            self.refill()
        self.submit_ready()

    @staticmethod
    def written(build: PreparedBuild, staging: Staging | None, value, error: str) -> CaptureOutcome:
        """The outcome of a twin task: its folder put in place (atomically)."""
        capture, out = build.config.capture, build.out
        try:
            if value is None:
                where = str(capture)
                return CaptureOutcome(capture, out, "failed", error=error if error.startswith(where)
                                      else f"{where}: {error}")
            if staging is None:  # from a cluster node: the report and the files it wrote
                report, files = value
                staging = Staging(out, force=build.config.force)
                write_files(staging.path, files)
            else:
                report = value
            staging.commit()
        except OutputError as exc:  # the folder changed meanwhile: it is kept, the twin discarded
            return CaptureOutcome(capture, out, "refused", error=str(exc))
        except OSError as exc:
            return CaptureOutcome(capture, out, "failed", error=f"{out}: {exc.strerror or exc}")
        finally:
            if staging is not None:
                staging.__exit__(None, None, None)
        return CaptureOutcome(capture, out, "built", dataclasses.replace(report, out=out))


class SerialExecutor:
    """The executor interface (see LocalPool) running each job at once, here."""

    def __init__(self):
        self._events: list = []
        self.events = self  # jobs put their progress here

    def put(self, event) -> None:
        self._events.append(event)

    def submit(self, fn, *args):
        handle: futures.Future = futures.Future()
        try:
            handle.set_result(fn(*args))
        except Exception as exc:
            handle.set_exception(exc)
        return handle

    def wait(self, handles: list, timeout: float) -> tuple[list, list]:
        return list(handles), []

    def get(self, handle):
        return handle.result()

    def drain(self):
        events, self._events = self._events, []
        yield from events

    def cancel(self, handles: list) -> None: ...


def twin_names(captures: list[Path]) -> list[str]:
    """The folder name of each capture's twin: the capture folder's name, with as many of its
    parents' names before it as make it unique (ycbv/test/000048 and lmo/test/000048 →
    ycbv_test_000048 and lmo_test_000048).

    Raises:
        CaptureError: a capture given twice.
    """
    paths = [Path(os.path.abspath(c)) for c in captures]
    depth = [1] * len(paths)

    def name(i: int) -> str:
        return "_".join(paths[i].parts[-depth[i]:])

    while True:
        names = [name(i) for i in range(len(paths))]
        clashing = [i for i, n in enumerate(names) if names.count(n) > 1]
        if not clashing:
            return names
        for i in clashing:
            if depth[i] >= len(paths[i].parts) - 1:
                same = [str(captures[j]) for j in clashing if names[j] == names[i]]
                raise CaptureError(f"{same[0]}, {same[1]}: the same capture given twice")
            depth[i] += 1


def _check_apart(out: Path, captures: list[Path]) -> None:
    """OutputError when a twin folder is, holds, or lies in any capture of the build."""
    target = out.resolve()
    for capture in captures:
        root = Path(capture).resolve()
        if target == root or root in target.parents or target in root.parents:
            raise OutputError(f"{out}: is, holds or lies inside the capture {capture}; choose another --out")


def is_current(out: Path, inputs: str) -> bool:
    """Whether out holds a build exactly as written (see outdir.is_unchanged_build) from these
    inputs, with every object built."""
    if not is_unchanged_build(out):
        return False
    try:
        report = Report.load(out)
    except Real2SimError:
        return False
    return report.inputs == inputs and not report.failed  # failed objects are tried again


BUILD_ONLY_OPTIONS = ("capture", "out", "force", "workers", "strict", "cache_dir", "no_cache", "preview",
                      "preview_host", "preview_port", "ray", "ray_address")
"""BuildConfig fields that do not change the twin (left out of build_inputs)."""


def build_inputs(config: BuildConfig) -> str:
    """Digest of what a build of config reads: the capture's files, the options that shape the
    twin, the reconstructor's weights, real2sim's version and cache versions.

    Raises:
        OSError: a file of the capture cannot be read.
    """
    import hashlib
    from importlib import metadata

    try:
        version = metadata.version("real2sim")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        version = "source"
    root = Path(config.capture)
    options = {k: v for k, v in dataclasses.asdict(config).items() if k not in BUILD_ONLY_OPTIONS}
    h = hashlib.sha256(digest(version, RECON_CACHE_VERSION, PART_RECON_VERSION, TEXTURE_VERSION,
                              _weights_digest(config),
                              repr(options)).encode())
    for path in sorted(f for f in root.rglob("*") if f.is_file()):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        with open(path, "rb") as f:
            while block := f.read(1 << 20):  # a file at a time, in blocks
                h.update(block)
    return h.hexdigest()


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
            if r.obj.border_views and len(r.obj.border_views) == len(r.obj.views):  # no view sees all of it
                fields["cut_off_views"] = list(r.obj.border_views)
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
