"""The paper's metrics (README "Scoring reconstructions"). Lengths are in metres; normalised metrics
divide by the GT diameter.

- adi: BOP's ADD-S one way — mean over GT points of the distance to the nearest predicted point.
- ADD-SB: mean of both one-way ADD-S, between surface samples of the posed meshes, / d.
- CD_norm: Chamfer distance (mean of both directions, unsquared) after rigid ICP of the prediction
  onto the GT, / d — shape error with the pose error removed.
- DRE: |d_pred − d_gt| / d_gt, d = the largest distance between two points of the mesh.
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

SAMPLES = 50000  # surface samples per mesh: the self-distance floor is ~0.5·sqrt(area / SAMPLES)
ICP_STRIDE = 5  # ICP on every 5th sample (10k points): the alignment, not the final distances
OCCLUSION_BINS = ((0.0, 0.03), (0.03, 0.2), (0.2, 0.4), (0.4, 0.7))


def bin_name(lo: float, hi: float) -> str:
    return f"{round(lo * 100)}-{round(hi * 100)}%"


def occlusion_bin(occlusion: float) -> str | None:
    """The paper's bin of an occlusion fraction, or None beyond 70%."""
    for lo, hi in OCCLUSION_BINS:
        if lo <= occlusion < hi:
            return bin_name(lo, hi)
    return None


def adi(points_gt: np.ndarray, points_pred: np.ndarray, tree_pred: cKDTree | None = None) -> float:
    """BOP `adi` (ADD-S, one way): mean nearest-neighbour distance from GT points to predicted points."""
    tree = tree_pred if tree_pred is not None else cKDTree(points_pred)
    d, _ = tree.query(points_gt, k=1, workers=-1)
    return float(d.mean())


def diameter(mesh_or_points) -> float:
    """Largest distance between two points of the mesh [m] (over its convex hull vertices)."""
    pts = mesh_or_points.vertices if isinstance(mesh_or_points, trimesh.Trimesh) else np.asarray(mesh_or_points)
    if len(pts) > 4:
        with contextlib.suppress(Exception):  # degenerate (flat) point sets: use all points
            pts = trimesh.convex.convex_hull(pts).vertices
    return float(pdist(pts).max()) if len(pts) > 1 else 0.0


def surface_samples(mesh: trimesh.Trimesh, count: int = SAMPLES, seed: int = 0) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(pts)


def add_sb(points_gt: np.ndarray, points_pred: np.ndarray) -> float:
    """Bidirectional ADD-S [m] between two posed point samplings."""
    return 0.5 * (adi(points_gt, points_pred) + adi(points_pred, points_gt))


def icp(source: np.ndarray, target: np.ndarray, max_distance: float, iterations: int = 40) -> np.ndarray:
    """(4, 4) rigid transform aligning source points onto target: centroids first, then point-to-point
    ICP with a shrinking correspondence distance (2, 1, 0.5 × max_distance)."""
    import open3d as o3d

    T = np.eye(4)
    T[:3, 3] = target.mean(axis=0) - source.mean(axis=0)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    for distance in (max_distance * 2, max_distance, max_distance / 2):
        T = o3d.pipelines.registration.registration_icp(
            src, tgt, distance, T, o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations)).transformation
    return np.asarray(T)


@dataclasses.dataclass(frozen=True)
class Score:
    """Metrics of one sample; normalised by the GT diameter (diameter in metres)."""

    add_sb: float
    cd_norm: float
    dre: float
    diameter_gt: float
    diameter_pred: float
    adds_gt_to_pred: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def score(mesh_gt: trimesh.Trimesh, mesh_pred: trimesh.Trimesh, d_gt: float | None = None,
          seed: int = 0, samples: int = SAMPLES) -> Score:
    """Score a predicted mesh against the GT, both posed in the same (camera) frame [m]; `samples`
    surface points per mesh (fewer: faster, a higher sampling floor)."""
    d_gt = d_gt or diameter(mesh_gt)
    p_gt = surface_samples(mesh_gt, samples, seed=seed)
    p_pred = surface_samples(mesh_pred, samples, seed=seed + 1)
    tree_gt, tree_pred = cKDTree(p_gt), cKDTree(p_pred)
    one_way = adi(p_gt, p_pred, tree_pred)
    addsb = 0.5 * (one_way + adi(p_pred, p_gt, tree_gt))
    T = icp(p_pred[::ICP_STRIDE], p_gt[::ICP_STRIDE], max_distance=0.1 * d_gt)
    # Chamfer between the aligned prediction and the GT, computed in the prediction's frame (same trees)
    R, t = T[:3, :3], T[:3, 3]
    gt_in_pred = (p_gt - t) @ R
    cd = 0.5 * (adi(gt_in_pred, p_pred, tree_pred) + adi(p_pred @ R.T + t, p_gt, tree_gt))
    d_pred = diameter(mesh_pred)
    return Score(addsb / d_gt, cd / d_gt, abs(d_pred - d_gt) / d_gt, d_gt, d_pred, one_way / d_gt)


