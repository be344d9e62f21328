"""`--reconstructor recgen`: RecGen as a reconstructor backend.

Per object: the (up to two) views with the most masked pixels become the condition; K seeds are
sampled; each seed gives an occupancy grid (→ marching cubes mesh in the canonical cube) and one
Sim(3) per view; every (seed, view pose) pair is a hypothesis, scored by the paper's cross-view
alignment (trimmed mean of all views' observed points → posed mesh). With `refine` (default), each
seed's best pose is then registered to the observations (`recon.register`) and the best
registered sample is kept. Stage 2, when the checkpoint has it, generates voxel colours for the
kept sample conditioned on its final pose; the texture stage uses them where no view sees the
surface.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from real2sim.errors import ReconstructionError
from real2sim.geometry.sim3 import Sim3
from real2sim.recon.base import Hypothesis, Observation, Reconstruction, Reconstructor
from real2sim.recon.select import alignment_score

WEIGHTS = Path(__file__).resolve().parent / "weights" / "cpu-small" / "checkpoint.safetensors"
_MODELS: dict[str, tuple] = {}


SURFACE_LEVEL = 0.85
"""Occupancy level of the surface: the soft training target is clip(1 − d/voxel, 0, 1) of the
signed distance d (`data.occupancy_grid`), so 0.85 lies 0.15 voxel outside the true surface."""


def _marching_cubes(prob: np.ndarray, level: float) -> trimesh.Trimesh | None:
    from skimage.measure import marching_cubes

    R = prob.shape[0]
    grid = np.pad(prob, 1, constant_values=0.0)
    if grid.max() <= level:
        return None
    verts, faces, _, _ = marching_cubes(grid, level=level)
    verts = (verts - 1 + 0.5) / R - 0.5
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    trimesh.smoothing.filter_taubin(mesh, iterations=5)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def occupancy_mesh(logits: np.ndarray) -> trimesh.Trimesh:
    """Surface of sigmoid(logits) on the (R, R, R) grid of [-0.5, 0.5]³ voxel centres.

    At `SURFACE_LEVEL` where that keeps the shape; parts thinner than a voxel (plates, doors)
    only reach the 0.5 level, and when the higher level loses more than half of the volume the
    0.5 level is used (half a voxel outside the surface)."""
    prob = 1.0 / (1.0 + np.exp(-np.clip(logits, -30, 30)))
    coarse = _marching_cubes(prob, 0.5)
    if coarse is None:
        raise ReconstructionError("RecGen predicted an empty shape")
    fine = _marching_cubes(prob, SURFACE_LEVEL)
    if fine is not None and fine.volume >= 0.5 * coarse.volume:
        return fine
    return coarse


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
        from real2sim.recon.register import Scorer, refine
        from real2sim.recon.select import FreeSpace

        cfg, config = self.model.cfg, self.config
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
        scorer = Scorer(points, FreeSpace(observations, config.free_space_tolerance), config.trim,
                        config.free_space_weight)
        K = max(1, config.samples)
        all_logits, all_poses = self.model.sample(batch, steps=config.steps, cfg_scale=config.cfg_scale,
                                                  seed=0, num_samples=K)
        hypotheses, candidates = [], []
        for seed in range(K):
            try:
                mesh = occupancy_mesh(all_logits[seed, 0].numpy())
            except (ReconstructionError, ValueError, RuntimeError):
                continue
            R, t, s = decode_pose(self.normaliser.denormalise(all_poses[seed]))
            for v, (obs, inputs) in enumerate(zip(used, views)):
                T_world_obj = self._world_pose(obs, inputs, R[v], t[v], s[v])
                world = mesh.copy().apply_transform(T_world_obj.as_matrix())
                # the paper's selection: trimmed mean of every view's observed points → posed mesh
                score = alignment_score(points, world, config.trim, samples=5000)
                name = f"seed{seed}_view{obs.im_id}"
                hypotheses.append(Hypothesis(name, float(score), float(score), 0.0, 0.0, float(world.volume)))
                candidates.append((score, name, seed, mesh, T_world_obj, world))
        if not candidates:
            raise ReconstructionError("RecGen produced no usable sample")
        if config.refine:
            # per seed, its better view pose, registered to the observations
            best_per_seed = {}
            for c in sorted(candidates, key=lambda c: c[0]):
                best_per_seed.setdefault(c[2], c)
            refined = []
            for _, name, seed, mesh, T_world_obj, _ in best_per_seed.values():
                reg = refine(mesh, T_world_obj, scorer)
                world = mesh.copy().apply_transform(reg.T_world_obj.as_matrix())
                hypotheses.append(Hypothesis(f"{name}_refined", reg.score, reg.alignment, reg.violation, 0.0,
                                             float(world.volume)))
                refined.append((reg.score, f"{name}_refined", seed, mesh, reg.T_world_obj, world))
            candidates = refined + candidates
            _, best_name, best_seed, best_mesh, T_world_obj, _ = min(refined, key=lambda c: c[0])
        else:
            _, best_name, best_seed, best_mesh, T_world_obj, _ = min(candidates, key=lambda c: c[0])
        appearance = None
        if int(self.model.appearance_steps) > 0 and config.appearance:
            appearance = self._appearance(batch, used, views, all_logits[best_seed:best_seed + 1], T_world_obj)
        poses = camera_poses(observations, T_world_obj)
        return Reconstruction(best_mesh, T_world_obj, poses, hypotheses, best_name, points,
                              {c[1]: c[5] for c in candidates}, appearance)

    @staticmethod
    def _world_pose(obs: Observation, inputs: dict, R, t, s) -> Sim3:
        """canonical → normalised camera frame of `obs` → camera → world."""
        Rw, tw = obs.T_world_cam[:3, :3], obs.T_world_cam[:3, 3]
        s_obs, c_obs = float(inputs["scale"]), inputs["centre"].astype(np.float64)
        Rv, tv, sv = (np.asarray(R, np.float64), np.asarray(t, np.float64), float(s))
        return Sim3(Rw @ Rv, Rw @ (s_obs * tv + c_obs) + tw, s_obs * sv)

    def _appearance(self, batch, used, views, logits, T_world_obj: Sim3) -> np.ndarray:
        """Stage 2 for the chosen sample: (R, R, R, 3) uint8 voxel colours, conditioned on the final
        pose (after refinement) expressed in each view's normalised frame."""
        from real2sim.recgen.pose import encode_pose

        poses = []
        for obs, inputs in zip(used, views):
            T_cam_obj = Sim3.from_matrix(np.linalg.inv(obs.T_world_cam) @ T_world_obj.as_matrix())
            s_obs, c_obs = float(inputs["scale"]), inputs["centre"].astype(np.float64)
            pose = encode_pose(torch.tensor(T_cam_obj.R, dtype=torch.float32),
                               torch.tensor((T_cam_obj.t - c_obs) / s_obs, dtype=torch.float32),
                               torch.tensor(T_cam_obj.s / s_obs, dtype=torch.float32))
            poses.append(self.normaliser.normalise(pose))
        colour = self.model.sample_appearance(batch, torch.sigmoid(logits), torch.stack(poses)[None],
                                              steps=self.config.appearance_steps, cfg_scale=self.config.cfg_scale)
        return (colour[0].permute(1, 2, 3, 0).numpy() * 255).round().astype(np.uint8)
