"""Mass, centre of mass and inertia of a watertight mesh from a density."""

from __future__ import annotations

import numpy as np
import trimesh

from real2sim.records import MassProperties


def mass_properties(mesh: trimesh.Trimesh, density: float, friction: float) -> MassProperties:
    """Solid mass properties of a closed mesh [body frame, SI]."""
    props = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).mass_properties
    volume = float(props["volume"])
    inertia = np.asarray(props["inertia"]) * density  # trimesh: unit density, about the centre of mass
    return MassProperties(volume * density, np.asarray(props["center_mass"]), inertia, density, friction)
