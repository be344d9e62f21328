"""Captures without masks or extrinsics (`real2sim import`), against the ground truth they were stripped of.

    python benchmarks/bench_ingest.py [--dexycb SCENE] [--scenes 12] [--seed 1000] [--eval-scenes 6]
                                      [--out bench_out/ingest]

1. The DexYCB fixture with its masks and GT removed (RGB, depth, K only): automatic masks against each
   object's mask_visib (IoU, one to one), and the centres of the build of the imported capture
   (|centre − GT| / diameter) beside the build from the GT masks.
2. Synthetic two-view scenes (scenes/two_view_orbit.yaml, held-out seed) with their extrinsics and
   masks removed: registration error (rotation, and translation at the scene's centre), mask IoU over
   all instances, and `real2sim eval --views 2` of the imported captures (auto masks, registered
   views) beside the same scenes with true masks and extrinsics.
3. The same scenes with only their extrinsics removed (their masks given, as the issue's goal has it):
   registration and the fused builds beside those with true extrinsics, on every instance.
4. The same as 2 on scenes/two_view.yaml (views from anywhere around the table, up to opposite sides):
   how many register, how many are refused, how many are wrong.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from real2sim.capture import load_capture, load_ground_truth
from real2sim.config import ImportConfig
from real2sim.errors import CaptureError
from real2sim.eval.harness import centre_errors
from real2sim.ingest.importer import import_capture

REPO = Path(__file__).resolve().parent.parent
DEXYCB = REPO.parent / "shared" / "fixtures" / "dexycb_tabletop" / "test" / "000001"
MARK = ".bench_ingest"


def strip(scene: Path, dest: Path, extrinsics: bool = True, masks: bool = False) -> Path:
    """A copy of a BOP scene with only rgb/, depth/ and scene_camera.json (intrinsics; extrinsics when
    asked), and with masks: mask_visib/ and scene_gt.json reduced to the object ids (no poses)."""
    dest.mkdir(parents=True)
    for sub in ("rgb", "depth") + (("mask_visib",) if masks else ()):
        shutil.copytree(scene / sub, dest / sub)
    if masks:
        gt = json.loads((scene / "scene_gt.json").read_text())
        ids = {im: [{"obj_id": e["obj_id"]} for e in entries] for im, entries in gt.items()}
        (dest / "scene_gt.json").write_text(json.dumps(ids))
    cameras = json.loads((scene / "scene_camera.json").read_text())
    if not extrinsics:
        cameras = {k: {f: v for f, v in c.items() if f not in ("cam_R_w2c", "cam_t_w2c")} for k, c in cameras.items()}
    (dest / "scene_camera.json").write_text(json.dumps(cameras))
    return dest


def match_masks(gt: dict[str, np.ndarray], auto: dict[int, np.ndarray]) -> dict[str, tuple[int | None, float]]:
    """GT key → (auto object id, IoU), one to one by IoU (Hungarian); (None, 0) when unmatched."""
    keys, ids = list(gt), list(auto)
    iou = np.array([[(gt[k] & auto[i]).sum() / max((gt[k] | auto[i]).sum(), 1) for i in ids] for k in keys])
    out: dict[str, tuple[int | None, float]] = {k: (None, 0.0) for k in keys}
    if iou.size:
        for r, c in zip(*linear_sum_assignment(-iou.reshape(len(keys), len(ids))), strict=True):
            if iou[r, c] > 0:
                out[keys[r]] = (ids[c], float(iou[r, c]))
    return out


def auto_masks(capture: Path) -> list[dict[int, np.ndarray]]:
    """Per view of an imported capture: object id → mask."""
    cap = load_capture(capture)
    return [{int(k): m for k, m in v.masks.items()} for v in cap.views]


def build(capture: Path, out: Path, cache: Path) -> None:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "osmesa"), REAL2SIM_CACHE=str(cache))
    proc = subprocess.run([sys.executable, "-m", "real2sim.cli", "build", str(capture), "--out", str(out)],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)


def dexycb(scene: Path, work: Path) -> None:
    raw = strip(scene, work / "raw")
    imported = work / "imported"
    import_capture(ImportConfig(source=raw, out=imported))
    truth = load_capture(scene)
    matches = match_masks(truth.views[0].masks, auto_masks(imported)[0])
    build(imported, work / "build_auto", work / "cache")
    build(scene, work / "build_gt", work / "cache")
    keys = {k: str(i) for k, (i, _) in matches.items() if i is not None}
    # centre_errors names each row by the built object (object_<id> here, the GT name there), in GT order
    auto_by_key = dict(zip(truth.views[0].masks, centre_errors(scene, work / "build_auto", keys).values(),
                           strict=True))
    gt = centre_errors(scene, work / "build_gt")
    print("## DexYCB fixture, masks and GT removed (1 view)")
    print("| object | mask IoU | centre err / d (auto masks) | (GT masks) |")
    print("|---|---|---|---|")
    for (key, (_, iou)), gt_err in zip(matches.items(), gt.values(), strict=True):
        err = auto_by_key.get(key, float("inf"))
        print(f"| {truth.objects[key].name} | {iou:.3f} | {err:.3f} | {gt_err:.3f} |")
    extra = len(auto_masks(imported)[0]) - len(keys)
    ok = sum(iou >= 0.8 for _, iou in matches.values())
    print(f"\n{ok}/{len(matches)} objects with mask IoU ≥ 0.8; {extra} extra masks; centres within 0.15·d: "
          f"{sum(e < 0.15 for e in auto_by_key.values())}/{len(matches)} (auto), "
          f"{sum(e < 0.15 for e in gt.values())}/{len(gt)} (GT masks)\n")


def relative_error(T_est: np.ndarray, T_true: np.ndarray, centre_cam: np.ndarray) -> tuple[float, float]:
    """(rotation error [deg], translation error at `centre_cam` (3,) [m]) of camera-1 → camera-0 transforms."""
    d = np.linalg.inv(T_true) @ T_est
    angle = float(np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))))
    offset = float(np.linalg.norm((T_est[:3, :3] - T_true[:3, :3]) @ centre_cam + T_est[:3, 3] - T_true[:3, 3]))
    return angle, offset


def scoring_scene(scene: Path, imported: Path, dest: Path) -> list[float]:
    """The imported capture as a scored scene: its masks and registered extrinsics, each auto object
    relabelled with the GT instance it matches best over the views (its pose as GT); unmatched auto
    objects left out. Returns every GT instance's mask IoU (0 when unmatched)."""
    truth = load_capture(scene)
    gt_poses = load_ground_truth(scene)
    auto = auto_masks(imported)
    votes: dict[int, dict[str, float]] = {}
    ious = []
    for view, masks in zip(truth.views, auto, strict=True):
        for key, (obj, iou) in match_masks(view.masks, masks).items():
            ious.append(iou)
            if obj is not None and iou >= 0.3:
                votes.setdefault(obj, {}).setdefault(key, 0.0)
                votes[obj][key] += iou
    label = {obj: max(v, key=v.get) for obj, v in votes.items()}
    shutil.copytree(imported, dest, ignore=shutil.ignore_patterns("mask_visib", "segmentation", "import.json"))
    (dest / "mask_visib").mkdir()
    gt_json, info_json = {}, {}
    from PIL import Image

    for im_id, (view, masks) in enumerate(zip(truth.views, auto, strict=True)):
        by_key = {inst.key: inst for inst in gt_poses[view.im_id]}
        gt_json[str(im_id)], info_json[str(im_id)] = [], []
        for obj, key in sorted(label.items()):
            if obj not in masks:
                continue
            inst = by_key[key]
            T = inst.T_cam_obj
            idx = len(gt_json[str(im_id)])
            Image.fromarray(masks[obj].astype(np.uint8) * 255).save(dest / "mask_visib" / f"{im_id:06d}_{idx:06d}.png")
            gt_json[str(im_id)].append({"cam_R_m2c": T[:3, :3].ravel().tolist(),
                                        "cam_t_m2c": (T[:3, 3] * 1000).tolist(), "obj_id": inst.obj_id})
            info_json[str(im_id)].append({"visib_fract": inst.visib_fract, "px_count_all": inst.px_count_all})
    (dest / "scene_gt.json").write_text(json.dumps(gt_json))
    (dest / "scene_gt_info.json").write_text(json.dumps(info_json))
    shutil.copy(scene / "capture.json", dest / "capture.json")
    return ious


