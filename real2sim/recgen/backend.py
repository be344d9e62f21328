"""`--reconstructor recgen`: RecGen as a reconstructor backend.

Per object: the (up to two) views with the most masked pixels become the condition; K seeds are
sampled; each seed gives an occupancy grid (→ marching cubes mesh in the canonical cube) and one
Sim(3) per view; every (seed, view pose) pair is a hypothesis, scored by the paper's cross-view
alignment (trimmed mean of all views' observed points → posed mesh). With `refine` (default), each
seed's best pose is then registered to the observations (`recon.register`), turned onto the face
it rests on when it stands on the support (`register.rest`: a shape registered a few degrees off
would tip over in the twin), and the best registered sample is kept. Stage 2, when the checkpoint
has it, generates voxel colours for the kept sample conditioned on its final pose; the texture stage
uses them where no view sees the surface.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import trimesh

from real2sim.errors import ReconstructionError
from real2sim.geometry.sim3 import Sim3
from real2sim.recon.base import Hypothesis, Observation, Reconstruction, Reconstructor
from real2sim.recon.select import alignment_score

WEIGHTS = Path(__file__).resolve().parent / "weights" / "cpu-small" / "checkpoint.safetensors"


@functools.cache
def _loaded_checkpoint(path: str, mtime_ns: int, size: int) -> tuple:
    """(RecGen, PoseNormaliser) of a checkpoint, loaded once per file version (a checkpoint
    retrained at the same path is loaded again)."""
    from real2sim.recgen.train import load_checkpoint

    return load_checkpoint(Path(path))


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


class _Candidate(NamedTuple):
    """One (seed, pose) sample of an object, as registered or as sampled."""

    score: float
    """Selection score (lower is better): the alignment score, or the registration's score."""
    name: str
    """Hypothesis name, e.g. seed0_view3, seed0_view3_refined or seed0_view3_rested."""
    seed: int
    """Sample index k (row k of the sampler's output)."""
    mesh: trimesh.Trimesh
    """The sample's surface in the canonical cube [-0.5, 0.5]³."""
    T_world_obj: Sim3
    """canonical → world."""
    world_mesh: trimesh.Trimesh
    """`mesh` posed in the world by `T_world_obj`."""


def _observed_points(used: list[Observation]) -> np.ndarray:
    """(N, 3) world points [m] of the masked depth of every view in `used`."""
    from real2sim.geometry.pointmap import masked_points

    points_world = []
    for obs in used:
        pts, _ = masked_points(obs.depth, obs.K, obs.mask)
        points_world.append(pts @ obs.T_world_cam[:3, :3].T + obs.T_world_cam[:3, 3])
    return np.vstack(points_world)


def _refine(candidates: list[_Candidate], scorer, resting: bool) -> tuple[list[Hypothesis], list[_Candidate],
                                                                         list[_Candidate]]:
    """Per seed, its best-scoring view pose registered to the observations (`recon.register.refine`),
    named *_refined, and, `resting` (an object on the support), that registration turned onto the
    face it rests on (`register.rest`), named *_rested (seeds in the order of their best score).

    Returns:
        (their hypotheses, the candidates to choose from: the rested ones when resting, else the
        registered ones; the registered ones, when resting, kept for the record).
    """
    from real2sim.recon.register import refine, rest

    best_per_seed: dict[int, _Candidate] = {}
    for c in sorted(candidates, key=lambda c: c.score):
        best_per_seed.setdefault(c.seed, c)
    hypotheses: list[Hypothesis] = []
    registered: list[_Candidate] = []
    rested: list[_Candidate] = []
    for c in best_per_seed.values():
        reg = refine(c.mesh, c.T_world_obj, scorer)
        stages = [("refined", reg, registered)] + ([("rested", rest(c.mesh, reg, scorer), rested)] if resting else [])
        for suffix, r, out in stages:
            world = c.mesh.copy().apply_transform(r.T_world_obj.as_matrix())
            hypotheses.append(Hypothesis(f"{c.name}_{suffix}", r.score, r.alignment, r.violation, 0.0,
                                         float(world.volume)))
            out.append(_Candidate(r.score, f"{c.name}_{suffix}", c.seed, c.mesh, r.T_world_obj, world))
    return (hypotheses, rested, registered) if resting else (hypotheses, registered, [])


class RecGenReconstructor(Reconstructor):
    name = "recgen"

    def __init__(self, config):
        from real2sim.recgen.train import load_checkpoint

        self.config = config
        path = Path(config.checkpoint) if getattr(config, "checkpoint", None) else WEIGHTS
        stat = path.stat() if path.is_file() else None
        if stat is None:
            self.model, self.normaliser = load_checkpoint(path)  # its own clear error
        else:
            self.model, self.normaliser = _loaded_checkpoint(str(path), stat.st_mtime_ns, stat.st_size)

    def reconstruct(self, observations: list[Observation], part: bool = False,
                    static: bool = False) -> Reconstruction:
        from real2sim.recon.geometric import camera_poses
        from real2sim.recon.register import Scorer
        from real2sim.recon.select import FreeSpace

        config = self.config
        batch, used, views = self._condition(observations)
        points = _observed_points(used)
        scorer = Scorer(points, FreeSpace(observations, config.free_space_tolerance), config.trim,
                        config.free_space_weight)
        all_logits, all_poses = self.model.sample(batch, steps=config.steps, cfg_scale=config.cfg_scale,
                                                  seed=0, num_samples=max(1, config.samples))
        hypotheses, candidates = self._candidates(all_logits, all_poses, used, views, points)
        if not candidates:
            raise ReconstructionError("RecGen produced no usable sample")
        if config.refine:
            refined_hypotheses, final, registered = _refine(candidates, scorer, resting=not (part or static))
            hypotheses += refined_hypotheses
            candidates = final + registered + candidates
            best = min(final, key=lambda c: c.score)
        else:
            best = min(candidates, key=lambda c: c.score)
        appearance = None
        if int(self.model.appearance_steps) > 0 and config.appearance:
            appearance = self._appearance(batch, used, views, all_logits[best.seed:best.seed + 1], best.T_world_obj)
        poses = camera_poses(observations, best.T_world_obj)
        return Reconstruction(best.mesh, best.T_world_obj, poses, hypotheses, best.name, points,
                              {c.name: c.world_mesh for c in candidates}, appearance)

    def _condition(self, observations: list[Observation]) -> tuple[dict, list[Observation], list[dict]]:
        """The sampler's condition batch (rgb/mask/pointmap (1, V, C, S, S), view_valid (1, V)) from the
        (up to `max_views`) observations with the most masked pixels that have enough masked depth,
        those observations and their `view_inputs`."""
        from real2sim.recgen.data import view_inputs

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
        return batch, used, views

    def _candidates(self, all_logits: torch.Tensor, all_poses: torch.Tensor, used: list[Observation],
                    views: list[dict], points: np.ndarray) -> tuple[list[Hypothesis], list[_Candidate]]:
        """Every (seed, view pose) pair of the samples (logits (K, 1, R, R, R), z-scored poses (K, V, 10))
        posed in the world and scored by the paper's cross-view alignment to `points` (N, 3) [m];
        seeds whose shape is empty are skipped."""
        from real2sim.recgen.pose import decode_pose

        config = self.config
        hypotheses, candidates = [], []
        for seed in range(all_logits.shape[0]):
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
                candidates.append(_Candidate(score, name, seed, mesh, T_world_obj, world))
        return hypotheses, candidates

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
