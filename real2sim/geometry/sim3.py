"""The Sim(3) pose type: x_target = s * R @ x_source + t."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Sim3:
    """Similarity transform.

    Attributes:
        R: (3, 3) rotation.
        t: (3,) translation [m].
        s: isotropic scale (> 0).
    """

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    @staticmethod
    def identity() -> Sim3:
        return Sim3(np.eye(3), np.zeros(3), 1.0)

    @staticmethod
    def from_matrix(T: np.ndarray) -> Sim3:
        """From a (4, 4) matrix whose upper-left block is s*R."""
        T = np.asarray(T, dtype=float)
        A = T[:3, :3]
        s = float(np.cbrt(np.linalg.det(A)))
        return Sim3(A / s, T[:3, 3].copy(), s)

    def as_matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.s * self.R
        T[:3, 3] = self.t
        return T

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points."""
        return self.s * np.asarray(points) @ self.R.T + self.t

    def compose(self, other: Sim3) -> Sim3:
        """self ∘ other: first other, then self."""
        return Sim3(self.R @ other.R, self.s * self.R @ other.t + self.t, self.s * other.s)

    def inverse(self) -> Sim3:
        R_inv = self.R.T
        return Sim3(R_inv, -(R_inv @ self.t) / self.s, 1.0 / self.s)

    def quaternion_wxyz(self) -> np.ndarray:
        return matrix_to_quat_wxyz(self.R)

    def to_json(self) -> dict:
        return {"R": self.R.tolist(), "t": self.t.tolist(), "s": float(self.s)}


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation → unit quaternion (w, x, y, z), w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def rigid_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous matrix from rotation and translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def frame_on_axis(axis: np.ndarray) -> np.ndarray:
    """(3, 3) a rotation whose first column is the unit `axis` (the other two: any perpendicular pair)."""
    x = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) matrix to (N, 3) points."""
    return np.asarray(points) @ T[:3, :3].T + T[:3, 3]
