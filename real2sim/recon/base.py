"""The reconstructor contract: observations of one object in, shape + Sim(3) poses out."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from real2sim.geometry.sim3 import Sim3
from real2sim.records import Observation

__all__ = ["Hypothesis", "Observation", "Reconstruction", "Reconstructor"]


@dataclasses.dataclass
class Hypothesis:
    """One completion candidate and its selection score (lower is better)."""

    name: str
    score: float
    alignment: float
    """Trimmed mean of observed-point → mesh distances [m]; for an object (not a part) the worse of
    that and the same where the build will rest it (lowered onto the support)."""
    free_space_violation: float
    """Fraction of the uncarved candidate's volume (grid cells) seen through in some view, by the
    ordinary tolerance (the part seen through only past the outline is `outline_violation`)."""
    thinness: float
    """0 when the candidate is as deep as it is wide along the viewing direction, up to 1 when flat."""
    volume: float
    """Volume after carving [m^3]."""
    outline_violation: float = 0.0
    """Fraction of the uncarved candidate's volume seen through only past the object's outline, where
    the background's raw depth counts with `silhouette_tolerance` (it grows past the silhouette);
    0 where the reconstructor does not test it (naive, RecGen)."""

    def to_json(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass
class Reconstruction:
    """Output of a reconstructor.

    Attributes:
        mesh: watertight mesh in the canonical frame, inside [-0.5, 0.5]^3, z up.
        T_world_obj: Sim(3) canonical → world.
        poses_cam: im_id → Sim(3) canonical → camera (x_cam = s R x_obj + t).
        hypotheses: every candidate with its score; `selected` names the chosen one.
        selected: name of the chosen hypothesis.
        points_world: (N, 3) fused observed points used [m].
        hypothesis_meshes: hypothesis name → its mesh in the world frame [m] (for inspection).
        appearance: (R, R, R, 3) uint8 colours at the voxel centres of the canonical cube
            [-0.5, 0.5]³ (RecGen stage 2), for surface no view shows; None = nearest seen colour.
    """

    mesh: trimesh.Trimesh
    T_world_obj: Sim3
    poses_cam: dict[int, Sim3]
    hypotheses: list[Hypothesis]
    selected: str
    points_world: np.ndarray
    hypothesis_meshes: dict[str, trimesh.Trimesh] = dataclasses.field(default_factory=dict)
    appearance: np.ndarray | None = None

    def appearance_at(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) RGB 0–255 of the generated appearance at world points (trilinear over voxels)."""
        from scipy.ndimage import map_coordinates

        if self.appearance is None:
            raise ValueError("this reconstruction has no generated appearance")
        R = self.appearance.shape[0]
        index = ((self.T_world_obj.inverse().apply(points_world) + 0.5) * R - 0.5).T
        return np.stack([map_coordinates(self.appearance[..., c].astype(np.float32), index, order=1, mode="nearest")
                         for c in range(3)], axis=1)

    def T_world_body(self) -> np.ndarray:
        """(4, 4) rigid body pose: T_world_obj without its scale (the body mesh is in metres)."""
        T = np.eye(4)
        T[:3, :3] = self.T_world_obj.R
        T[:3, 3] = self.T_world_obj.t
        return T

    def world_mesh(self) -> trimesh.Trimesh:
        mesh = self.mesh.copy()
        mesh.apply_transform(self.T_world_obj.as_matrix())
        return mesh


class Reconstructor:
    """Backend interface."""

    name = "base"

    def reconstruct(self, observations: list[Observation], part: bool = False,
                    static: bool = False) -> Reconstruction:  # pragma: no cover
        """The object seen in `observations`; `part`: it is a part of another object (a door, a
        drawer), held by its parent rather than resting on the support; `static`: it stays where it
        was seen (a shelf on a wall), the build does not rest it on the support either."""
        raise NotImplementedError
