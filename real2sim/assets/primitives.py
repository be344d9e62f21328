"""Collision primitives fitted to a watertight mesh: box, cylinder and sphere, each sized for the
largest volume IoU with the mesh (not its bounding shape), in MuJoCo's size conventions."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

CYLINDER_SECTIONS = 24  # the coarse mesh form of a cylinder (the hull file): 50 vertices
SHRINK = (1.0, 0.97, 0.94, 0.9, 0.85, 0.8)  # fractions of the bounding size tried per parameter


@dataclasses.dataclass(frozen=True)
class Primitive:
    """One MuJoCo geom primitive in the body frame.

    Attributes:
        kind: 'box', 'cylinder' or 'sphere'.
        size: MuJoCo geom size [m]: box half-extents (3,), cylinder (radius, half-height),
            sphere (radius,).
        T_body_geom: (4, 4) geom pose in the body frame (a cylinder's axis is the geom's z).
    """

    kind: str
    size: tuple[float, ...]
    T_body_geom: np.ndarray

    def mesh(self, fine: bool = False, sections: int | None = None) -> trimesh.Trimesh:
        """The primitive as a closed convex mesh in the body frame, vertices on its surface, its
        lowest and highest points included (resting it on z = 0 rests the primitive). Coarse
        (≤ 50 vertices: the hull file, for USD and the preview) or fine (to measure fidelity);
        `sections` sets a cylinder's number of sides."""
        if self.kind == "box":
            mesh = trimesh.creation.box(extents=2 * np.asarray(self.size))
        elif self.kind == "cylinder":
            sides = sections or (96 if fine else CYLINDER_SECTIONS)
            mesh = trimesh.creation.cylinder(radius=self.size[0], height=2 * self.size[1], sections=sides)
        elif self.kind == "sphere":
            mesh = trimesh.creation.uv_sphere(radius=self.size[0], count=[32, 32] if fine else [6, 6])
        else:
            raise ValueError(f"unknown primitive kind {self.kind!r}")
        return mesh.apply_transform(self.T_body_geom)

    def to_json(self) -> dict:
        return {"kind": self.kind, "size": [float(s) for s in self.size], "T_body_geom": self.T_body_geom.tolist()}


def _frames(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Candidate (4, 4) primitive frames: upright (z up, x along the footprint's minimum-area
    rectangle: how an object rests on its support) and the mesh's oriented bounding box."""
    xy = np.asarray(mesh.vertices[:, :2])
    T2, _ = trimesh.bounds.oriented_bounds_2D(xy)
    R2 = np.linalg.inv(T2)[:2, :2]  # columns: the rectangle's axes in the body frame
    upright = np.eye(4)
    upright[:2, :2] = R2
    upright[:3, :3] /= np.linalg.norm(upright[:3, :3], axis=0)
    if np.linalg.det(upright[:3, :3]) < 0:
        upright[:3, 1] *= -1
    obb = np.asarray(mesh.bounding_box_oriented.primitive.transform, float).copy()
    obb[:3, 3] = 0.0
    if np.linalg.det(obb[:3, :3]) < 0:
        obb[:3, 1] *= -1
    return [upright, obb]


def _local_bounds(mesh: trimesh.Trimesh, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    local = np.asarray(mesh.vertices) @ R
    return local.min(axis=0), local.max(axis=0)


def _posed(R: np.ndarray, centre_local: np.ndarray, axis_to_z: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R if axis_to_z is None else R @ axis_to_z
    T[:3, 3] = R @ centre_local
    return T


def _search(evaluate, base: np.ndarray) -> tuple[np.ndarray, float]:
    """Coordinate search over per-parameter shrink fractions of base (two sweeps). Returns the best
    parameters and their score."""
    best, best_score = base.copy(), evaluate(base)
    for _ in range(2):
        for i in range(len(base)):
            for f in SHRINK[1:]:
                trial = best.copy()
                trial[i] = base[i] * f
                score = evaluate(trial)
                if score > best_score + 1e-6:
                    best, best_score = trial, score
    return best, best_score


def fit_primitives(mesh: trimesh.Trimesh, iou) -> list[tuple[Primitive, float]]:
    """Each primitive kind fitted for the largest IoU with mesh (best over the candidate frames).

    Args:
        mesh: watertight mesh in the body frame [m].
        iou: callable(trimesh.Trimesh) → volume IoU of that mesh with `mesh`.

    Returns:
        [(primitive, iou)] for box, cylinder and sphere, best first.
    """
    fitted: dict[str, tuple[Primitive, float]] = {}

    def keep(prim: Primitive, score: float) -> None:
        if prim.kind not in fitted or score > fitted[prim.kind][1]:
            fitted[prim.kind] = (prim, score)

    for T in _frames(mesh):
        R = T[:3, :3]
        lo, hi = _local_bounds(mesh, R)
        centre, half = (lo + hi) / 2, (hi - lo) / 2

        def box(h, R=R, centre=centre):
            return Primitive("box", tuple(float(v) for v in h), _posed(R, centre))

        h, score = _search(lambda h: iou(box(h).mesh(fine=True)), half)
        keep(box(h), score)
        # The cylinder's axis: the frame axis whose cross-section is the most circular.
        ratios = [min(half[j], half[k]) / max(half[j], half[k], 1e-9) for j, k in ((1, 2), (0, 2), (0, 1))]
        axis = int(np.argmax(ratios))
        perm = np.eye(3)[:, [(axis + 1) % 3, (axis + 2) % 3, axis]]  # local axis → geom z
        local = (np.asarray(mesh.vertices) @ R - centre) @ perm
        radius = float(np.max(np.linalg.norm(local[:, :2], axis=1)))

        def cylinder(p, R=R, centre=centre, perm=perm):
            return Primitive("cylinder", (float(p[0]), float(p[1])), _posed(R, centre, perm))

        p, score = _search(lambda p: iou(cylinder(p).mesh(fine=True)), np.array([radius, half[axis]]))
        keep(cylinder(p), score)
    centre = mesh.bounds.mean(axis=0)
    radius = float(np.max(np.linalg.norm(mesh.vertices - centre, axis=1)))
    T = np.eye(4)
    T[:3, 3] = centre

    def sphere(r):
        return Primitive("sphere", (float(r[0]),), T)

    r, score = _search(lambda r: iou(sphere(r).mesh(fine=True)), np.array([radius]))
    keep(sphere(r), score)
    return sorted(fitted.values(), key=lambda ps: -ps[1])
