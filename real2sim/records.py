"""Typed records that cross stage boundaries: what a stage takes and gives, with no behaviour of
its own beyond small accessors. Every stage may import this module; it imports no stage."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Observation:
    """One view of one object, in the scene world frame (z up, support at z = 0).

    Attributes:
        im_id: image id of the view.
        rgb: (H, W, 3) uint8.
        depth: (H, W) [m], 0 = no measurement.
        K: (3, 3) intrinsics.
        T_world_cam: (4, 4) camera → world.
        mask: (H, W) bool visible mask of this object.
        occluders: (H, W) bool pixels of other labelled objects (may hide this one).
        obj_id: the capture's id of the object (what imported predictions name it by); -1 unknown.
    """

    im_id: int
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    mask: np.ndarray
    occluders: np.ndarray
    obj_id: int = -1


@dataclasses.dataclass
class TexturedMesh:
    """A watertight mesh with UVs.

    Attributes:
        vertices: (V, 3) positions [m], body frame.
        faces: (F, 3) position indices.
        uvs: (U, 2) texture coordinates (OBJ / USD convention, v up).
        uv_faces: (F, 3) indices into uvs.
        texture: (S, S, 3) uint8 image.
        seen_fraction: fraction of texels coloured directly from a view.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    uv_faces: np.ndarray
    texture: np.ndarray
    seen_fraction: float


@dataclasses.dataclass(frozen=True)
class MassProperties:
    """Rigid-body inertial parameters in the body frame.

    Attributes:
        mass: [kg].
        com: (3,) centre of mass [m].
        inertia: (3, 3) inertia tensor about the centre of mass [kg m^2].
        density: [kg/m^3].
        friction: sliding friction coefficient.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    density: float
    friction: float

    def principal(self) -> tuple[np.ndarray, np.ndarray]:
        """Principal moments (3,) [kg m^2] and axes (3, 3) (columns)."""
        moments, axes = np.linalg.eigh(self.inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        return moments, axes

    def to_json(self) -> dict:
        return {
            "mass": self.mass,
            "com": self.com.tolist(),
            "inertia": self.inertia.tolist(),
            "density": self.density,
            "friction": self.friction,
        }


@dataclasses.dataclass(frozen=True)
class BodyStability:
    """One free body after the simulated settle.

    Attributes:
        drift: displacement [m]; rotation_deg: rotation [deg] (inf when the state blew up).
        initial_penetration: deepest initial contact with another body [m].
        stable: all three within the VerifyConfig limits.
    """

    drift: float
    rotation_deg: float
    initial_penetration: float
    stable: bool


@dataclasses.dataclass(frozen=True)
class JointSweep:
    """One part's joint swept through its range in MuJoCo.

    Attributes:
        worst_penetration: the deepest overlap of the part's collision geometry with its parent's
            at any of the swept values [m] (their contacts are excluded in the twin).
        root_drift [m] / root_rotation_deg [deg]: the largest displacement of the object's free root
            while the joint was driven through its range and back.
        collision_free / root_stable: within VerifyConfig.max_penetration / max_drift and max_rotation_deg.
    """

    worst_penetration: float
    root_drift: float
    root_rotation_deg: float
    collision_free: bool
    root_stable: bool


@dataclasses.dataclass(frozen=True)
class StabilityResult:
    """The MuJoCo settle of a whole scene: `duration` [s] from its initial state.

    Attributes:
        stable: every free body stable and no MuJoCo warning.
        warnings: MuJoCo warning name → count.
        initial_penetration: the deepest initial contact [m].
        bodies: free body (and jointed part) name → its BodyStability.
        joints: jointed part name → its JointSweep.
    """

    stable: bool
    duration: float
    warnings: dict[str, int]
    initial_penetration: float
    bodies: dict[str, BodyStability]
    joints: dict[str, JointSweep] = dataclasses.field(default_factory=dict)
