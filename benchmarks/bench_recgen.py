"""RecGen model-space benchmark on a held-out dataset: the raw model, before any refinement.

    python benchmarks/bench_recgen.py [DATASET] [--checkpoint PATH] [--steps 25]

DATASET: default the seed-0 `tabletop` set of bench_eval.py (generated when missing).

Per sample (one view, the dataset's GT crops): pose and shape errors in the normalised camera
frame, as fractions of the object's diameter, between surface voxels (a coarse proxy, lenient
next to `real2sim eval`, which scores the built meshes): ADD-SB of the generated shape at the generated pose
(the full model), of the GT shape at the generated pose (pose only) and of the generated shape at
the GT pose (shape only); rotation error, scale ratio. Stage 2: colour error on the surface voxels
the view does not see, for the generated colours (conditioned on the GT pose and structure, as
in training) against the texture stage's default (the colour of the nearest seen voxel).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree


def shell(occupied: np.ndarray) -> np.ndarray:
    """The surface voxels of an occupancy grid (occupied, with an empty 6-neighbour)."""
    from scipy.ndimage import binary_erosion

    return occupied & ~binary_erosion(occupied, border_value=0)


def main() -> None:
    from real2sim.recgen.backend import WEIGHTS
    from real2sim.recgen.data import build_dataset, voxel_centres
    from real2sim.recgen.pose import decode_pose
    from real2sim.recgen.train import load_checkpoint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path, nargs="?")
    parser.add_argument("--checkpoint", type=Path, default=WEIGHTS)
    parser.add_argument("--steps", type=int, default=25)
    args = parser.parse_args()
    if args.dataset is None:
        from bench_eval import REPO, ensure_set

        args.dataset = ensure_set("tabletop", REPO / "bench_out" / "eval", 6)
    torch.set_flush_denormal(True)
    model, normaliser = load_checkpoint(args.checkpoint)
    cfg = model.cfg
    data = build_dataset(args.dataset, cfg, seed=1)
    data["view_valid"][:, 1] = False
    cond = {k: data[k] for k in ("rgb", "mask", "pointmap", "view_valid")}
    t0 = time.perf_counter()
    logits, z = model.sample(cond, steps=args.steps)
    seconds = time.perf_counter() - t0
    R, t, s = decode_pose(normaliser.denormalise(z[:, :1]))
    Rg, tg, sg = decode_pose(data["pose_raw"][:, :1])
    grid = voxel_centres(cfg.resolution)
    rows = []
    for i in range(len(logits)):
        gt_shape = grid[shell(data["occupancy"][i, 0].numpy() > 0.5)]
        shape = grid[shell(logits[i, 0].numpy() > 0)]
        if len(gt_shape) < 2:
            continue
        if len(shape) == 0:
            shape = np.zeros((1, 3), np.float32)

        def posed(points, which, i=i):
            Rm, tm, sm = (R, t, s) if which == "pred" else (Rg, tg, sg)
            return float(sm[i, 0]) * points @ Rm[i, 0].numpy().T + tm[i, 0].numpy()

        gt = posed(gt_shape, "gt")
        diameter = float(np.linalg.norm(np.ptp(gt, axis=0)))

        def add_sb(a, b, diameter=diameter):
            return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / diameter

        cos = (np.trace(R[i, 0].numpy().T @ Rg[i, 0].numpy()) - 1) / 2
        rows.append((add_sb(gt, posed(shape, "pred")), add_sb(gt, posed(gt_shape, "pred")),
                     add_sb(gt, posed(shape, "gt")), np.degrees(np.arccos(np.clip(cos, -1, 1))),
                     float(s[i, 0] / sg[i, 0])))
    a = np.array(rows)
    print(f"{args.dataset}: {len(a)} samples, {args.checkpoint}")
    print(f"sampling: {seconds / len(logits) * 1000:.0f} ms per sample ({args.steps} steps, CFG, batched)")
    for name, col in (("full model", 0), ("pose only (GT shape)", 1), ("shape only (GT pose)", 2)):
        print(f"ADD-SB/diameter {name}: mean {a[:, col].mean():.3f}, @0.1 {100 * (a[:, col] < 0.1).mean():.1f}%")
    print(f"rotation error median {np.median(a[:, 3]):.1f} deg; scale ratio median {np.median(a[:, 4]):.3f}, "
          f"within 10% {100 * (np.abs(np.log(a[:, 4])) < 0.1).mean():.0f}%")
    if int(model.appearance_steps) == 0:
        print("stage 2: not trained in this checkpoint")
        return
    colour = model.sample_appearance(cond, data["occupancy"], normaliser.normalise(data["pose_raw"]), steps=args.steps)
    generated_err, copied_err = [], []
    for i in range(len(colour)):
        surface = (data["occupancy"][i, 0].numpy() > 0.5) & (data["occupancy"][i, 0].numpy() < 1.0)
        if surface.sum() < 8:
            continue
        # seen: surface voxels within a voxel of the view's (normalised) points, at the GT pose
        pts = data["pointmap"][i, 0].numpy().reshape(3, -1).T
        pts = pts[np.abs(pts).sum(axis=1) > 0]
        centres = grid[surface]
        cam = float(sg[i, 0]) * centres @ Rg[i, 0].numpy().T + tg[i, 0].numpy()
        seen = cKDTree(pts).query(cam)[0] < float(sg[i, 0]) / cfg.resolution
        if seen.sum() < 2 or (~seen).sum() < 2:
            continue
        truth = data["colour"][i].numpy().transpose(1, 2, 3, 0)[surface].astype(np.float32)
        generated = colour[i].numpy().transpose(1, 2, 3, 0)[surface] * 255
        nearest = cKDTree(centres[seen]).query(centres[~seen])[1]
        copied = truth[seen][nearest]
        generated_err.append(np.abs(generated[~seen] - truth[~seen]).mean())
        copied_err.append(np.abs(copied - truth[~seen]).mean())
    print(f"stage 2, unseen surface voxels, mean |RGB error| (0-255) over {len(generated_err)} samples: "
          f"generated {np.mean(generated_err):.1f}, nearest seen colour {np.mean(copied_err):.1f}")


if __name__ == "__main__":
    main()
