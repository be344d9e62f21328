"""Reconstruction benchmark: the standard synthetic sets through `real2sim eval`, 1 and 2 views.

    python benchmarks/bench_eval.py [--scenes N] [--out DIR] [--sets tabletop clutter_heavy]

Generates each set (`real2sim synth scenes/<set>.yaml --scenes N --seed 0`, reused when present),
evaluates the geometric reconstructor with the naive and oracle baselines, and prints one table
per set (DIR/<set>/eval/table.md). Builds are cached in DIR/<set>/eval/builds, so a rerun only scores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

from real2sim.cli import main as cli_main  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=6)
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "eval")
    parser.add_argument("--sets", nargs="+", default=["tabletop", "clutter_heavy"])
    args = parser.parse_args()
    for name in args.sets:
        data = args.out / name / "data"
        if not (data / "synth.json").is_file():
            rc = cli_main(["synth", str(REPO / "scenes" / f"{name}.yaml"), "--out", str(data),
                           "--scenes", str(args.scenes), "--seed", "0", "--overwrite"])
            if rc:
                sys.exit(rc)
        t = time.perf_counter()
        rc = cli_main(["eval", str(data), "--out", str(args.out / name / "eval"), "--views", "1", "2"])
        print(f"{name}: eval took {time.perf_counter() - t:.0f} s", flush=True)
        if rc:
            sys.exit(rc)
    for name in args.sets:
        print(f"\n### {name}\n")
        print((args.out / name / "eval" / "table.md").read_text())


if __name__ == "__main__":
    main()
