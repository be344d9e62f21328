"""Convex collision geometry: CoACD run in a child process (crash-isolated, with a timeout),
cached by a hash of the normalised mesh and the parameters; collision fidelity measured."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from real2sim.assets.cache import Cache, digest


@dataclasses.dataclass
class CollisionResult:
    """Convex hulls of one mesh.

    Attributes:
        hulls: list of convex trimesh pieces, same frame as the input mesh.
        fidelity: volume IoU of the hull union against the mesh (1 = exact).
        method: 'coacd', 'coacd-cached' or 'convex_hull' (fallback).
        message: why the fallback was used, else ''.
    """

    hulls: list[trimesh.Trimesh]
    fidelity: float
    method: str
    message: str = ""


def _normalise(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    """Vertices centred and scaled into the unit cube (the cache key is scale-free)."""
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    scale = float(np.max(hi - lo))
    return (mesh.vertices - centre) / scale, centre, scale


def run_coacd_isolated(vertices: np.ndarray, faces: np.ndarray, params: dict, timeout: float) -> list[tuple[np.ndarray, np.ndarray]]:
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


def collision_fidelity(mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh]) -> float:
    """Volume IoU of the union of hulls and the mesh (manifold3d booleans)."""
    import manifold3d

    from real2sim.assets.watertight import to_manifold

    target = to_manifold(mesh)
    pieces = [manifold3d.Manifold.hull_points(np.asarray(h.vertices, dtype=np.float32)) for h in hulls]
    if target is None or not pieces:
        return 0.0
    union = manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add)
    inter = (union ^ target).volume()
    both = (union + target).volume()
    return float(inter / both) if both > 0 else 0.0


def decompose(mesh: trimesh.Trimesh, threshold: float, max_hulls: int, timeout: float, cache: Cache) -> CollisionResult:
    """Convex decomposition of a watertight mesh, with fallback to its convex hull."""
    unit, centre, scale = _normalise(mesh)
    params = {
        "threshold": threshold,
        "max_convex_hull": max_hulls,
        "preprocess_mode": "off",
        "resolution": 1000,
        "mcts_iterations": 60,
        "mcts_max_depth": 2,
        "mcts_nodes": 12,
        "seed": 0,
    }
    # The timeout is part of the key: a run that timed out is cached as such (a warm build never
    # repeats it), and a longer --assets.coacd-timeout tries again.
    key = digest("coacd-v2", np.round(unit, 5), mesh.faces, json.dumps(params, sort_keys=True), float(timeout))
    cached = cache.get("coacd", key)  # {"parts": unit-cube hulls or None (fallback), "fidelity", "message"}
    if cached is not None:
        if cached["parts"] is None:
            return CollisionResult([mesh.convex_hull], cached["fidelity"], "convex_hull", cached["message"])
        hulls = _hulls(cached["parts"], centre, scale)
        if hulls:
            return CollisionResult(hulls, cached["fidelity"], "coacd-cached")
    try:
        parts = run_coacd_isolated(unit, np.asarray(mesh.faces), params, timeout)
        hulls = _hulls(parts, centre, scale)
        message = "" if hulls else "CoACD gave only slivers"
    except RuntimeError as exc:
        parts, hulls, message = None, [], str(exc)
    if not hulls:
        hulls = [mesh.convex_hull]
        fidelity = collision_fidelity(mesh, hulls)
        cache.put("coacd", key, {"parts": None, "fidelity": fidelity, "message": message})
        return CollisionResult(hulls, fidelity, "convex_hull", message)
    fidelity = collision_fidelity(mesh, hulls)
    cache.put("coacd", key, {"parts": parts, "fidelity": fidelity, "message": ""})
    return CollisionResult(hulls, fidelity, "coacd")


MIN_HULL_VOLUME = 1e-9  # m^3 (a 1 mm cube): MuJoCo refuses meshes this thin ("mesh volume is too small")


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
