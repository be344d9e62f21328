"""Imported predictions: shapes and poses from a model run elsewhere (SAM 3D Objects, RecGen on a GPU
machine), chosen among and placed by the same alignment score as the other reconstructors.

The format (`--reconstructor import --recon.predictions DIR`), `DIR/predictions.json`:

    {"<im_id>": [{"obj_id": 1, "mesh": "meshes/mug.obj", "R": [[...], [...], [...]],
                  "t": [x, y, z], "s": 1.0}, ...], ...}

- `mesh`: a mesh file relative to DIR (anything trimesh reads: OBJ, PLY, GLB, STL, OFF), in the
  prediction's own canonical frame and units;
- `R` (3×3, row-major: a list of three rows, or nine numbers), `t` [m] and `s` map a canonical mesh
  point x to the OpenCV camera frame of view `im_id` (x right, y down, z forward):
  x_cam = s · R · x + t (s optional, default 1; a per-axis scale belongs in the mesh);
- several entries for one object (in one view or in several) are hypotheses: each is placed in the
  world through its view's camera pose and scored by the trimmed distance of the object's observed
  points to its surface; the best is built. An object with no entry fails alone (the scene builds).
- image ids restart in each capture: for several captures (or a dataset's scenes), one folder per
  capture, DIR/<capture name>/predictions.json.

SAM 3D Objects' own output is read as it comes, in an entry that carries its pose keys instead of
R, t, s: {"obj_id", "mesh", "rotation": [w, x, y, z], "translation": [x, y, z], "scale": [s, s, s]}
(`output["rotation"].tolist()` and so on; the (1, 4) / (1, 3) shapes as dumped are accepted). Its
conventions, as its code applies them (`compose_transform`, `get_mesh`, `to_glb`,
`camera_to_pytorch3d_camera`): the quaternion is scalar-first; PyTorch3D's Transform3d is
row-vector, x_p3d = (s·x) @ R(q) + t; the camera frame is PyTorch3D's (x left, y up, z forward),
x_cv = diag(-1, -1, 1)·x_p3d; the mesh is the decoder's z-up frame, which `to_glb` turns y-up
(x_glb = x_z @ A). So x_cv = s·(F·R(q)ᵀ·A)·x_glb + F·t, with `"mesh_axes": "y-up"` (default for
.glb / .gltf) or "z-up" (the decoder's own frame, the default for any other file). The
translation is in the units of the pointmap SAM 3D was given: pass one made from the metric depth
(PyTorch3D axes, as SAM 3D expects a user pointmap), not MoGe's, whose scale is arbitrary.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
import trimesh

from real2sim.capture import read_mesh
from real2sim.errors import Real2SimError, ReconstructionError
from real2sim.geometry.sim3 import matrix_to_quat_wxyz, transform_points
from real2sim.recon.base import Hypothesis, Observation, Reconstruction, Reconstructor
from real2sim.recon.geometric import camera_poses, canonicalise, fuse_points
from real2sim.recon.hypotheses import footprint_rectangle
from real2sim.recon.select import surface_samples, trimmed_distance

PREDICTIONS_FILE = "predictions.json"
MISFIT_FRACTION, MISFIT_MIN = 0.25, 0.01
"""An object whose best prediction lies further from its observed points (trimmed mean) than this
fraction of their extent's diagonal, and than MISFIT_MIN [m], fails: its prediction is in another frame."""


@dataclasses.dataclass(frozen=True, eq=False)
class Prediction:
    """One imported hypothesis: a mesh file and its Sim(3) canonical → camera of view `im_id`."""

    im_id: int
    obj_id: int
    mesh: Path
    R: np.ndarray
    t: np.ndarray
    s: float

    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) x_cam = s R x + t as a homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.s * self.R
        T[:3, 3] = self.t
        return T


