"""`real2sim eval`: build every scene of a BOP dataset (the `real2sim build` code path), score every
GT instance with the paper's metrics, per method, occlusion bin and object.

Samples. 1 view: every image of a scene is a capture of its own. 2 views: consecutive image pairs
(im_ids[0], im_ids[1]), (im_ids[2], im_ids[3]) ... of scenes with extrinsics; scored in the first
image's camera frame. An instance counts when it is in the image (amodal pixels > 0) and less than
70% occluded (the paper's bins end at 70%; the rest are listed as excluded).

Methods. The evaluated reconstructor and the naive baseline are built; the oracle is the GT mesh at
the GT pose, sampled independently (the scorer's floor). With 2 views, besides the fused 2-view
build, the paper's pose-selection variants choose between the two single-view reconstructions:
first view, single-view alignment (each against its own view's points), cross-view alignment
(against both views' points), oracle selection (the lower ADD-SB).
Predicted poses are the reconstruction's estimates (manifest `T_world_body_estimated`); the
"· as written" rows score the twin users get (`T_world_body`, after interpenetration resolution).
Joints: each part with a ground-truth joint in capture.json (the articulated synthetic set) is also
scored as a joint (joints.csv): type, axis angle, hinge pivot, range and value errors, and the build's
own sweep check (overlap with the parent, root steadiness); the builds estimate the joints unless
`--joints capture`.
Diagnosis: every completion hypothesis a build kept (manifest `hypotheses`) is scored against the GT
too, at the estimated pose: hypotheses.csv has each one's selection score beside its true error,
and the "· best hypothesis" rows show what an oracle choice among them would have scored.
"""

from __future__ import annotations

import dataclasses
import functools
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import trimesh

from real2sim.capture import (
    GroundTruthModels,
    find_split,
    list_scenes,
    load_capture,
    load_ground_truth,
    read_capture_json,
    read_scene_camera,
)
from real2sim.errors import CaptureError
from real2sim.eval import metrics
from real2sim.geometry.pointmap import masked_points
from real2sim.manifest import Manifest, Report

if TYPE_CHECKING:
    from real2sim.config import JointSource, ReconConfig, ReconstructorName

MAX_OCCLUSION = 0.7


@dataclasses.dataclass(frozen=True)
class ViewSet:
    scene: Path
    im_ids: tuple[int, ...]

    @property
    def tag(self) -> str:
        return "im" + "-".join(str(i) for i in self.im_ids)


def view_sets(scene: Path, views: int, max_images: int | None) -> list[ViewSet]:
    cams = read_scene_camera(scene)
    ids = sorted(cams)
    if max_images:
        ids = ids[:max_images]
    if views == 1:
        return [ViewSet(scene, (i,)) for i in ids]
    if not all("cam_R_w2c" in cams[i] for i in ids):
        return []
    return [ViewSet(scene, tuple(ids[k:k + 2])) for k in range(0, len(ids) - 1, 2)]


@dataclasses.dataclass(frozen=True)
class Built:
    """A build of one view set: its manifest and the objects it could not build (key → why)."""

    manifest: Manifest
    failures: dict[str, str]


def ensure_build(vs: ViewSet, out: Path, reconstructor: ReconstructorName, allow_build: bool, cache_dir: Path | None,
                 recon=None, joints: JointSource = "estimate") -> Built | str:
    """The build (built now if missing and allowed), or an error string."""
    return build_view_sets({out: (vs, reconstructor, recon)}, allow_build, cache_dir, joints)[out]


