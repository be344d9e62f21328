"""Articulated objects for the part track (like the paper's ArtVIP scenes): each part is its own
instance with a `parent` and a joint, posed at a random joint value.

Joint convention: {"type": "slide" | "hinge", "axis": [3] unit vector and "pos": [3] m, both in the
parent's model frame here (synth.generate writes them in the capture frame), "range": [lo, hi] (m or
rad, 0 = closed), "value": the pose's joint value, inside the range}. A part's pose is its closed pose
moved by `value` along the axis (slide) or rotated by `value` about the axis through pos (hinge, right
hand): a positive value opens it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from real2sim.assets.watertight import from_manifold
from real2sim.synth.library import SynthModel, closed_manifold, random_appearance, random_colour, solid


@dataclasses.dataclass
class Part:
    """One part: its model (centred in its own frame), its pose in the assembly frame, joint or None."""

    name: str
    model: SynthModel
    T_assembly_part: np.ndarray
    parent: int | None = None  # index of the parent part
    joint: dict | None = None


def _box(extents, centre) -> trimesh.Trimesh:
    b = trimesh.creation.box(np.asarray(extents, float))
    b.apply_translation(centre)
    return b


def _centred_part(name: str, mesh: trimesh.Trimesh, appearance, T_motion=None, parent=None, joint=None) -> Part:
    centre = mesh.bounds.mean(axis=0)
    local = mesh.copy()
    local.apply_translation(-centre)
    T = np.eye(4)
    T[:3, 3] = centre
    if T_motion is not None:
        T = T_motion @ T
    return Part(name, SynthModel("part", local, appearance), T, parent, joint)


def _hinge_motion(axis, pos, angle) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis, pos)


def _slide_motion(axis, distance) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(axis, float) * distance
    return T


def cabinet(rng: np.random.Generator, size: float) -> list[Part]:
    """A cabinet (front at −y) with 1–2 drawers below and a hinged door above; size = height [m]."""
    H = size
    W = H * rng.uniform(0.7, 1.1)
    D = H * rng.uniform(0.5, 0.8)
    t = max(0.008, 0.035 * H)
    gap = 0.002
    n_drawers = int(rng.integers(1, 3))
    split = H * rng.uniform(0.4, 0.6)  # drawers below, door compartment above
    wood = random_colour(rng)
    carcass = closed_manifold(_box((W, D, H), (0, 0, 0)))
    z0 = -H / 2 + t
    drawer_h = (split - t) / n_drawers
    bays = [(z0 + i * drawer_h, z0 + (i + 1) * drawer_h - t) for i in range(n_drawers)]
    door_bay = (-H / 2 + split + t / 2, H / 2 - t)
    for lo, hi in bays + [door_bay]:
        cavity = _box((W - 2 * t, D - t + 0.02, hi - lo), (0, -t / 2 - 0.01, (lo + hi) / 2 + 0.0))
        carcass = carcass - closed_manifold(cavity)
    parts = [_centred_part("cabinet", from_manifold(carcass), solid(wood, seed=int(rng.integers(1 << 30))))]
    for i, (lo, hi) in enumerate(bays):
        w, d, h = W - 2 * t - 2 * gap, D - 2 * t - 2 * gap, hi - lo - 2 * gap  # the bay, less the back wall
        front = _box((W - 2 * t - gap, t, hi - lo - gap), (0, -D / 2 + t / 2, (lo + hi) / 2))
        tray = closed_manifold(_box((w, d, h), (0, -D / 2 + t + d / 2 - 1e-4 + gap, (lo + hi) / 2)))
        inner = _box((w - 2 * t * 0.6, d - 2 * t * 0.6, h), (0, -D / 2 + t + d / 2 + gap, (lo + hi) / 2 + t * 0.6))
        drawer = from_manifold((tray - closed_manifold(inner)) + closed_manifold(front))
        travel = 0.75 * d
        value = float(rng.uniform(0, travel))
        joint = {"type": "slide", "axis": [0.0, -1.0, 0.0], "pos": [0.0, 0.0, 0.0], "range": [0.0, travel],
                 "value": value}
        parts.append(_centred_part(f"drawer_{i}", drawer, random_appearance(rng, np.array([w, d, h])),
                                   _slide_motion([0, -1, 0], value), 0, joint))
    lo, hi = door_bay
    door = _box((W - 2 * t - gap, t, hi - lo + t - gap), (0, -D / 2 - t / 2 - gap, (lo + hi) / 2))
    hinge = [-W / 2 + t, -D / 2 - gap, 0.0]
    angle = float(rng.uniform(0, np.radians(110)))
    # the left edge, seen from the front (−y): it opens outwards, clockwise seen from above
    joint = {"type": "hinge", "axis": [0.0, 0.0, -1.0], "pos": hinge, "range": [0.0, float(np.radians(110))],
             "value": angle}
    parts.append(_centred_part("door", door, solid(random_colour(rng), seed=int(rng.integers(1 << 30))),
                               _hinge_motion([0, 0, -1], hinge, angle), 0, joint))
    return _to_parent_frames(parts)


def lidded_box(rng: np.random.Generator, size: float) -> list[Part]:
    """A box with a lid hinged along its back edge (+y); size = width [m]."""
    W = size
    D = W * rng.uniform(0.5, 0.9)
    H = W * rng.uniform(0.3, 0.6)
    t = max(0.004, 0.04 * W)
    base = closed_manifold(_box((W, D, H), (0, 0, 0))) - closed_manifold(_box((W - 2 * t, D - 2 * t, H), (0, 0, t)))
    lid = _box((W, D, t), (0, 0, H / 2 + t / 2 + 0.001))
    hinge = [0.0, D / 2, H / 2 + 0.001]
    angle = float(rng.uniform(0, np.radians(120)))
    # −x: a positive angle lifts the front edge (about +x it would swing down into the box)
    joint = {"type": "hinge", "axis": [-1.0, 0.0, 0.0], "pos": hinge, "range": [0.0, float(np.radians(120))],
             "value": angle}
    parts = [_centred_part("box", from_manifold(base), random_appearance(rng, np.array([W, D, H]))),
             _centred_part("lid", lid, solid(random_colour(rng), seed=int(rng.integers(1 << 30))),
                           _hinge_motion([-1, 0, 0], hinge, angle), 0, joint)]
    return _to_parent_frames(parts)


def _to_parent_frames(parts: list[Part]) -> list[Part]:
    """Express each joint's pos/axis in its parent's model frame (the parts were built in the assembly frame)."""
    for part in parts:
        if part.joint is None or part.parent is None:
            continue
        T_parent = parts[part.parent].T_assembly_part
        R, t = T_parent[:3, :3], T_parent[:3, 3]
        part.joint["axis"] = (R.T @ np.asarray(part.joint["axis"])).round(9).tolist()
        part.joint["pos"] = (R.T @ (np.asarray(part.joint["pos"]) - t)).round(9).tolist()
    return parts


ASSEMBLIES = {"cabinet": cabinet, "lidded_box": lidded_box}