def _matrix(value, where: str) -> np.ndarray:
    try:
        R = np.asarray(value, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        raise Real2SimError(f"{where}.R: expected a 3x3 rotation (three rows or nine numbers)") from None
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise Real2SimError(f"{where}.R: not a rotation (R·Rᵀ ≠ I or det < 0; put a scale in s, a mirror nowhere)")
    return R


P3D_TO_OPENCV = np.diag([-1.0, -1.0, 1.0])
"""PyTorch3D camera axes (x left, y up, z forward) → OpenCV's (x right, y down, z forward)."""
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""SAM 3D's `to_glb`: x_glb = x_z @ Z_UP_TO_Y_UP (row vectors), i.e. (x, y, z) → (x, z, −y)."""


def quaternion_matrix(q_wxyz) -> np.ndarray:
    """(3, 3) rotation of a scalar-first quaternion (PyTorch3D's `quaternion_to_matrix`)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(q_wxyz, float)
    return Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy's order is scalar-last


def sam3d_to_opencv(q_wxyz, translation, mesh_axes: str = "y-up") -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with x_cam = s·R·x + t (OpenCV camera; s is SAM 3D's scale, unchanged) for SAM 3D
    Objects' rotation and translation of a mesh whose points x are in `mesh_axes` ("y-up": its GLB;
    "z-up": the decoder's frame); see the module docstring."""
    axes = Z_UP_TO_Y_UP if mesh_axes == "y-up" else np.eye(3)
    return P3D_TO_OPENCV @ quaternion_matrix(q_wxyz).T @ axes, P3D_TO_OPENCV @ np.asarray(translation, float)


def opencv_to_sam3d(R: np.ndarray, t: np.ndarray, mesh_axes: str = "y-up") -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `sam3d_to_opencv`: (scalar-first quaternion (4,), translation (3,)) in SAM 3D's
    conventions for x_cam = s·R·x + t in the OpenCV camera."""
    axes = Z_UP_TO_Y_UP if mesh_axes == "y-up" else np.eye(3)
    R_p3d = (P3D_TO_OPENCV @ np.asarray(R, float) @ axes.T).T
    return matrix_to_quat_wxyz(R_p3d), P3D_TO_OPENCV @ np.asarray(t, float)


def _sam3d_pose(record: dict, mesh: Path, where: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) in this module's convention of an entry holding SAM 3D's rotation / translation / scale."""
    try:
        q = np.asarray(record["rotation"], float).reshape(4)
        translation = np.asarray(record["translation"], float).reshape(3)
        scales = np.asarray(record["scale"], float).reshape(-1)
    except (TypeError, ValueError, KeyError):
        raise Real2SimError(f"{where}: a SAM 3D entry needs rotation [w, x, y, z], translation [x, y, z] "
                            "and scale (one number or three)") from None
    if not (np.isfinite(q).all() and np.linalg.norm(q) > 1e-6):
        raise Real2SimError(f"{where}.rotation: not a quaternion (four finite numbers, w first, not all zero)")
    if not np.isfinite(translation).all():
        raise Real2SimError(f"{where}.translation: must be finite")
    isotropic = len(scales) in (1, 3) and np.ptp(scales) <= 1e-6 * abs(scales).max()
    if not (isotropic and np.isfinite(scales).all() and scales.min() > 0):
        raise Real2SimError(f"{where}.scale: expected one positive number, or three equal ones (got {scales.tolist()})")
    axes = record.get("mesh_axes", "y-up" if mesh.suffix.lower() in (".glb", ".gltf") else "z-up")
    if axes not in ("y-up", "z-up"):
        raise Real2SimError(f"{where}.mesh_axes: expected 'y-up' (SAM 3D's GLB) or 'z-up' (its decoder's frame)")
    R, t = sam3d_to_opencv(q / np.linalg.norm(q), translation, axes)
    return R, t, float(scales[0])


def _entry(record, root: Path, im_id: int, where: str) -> Prediction:
    if not isinstance(record, dict):
        raise Real2SimError(f"{where}: expected an object with obj_id, mesh, R, t, s")
    if "rotation" in record and "R" in record:
        raise Real2SimError(f"{where}: both R and rotation: give the pose one way (R, t, s or SAM 3D's rotation, "
                            "translation, scale)")
    sam3d = "rotation" in record
    missing = [k for k in ("obj_id", "mesh", *(("rotation", "translation", "scale") if sam3d else ("R", "t")))
               if k not in record]
    if missing:
        raise Real2SimError(f"{where}: missing {', '.join(missing)}")
    try:
        obj_id = int(record["obj_id"])
    except (TypeError, ValueError):
        raise Real2SimError(f"{where}: obj_id must be an integer") from None
    mesh = root / str(record["mesh"])
    if not mesh.is_file():
        raise Real2SimError(f"{where}.mesh: {mesh} not found")
    if sam3d:
        return Prediction(im_id, obj_id, mesh, *_sam3d_pose(record, mesh, where))
    try:
        t = np.asarray(record["t"], dtype=float).reshape(3)
        s = float(record.get("s", 1.0))
    except (TypeError, ValueError):
        raise Real2SimError(f"{where}: t must be three numbers [m], s a number") from None
    if not (np.isfinite(t).all() and np.isfinite(s) and s > 0):
        raise Real2SimError(f"{where}: t must be finite and s positive (got s = {s})")
    return Prediction(im_id, obj_id, mesh, _matrix(record["R"], where), t, s)


def load_predictions(root: Path) -> list[Prediction]:
    """Every entry of ROOT/predictions.json, checked (Real2SimError naming the file and the entry)."""
    path = Path(root) / PREDICTIONS_FILE
    if not path.is_file():
        raise Real2SimError(f"{path}: not found (--recon.predictions must be a folder with {PREDICTIONS_FILE})")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Real2SimError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise Real2SimError(f'{path}: expected {{"<im_id>": [entries]}}')
    predictions = []
    for key, entries in data.items():
        try:
            im_id = int(key)
        except ValueError:
            raise Real2SimError(f"{path}: key {key!r} is not an image id") from None
        if not isinstance(entries, list):
            raise Real2SimError(f"{path}: [{key!r}] must be a list of entries")
        predictions += [_entry(e, path.parent, im_id, f"{path}: [{key!r}][{i}]") for i, e in enumerate(entries)]
    return predictions


def predictions_folder(root: Path, capture_name: str) -> Path:
    """The folder of a capture's predictions: ROOT/<capture name>/ when it holds a predictions.json
    (one folder per capture or scene: image ids restart in each), else ROOT."""
    own = Path(root) / capture_name
    if (own / PREDICTIONS_FILE).is_file():
        return own
    if not (Path(root) / PREDICTIONS_FILE).is_file():
        raise Real2SimError(f"{Path(root) / PREDICTIONS_FILE}: not found (nor {own / PREDICTIONS_FILE})")
    return Path(root)


def check_predictions(root: Path) -> int:
    """Every predictions.json of ROOT checked (ROOT/predictions.json, or one per capture in
    ROOT/<capture name>/): the number of entries; Real2SimError naming the first bad one."""
    root = Path(root)
    files = ([root / PREDICTIONS_FILE] if (root / PREDICTIONS_FILE).is_file()
             else sorted(root.glob(f"*/{PREDICTIONS_FILE}")))
    if not files:
        raise Real2SimError(f"{root / PREDICTIONS_FILE}: not found (--recon.predictions must be a folder with "
                            f"{PREDICTIONS_FILE}, or one per capture in <capture name>/)")
    return sum(len(load_predictions(f.parent)) for f in files)


def write_predictions(root: Path, predictions: list[Prediction]) -> Path:
    """ROOT/predictions.json for `predictions` (their meshes already under ROOT): the format a model
    run elsewhere writes for `--reconstructor import`."""
    root = Path(root)
    data: dict[str, list] = {}
    for p in predictions:
        data.setdefault(str(p.im_id), []).append({
            "obj_id": p.obj_id, "mesh": Path(p.mesh).resolve().relative_to(root.resolve()).as_posix(),
            "R": np.asarray(p.R, float).tolist(), "t": np.asarray(p.t, float).tolist(), "s": float(p.s)})
    path = root / PREDICTIONS_FILE
    path.write_text(json.dumps(data, indent=1))
    return path


def prediction_files(root: Path) -> list[Path]:
    """Every predictions.json under ROOT (ROOT's own and its captures' folders) and the mesh files
    each names, unchecked (an unreadable file contributes itself): what the build cache's key and
    the "twin is current" check follow."""
    root = Path(root)
    files = []
    for listing in [root / PREDICTIONS_FILE, *sorted(root.glob(f"*/{PREDICTIONS_FILE}"))]:
        if not listing.is_file():
            continue
        files.append(listing)
        try:
            data = json.loads(listing.read_text())
            names = {str(e["mesh"]) for entries in data.values() for e in entries
                     if isinstance(e, dict) and "mesh" in e}
        except (OSError, ValueError, AttributeError, TypeError):
            continue
        files += [listing.parent / name for name in sorted(names)]
    return files


@functools.lru_cache(maxsize=64)
def _load_mesh(path: Path, mtime_ns: int) -> trimesh.Trimesh:
    """A prediction's mesh, read once per version of the file."""
    return read_mesh(path, ReconstructionError)


class ImportedReconstructor(Reconstructor):
    """Predictions made elsewhere, read from `--recon.predictions DIR` (see the module docstring)."""

    name = "import"

    def __init__(self, config):
        if config.predictions is None:
            raise Real2SimError("--reconstructor import needs --recon.predictions DIR (a folder with predictions.json)")
        self.config = config
        self.predictions = load_predictions(config.predictions)

    def reconstruct(self, observations: list[Observation], part: bool = False,
                    static: bool = False) -> Reconstruction:
        obj_id = observations[0].obj_id
        views = {obs.im_id: obs for obs in observations}
        mine = [p for p in self.predictions if p.obj_id == obj_id and p.im_id in views]
        if not mine:
            raise ReconstructionError(f"{PREDICTIONS_FILE} has no entry for obj_id {obj_id} in the views "
                                      f"that show it (im_id {', '.join(str(i) for i in sorted(views))})")
        points, _, _ = fuse_points(observations, self.config.erosion)
        scored = []
        for k, p in enumerate(mine):
            mesh = _load_mesh(p.mesh, p.mesh.stat().st_mtime_ns).copy()
            mesh.vertices = transform_points(views[p.im_id].T_world_cam @ p.T_cam_obj(), mesh.vertices)
            align = trimmed_distance(points, surface_samples(mesh), self.config.trim)
            name = f"import_{p.im_id}_{k}"
            scored.append((Hypothesis(name, align, align, 0.0, 0.0, float(abs(mesh.volume))), mesh))
        best, best_mesh = min(scored, key=lambda hm: hm[0].score)
        size = float(np.linalg.norm(np.ptp(points, axis=0)))
        if best.alignment > max(MISFIT_MIN, MISFIT_FRACTION * size):
            raise ReconstructionError(
                f"obj_id {obj_id}: its best prediction ({best.name}) lies {best.alignment * 100:.1f} cm on average "
                f"from the {len(points)} points the views saw of it: a wrong frame or unit? (x_cam = s·R·x + t in "
                "the OpenCV camera frame, metres)")
        _, _, yaw = footprint_rectangle(best_mesh.vertices[:, :2])
        canonical, T_world_obj = canonicalise(best_mesh, yaw)
        poses = camera_poses(observations, T_world_obj)
        return Reconstruction(canonical, T_world_obj, poses, [h for h, _ in scored], best.name, points,
                              {h.name: m for h, m in scored})
