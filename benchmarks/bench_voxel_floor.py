"""The shape floor of a voxel grid: how close RecGen's occupancy can come to a shape at best.

    python benchmarks/bench_voxel_floor.py [--meshes bench_out/third_party_meshes] [--resolutions 16 32 64]

Each mesh is turned into the training target at R³ (`recgen.data.occupancy_grid`, the soft
occupancy of its signed distance), meshed exactly as inference meshes a prediction
(`recgen.backend.occupancy_mesh`) and scored against itself with the paper's metrics
(`eval.metrics.score`, same pose, so ADD-SB is the shape error alone). A model at R³ that
predicted its target perfectly would score this; a trained one scores worse.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

from real2sim.eval import metrics
from real2sim.recgen.backend import occupancy_mesh
from real2sim.recgen.data import canonical_frame, occupancy_grid

REPO = Path(__file__).resolve().parents[1]


def floor_scores(mesh: trimesh.Trimesh, resolution: int) -> metrics.Score:
    """The mesh's R³ target, meshed as inference does and put back in the mesh's frame, scored."""
    occupancy = np.clip(occupancy_grid(mesh, resolution), 1e-6, 1 - 1e-6)
    canonical = occupancy_mesh(np.log(occupancy / (1 - occupancy)))
    centre, extent = canonical_frame(mesh)
    recovered = trimesh.Trimesh(canonical.vertices * extent + centre, canonical.faces, process=False)
    return metrics.score(mesh, recovered, samples=20000)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=Path, default=REPO / "bench_out" / "third_party_meshes")
    parser.add_argument("--resolutions", type=int, nargs="+", default=[16, 32, 64])
    args = parser.parse_args(argv)
    found = args.meshes.iterdir() if args.meshes.is_dir() else ()
    paths = sorted(p for p in found if p.suffix in (".ply", ".obj", ".stl"))
    if not paths:
        print(f"error: no meshes in {args.meshes} (run benchmarks/third_party_meshes.py)", file=sys.stderr)
        return 1
    rows: dict[tuple[int, str], list[metrics.Score]] = {}
    for path in paths:
        mesh = trimesh.load(path, force="mesh")
        # the signed distance of an open or self-overlapping mesh has no well-defined sign
        kind = "closed" if mesh.is_volume else "open"
        line = []
        for r in args.resolutions:
            s = floor_scores(mesh, r)
            rows.setdefault((r, kind), []).append(s)
            rows.setdefault((r, "all"), []).append(s)
            line.append(f"R={r}: CD {s.cd_norm:.4f} DRE {s.dre:.3f}")
        print(f"{path.stem:16s} {kind:6s} " + " | ".join(line), flush=True)
    print("\n| grid | meshes | n | CD_norm median | CD_norm max | ADD-SB median | DRE@0.05 |")
    print("|---|---|---|---|---|---|---|")
    for (r, kind), scores in sorted(rows.items()):
        cd = np.array([s.cd_norm for s in scores])
        add = np.array([s.add_sb for s in scores])
        dre = np.array([s.dre for s in scores])
        print(f"| {r}³ | {kind} | {len(scores)} | {np.median(cd):.4f} | {cd.max():.4f} | {np.median(add):.4f} "
              f"| {100 * np.mean(dre < 0.05):.1f}% |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