def build_view_sets(wanted: dict[Path, tuple[ViewSet, ReconstructorName, ReconConfig | None]], allow_build: bool,
                    cache_dir: Path | None, joints: JointSource = "estimate", workers: int = 2, executor=None,
                    progress=None) -> dict[Path, Built | str]:
    """Build folder → its Built (or an error string) for each (view set, reconstructor, recon
    options): existing builds are reused; the missing ones are built together, their objects
    sharing `workers` processes (or the tasks of `executor`, a cluster.Cluster)."""
    from real2sim.config import BuildConfig, ReconConfig
    from real2sim.errors import Real2SimError
    from real2sim.pipeline import CaptureOutcome, build_prepared, fork_safe_workers, prepare_build

    found: dict[Path, Built | str] = {}
    missing = []
    for out in wanted:
        if (out / "manifest.json").is_file() and allow_build and not _joints_match(Manifest.load(out), joints):
            shutil.rmtree(out)  # built with the other --joints mode: build it again (the cache keeps it quick)
        if (out / "manifest.json").is_file():
            continue
        if not allow_build:
            found[out] = f"{out}: no build"
            continue
        missing.append(out)

    def prepare(out: Path):
        vs, reconstructor, recon = wanted[out]
        try:
            capture = load_capture(vs.scene, im_ids=list(vs.im_ids))
            config = BuildConfig(capture=vs.scene, out=out, reconstructor=reconstructor, format="mjcf",
                                 preview_image=False, cache_dir=cache_dir, recon=recon or ReconConfig(), joints=joints)
            return prepare_build(config, progress, capture, tag_prefix=f"{out}/")  # (checks out)
        except Real2SimError as exc:
            return CaptureOutcome(vs.scene, out, "failed", error=str(exc))
        except Exception as exc:  # a defect or an unreadable file: this view set only
            return CaptureOutcome(vs.scene, out, "failed", error=f"{vs.scene}: {type(exc).__name__}: {exc}")

    outcomes: dict[str, CaptureOutcome] = {}
    workers = fork_safe_workers(workers, [wanted[out][1] for out in missing])
    build_prepared(((str(out), functools.partial(prepare, out)) for out in missing), outcomes, workers, progress,
                   executor)
    for name, outcome in outcomes.items():
        if outcome.status != "built":
            found[Path(name)] = outcome.error
    for out in wanted:
        if out not in found:
            failures = Report.load(out).failures if (out / "report.json").is_file() else {}
            found[out] = Built(Manifest.load(out), failures)
    return found


def _joints_match(manifest: Manifest, joints: JointSource) -> bool:
    """Whether a build's jointed parts were made in this --joints mode (given only where the capture
    gives type and axis and the mode takes capture joints)."""
    for obj in manifest.objects:
        if obj.parent is None or obj.joint is None:
            continue
        given = joints == "capture" and isinstance(obj.joint_hint, dict) and {"type", "axis"} <= obj.joint_hint.keys()
        if (obj.joint.source == "given") != given:
            return False
    return True


def predicted_meshes(manifest: Manifest, build_dir: Path, im_id: int,
                     written: bool = False) -> dict[str, trimesh.Trimesh]:
    """Object key → predicted mesh posed in camera im_id's frame [m]: at the estimated pose, or with
    `written` at the pose the twin was written with."""
    T_cam_world = np.linalg.inv(manifest.views[str(im_id)].T_world_cam)
    out = {}
    for obj in manifest.objects:
        mesh = trimesh.load(build_dir / obj.visual_mesh, force="mesh", process=False)
        pose = obj.T_world_body if written else obj.T_world_body_estimated
        out[obj.key] = mesh.apply_transform(T_cam_world @ pose)
    return out


def hypothesis_meshes(manifest: Manifest, build_dir: Path,
                      im_id: int) -> dict[str, dict[str, tuple[dict, trimesh.Trimesh]]]:
    """Object key → hypothesis name → (its manifest entry, its mesh at the estimated pose in camera
    im_id's frame [m]), for the hypotheses whose meshes the build kept."""
    T_cam_world = np.linalg.inv(manifest.views[str(im_id)].T_world_cam)
    out = {}
    for obj in manifest.objects:
        T = T_cam_world @ obj.T_world_body_estimated
        kept = {}
        for hyp in obj.hypotheses:
            path = build_dir / hyp["mesh"] if "mesh" in hyp else None
            if path is not None and path.is_file():
                entry = {**hyp, "selected": hyp["name"] == obj.selected_hypothesis}
                kept[hyp["name"]] = (entry, trimesh.load(path, force="mesh", process=False).apply_transform(T))
        out[obj.key] = kept
    return out


