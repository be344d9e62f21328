"""Reconstruction benchmark: the standard synthetic sets through `real2sim eval`, 1 and 2 views.

    python benchmarks/bench_eval.py [--scenes N] [--out DIR] [--sets tabletop clutter_heavy third_party]
        [--reconstructor geometric|recgen] [--no-refine]

Generates each set (`real2sim synth scenes/<set>.yaml --scenes N --seed 0`, reused when present),
evaluates the reconstructor (default geometric, with the naive and oracle baselines; another
reconstructor with the oracle only) and prints
one table per set (DIR/<set>/eval[_recgen[_raw]]/table.md). Builds are cached there, so a rerun
only scores. `--no-refine`: RecGen's poses as sampled (`--recon.no-refine`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

from real2sim.cli import main as cli_main

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENES = {"third_party": 16}  # the README's third-party figures: 16 scenes, n = 86


def ensure_set(name: str, out: Path, scenes: int) -> Path:
    """The synthetic evaluation set `name` (generated with seed 0 when missing)."""
    data = out / name / "data"
    if not (data / "synth.json").is_file():
        if name == "third_party":  # its spec reads the meshes of other projects' wheels
            from benchmarks.third_party_meshes import prepare

            prepare(REPO / "bench_out" / "third_party_meshes")
        rc = cli_main(["synth", str(REPO / "scenes" / f"{name}.yaml"), "--out", str(data),
                       "--scenes", str(scenes), "--seed", "0", "--overwrite"])
        if rc:
            sys.exit(rc)
    return data


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=None, help="scenes per set (default: 6; third_party 16)")
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "eval")
    parser.add_argument("--sets", nargs="+", default=["tabletop", "clutter_heavy", "third_party"])
    parser.add_argument("--reconstructor", default="geometric", choices=["geometric", "naive", "recgen"])
    parser.add_argument("--no-refine", action="store_true")
    args = parser.parse_args()
    run = ("eval" if args.reconstructor == "geometric"
           else f"eval_{args.reconstructor}" + ("_raw" if args.no_refine else ""))
    # (the naive baseline is the same for every reconstructor: built with the geometric run only)
    baselines = ["naive", "oracle"] if args.reconstructor == "geometric" else ["oracle"]
    extra = ["--reconstructor", args.reconstructor, "--baselines", *baselines]
    if args.no_refine:
        extra += ["--recon.no-refine"]
    for name in args.sets:
        data = ensure_set(name, args.out, args.scenes or DEFAULT_SCENES.get(name, 6))
        t = time.perf_counter()
        rc = cli_main(["eval", str(data), "--out", str(args.out / name / run), "--views", "1", "2", *extra])
        print(f"{name}: eval took {time.perf_counter() - t:.0f} s", flush=True)
        if rc:
            sys.exit(rc)
    for name in args.sets:
        print(f"\n### {name}\n")
        print((args.out / name / run / "table.md").read_text())


if __name__ == "__main__":
    main()
