"""Synthetic-capture throughput: rendered views per second at 640x480 with 6 objects per scene.

    python benchmarks/bench_synth.py [--scenes N] [--workers W]

Each scene: a main object and 5 distractors, 4 views. Times the whole `generate` (layout, MuJoCo
settling, rendering, writing PNGs and models) per depth model; prints a Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

from real2sim.synth.generate import generate
from real2sim.synth.spec import ImageSpec, load_spec

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--noise", nargs="+", default=["none", "structured_light", "tof", "stereo"])
    args = parser.parse_args()
    base = load_spec(REPO / "scenes" / "tabletop.yaml")
    spec = dataclasses.replace(base, image=ImageSpec(640, 480, 600.0, 600.0),
                               views=dataclasses.replace(base.views, count=(4, 4)),
                               distractors=dataclasses.replace(base.distractors, count=(5, 5)))
    print("| depth model | workers | scenes | views | objects | seconds | views/s |")
    print("|---|---|---|---|---|---|---|")
    for noise in args.noise:
        for workers in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                s = generate(dataclasses.replace(spec, depth_noise=noise), Path(tmp) / "ds", args.scenes, seed=0,
                             workers=workers)
            print(f"| {noise} | {workers} | {s['scenes']} | {s['views']} | {s['objects']} | {s['seconds']:.1f} "
                  f"| {s['views_per_second']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
