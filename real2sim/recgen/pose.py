"""Pose parameterisation of RecGen: 6D rotation (Gram–Schmidt), translation, log scale; z-scored.

A pose vector is (10,): the first two columns of R (6), t (3), log s (1). It maps the canonical
object (inside [-0.5, 0.5]^3) into the *normalised* camera frame of its view: x_norm =
s·R·x_canonical + t, where x_norm = (x_cam − c_obj) / s_obj (the paper's pointmap normalisation,
`geometry.pointmap.normalise_pointmap`).
"""

from __future__ import annotations

import dataclasses

import torch

POSE_DIM = 10


def matrix_to_6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) → (..., 6): the first two columns, stacked."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) → (..., 3, 3) by Gram–Schmidt (Zhou et al. 2019): a proper rotation for any input."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def encode_pose(R: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3), (...,) → (..., 10)."""
    return torch.cat([matrix_to_6d(R), t, torch.log(s)[..., None]], dim=-1)


def decode_pose(vec: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 10) → R (..., 3, 3), t (..., 3), s (...,)."""
    return rotation_6d_to_matrix(vec[..., :6]), vec[..., 6:9], torch.exp(vec[..., 9])


@dataclasses.dataclass
class PoseNormaliser:
    """Component-wise z-score of pose vectors with training-set statistics (stored in the checkpoint)."""

    mean: torch.Tensor
    std: torch.Tensor

    @classmethod
    def fit(cls, poses: torch.Tensor) -> PoseNormaliser:
        return cls(poses.mean(dim=0), poses.std(dim=0).clamp_min(1e-3))

    def normalise(self, poses: torch.Tensor) -> torch.Tensor:
        return (poses - self.mean) / self.std

    def denormalise(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean

    def state(self) -> dict[str, torch.Tensor]:
        return {"pose_mean": self.mean, "pose_std": self.std}

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor]) -> PoseNormaliser:
        return cls(state["pose_mean"], state["pose_std"])