class ScoreMemo:
    """`score` remembered by the meshes' content, for one evaluation: it scores the same prediction
    under several names (a view's estimate is also its pair's "first" choice; a kept hypothesis is
    often the estimate), and each score takes seconds (nearest neighbours of 50k points)."""

    def __init__(self):
        self._scores: dict[tuple, Score] = {}

    def __call__(self, mesh_gt: trimesh.Trimesh, mesh_pred: trimesh.Trimesh, d_gt: float | None = None,
                 seed: int = 0) -> Score:
        key = (_content(mesh_gt), _content(mesh_pred), d_gt, seed)
        if key not in self._scores:
            self._scores[key] = score(mesh_gt, mesh_pred, d_gt, seed)
        return self._scores[key]


def _content(mesh: trimesh.Trimesh) -> str:
    import hashlib

    h = hashlib.sha1(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


FAILED = Score(add_sb=1.0, cd_norm=1.0, dre=1.0, diameter_gt=0.0, diameter_pred=0.0, adds_gt_to_pred=1.0)
"""What a sample that did not build scores: one diameter of error in every metric (and a miss)."""


def summarise(rows: list[dict]) -> dict:
    """n, means of cd_norm / add_sb / dre, and the @-thresholds, over rows with those keys."""
    if not rows:
        return {"n": 0, "failed": 0, "cd_norm": None, "add_sb": None, "add_sb@0.1": None, "add_sb@0.05": None,
                "dre@0.05": None}
    add = np.array([r["add_sb"] for r in rows])
    return {
        "n": len(rows),
        "failed": int(sum(1 for r in rows if r.get("failed"))),
        "cd_norm": float(np.mean([r["cd_norm"] for r in rows])),
        "add_sb": float(add.mean()),
        "add_sb@0.1": float((add < 0.1).mean()),
        "add_sb@0.05": float((add < 0.05).mean()),
        "dre@0.05": float((np.array([r["dre"] for r in rows]) < 0.05).mean()),
    }


def joint_errors(estimated: dict, T_world_parent: np.ndarray, truth: dict, T_world_capture: np.ndarray) -> dict:
    """An estimated joint (manifest form: axis and pos in the parent's body frame) against the
    capture's ground truth (axis and pos in the capture frame).

    Returns:
        {"type_correct", "axis_deg" (angle between the opening axes), "pivot_cm" (hinges: the ground
        truth pivot's distance from the estimated axis line), "range_error" (largest end error, deg or
        cm), "value_error" (deg or cm)}; only type_correct when the types differ.
    """
    out: dict = {"type_correct": estimated["type"] == truth["type"]}
    if not out["type_correct"]:
        return out
    axis_e = T_world_parent[:3, :3] @ np.asarray(estimated["axis"], float)
    axis_t = T_world_capture[:3, :3] @ np.asarray(truth["axis"], float)
    axis_e, axis_t = axis_e / np.linalg.norm(axis_e), axis_t / np.linalg.norm(axis_t)
    out["axis_deg"] = float(np.degrees(np.arccos(np.clip(axis_e @ axis_t, -1.0, 1.0))))
    unit = np.degrees(1.0) if truth["type"] == "hinge" else 100.0  # deg or cm
    if truth["type"] == "hinge":
        pos_e = T_world_parent[:3, :3] @ np.asarray(estimated["pos"], float) + T_world_parent[:3, 3]
        pos_t = T_world_capture[:3, :3] @ np.asarray(truth["pos"], float) + T_world_capture[:3, 3]
        offset = pos_t - pos_e
        out["pivot_cm"] = float(np.linalg.norm(offset - (offset @ axis_e) * axis_e) * 100)
    out["range_error"] = float(np.abs(np.subtract(estimated["range"], truth["range"])).max() * unit)
    out["value_error"] = float(abs(estimated["value"] - truth["value"]) * unit)
    return out
