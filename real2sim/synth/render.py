"""Ray-cast RGB-D rendering (Open3D) of posed meshes on a support plane, written as a BOP scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh


@dataclasses.dataclass
class PosedObject:
    """A ground-truth object: mesh in its model frame [m], pose model → world, colour (3,) in [0, 1]."""

    obj_id: int
    name: str
    mesh: trimesh.Trimesh
    T_world_obj: np.ndarray
    colour: np.ndarray


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) camera → world for an OpenCV camera at eye looking at target."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _raycast(meshes_world: list[trimesh.Trimesh], rays: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes_world:
        scene.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)), o3d.core.Tensor(m.faces.astype(np.uint32)))
    ans = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    return ans["t_hit"].numpy(), ans["geometry_ids"].numpy(), ans["primitive_normals"].numpy()


def render_view(objects: list[PosedObject], support_size: float, K: np.ndarray, T_world_cam: np.ndarray,
                width: int, height: int, depth_noise: float = 0.0, rng: np.random.Generator | None = None) -> dict:
    """Render one view: rgb, depth [m], per-object visible and amodal masks, GT poses.

    Args:
        depth_noise: axial noise σ at 1 m [m] (grows with z², then 1 mm quantisation); 0 = exact.
    """
    rng = rng or np.random.default_rng(0)
    u, v = np.meshgrid(np.arange(width) + 0.0, np.arange(height) + 0.0)
    dirs_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1).reshape(-1, 3)
    dirs = dirs_cam @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    rays = np.concatenate([origins, dirs], axis=1)
    table = trimesh.creation.box((support_size, support_size, 0.02))
    table.apply_translation([0, 0, -0.01])
    world = []
    for obj in objects:
        m = obj.mesh.copy()
        m.apply_transform(obj.T_world_obj)
        world.append(m)
    t_hit, gid, normals = _raycast([table] + world, rays)
    hit = np.isfinite(t_hit)
    depth = np.where(hit, t_hit, 0.0)  # along the ray; z = t · dir_cam.z = t (dir_cam z = 1)
    # Shading: Lambert with a key light, object colours, a checkered table.
    light = np.array([0.3, -0.4, 1.0])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(np.abs(normals @ light), 0, 1)
    colours = np.zeros((len(rays), 3))
    pts = origins + dirs * np.where(hit, t_hit, 0)[:, None]
    checker = ((np.floor(pts[:, 0] / 0.05) + np.floor(pts[:, 1] / 0.05)) % 2)[:, None]
    colours[gid == 0] = (np.array([0.55, 0.5, 0.45]) + 0.08 * checker[gid == 0])
    for i, obj in enumerate(objects):
        sel = gid == i + 1
        stripes = 0.85 + 0.15 * np.sign(np.sin(pts[sel, 2] * 120.0))[:, None]
        colours[sel] = obj.colour * stripes
    rgb = (np.clip(colours * shade[:, None], 0, 1) * 255).astype(np.uint8).reshape(height, width, 3)
    rgb[~hit.reshape(height, width)] = (40, 50, 70)
    depth = depth.reshape(height, width)
    if depth_noise > 0:
        noisy = depth + rng.normal(0, 1, depth.shape) * depth_noise * depth**2
        depth = np.where(depth > 0, np.round(noisy * 1000) / 1000, 0.0)
    instances = []
    T_cam_world = np.linalg.inv(T_world_cam)
    for i, (obj, m) in enumerate(zip(objects, world)):
        t_alone, _, _ = _raycast([m], rays)
        amodal = np.isfinite(t_alone).reshape(height, width)
        instances.append({
            "obj_id": obj.obj_id,
            "mask_visib": (gid == i + 1).reshape(height, width),
            "mask": amodal,
            "T_cam_obj": T_cam_world @ obj.T_world_obj,
        })
    return {"rgb": rgb, "depth": depth.astype(np.float32), "K": K, "T_world_cam": T_world_cam, "instances": instances}
