"""Imported predictions benchmark: a BOP dataset's ground truth written as `--reconstructor import`
predictions (each beside a decoy moved --decoy metres, which the alignment score must reject) and
scored by `real2sim eval`: the floor the import path reaches when the model elsewhere is perfect.

    python benchmarks/bench_import.py DATA [--out bench_out/import] [--max-scenes N] [--decoy 0.05]

DATA is a `real2sim synth` output (or any BOP dataset with models/ and scene_gt.json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "osmesa")

from real2sim.cli import main as cli_main
from real2sim.recon.imported import Prediction, write_predictions

REPO = Path(__file__).resolve().parent.parent


def ground_truth_predictions(dataset: Path, scenes: list[str], root: Path, decoy: float) -> int:
    """ROOT/<scene>/predictions.json of each scene's ground truth (image ids restart in each scene, so
    one folder per scene, as `--recon.predictions` reads them). Returns the number of entries."""
    count = 0
    for name in scenes:
        scene, folder = dataset / "test" / name, root / name
        (folder / "meshes").mkdir(parents=True, exist_ok=True)
        predictions = []
        for im_id, entries in json.loads((scene / "scene_gt.json").read_text()).items():
            for e in entries:
                mesh = folder / "meshes" / f"obj_{e['obj_id']:06d}.ply"
                if not mesh.exists():
                    shutil.copy(dataset / "models" / mesh.name, mesh)
                R, t = np.reshape(e["cam_R_m2c"], (3, 3)), np.asarray(e["cam_t_m2c"]) / 1000.0
                predictions.append(Prediction(int(im_id), e["obj_id"], mesh, R, t, 0.001))
                if decoy > 0:
                    predictions.append(Prediction(int(im_id), e["obj_id"], mesh, R, t + [decoy, 0.0, 0.0], 0.001))
        write_predictions(folder, predictions)
        count += len(predictions)
    return count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "import")
    parser.add_argument("--max-scenes", type=int, default=None)
    parser.add_argument("--decoy", type=float, default=0.05, help="decoy offset [m]; 0 = none")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scenes = sorted(p.name for p in (args.dataset / "test").iterdir() if (p / "scene_gt.json").is_file())
    scenes = scenes[: args.max_scenes] if args.max_scenes else scenes
    entries = ground_truth_predictions(args.dataset, scenes, args.out / "predictions", args.decoy)
    print(f"{entries} entries written under {args.out / 'predictions'}", file=sys.stderr)
    start = time.perf_counter()
    out = args.out / "eval"
    code = cli_main(["eval", str(args.dataset), "--scenes", *scenes, "--out", str(out), "--reconstructor", "import",
                     "--recon.predictions", str(args.out / "predictions"), "--baselines", "oracle",
                     "--no-diagnosis", "--cache-dir", str(args.out / "cache")])
    if code != 0:
        return code
    rows = [r for r in json.loads((out / "results.json").read_text())["samples"] if r["method"] == "import"]
    add = np.array([r["add_sb"] for r in rows])
    cd = np.array([r["cd_norm"] for r in rows])
    print(f"| n | failed | CD_norm | ADD-SB | @0.1 | @0.05 | wall |\n|---|---|---|---|---|---|---|\n"
          f"| {len(rows)} | {sum(bool(r.get('failed')) for r in rows)} | {cd.mean():.4f} | {add.mean():.4f} | "
          f"{(add < 0.1).mean():.1%} | {(add < 0.05).mean():.1%} | {time.perf_counter() - start:.0f} s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
