"""Collision geometry: per object the cheapest candidate that reaches the fidelity target — a
fitted primitive, one convex hull, then CoACD with a growing hull budget — every hull capped in
vertices by an enclosing simplification; fidelity = volume IoU of the collision union against the
watertight mesh. CoACD runs in a child process (crash-isolated, bounded in time); results are
cached by a hash of the normalised mesh and the settings."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from real2sim.assets.cache import Cache, digest
from real2sim.assets.primitives import Primitive, fit_primitives
from real2sim.assets.watertight import decimate

COLLISION_CACHE_VERSION = "collision-v4"  # v4: mjx cylinders are 20-sided prisms
PRIMITIVE_KINDS = ("box", "cylinder", "sphere")
FIT_FACES = 800  # primitives are sized against a copy simplified to this many faces
MIN_HULL_VOLUME = 1e-9  # m^3 (a 1 mm cube): MuJoCo refuses meshes this thin ("mesh volume is too small")
# CoACD passes, cheapest first: (concavity threshold, hull budget). A pass runs only while the
# previous one missed the fidelity target, up to the profile's budget (see _schedule).
COACD_SCHEDULE = ((0.2, 4), (0.1, 8), (0.05, 16), (0.03, 32))
# Without CoACD's remeshing a pass is fast and exact on clean meshes but can crash or stall on
# others: past this many seconds it is retried with remeshing ("auto").
OFF_PASS_SECONDS = 10.0
COACD_PARAMS = {"resolution": 1000, "mcts_iterations": 60, "mcts_max_depth": 2,
                "mcts_nodes": 12, "seed": 0}


@dataclasses.dataclass(frozen=True)
class CollisionProfile:
    """What a target simulator accepts.

    Attributes:
        name: 'default', 'physx' or 'mjx'.
        max_hulls: convex pieces per object at most.
        max_vertices: vertices per convex piece at most.
        native_primitives: primitive kinds written as the simulator's own geoms (others as meshes).
        primitive_slack: a primitive is accepted this much below the fidelity target.
        hull_inset: a capped hull may lie this far inside the dense one (at most 1% of the
            object's size) [m]: an object rests at most this much lower.
        max_face_vertices: a cylinder written as a mesh is a prism with this many sides, so that
            no face has more vertices (None: its capped hull, whose caps are single large faces).
    """

    name: str
    max_hulls: int
    max_vertices: int
    native_primitives: tuple[str, ...]
    primitive_slack: float = 0.0
    hull_inset: float = 0.001
    max_face_vertices: int | None = None


PROFILES = {
    "default": CollisionProfile("default", 16, 64, ("box", "cylinder", "sphere")),
    # PhysX cooks at most 255 vertices per convex mesh.
    "physx": CollisionProfile("physx", 32, 255, ("box", "cylinder", "sphere")),
    # MJX: contact cost and compile time grow with pieces and vertices; boxes and spheres are cheap, a
    # cylinder against the support box is not implemented (a mesh then). 32 vertices made a lying
    # marker of the DexYCB fixture roll away; 64 rest it (jit compile 22 s either way). MJX's convex
    # collision misbehaves on faces of more than 20 vertices (it warns): a capped cylinder's 32-gon
    # caps launched a resting can at 6 m/s, so a cylinder is a 20-sided prism.
    "mjx": CollisionProfile("mjx", 8, 64, ("box", "sphere"), primitive_slack=0.05, max_face_vertices=20),
}


def profile_for(name: str, max_hulls: int | None = None, max_vertices: int | None = None) -> CollisionProfile:
    """A named profile with optional overrides of its hull budget and vertex cap."""
    base = PROFILES[name]
    return dataclasses.replace(base, max_hulls=max_hulls or base.max_hulls,
                               max_vertices=max_vertices or base.max_vertices)


@dataclasses.dataclass
class CollisionResult:
    """The collision geometry of one mesh.

    Attributes:
        hulls: convex pieces, same frame as the input mesh (a primitive in mesh form).
        fidelity: volume IoU of the hull union against the mesh (1 = exact).
        method: the chosen candidate: 'box', 'cylinder', 'sphere', 'convex_hull' or 'coacd'.
        primitive: the geom to write natively (a primitive the profile's simulator has), else None.
        message: why the fidelity target was missed or a CoACD pass failed, else ''.
        candidates: per candidate tried: method, hulls, max_vertices, fidelity, seconds.
        dense: the chosen candidate's uncapped hulls (the mesh's convex hull for a primitive): the
            drop test's reference.
        drop_test: the chosen geometry settled beside the dense hulls (`drop_test.drop_test`).
        cached: served from the cache.
    """

    hulls: list[trimesh.Trimesh]
    fidelity: float
    method: str
    primitive: Primitive | None = None
    message: str = ""
    candidates: list[dict] = dataclasses.field(default_factory=list)
    dense: list[trimesh.Trimesh] = dataclasses.field(default_factory=list)
    drop_test: dict = dataclasses.field(default_factory=dict)
    cached: bool = False

    @property
    def max_vertices(self) -> int:
        return max((len(h.vertices) for h in self.hulls), default=0)

    def summary(self) -> dict:
        """The manifest's `collision` entry."""
        return {"method": self.method, "fidelity": self.fidelity, "hulls": len(self.hulls),
                "max_vertices": self.max_vertices,
                "primitive": self.primitive.to_json() if self.primitive is not None else None,
                "drop_test": self.drop_test, "message": self.message}


def _normalise(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    """Vertices centred and scaled into the unit cube (the cache key is scale-free)."""
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    scale = float(np.max(hi - lo))
    return (mesh.vertices - centre) / scale, centre, scale


def run_coacd_isolated(vertices: np.ndarray, faces: np.ndarray, params: dict,
                       timeout: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Run CoACD in a child Python process.

    Raises:
        RuntimeError: on crash, timeout or empty output (message says which).
    """
    with tempfile.TemporaryDirectory(prefix="real2sim-coacd-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, vertices=vertices, faces=faces)
        cmd = [sys.executable, "-m", "real2sim.assets.coacd_worker", str(src), str(dst), json.dumps(params),
               str(os.getpid())]  # the child dies with this process (processes.die_with_parent)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"CoACD timed out after {timeout:.0f} s") from None
        if proc.returncode != 0 or not dst.exists():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
            raise RuntimeError(f"CoACD failed ({tail[0]})")
        data = np.load(dst)
        count = int(data["count"])
        parts = [(data[f"v{i}"], data[f"f{i}"]) for i in range(count)]
    if not parts:
        raise RuntimeError("CoACD returned no hulls")
    return parts


class Fidelity:
    """Volume IoU against one watertight mesh (manifold3d booleans; the mesh converted once)."""

    def __init__(self, mesh: trimesh.Trimesh):
        from real2sim.assets.watertight import to_manifold

        self.target = to_manifold(mesh)
        self.volume = self.target.volume() if self.target is not None else 0.0

    def __call__(self, hulls: list[trimesh.Trimesh] | trimesh.Trimesh) -> float:
        import manifold3d

        hulls = [hulls] if isinstance(hulls, trimesh.Trimesh) else hulls
        pieces = [manifold3d.Manifold.hull_points(np.asarray(h.vertices, dtype=np.float32)) for h in hulls]
        if self.target is None or not pieces:
            return 0.0
        union = pieces[0] if len(pieces) == 1 else manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add)
        common = (union ^ self.target).volume()
        both = union.volume() + self.volume - common
        return float(min(common / both, 1.0)) if both > 0 else 0.0  # ≤ 1 also for a self-intersecting mesh


def collision_fidelity(mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh]) -> float:
    """Volume IoU of the union of hulls and the mesh."""
    return Fidelity(mesh)(hulls)


def _directions(normals: np.ndarray, areas: np.ndarray, count: int, iterations: int = 8) -> np.ndarray:
    """count unit directions summarising face normals: area-weighted spherical k-means, seeded by
    farthest-point sampling from the largest face."""
    chosen = [int(np.argmax(areas))]
    closeness = normals @ normals[chosen[0]]
    for _ in range(min(count, len(normals)) - 1):
        nxt = int(np.argmin(closeness))
        chosen.append(nxt)
        closeness = np.maximum(closeness, normals @ normals[nxt])
    centres = normals[chosen]
    for _ in range(iterations):
        label = np.argmax(normals @ centres.T, axis=1)
        sums = np.zeros_like(centres)
        np.add.at(sums, label, normals * areas[:, None])
        norm = np.linalg.norm(sums, axis=1)
        centres = np.where(norm[:, None] > 1e-12, sums / np.maximum(norm, 1e-12)[:, None], centres)
    return centres


def _intersect(normals: np.ndarray, offsets: np.ndarray, interior: np.ndarray) -> np.ndarray | None:
    """Corners (K, 3) of the polytope x·n ≤ offset (None when unbounded or degenerate)."""
    from scipy.spatial import HalfspaceIntersection

    try:
        corners = HalfspaceIntersection(np.column_stack([normals, -offsets]), interior).intersections
    except Exception:  # unbounded (normals not spanning every side) or degenerate
        return None
    return corners if np.isfinite(corners).all() else None


def _unique(corners: np.ndarray, scale: float) -> np.ndarray:
    q = scale * 1e-6
    return np.unique(np.round(corners / q), axis=0) * q


def capped_hull(points: np.ndarray, max_vertices: int, inset: float = 0.0) -> trimesh.Trimesh:
    """The convex hull of points; above max_vertices, a polytope with at most max_vertices vertices
    that encloses the hull shrunk by `inset` [m] (every plane lies at most inset inside a tangent
    plane, so an object resting on it sits at most inset lower than on the dense hull).

    The polytope starts as planes tangent to the hull along its main face directions (area-weighted
    clusters of face normals), then greedily takes the hull's own face plane that cuts off its
    corner farthest outside the hull, while the vertex count allows.
    """
    hull = trimesh.convex.convex_hull(points)
    if len(hull.vertices) <= max_vertices:
        return hull
    verts = np.asarray(hull.vertices)
    scale = float(np.ptp(verts, axis=0).max())
    interior = verts.mean(axis=0)
    face_n = np.asarray(hull.face_normals)
    face_d = np.einsum("ij,ij->i", face_n, verts[hull.faces[:, 0]]) - inset
    best = None
    count = max(max_vertices // 4 + 2, 4)
    while best is None and count >= 4:
        normals = _directions(face_n, np.asarray(hull.area_faces), count)
        offsets = (verts @ normals.T).max(axis=0) - inset
        corners = _intersect(normals, offsets, interior)
        if corners is not None and np.ptp(corners, axis=0).max() < 10 * scale:
            corners = _unique(corners, scale)
            if len(corners) <= max_vertices:
                best = corners
        count -= 1
    if best is None:
        if inset > 0:
            return capped_hull(points, max_vertices, 0.0)
        return hull.bounding_box_oriented  # 8 vertices, always enclosing
    for _ in range(4 * max_vertices):
        outside = best @ face_n.T - face_d  # (K, F) how far each corner lies beyond each hull face
        corner = int(np.argmax(outside.max(axis=1)))
        if outside[corner].max() < 1e-4 * scale:
            break
        plane = int(np.argmax(outside[corner]))
        trial_n = np.vstack([normals, face_n[plane]])
        trial_d = np.append(offsets, face_d[plane])
        corners = _intersect(trial_n, trial_d, interior)
        if corners is None:
            break
        corners = _unique(corners, scale)
        if len(corners) > max_vertices:
            break
        normals, offsets, best = trial_n, trial_d, corners
    try:
        return trimesh.convex.convex_hull(best)
    except Exception:  # qhull on a degenerate corner set
        return hull.bounding_box_oriented


def _hulls(parts, centre: np.ndarray, scale: float) -> list[trimesh.Trimesh]:
    """Hulls back in the mesh frame; slivers (degenerate or below MIN_HULL_VOLUME) are dropped."""
    hulls = [trimesh.Trimesh(v * scale + centre, f, process=True) for v, f in parts]
    out = []
    for h in hulls:
        if len(h.faces) < 4:
            continue
        try:
            hull = h.convex_hull
        except Exception:  # qhull on coplanar points
            continue
        if hull.is_volume and hull.volume > MIN_HULL_VOLUME:
            out.append(hull)
    return out


@dataclasses.dataclass
class _Candidate:
    method: str
    hulls: list[trimesh.Trimesh]
    dense: list[trimesh.Trimesh]
    fidelity: float
    seconds: float
    primitive: Primitive | None = None

    def summary(self) -> dict:
        return {"method": self.method, "hulls": len(self.hulls),
                "max_vertices": max(len(h.vertices) for h in self.hulls), "fidelity": round(self.fidelity, 4),
                "seconds": round(self.seconds, 3)}


def _primitive_form(primitive: Primitive, profile: CollisionProfile, fidelity: Fidelity, inset: float):
    """(hull meshes, the native primitive or None, fidelity) of a fitted primitive under a profile."""
    fine = primitive.mesh(fine=True)
    if primitive.kind in profile.native_primitives:  # simulated exactly: its fidelity is the fine mesh's
        form = primitive.mesh()  # the hull file (USD, preview) within the vertex cap
        if len(form.vertices) > profile.max_vertices:
            form = capped_hull(fine.vertices, profile.max_vertices)
        return [form], primitive, fidelity(fine)
    if primitive.kind == "cylinder" and profile.max_face_vertices:
        hulls = [primitive.mesh(sections=profile.max_face_vertices)]
    else:
        hulls = [capped_hull(fine.vertices, profile.max_vertices, inset)]
    return hulls, None, fidelity(hulls)


def _candidates(mesh: trimesh.Trimesh, profile: CollisionProfile, timeout: float, accept):
    """Candidates cheapest first, stopping at the first that `accept`s. Yields _Candidate, and a
    str message when a CoACD pass failed (the search stops there)."""
    fidelity = Fidelity(mesh)
    inset = min(profile.hull_inset, 0.01 * float(mesh.extents.max()))
    t = time.perf_counter()
    proxy = decimate(mesh, FIT_FACES) if len(mesh.faces) > FIT_FACES else None  # fitting is ~100 booleans
    fit = Fidelity(proxy) if proxy is not None else fidelity
    primitive, _ = fit_primitives(mesh, fit if fit.target is not None else fidelity)[0]
    hulls, native, score = _primitive_form(primitive, profile, fidelity, inset)
    candidate = _Candidate(primitive.kind, hulls, [mesh.convex_hull], score, time.perf_counter() - t, native)
    yield candidate
    if accept(candidate):
        return
    t = time.perf_counter()
    hull = capped_hull(np.asarray(mesh.vertices), profile.max_vertices, inset)
    candidate = _Candidate("convex_hull", [hull], [mesh.convex_hull], fidelity([hull]), time.perf_counter() - t)
    yield candidate
    if accept(candidate):
        return
    unit, centre, scale = _normalise(mesh)
    deadline = time.monotonic() + timeout
    preprocess = "off"  # CoACD's own remeshing (resolution 50) costs fidelity: only after a crash
    for threshold, budget in _schedule(profile.max_hulls):
        t = time.perf_counter()
        dense = None
        while dense is None:
            left = deadline - time.monotonic()
            if left <= 1.0:
                yield f"CoACD time budget ({timeout:.0f} s) spent before the {budget}-hull pass"
                return
            params = {**COACD_PARAMS, "threshold": threshold, "max_convex_hull": budget, "preprocess_mode": preprocess}
            limit = min(left, OFF_PASS_SECONDS) if preprocess == "off" else left
            try:
                dense = _hulls(run_coacd_isolated(unit, np.asarray(mesh.faces), params, limit), centre, scale)
            except RuntimeError as exc:
                if preprocess == "off" and limit < left:  # a crash, or stuck on this mesh: let CoACD remesh it
                    preprocess = "auto"
                    continue
                yield f"{exc} in the {budget}-hull pass"
                return
        if not dense:
            yield f"CoACD gave only slivers in the {budget}-hull pass"
            continue
        hulls = [h for h in (_capped_piece(h, profile.max_vertices, inset) for h in dense) if h is not None]
        if not hulls:
            continue
        candidate = _Candidate("coacd", hulls, dense, fidelity(hulls), time.perf_counter() - t)
        yield candidate
        if accept(candidate):
            return


def _schedule(max_hulls: int) -> list[tuple[float, int]]:
    """The CoACD passes within a hull budget: COACD_SCHEDULE's up to it, then one at the budget."""
    passes = [(threshold, budget) for threshold, budget in COACD_SCHEDULE if budget <= max_hulls]
    if not passes or passes[-1][1] < max_hulls:
        finer = [threshold for threshold, budget in COACD_SCHEDULE if budget > max_hulls]
        passes.append((finer[0] if finer else COACD_SCHEDULE[-1][0], max_hulls))
    return passes


def _capped_piece(hull: trimesh.Trimesh, max_vertices: int, inset: float) -> trimesh.Trimesh | None:
    """One CoACD piece capped in vertices; the inset is at most a tenth of the piece's thinnest
    side (a thin wall piece stays a wall). None for a sliver."""
    thinnest = float(np.min(hull.bounding_box_oriented.primitive.extents))
    capped = capped_hull(np.asarray(hull.vertices), max_vertices, min(inset, 0.1 * thinnest))
    return capped if capped.is_volume and capped.volume > MIN_HULL_VOLUME else None


def decompose(mesh: trimesh.Trimesh, profile: CollisionProfile, target: float, timeout: float,
              cache: Cache, R_world_body: np.ndarray | None = None) -> CollisionResult:
    """Collision geometry of a watertight mesh (body frame, oriented in the world by R_world_body):
    the cheapest candidate that reaches `target` fidelity and rests like its dense hulls (the drop
    test), else the most faithful one found (within the profile's budgets and `timeout` seconds of
    CoACD). The result carries the chosen candidate's drop test."""
    R = np.eye(3) if R_world_body is None else np.asarray(R_world_body, float)
    unit, centre, scale = _normalise(mesh)
    # The shape is keyed scale-free, the size apart: the drop test and the inset are in metres.
    key = digest(COLLISION_CACHE_VERSION, np.round(unit, 5), mesh.faces, round(scale, 6), np.round(R, 6),
                 dataclasses.asdict(profile),
                 float(target), float(timeout), COACD_SCHEDULE, json.dumps(COACD_PARAMS, sort_keys=True))
    cached = cache.get("collision", key)  # the result in the unit cube
    if cached is not None:
        return _from_unit(cached, centre, scale)
    drops: dict[int, dict] = {}

    def accept(c: _Candidate) -> bool:
        slack = profile.primitive_slack if c.method in PRIMITIVE_KINDS else 0.0
        if c.fidelity < target - slack:
            return False
        drops[id(c)] = _safe_drop_test(mesh, c, R)
        return not drops[id(c)]["flagged"]

    found: list[_Candidate] = []
    messages: list[str] = []
    for item in _candidates(mesh, profile, timeout, accept):
        (messages if isinstance(item, str) else found).append(item)
    passed = [c for c in found if id(c) in drops and not drops[id(c)]["flagged"]]
    chosen = passed[0] if passed else max(found, key=lambda c: c.fidelity)
    if not passed:
        messages.insert(0, f"no candidate reached fidelity {target:g} and rested like its dense hulls; kept the "
                           f"most faithful ({chosen.method}, {chosen.fidelity:.2f})")
    drop = drops.get(id(chosen)) or _safe_drop_test(mesh, chosen, R)
    summaries = [{**c.summary(), **({"drop_test": drops[id(c)]} if id(c) in drops else {})} for c in found]
    result = CollisionResult(chosen.hulls, chosen.fidelity, chosen.method, chosen.primitive, "; ".join(messages),
                             summaries, chosen.dense, drop_test=drop)
    cache.put("collision", key, _to_unit(result, centre, scale))
    return result


def _safe_drop_test(mesh: trimesh.Trimesh, c: _Candidate, R: np.ndarray) -> dict:
    """The drop test of one candidate; a model MuJoCo refuses is a flagged result, not a crash."""
    from real2sim.assets.drop_test import drop_test

    try:
        return drop_test(mesh, c.hulls, c.primitive, c.dense, R)
    except Exception as exc:  # MuJoCo compile errors (e.g. a degenerate hull)
        return {"position_mm": None, "rotation_deg": None, "flagged": True, "error": str(exc).splitlines()[0]}


def _to_unit(result: CollisionResult, centre: np.ndarray, scale: float) -> dict:
    def unit(meshes):
        return [((np.asarray(m.vertices) - centre) / scale, np.asarray(m.faces)) for m in meshes]

    prim = None
    if result.primitive is not None:
        T = result.primitive.T_body_geom.copy()
        T[:3, 3] = (T[:3, 3] - centre) / scale
        prim = (result.primitive.kind, tuple(s / scale for s in result.primitive.size), T)
    return {"hulls": unit(result.hulls), "dense": unit(result.dense), "primitive": prim,
            **{f: getattr(result, f) for f in ("fidelity", "method", "message", "candidates", "drop_test")}}


def _from_unit(data: dict, centre: np.ndarray, scale: float) -> CollisionResult:
    def back(parts):
        return [trimesh.Trimesh(v * scale + centre, f, process=False) for v, f in parts]

    prim = None
    if data["primitive"] is not None:
        kind, size, T = data["primitive"]
        T = T.copy()
        T[:3, 3] = T[:3, 3] * scale + centre
        prim = Primitive(kind, tuple(s * scale for s in size), T)
    return CollisionResult(back(data["hulls"]), data["fidelity"], data["method"], prim, data["message"],
                           data["candidates"], back(data["dense"]), data["drop_test"], cached=True)