def synthetic(spec: str, scenes: int, seed: int, work: Path, eval_scenes: int, masks: bool = False) -> None:
    """Part 2 or 3: `spec`'s scenes with their extrinsics removed, and their masks too unless `masks`."""
    dataset = work / "dataset"
    subprocess.run([sys.executable, "-m", "real2sim.cli", "synth", str(REPO / "scenes" / spec), "--out", str(dataset),
                    "--scenes", str(scenes), "--seed", str(seed)], check=True, capture_output=True)
    scored = work / "scored"
    (scored / "test").mkdir(parents=True)
    shutil.copytree(dataset / "models", scored / "models")
    rows, ious, refused = [], [], []
    for scene in sorted((dataset / "test").iterdir()):
        raw = strip(scene, work / "raw" / scene.name, extrinsics=False, masks=masks)
        imported = work / "imported" / scene.name
        try:
            result = import_capture(ImportConfig(source=raw, out=imported))
        except CaptureError as exc:  # a refused registration is a result here
            refused.append((scene.name, str(exc).split(" (")[0]))
            continue
        if result.registration is None:
            raise SystemExit(f"{scene}: imported without registration (were the extrinsics stripped?)")
        truth = load_capture(scene)
        T_true = np.linalg.inv(truth.views[0].T_world_cam) @ truth.views[1].T_world_cam
        T_est = result.registration.T_world_cam[1]
        gt = load_ground_truth(scene)[truth.views[1].im_id]
        centre = np.median([inst.T_cam_obj[:3, 3] for inst in gt], axis=0)
        rows.append((scene.name, *relative_error(T_est, T_true, centre), result.registration.fitness[1]))
        ious += scoring_scene(scene, imported, scored / "test" / scene.name)
    angles = np.array([r[1] for r in rows])
    offsets = np.array([r[2] for r in rows])
    removed = "extrinsics removed, masks given" if masks else "extrinsics and masks removed"
    print(f"## {spec}: {scenes} scenes (seed {seed}), {removed}")
    print("| scene | rotation err [°] | translation err at scene centre [mm] | fitness |")
    print("|---|---|---|---|")
    for name, angle, offset, fitness in rows:
        print(f"| {name} | {angle:.2f} | {1000 * offset:.1f} | {fitness:.2f} |")
    good = (angles <= 1.0) & (offsets <= 0.01)
    wrong = (angles > 5) | (offsets > 0.03)
    print(f"\nregistered {len(rows)}/{scenes}, refused {len(refused)} ({', '.join(n for n, _ in refused) or '-'}); "
          f"within 1°/1 cm: {good.sum()}/{len(rows)}; wrong (> 5° or > 3 cm): {wrong.sum()}; "
          f"median {np.median(angles):.2f}° / {1000 * np.median(offsets):.1f} mm")
    iou = np.array(ious)
    print(f"mask IoU over {len(iou)} instance-views: median {np.median(iou):.3f}, ≥ 0.8 {np.mean(iou >= 0.8):.1%}, "
          f"≥ 0.5 {np.mean(iou >= 0.5):.1%}\n")
    if eval_scenes:
        evaluate(dataset, scored, work, eval_scenes, "imported (given masks)" if masks else "imported (auto masks)")


