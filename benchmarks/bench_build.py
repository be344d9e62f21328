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

from real2sim.eval.harness import centre_errors

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = REPO.parent / "shared" / "fixtures" / "dexycb_tabletop" / "test" / "000001"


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
