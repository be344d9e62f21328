"""Build benchmark on the real DexYCB capture (../shared/fixtures) or any BOP scene folder.

    python benchmarks/bench_build.py [SCENE_DIR]

Prints: cold build time (empty cache), warm build time (second build), objects built, stability,
USD validation, and per object the centre error / GT diameter (geometric and naive reconstructors).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = REPO.parent / "shared" / "fixtures" / "dexycb_tabletop" / "test" / "000001"


def centre_errors(scene: Path, out: Path) -> dict[str, float]:
    """Per GT instance: |built bbox centre − GT bbox centre| / GT diameter, in the camera frame."""
    import trimesh

    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene.parent.parent / "models" / "models_info.json").read_text())
    manifest = json.loads((out / "manifest.json").read_text())
    im_id = next(iter(manifest["views"]))
    by_key = {o["key"]: o for o in manifest["objects"]}
    errors = {}
    for inst in gt[im_id]:
        key = str(inst["obj_id"])
        m = info[key]
        R = np.array(inst["cam_R_m2c"]).reshape(3, 3)
        lo = np.array([m["min_x"], m["min_y"], m["min_z"]])
        size = np.array([m["size_x"], m["size_y"], m["size_z"]])
        gt_centre = (R @ (lo + size / 2) + np.array(inst["cam_t_m2c"])) / 1000.0
        if key not in by_key:
            errors[key] = float("inf")
            continue
        obj = by_key[key]
        mesh = trimesh.load(out / obj["visual_mesh"], process=False, force="mesh")
        T_cam_world = np.linalg.inv(np.array(manifest["views"][im_id]["T_world_cam"]))
        T = T_cam_world @ np.array(obj["T_world_body"])
        centre_body = mesh.bounds.mean(axis=0)
        centre = T[:3, :3] @ centre_body + T[:3, 3]
        errors[obj["name"]] = float(np.linalg.norm(centre - gt_centre) / (m["diameter"] / 1000.0))
    return errors


def _build(scene: Path, out: Path, cache: Path, *extra: str) -> float:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "osmesa"), REAL2SIM_CACHE=str(cache))
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "real2sim.cli", "build", str(scene), "--out", str(out), *extra],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    return time.perf_counter() - t


def main() -> None:
    scene = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_SCENE
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cold = _build(scene, tmp / "cold", tmp / "cache", "--format", "mjcf,usd")
        warm = _build(scene, tmp / "warm", tmp / "cache", "--format", "mjcf,usd")
        naive = _build(scene, tmp / "naive", tmp / "cache", "--reconstructor", "naive")
        report = json.loads((tmp / "cold" / "report.json").read_text())
        print(f"scene: {scene}")
        print(f"cold build {cold:.1f} s, warm build {warm:.1f} s ({cold / warm:.1f}x), naive build {naive:.1f} s")
        print(f"built {report['built']} failed {report['failed']} stable {report['stable']} "
              f"warnings {report['warnings']} usd issues {len(report['usd_validation'])}")
        for name, o in report["objects"].items():
            if o.get("built"):
                drift, rotation = (float("nan") if o.get(k) is None else o[k] for k in ("drift", "rotation_deg"))
                print(f"  {name:16s} drift {1000 * drift:.2f} mm  rotation {rotation:.2f} deg")
        for label, out in (("geometric", tmp / "cold"), ("naive", tmp / "naive")):
            errs = centre_errors(scene, out)
            hits = sum(e < 0.15 for e in errs.values())
            detail = ", ".join(f"{k} {v:.3f}" for k, v in errs.items())
            print(f"centre error / diameter ({label}): {hits}/{len(errs)} within 0.15 — {detail}")


if __name__ == "__main__":
    main()