def evaluate(dataset: Path, scored: Path, work: Path, eval_scenes: int, imported: str) -> None:
    """`real2sim eval --views 2` of the true and the imported captures, then the fused builds of both
    on the instances both have (the imported set lacks the objects segmentation missed)."""
    import csv

    tables = {}
    for label, data in (("true masks + extrinsics", dataset), (imported, scored)):
        results = work / f"eval_{label[:4]}"
        subprocess.run([sys.executable, "-m", "real2sim.cli", "eval", str(data), "--out", str(results),
                        "--views", "2", "--baselines", "--no-diagnosis", "--max-scenes", str(eval_scenes)],
                       check=True, capture_output=True)
        table = (results / "table.md").read_text()
        print(f"### eval --views 2 on the first {eval_scenes} scenes, {label}\n{table}\n")
        with open(results / "results.csv") as f:
            tables[label] = {(r["scene"], r["key"]): r for r in csv.DictReader(f)
                             if r["views"] == "2" and r["method"] == "geometric · 2 views · fused"}
    common = sorted(set(tables["true masks + extrinsics"]) & set(tables[imported]))
    print(f"### fused 2-view builds on the {len(common)} instances both have")
    print("| capture | CD_norm mean / median | ADD-SB mean / median | @0.1 | @0.05 | DRE@0.05 |")
    print("|---|---|---|---|---|---|")
    for label, rows in tables.items():
        add = np.array([float(rows[k]["add_sb"]) for k in common])
        cd = np.array([float(rows[k]["cd_norm"]) for k in common])
        dre = np.array([float(rows[k]["dre"]) for k in common])
        print(f"| {label} | {cd.mean():.3f} / {np.median(cd):.3f} | {add.mean():.3f} / {np.median(add):.3f} | "
              f"{np.mean(add < 0.1):.1%} | {np.mean(add < 0.05):.1%} | {np.mean(dre < 0.05):.1%} |")
    missed = sorted(set(tables["true masks + extrinsics"]) - set(tables[imported]))
    print(f"\nnot found by segmentation: {len(missed)} ("
          + ", ".join(tables["true masks + extrinsics"][k]["object"] for k in missed) + ")\n")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dexycb", type=Path, default=DEXYCB)
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--eval-scenes", type=int, default=6, help="scenes scored by real2sim eval (3 builds each)")
    parser.add_argument("--out", type=Path, default=None, help="keep the work here (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.out or Path(tmp)
        if args.out and work.exists():  # only an earlier run of this benchmark is replaced
            if not (work / MARK).is_file():
                raise SystemExit(f"{work}: exists and is not an earlier bench_ingest run; choose another --out")
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        (work / MARK).write_text("bench_ingest")
        if args.dexycb.is_dir():
            dexycb(args.dexycb, work / "dexycb")
        else:
            print(f"{args.dexycb}: not found, DexYCB part skipped\n")
        synthetic("two_view_orbit.yaml", args.scenes, args.seed, work / "orbit", args.eval_scenes)
        synthetic("two_view_orbit.yaml", args.scenes, args.seed, work / "orbit_given_masks", args.eval_scenes,
                  masks=True)
        synthetic("two_view.yaml", args.scenes, args.seed, work / "anywhere", 0)


if __name__ == "__main__":
    main()