def centre_errors(scene: Path, out: Path, built_keys: dict[str, str] | None = None) -> dict[str, float]:
    """Per GT instance of a build's first view: |built bbox centre − GT bbox centre| / GT diameter,
    in that camera's frame (an instance the build lacks: inf, under its key).

    Args:
        built_keys: GT instance key → the build's object key, when the build's capture names its
            objects otherwise (an imported capture); default: the same keys.
    """
    manifest = Manifest.load(out)
    models = GroundTruthModels(scene.parent.parent)  # DATASET/<split>/<scene>
    im_id = next(iter(manifest.views))
    T_cam_world = np.linalg.inv(manifest.views[im_id].T_world_cam)
    by_key = {o.key: o for o in manifest.objects}
    errors = {}
    for inst in load_ground_truth(scene).get(int(im_id), []):
        gt_centre = inst.T_cam_obj[:3, :3] @ models.bbox_centre(inst.obj_id) + inst.T_cam_obj[:3, 3]
        obj = by_key.get(inst.key if built_keys is None else built_keys.get(inst.key, ""))
        if obj is None:
            errors[inst.key] = float("inf")
            continue
        mesh = trimesh.load(out / obj.visual_mesh, process=False, force="mesh")
        T = T_cam_world @ obj.T_world_body
        centre = T[:3, :3] @ mesh.bounds.mean(axis=0) + T[:3, 3]
        errors[obj.name] = float(np.linalg.norm(centre - gt_centre) / models.diameter(inst.obj_id))
    return errors


def gt_instances(vs: ViewSet, models: GroundTruthModels) -> list[dict]:
    """GT instances of the reference view, with key, occlusion and pose."""
    gt = load_ground_truth(vs.scene)
    meta = read_capture_json(vs.scene).get("objects", {})
    ref = vs.im_ids[0]
    rows = []
    for inst in gt.get(ref, []):
        obj_id = inst.obj_id
        px_all = inst.px_count_all if inst.px_count_all is not None else 1
        visib = inst.visib_fract if inst.visib_fract is not None else 1.0
        label = meta.get(str(obj_id), {}).get("family") or f"obj_{obj_id:06d}"
        rows.append({"key": inst.key, "obj_id": obj_id, "T_cam_obj": inst.T_cam_obj, "occlusion": 1.0 - visib,
                     "in_image": px_all > 0, "object": label.replace("user:", ""),
                     "diameter": models.diameter(obj_id), "part": "parent" in meta.get(str(obj_id), {})})
    return rows


def posed_gt(models: GroundTruthModels, row: dict) -> trimesh.Trimesh:
    """The GT model of an instance row posed in the reference camera's frame [m]."""
    return models.mesh(row["obj_id"]).copy().apply_transform(row["T_cam_obj"])


def _sample(vs: ViewSet, row: dict, method: str, score: metrics.Score | None, error: str | None = None) -> dict:
    s = score or metrics.FAILED
    return {"scene": vs.scene.name, "views": len(vs.im_ids), "im_ids": list(vs.im_ids), "key": row["key"],
            "obj_id": row["obj_id"], "object": row["object"], "method": method,
            "occlusion": round(row["occlusion"], 4), "bin": metrics.occlusion_bin(row["occlusion"]),
            "part": row.get("part", False),
            "failed": score is None, "error": error, **{k: v for k, v in s.as_dict().items()}}


def _alignment(mesh: trimesh.Trimesh, points: np.ndarray) -> float:
    from real2sim.recon.select import alignment_score

    return alignment_score(points, mesh, samples=5000) if len(points) else np.inf


