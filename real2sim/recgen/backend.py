"""`--reconstructor recgen`: RecGen stage 1 as a reconstructor backend.

Per object: the (up to two) views with the most masked pixels become the condition; K seeds are
sampled; each seed gives an occupancy grid (→ marching cubes mesh in the canonical cube) and one
Sim(3) per view; every (seed, view pose) pair is a hypothesis, scored by the paper's cross-view
alignment (trimmed mean of all views' observed points → posed mesh) and the best is kept.
Appearance is baked from the views by the shared texture stage (stage 2 is not implemented yet).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from real2sim.errors import ReconstructionError
from real2sim.geometry.sim3 import Sim3
from real2sim.recon.base import Hypothesis, Observation, Reconstruction, Reconstructor

WEIGHTS = Path(__file__).resolve().parent / "weights" / "cpu-small" / "checkpoint.safetensors"
_MODELS: dict[str, tuple] = {}


def occupancy_mesh(logits: np.ndarray) -> trimesh.Trimesh:
    """Marching cubes of sigmoid(logits) = 0.5 on the (R, R, R) grid of [-0.5, 0.5]³ voxel centres."""
    from skimage.measure import marching_cubes

    R = logits.shape[0]
    grid = np.pad(logits, 1, constant_values=-20.0)
    if grid.max() <= 0:
        raise ReconstructionError("RecGen predicted an empty shape")
    verts, faces, _, _ = marching_cubes(grid, level=0.0)
    verts = (verts - 1 + 0.5) / R - 0.5
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    trimesh.smoothing.filter_taubin(mesh, iterations=5)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


class RecGenReconstructor(Reconstructor):
    name = "recgen"

    def __init__(self, config):
        from real2sim.recgen.train import load_checkpoint

        self.config = config
        path = Path(config.checkpoint) if getattr(config, "checkpoint", None) else WEIGHTS
        key = str(path)
        if key not in _MODELS:
            _MODELS[key] = load_checkpoint(path)
        self.model, self.normaliser = _MODELS[key]

    def reconstruct(self, observations: list[Observation]) -> Reconstruction:
        from real2sim.geometry.pointmap import masked_points
        from real2sim.recgen.data import view_inputs
        from real2sim.recgen.pose import decode_pose
        from real2sim.recon.geometric import camera_poses
        from real2sim.recon.select import alignment_score

        cfg = self.model.cfg
        ranked = sorted(observations, key=lambda o: -int(o.mask.sum()))
        views, used = [], []
        for obs in ranked:
            inputs = view_inputs(obs.rgb, obs.depth, obs.K, obs.mask, cfg.crop)
            if inputs is not None:
                views.append(inputs)
                used.append(obs)
            if len(views) == cfg.max_views:
                break
        if not views:
            raise ReconstructionError("no view has enough masked depth for RecGen")
        batch = {k: torch.from_numpy(np.stack([v[k] for v in views]))[None] for k in ("rgb", "mask", "pointmap")}
        batch["view_valid"] = torch.ones(1, len(views), dtype=torch.bool)
        points_world = []
        for obs in used:
            pts, _ = masked_points(obs.depth, obs.K, obs.mask)
            points_world.append(pts @ obs.T_world_cam[:3, :3].T + obs.T_world_cam[:3, 3])
        points = np.vstack(points_world)
        hypotheses, candidates = [], []
        K = max(1, self.config.samples)
        all_logits, all_poses = self.model.sample(batch, steps=self.config.steps, cfg_scale=self.config.cfg_scale,
                                                  seed=0, num_samples=K)
        for seed in range(K):
            try:
                mesh = occupancy_mesh(all_logits[seed, 0].numpy())
            except (ReconstructionError, ValueError, RuntimeError):
                continue
            R, t, s = decode_pose(self.normaliser.denormalise(all_poses[seed]))
            for v, (obs, inputs) in enumerate(zip(used, views)):
                # canonical → normalised camera v → camera v → world
                Rw, tw = obs.T_world_cam[:3, :3], obs.T_world_cam[:3, 3]
                s_obs, c_obs = float(inputs["scale"]), inputs["centre"].astype(np.float64)
                Rv, tv, sv = R[v].numpy().astype(np.float64), t[v].numpy().astype(np.float64), float(s[v])
                T_world_obj = Sim3(Rw @ Rv, Rw @ (s_obs * tv + c_obs) + tw, s_obs * sv)
                world = mesh.copy().apply_transform(T_world_obj.as_matrix())
                align = alignment_score(points, world, self.config.trim, samples=5000)
                name = f"seed{seed}_view{obs.im_id}"
                hypotheses.append(Hypothesis(name, float(align), float(align), 0.0, 0.0, float(world.volume)))
                candidates.append((align, name, mesh, T_world_obj, world))
        if not candidates:
            raise ReconstructionError("RecGen produced no usable sample")
        _, best_name, best_mesh, T_world_obj, _ = min(candidates, key=lambda c: c[0])
        poses = camera_poses(observations, T_world_obj)
        return Reconstruction(best_mesh, T_world_obj, poses, hypotheses, best_name, points,
                              {name: world for _, name, _, _, world in candidates})
