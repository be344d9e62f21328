"""Completion alone: the reconstructor on every 1-view sample of a synthetic set, every hypothesis scored.

    python benchmarks/bench_completion.py DATA [--reconstructor geometric] [--recon.* via --set k=v]
        [--max-images N] [--jobs 2] [--csv OUT.csv]

The fast loop for work on completion: no texture, collision, export or physics (those are what
`real2sim eval` adds, and it reports the twin as written). Per instance: the support plane, the
observations and the reconstruction exactly as `real2sim build` makes them, then the paper's
metrics (with fewer surface samples than `real2sim eval`) at the estimated pose (rested on the
support, as the build does) for the chosen hypothesis and for each one kept. Prints the
summary, the oracle choice among the hypotheses, and the chosen-vs-best count per hypothesis.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

import numpy as np

from real2sim.capture import GroundTruthModels, find_split, list_scenes, load_capture
from real2sim.config import ReconConfig, SupportConfig
from real2sim.eval import metrics
from real2sim.eval.harness import (
    MAX_OCCLUSION,
    ViewSet,
    gt_instances,
    posed_gt,
    view_sets,
)

SAMPLES = 15000  # surface samples per mesh (eval uses 50 000): a faster loop, a floor of ~0.006 ADD-SB


def rested(mesh_world, lift: float):
    """A copy lifted by `lift` [m]: `real2sim build` rests the chosen mesh on the support (its lowest
    point at z = 0) and every kept hypothesis moves with it."""
    mesh = mesh_world.copy()
    mesh.apply_translation([0.0, 0.0, lift])
    return mesh


def run_view(job) -> list[dict]:
    """Rows (one per instance × hypothesis, plus the chosen one) of one 1-view sample."""
    from real2sim.pipeline import observations_for
    from real2sim.recon.registry import get_reconstructor
    from real2sim.support import estimate_support

    dataset, scene, im_id, reconstructor, recon = job
    models = GroundTruthModels(dataset)
    capture = load_capture(scene, im_ids=[im_id])
    support = estimate_support(capture, SupportConfig())
    T_cam_world = np.linalg.inv(support.T_world_capture @ capture.views[0].T_world_cam
                                if capture.views[0].T_world_cam is not None else support.T_world_capture)
    backend = get_reconstructor(reconstructor, recon)
    rows = []
    for row in gt_instances(ViewSet(scene, (im_id,)), models):
        key, occlusion = row["key"], row["occlusion"]
        if key not in capture.objects or occlusion >= MAX_OCCLUSION or not row["in_image"]:
            continue
        gt_mesh = posed_gt(models, row)
        base = {"scene": scene.name, "im_id": im_id, "key": key, "object": row["object"],
                "occlusion": round(occlusion, 3), "bin": metrics.occlusion_bin(occlusion)}
        observations = observations_for(capture, key, support.T_world_capture)
        try:
            rec = backend.reconstruct(observations)
        except Exception as exc:  # one failing object is a failed sample, not a failed run
            rows.append({**base, "hypothesis": "(chosen)", "selected": True, "failed": True, "error": str(exc),
                         **metrics.FAILED.as_dict()})
            continue
        d = row["diameter"]
        lift = -float(rec.world_mesh().vertices[:, 2].min())
        pts = rec.points_world
        size = float(np.linalg.norm(np.percentile(pts, 98, axis=0) - np.percentile(pts, 2, axis=0)))
        for hyp in rec.hypotheses:
            mesh = rec.hypothesis_meshes.get(hyp.name)
            if mesh is None:
                continue
            s = metrics.score(gt_mesh, rested(mesh, lift).apply_transform(T_cam_world), d, samples=SAMPLES)
            rows.append({**base, "hypothesis": hyp.name, "selected": hyp.name == rec.selected, "failed": False,
                         "score": hyp.score, "alignment": hyp.alignment, "violation": hyp.free_space_violation,
                         "outline": hyp.outline_violation,
                         "thinness": hyp.thinness, "volume": hyp.volume, "size": size, **s.as_dict()})
        s = metrics.score(gt_mesh, rested(rec.world_mesh(), lift).apply_transform(T_cam_world), d, samples=SAMPLES)
        rows.append({**base, "hypothesis": "(chosen)", "selected": True, "failed": False, "chosen": rec.selected,
                     **s.as_dict()})
    return rows


def summary_line(label: str, rows: list[dict]) -> str:
    s = metrics.summarise(rows)
    return (f"{label:28s} n={s['n']:3d} ADD-SB {s['add_sb']:.3f}  @0.1 {100 * s['add_sb@0.1']:5.1f}%  "
            f"@0.05 {100 * s['add_sb@0.05']:5.1f}%  CD_norm {s['cd_norm']:.3f}  DRE@0.05 {100 * s['dre@0.05']:5.1f}%")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("data", type=Path)
    parser.add_argument("--reconstructor", default="geometric")
    parser.add_argument("--set", nargs="*", default=[], help="ReconConfig fields, name=value")
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--csv", type=Path, default=None)
    args = parser.parse_args()
    fields = {f.name: str(f.type) for f in dataclasses.fields(ReconConfig)}
    overrides = {}
    for item in args.set:
        name, value = item.split("=", 1)
        default = (getattr(ReconConfig(), name) if name in fields
                   else sys.exit(f"--set: unknown ReconConfig field {name}"))
        if fields[name] == "float | None":  # an optional number
            overrides[name] = None if value.lower() == "none" else float(value)
        elif isinstance(default, bool):
            overrides[name] = value.lower() in ("1", "true", "yes")
        elif isinstance(default, (int, float)):
            overrides[name] = type(default)(value)
        else:
            sys.exit(f"--set: {name} is not a number or flag")
    recon = ReconConfig(**overrides)
    scenes = list_scenes(find_split(args.data, None))
    jobs = [(args.data, vs.scene, vs.im_ids[0], args.reconstructor, recon)
            for scene in scenes for vs in view_sets(scene, 1, args.max_images)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [r for part in pool.map(run_view, jobs) for r in part]
    chosen = [r for r in rows if r["hypothesis"] == "(chosen)"]
    instances = {}
    for r in rows:
        if r["hypothesis"] != "(chosen)":
            instances.setdefault((r["scene"], r["im_id"], r["key"]), []).append(r)
    best = [min(h, key=lambda r: r["add_sb"]) for h in instances.values()]
    print(summary_line(f"{args.reconstructor} (chosen)", chosen))
    print(summary_line("best hypothesis (oracle)", best))
    for b in sorted({r["bin"] for r in chosen if r["bin"]}):
        print(summary_line(f"  chosen, occlusion {b}", [r for r in chosen if r["bin"] == b]))
    names = sorted({r["hypothesis"] for r in rows} - {"(chosen)"})
    print("\nhypothesis        chosen  best   mean ADD-SB")
    for name in names:
        own = [r for r in rows if r["hypothesis"] == name]
        print(f"{name:16s} {sum(r['selected'] for r in own):6d} {sum(b['hypothesis'] == name for b in best):5d}"
              f"   {np.mean([r['add_sb'] for r in own]):.3f}")
    print("\nobject            n  chosen ADD-SB  best ADD-SB  chosen → best")
    for obj in sorted({r["object"] for r in chosen}):
        c = [r for r in chosen if r["object"] == obj]
        b = [r for r in best if r["object"] == obj]
        picks = ", ".join(f"{r.get('chosen', '-')}→{r2['hypothesis']}" for r, r2 in zip(
            sorted(c, key=lambda r: (r["scene"], r["im_id"], r["key"])),
            sorted(b, key=lambda r: (r["scene"], r["im_id"], r["key"]))))
        print(f"{obj:16s} {len(c):2d}  {np.mean([r['add_sb'] for r in c]):.3f}         "
              f"{np.mean([r['add_sb'] for r in b]) if b else float('nan'):.3f}        {picks}")
    if args.csv:
        keys = sorted({k for r in rows for k in r})
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