def _observed_points(capture, key: str, T_ref_cam: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Per view of the capture, the object's masked depth points (eroded) in the reference camera frame."""
    out = {}
    for view in capture.views:
        mask = view.masks.get(key)
        pts = masked_points(view.depth, view.K, mask)[0] if mask is not None else np.zeros((0, 3))
        T = T_ref_cam[view.im_id]
        out[view.im_id] = pts @ T[:3, :3].T + T[:3, 3]
    return out


def evaluate(config, progress=None, executor=None) -> dict:
    """Run the evaluation of config (an EvalConfig); writes results.json/csv, table.md, plots.
    executor: a cluster.Cluster to build on (else config.workers local processes)."""
    from real2sim.eval import report

    run = _Evaluation(config, progress)
    run.executor = executor
    run.build_all()
    samples: list[dict] = []
    diagnosis: list[dict] = []
    joints: list[dict] = []
    excluded = {"occluded_70_or_more": 0, "out_of_image": 0}
    for vs, n_views in run.plan:
        built = run.builds[(config.reconstructor, vs)]
        if not isinstance(built, str):
            joints += joint_rows(vs, built, run.build_dir(config.reconstructor, vs))
        rows = gt_instances(vs, run.models)
        excluded["out_of_image"] += sum(1 for r in rows if not r["in_image"])
        excluded["occluded_70_or_more"] += sum(1 for r in rows if r["in_image"] and r["occlusion"] >= MAX_OCCLUSION)
        scored = [r for r in rows if r["in_image"] and r["occlusion"] < MAX_OCCLUSION]
        view_samples, view_diagnosis = run.score(vs, n_views, scored)
        samples += view_samples
        diagnosis += view_diagnosis
        run.report_progress(f"scored {vs.scene.name}/{vs.tag}")
    results = report.assemble(config, samples, excluded)
    results["diagnosis"] = report.diagnosis_summary(diagnosis)
    results["joints"] = report.joint_summary(joints)
    report.write_all(results, Path(config.out), diagnosis, joints)
    return results


class _BuildProgress:
    """The builds' progress as eval shows it: objects built of all objects."""

    queue = None

    def __init__(self, run: _Evaluation):
        self.run = run

    def start(self, key: str, name: str) -> None:
        self.run.total += 1
        self.run.report_progress("building")

    def finish(self, key: str, result) -> None:
        self.run.done += 1
        self.run.report_progress(f"built {key}")

    def events(self, events) -> None:
        for _ in events:
            pass

    def stage(self, text: str) -> None: ...


def joint_rows(vs: ViewSet, built: Built, build_dir: Path) -> list[dict]:
    """One row per built part whose capture.json joint is a ground truth (a type and an axis): its
    estimated joint's errors and the build's sweep check."""
    meta = read_capture_json(vs.scene).get("objects", {})
    by_key = {o.key: o for o in built.manifest.objects}
    sweeps = Report.load(build_dir).objects if (build_dir / "report.json").is_file() else {}
    rows = []
    for obj in built.manifest.objects:
        truth = meta.get(obj.key, {}).get("joint")
        hinge = isinstance(truth, dict) and truth.get("type") == "hinge"
        needed = {"type", "axis", "range", "value"} | ({"pos"} if hinge else set())
        if obj.parent is None or not isinstance(truth, dict) or not needed <= truth.keys() or obj.parent not in by_key:
            continue
        row = {"scene": vs.scene.name, "views": len(vs.im_ids), "im_ids": list(vs.im_ids), "key": obj.key,
               "object": obj.name, "type_truth": truth["type"], "type": obj.joint.type if obj.joint else "fixed",
               "kind": obj.joint.kind if obj.joint else "", "confidence": obj.joint.confidence if obj.joint else 0.0}
        if obj.joint is not None:
            # the parent as estimated: the pose the joint was estimated with (interpenetration moves the
            # written one, and the part with it, away from the ground truth)
            row.update(metrics.joint_errors(obj.joint.to_json(), by_key[obj.parent].T_world_body_estimated, truth,
                                            built.manifest.T_world_capture))
        else:
            row["type_correct"] = False
        sweep = sweeps[obj.name].joint_sweep if obj.name in sweeps else None
        if sweep:
            row.update(worst_penetration=sweep["worst_penetration"], collision_free=sweep["collision_free"],
                       root_stable=sweep["root_stable"])
        rows.append(row)
    return rows


class Predictions(NamedTuple):
    """What one build predicts, in its first view's camera frame."""

    meshes: dict[str, trimesh.Trimesh]
    """Object key → predicted mesh [m]."""
    failures: dict[str, str]
    """Object key → why it was not built."""
    error: str | None
    """Why the whole build failed (None when it did not)."""


class _Evaluation:
    """One `real2sim eval` run: which view sets, their builds (made once), their predictions."""

    def __init__(self, config, progress=None):
        self.config, self.progress = config, progress
        self.builds_root = Path(config.builds) if config.builds else Path(config.out)
        scenes = list_scenes(find_split(config.dataset, config.split), tuple(config.scenes), config.max_scenes)
        self.models = GroundTruthModels(config.dataset)
        self.methods = [config.reconstructor] + [m for m in config.baselines
                                                 if m not in ("oracle", config.reconstructor)]
        self.plan = [(vs, v) for v in sorted(set(config.views)) for scene in scenes
                     for vs in view_sets(scene, v, config.max_images)]
        # the 2-view pose-selection variants choose between the single-view builds of each pair
        self.needed_single = {ViewSet(vs.scene, (i,)) for vs, v in self.plan if v == 2 for i in vs.im_ids}
        self.builds: dict[tuple[str, ViewSet], Built | str] = {}
        self._loaded: dict[tuple[str, ViewSet, bool], Predictions] = {}
        self.score_mesh = metrics.ScoreMemo()
        self.done = self.total = 0

    executor = None
    """A cluster.Cluster to build on (--ray / --ray-address), else local processes."""

    def report_progress(self, what: str) -> None:
        if self.progress:
            self.progress(self.done, self.total, what)

    def build_dir(self, method: str, vs: ViewSet) -> Path:
        root = self.builds_root
        base = root / "builds" if method == self.config.reconstructor else root / "baselines" / method
        return base / vs.scene.name / vs.tag

    def build_all(self) -> None:
        """Every method's build of every view set (existing builds are reused)."""
        single = sorted({vs for vs, v in self.plan if v == 1} | self.needed_single,
                        key=lambda s: (s.scene.name, s.im_ids))
        multi = [vs for vs, v in self.plan if v == 2]
        wanted = {self.build_dir(method, vs): (vs, method, self.config.recon if method == self.config.reconstructor
                                               else None)
                  for vs in single + multi for method in self.methods}
        self.report_progress("building")
        built = build_view_sets(wanted, self.config.builds is None, self.config.cache_dir, self.config.joints,
                                self.config.workers, self.executor, _BuildProgress(self))
        for out, (vs, method, _) in wanted.items():
            self.builds[(method, vs)] = built[out]

    def predictions(self, method: str, vs: ViewSet, written: bool = False) -> Predictions:
        """The predictions of a build (loaded once; single-view ones serve the pose selection too)."""
        if (method, vs, written) in self._loaded:
            return self._loaded[(method, vs, written)]
        built = self.builds[(method, vs)]
        if isinstance(built, str):
            result = Predictions({}, {}, built)
        else:
            result = Predictions(predicted_meshes(built.manifest, self.build_dir(method, vs), vs.im_ids[0], written),
                                 built.failures, None)
        if vs in self.needed_single and not written:
            self._loaded[(method, vs, written)] = result
        return result

    def score(self, vs: ViewSet, n_views: int, scored: list[dict]) -> tuple[list[dict], list[dict]]:
        """(samples, diagnosis rows) of one view set's scored GT instances, every method."""
        suffix = "" if n_views == 1 else " · 2 views"
        gt_meshes = [posed_gt(self.models, row) for row in scored]
        samples = [_sample(vs, row, "oracle" + suffix, self.score_mesh(gt_mesh, gt_mesh, row["diameter"], seed=7))
                   for row, gt_mesh in zip(scored, gt_meshes)]
        diagnosis: list[dict] = []
        for method in self.methods:
            label = method + ("" if n_views == 1 else " · 2 views · fused")
            estimates = []
            for written in (False, True):
                method_samples = self._method_samples(vs, method, label, written, scored, gt_meshes)
                samples += method_samples
                if not written:
                    estimates = method_samples
            built = self.builds[(method, vs)]
            if method == self.config.reconstructor and not isinstance(built, str) and self.config.diagnosis:
                hyps = hypothesis_meshes(built.manifest, self.build_dir(method, vs), vs.im_ids[0])
                rows_h, best = _diagnose(vs, scored, gt_meshes, hyps, estimates, self.score_mesh)
                diagnosis += rows_h
                samples += [_sample(vs, row, label + " · best hypothesis", s) for row, s in best]
            if n_views == 2:
                samples += _pose_selection(vs, scored, gt_meshes, method, self.predictions, self.score_mesh)
        return samples, diagnosis

    def _method_samples(self, vs: ViewSet, method: str, label: str, written: bool, scored: list[dict],
                        gt_meshes: list[trimesh.Trimesh]) -> list[dict]:
        preds, failures, build_error = self.predictions(method, vs, written)
        name = label + " · as written" * written
        out = []
        for row, gt_mesh in zip(scored, gt_meshes):
            mesh = preds.get(row["key"])
            if mesh is None:
                out.append(_sample(vs, row, name, None, build_error or failures.get(row["key"], "not built")))
            else:
                out.append(_sample(vs, row, name, self.score_mesh(gt_mesh, mesh, row["diameter"])))
        return out


def _diagnose(vs: ViewSet, rows: list[dict], gt_meshes: list[trimesh.Trimesh], hyps: dict,
              estimate_samples: list[dict], score_mesh: metrics.ScoreMemo
              ) -> tuple[list[dict], list[tuple[dict, metrics.Score | None]]]:
    """Every kept hypothesis of every scored instance against its GT.

    Returns:
        one diagnosis row per (instance, hypothesis), and per instance its best hypothesis's score
        (the build's own estimate when it kept none, None when it failed).
    """
    out: list[dict] = []
    best: list[tuple[dict, metrics.Score | None]] = []
    for row, gt_mesh, estimate in zip(rows, gt_meshes, estimate_samples):
        kept = hyps.get(row["key"], {})
        scores = {}
        for name, (entry, mesh) in kept.items():
            s = score_mesh(gt_mesh, mesh, row["diameter"])
            scores[name] = s
            out.append({"scene": vs.scene.name, "views": len(vs.im_ids), "im_ids": list(vs.im_ids), "key": row["key"],
                        "object": row["object"], "occlusion": round(row["occlusion"], 4), "hypothesis": name,
                        "selected": bool(entry.get("selected")), "score": entry.get("score"),
                        "alignment": entry.get("alignment"), "free_space_violation": entry.get("free_space_violation"),
                        "outline_violation": entry.get("outline_violation"),
                        "add_sb": s.add_sb, "cd_norm": s.cd_norm, "dre": s.dre})
        if scores:
            best.append((row, min(scores.values(), key=lambda s: s.add_sb)))
        else:
            best.append((row, None if estimate["failed"] else metrics.Score(
                **{f.name: estimate[f.name] for f in dataclasses.fields(metrics.Score)})))
    return out, best


def _pose_selection(vs: ViewSet, rows: list[dict], gt_meshes: list[trimesh.Trimesh], method: str,
                    predictions, score_mesh: metrics.ScoreMemo) -> list[dict]:
    """The paper's 2-view pose selection, between the two single-view reconstructions."""
    a, b = vs.im_ids
    capture = load_capture(vs.scene, im_ids=[a, b])  # extrinsics and the observed points
    T_world_cam: dict[int, np.ndarray] = {}
    for v in capture.views:
        if v.T_world_cam is None:  # load_capture refuses several views without extrinsics
            raise CaptureError(f"{vs.scene}: view {v.im_id} has no extrinsics (cam_R_w2c, cam_t_w2c)")
        T_world_cam[v.im_id] = v.T_world_cam
    T_a_from = {i: np.linalg.inv(T_world_cam[a]) @ T_world_cam[i] for i in (a, b)}
    per_view = {}
    for i in (a, b):
        preds, failures, error = predictions(method, ViewSet(vs.scene, (i,)))
        per_view[i] = Predictions({k: m.copy().apply_transform(T_a_from[i]) for k, m in preds.items()}, failures,
                                  error)
    out = []
    for row, gt_mesh in zip(rows, gt_meshes):
        d_gt = row["diameter"]
        candidates = {i: per_view[i].meshes.get(row["key"]) for i in (a, b)}
        available = {i: m for i, m in candidates.items() if m is not None}
        label = f"{method} · 2 views · "
        if not available:
            err = per_view[a].error or per_view[a].failures.get(row["key"], "not built")
            out += [_sample(vs, row, label + v, None, err)
                    for v in ("first", "single-view align", "cross-view align", "oracle select")]
            continue
        scores = {i: score_mesh(gt_mesh, m, d_gt) for i, m in available.items()}
        points = _observed_points(capture, row["key"], T_a_from)
        single = {i: _alignment(m, points[i]) for i, m in available.items()}
        cross = {i: _alignment(m, np.vstack([points[a], points[b]])) for i, m in available.items()}
        first = a if a in available else None
        out.append(_sample(vs, row, label + "first", scores.get(first) if first is not None else None,
                           None if first is not None else "first view not built"))
        out.append(_sample(vs, row, label + "single-view align", scores[min(single, key=lambda i: single[i])]))
        out.append(_sample(vs, row, label + "cross-view align", scores[min(cross, key=lambda i: cross[i])]))
        out.append(_sample(vs, row, label + "oracle select", min(scores.values(), key=lambda s: s.add_sb)))
    return out
