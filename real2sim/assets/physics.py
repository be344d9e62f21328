"""Mass, centre of mass and inertia of a watertight mesh from a density."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh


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


def mass_properties(mesh: trimesh.Trimesh, density: float, friction: float) -> MassProperties:
    """Solid mass properties of a closed mesh [body frame, SI]."""
    props = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).mass_properties
    volume = float(props["volume"])
    inertia = np.asarray(props["inertia"]) * density  # trimesh: unit density, about the centre of mass
    return MassProperties(volume * density, np.asarray(props["center_mass"]), inertia, density, friction)
