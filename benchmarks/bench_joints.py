"""Joint benchmark: estimated joints of the articulated synthetic set against its ground truth.

    python benchmarks/bench_joints.py [--scenes 20] [--seed 1000] [--out bench_out/joints]
        [--reconstructor geometric] [--cache-dir DIR] [--all-views]

Generates `real2sim synth scenes/articulated.yaml --scenes N --seed S` (reused when present), builds
every image with `--joints estimate` (the reconstructions cached in DIR/cache, so a rerun after a
change to the joint estimator takes seconds per scene) and prints the joint table of `real2sim eval`
(type accuracy, axis / pivot / range / value errors, sweep checks) from the same rows
(`real2sim.eval.harness.joint_rows`), plus the build time per scene. Seed 1000 is the held-out set:
the estimator was tuned on seed 0. With --all-views, each scene is built once from all its views
(two where it has two, fused, as `real2sim build` does with the capture), not each image alone.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

from real2sim.cli import main as cli_main

REPO = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "joints")
    parser.add_argument("--reconstructor", default="geometric", choices=("geometric", "naive", "recgen"))
    parser.add_argument("--cache-dir", type=Path, default=None, help="reconstruction cache (default: OUT/cache)")
    parser.add_argument("--all-views", action="store_true", help="one build per scene from all its views")
    args = parser.parse_args(argv)

    from real2sim.capture import find_split, list_scenes
    from real2sim.eval.harness import ensure_build, joint_rows, view_sets
    from real2sim.eval.report import joint_summary, joint_table

    data = args.out / f"seed{args.seed}" / "data"
    if not (data / "synth.json").is_file():
        rc = cli_main(["synth", str(REPO / "scenes" / "articulated.yaml"), "--out", str(data),
                       "--scenes", str(args.scenes), "--seed", str(args.seed), "--overwrite"])
        if rc:
            return rc
    builds = args.out / f"seed{args.seed}" / f"builds_{args.reconstructor}"
    rows, seconds = [], []
    for scene in list_scenes(find_split(data, None), (), args.scenes):
        for vs in (args.all_views and view_sets(scene, 2, None)) or view_sets(scene, 1, None):
            t = time.perf_counter()
            shutil.rmtree(builds / scene.name / vs.tag, ignore_errors=True)  # joints made afresh
            built = ensure_build(vs, builds / scene.name / vs.tag, args.reconstructor, True,
                                 args.cache_dir or args.out / "cache")
            seconds.append(time.perf_counter() - t)
            if isinstance(built, str):
                print(f"{scene.name}/{vs.tag}: {built}", file=sys.stderr)
                continue
            rows += joint_rows(vs, built, builds / scene.name / vs.tag)
    builds.mkdir(parents=True, exist_ok=True)
    with open(builds / "joints.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    print(joint_table({"joints": joint_summary(rows)}))
    kinds = {}
    for r in rows:
        kinds.setdefault((r["type_truth"], r["kind"] or r["type"]), []).append(r["type_correct"])
    print("truth → estimated kind (n): " + ", ".join(f"{t} → {k} ({len(v)})" for (t, k), v in sorted(kinds.items())))
    print(f"{len(seconds)} builds, {sum(seconds):.0f} s ({sum(seconds) / max(len(seconds), 1):.1f} s each); "
          f"rows in {builds / 'joints.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
