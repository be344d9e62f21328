"""Drop test of one object's collision geometry: settle it alone on a plane with the chosen
collision and with a dense reference, and compare where each comes to rest."""

from __future__ import annotations

import numpy as np
import trimesh

from real2sim.assets.physics import mass_properties
from real2sim.assets.primitives import Primitive
from real2sim.geometry.attribute import numbers_text
from real2sim.geometry.sim3 import matrix_to_quat_wxyz
from real2sim.records import MassProperties

MAX_POSITION_MM = 2.0
MAX_ROTATION_DEG = 2.0
DENSITY = 500.0  # kg/m^3: the build's default; both settle with the same body, so it hardly matters


def _geoms(hulls: list[trimesh.Trimesh], primitive: Primitive | None, prefix: str) -> tuple[list[str], list[str]]:
    """(asset lines, geom lines) of one collision set in MJCF."""
    if primitive is not None:
        T = primitive.T_body_geom
        geom = (f'<geom class="collision" type="{primitive.kind}" size="{numbers_text(primitive.size)}" '
                f'pos="{numbers_text(T[:3, 3])}" quat="{numbers_text(matrix_to_quat_wxyz(T[:3, :3]))}"/>')
        return [], [geom]
    assets = [f'<mesh name="{prefix}{i}" vertex="{numbers_text(h.vertices)}"/>' for i, h in enumerate(hulls)]
    return assets, [f'<geom class="collision" type="mesh" mesh="{prefix}{i}"/>' for i in range(len(hulls))]


def _simulate(assets: list[str], worldbody: str, seconds: float):
    """MjData after `seconds` of a scene of these mesh assets and worldbody (the collision class:
    condim 4, stiff contact, friction 0.8)."""
    import mujoco

    xml = f"""<mujoco><option timestep="0.002" integrator="implicitfast"/>
<default><default class="collision"><geom condim="4" solref="0.004 1" friction="0.8 0.005 0.0001"/></default></default>
<asset>{''.join(assets)}</asset>
<worldbody>{worldbody}</worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=int(seconds / model.opt.timestep))
    return data


def _settle(hulls, primitive, mass: MassProperties, R_world_body: np.ndarray, z0: float, seconds: float) -> np.ndarray:
    """(7,) final free-joint pose [x y z qw qx qy qz] of the body dropped from height z0 [m]."""
    I = mass.inertia
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    assets, geoms = _geoms(hulls, primitive, "h")
    worldbody = f"""<geom type="plane" size="1 1 0.1" friction="0.8 0.005 0.0001"/>
<body pos="0 0 {z0:.9g}" quat="{numbers_text(matrix_to_quat_wxyz(R_world_body))}"><freejoint/>
<inertial pos="{numbers_text(mass.com)}" mass="{mass.mass:.9g}" fullinertia="{numbers_text(full)}"/>
{''.join(geoms)}
</body>"""
    return _simulate(assets, worldbody, seconds).qpos[:7].copy()


def drop_test(mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh], primitive: Primitive | None,
              reference: list[trimesh.Trimesh], R_world_body: np.ndarray, seconds: float = 1.0) -> dict:
    """Where the object rests with its collision geometry vs with the dense reference hulls.

    Both start from the same pose (orientation R_world_body, the lower geometry 1 mm above the
    plane) and settle for `seconds`.

    Returns:
        {"position_mm", "rotation_deg", "flagged"}: the rest poses' distance and angle, and whether
        either is above MAX_POSITION_MM / MAX_ROTATION_DEG.
    """
    def lowest(meshes):
        return min(float((np.asarray(m.vertices) @ R_world_body.T)[:, 2].min()) for m in meshes)

    chosen_meshes = [primitive.mesh()] if primitive is not None else hulls
    z0 = 0.001 - min(lowest(chosen_meshes), lowest(reference))
    mass = mass_properties(mesh, DENSITY, 0.8)
    a = _settle(hulls, primitive, mass, R_world_body, z0, seconds)
    b = _settle(reference, None, mass, R_world_body, z0, seconds)
    position_mm = float(np.linalg.norm(a[:3] - b[:3]) * 1000)
    rotation_deg = float(np.degrees(2 * np.arccos(min(1.0, abs(float(a[3:] @ b[3:]))))))
    return {"position_mm": round(position_mm, 3), "rotation_deg": round(rotation_deg, 3),
            "flagged": not (position_mm <= MAX_POSITION_MM and rotation_deg <= MAX_ROTATION_DEG)}  # NaN flags


def ball_rest_position(hulls: list[trimesh.Trimesh], primitive: Primitive | None, drop_from: np.ndarray,
                       radius: float, seconds: float = 1.5) -> np.ndarray:
    """(3,) where a ball of `radius` [m] dropped from drop_from [m] comes to rest on the fixed
    collision geometry (body frame = world, a floor at z = 0): inside a bowl or cup when its
    cavity survived the decomposition, on its rim when it did not."""
    assets, geoms = _geoms(hulls, primitive, "h")
    worldbody = f"""<geom class="collision" type="plane" size="1 1 0.1"/>{''.join(geoms)}
<body pos="{numbers_text(drop_from)}"><freejoint/>
<geom class="collision" type="sphere" size="{radius}" density="500"/></body>"""
    return _simulate(assets, worldbody, seconds).qpos[:3].copy()
