"""Ray-cast RGB-D rendering (Open3D) of posed, textured meshes on a support slab.

One ray per pixel centre (OpenCV convention: pixel (u, v) centre at integer coordinates), Lambert +
Blinn-Phong shading with a directional light and cast shadows, per-object visible and amodal masks,
and the sensor depth models of `real2sim.synth.noise` (stereo depth renders a projected-dot IR pair).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from real2sim.synth import noise as depth_noise_models
from real2sim.synth.library import Appearance


@dataclasses.dataclass
class PosedObject:
    """A ground-truth object: mesh in its model frame [m], pose model → world, appearance.

    `colour` (3,) in [0, 1] gives a plain striped look when no `appearance` is set.
    """

    obj_id: int
    name: str
    mesh: trimesh.Trimesh
    T_world_obj: np.ndarray
    colour: np.ndarray | None = None
    appearance: Appearance | None = None

    def colours(self, p, n, f, b) -> np.ndarray:
        if self.appearance is not None:
            return self.appearance(p, n, f, b)
        stripes = 0.85 + 0.15 * np.sign(np.sin(p[:, 2] * 120.0))[:, None]
        return np.asarray(self.colour, float)[None] * stripes


@dataclasses.dataclass
class Lighting:
    """A directional light with shadows. direction: unit (3,) world vector towards the light."""

    direction: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0]))
    intensity: float = 0.65
    ambient: float = 0.35
    colour: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(3))
    specular: float = 0.0
    shadows: bool = False
    sensor_noise: float = 0.0  # σ of per-pixel RGB noise, in [0, 1] units

    @classmethod
    def random(cls, rng: np.random.Generator) -> Lighting:
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(35), np.radians(85))
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        warmth = rng.uniform(-0.12, 0.12)
        return cls(direction, float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.15, 0.4)),
                   np.array([1 + warmth, 1.0, 1 - warmth]), float(rng.uniform(0.0, 0.35)), True,
                   float(rng.uniform(0.005, 0.02)))


@dataclasses.dataclass
class Support:
    """The table: a square slab [m] with its top at z = 0, and its appearance."""

    size: float
    appearance: Appearance | None = None
    thickness: float = 0.02

    def mesh(self) -> trimesh.Trimesh:
        slab = trimesh.creation.box((self.size, self.size, self.thickness))
        slab.apply_translation([0, 0, -self.thickness / 2])
        return slab

    def colours(self, p, n, f, b) -> np.ndarray:
        if self.appearance is not None:
            return self.appearance(p, n, f, b)
        checker = ((np.floor(p[:, 0] / 0.05) + np.floor(p[:, 1] / 0.05)) % 2)[:, None]
        return np.array([0.55, 0.5, 0.45])[None] + 0.08 * checker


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


def _camera_rays(K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H·W, 6) origins + directions; directions have unit z in the camera frame, so t = depth."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return _pixel_rays(K, T_world_cam, u.reshape(-1), v.reshape(-1))


def _pixel_rays(K: np.ndarray, T_world_cam: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 6) rays through pixels (u, v) (N,) [px], inside the image or beyond its border."""
    dirs_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    dirs = dirs_cam @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    return np.concatenate([origins, dirs], axis=1).astype(np.float32)


class _Scene:
    """An Open3D ray-casting scene of the support (geometry 0) and the objects (1..n)."""

    def __init__(self, meshes_world: list[trimesh.Trimesh]):
        import open3d as o3d

        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        for m in meshes_world:
            # open3d's stubs make Tensor's dtype and device required (they default to the array's, CPU)
            vertices = o3d.core.Tensor(np.asarray(m.vertices, np.float32))  # type: ignore[call-overload]
            faces = o3d.core.Tensor(np.asarray(m.faces, np.uint32))  # type: ignore[call-overload]
            self.scene.add_triangles(vertices, faces)

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        ans = self.scene.cast_rays(self.o3d.core.Tensor(rays))  # type: ignore[call-overload]  # as in __init__
        return {k: v.numpy() for k, v in ans.items()}

    def occluded(self, rays: np.ndarray) -> np.ndarray:
        rays_t = self.o3d.core.Tensor(rays)  # type: ignore[call-overload]  # as in __init__
        return self.scene.test_occlusions(rays_t, tnear=0.0, tfar=100.0).numpy()


def _albedo_and_normals(hits: dict, rays: np.ndarray, surfaces: list, transforms: list[np.ndarray]):
    """Per ray: albedo (N, 3), world normal facing the camera (N, 3), hit points (N, 3), hit mask, geometry id."""
    t = hits["t_hit"]
    hit = np.isfinite(t)
    gid = hits["geometry_ids"].astype(np.int64)
    idx = np.flatnonzero(hit)
    points = np.zeros((len(rays), 3), np.float32)
    normals = np.zeros((len(rays), 3), np.float32)
    albedo = np.zeros((len(rays), 3), np.float32)
    d = rays[idx, 3:]
    p = rays[idx, :3] + d * t[idx, None]
    n = hits["primitive_normals"][idx]
    n[np.einsum("ij,ij->i", n, d) > 0] *= -1
    points[idx], normals[idx] = p, n
    uv = hits["primitive_uvs"][idx]
    bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    faces = hits["primitive_ids"][idx].astype(np.int64)
    order = np.argsort(gid[idx], kind="stable")
    bounds = np.searchsorted(gid[idx][order], np.arange(len(surfaces) + 1))
    for g, (surface, T) in enumerate(zip(surfaces, transforms)):
        sel = order[bounds[g]:bounds[g + 1]]
        if len(sel) == 0:
            continue
        R, tr = T[:3, :3], T[:3, 3]
        p_obj = (p[sel] - tr) @ R
        n_obj = n[sel] @ R
        albedo[idx[sel]] = np.clip(surface.colours(p_obj, n_obj, faces[sel], bary[sel]), 0, 1)
    return albedo, normals, points, hit, gid


def _shade(scene: _Scene, albedo, normals, points, hit, view_dirs, lighting: Lighting) -> np.ndarray:
    idx = np.flatnonzero(hit)
    n = normals[idx]
    lit = np.clip(n @ lighting.direction.astype(np.float32), 0, 1)
    if lighting.shadows and len(idx):
        shadow_rays = np.concatenate([points[idx] + n * 1e-4,
                                      np.broadcast_to(lighting.direction, (len(idx), 3))], axis=1)
        lit[scene.occluded(shadow_rays.astype(np.float32))] = 0.0
    shaded = albedo[idx] * (lighting.ambient + lighting.intensity * lit)[:, None]
    if lighting.specular > 0:
        v = -view_dirs[idx] / np.linalg.norm(view_dirs[idx], axis=1, keepdims=True)
        h = v + lighting.direction
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        shaded += lighting.specular * (np.clip(np.einsum("ij,ij->i", n, h), 0, 1) ** 40 * (lit > 0))[:, None]
    radiance = np.zeros((len(hit), 3), np.float32)
    radiance[idx] = shaded * lighting.colour[None]
    return radiance


def _amodal_mask(mesh_world: trimesh.Trimesh, rays: np.ndarray, K, T_world_cam, width, height,
                 cache: dict) -> tuple[np.ndarray, int]:
    """The object's full silhouette, ray cast on its own over its projected bounding box.

    Returns:
        the (H, W) mask inside the image, and the silhouette's pixel count including the part beyond
        the image border (as BOP's px_count_all: an object the frame cuts is that much occluded;
        counted within one image size around the image, as BOP renders a 3× larger image).
    """
    T_cam_world = np.linalg.inv(T_world_cam)
    v_cam = mesh_world.vertices @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    mask = np.zeros(height * width, bool)
    if (v_cam[:, 2] <= 1e-6).any():
        u0, v0, u1, v1 = 0, 0, width, height
        outer = (-width, -height, 2 * width, 2 * height)  # it reaches behind the camera: past the frame too
    else:
        uv = v_cam[:, :2] / v_cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        lo = np.floor(uv.min(axis=0)).astype(int) - 1
        hi = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0 = np.maximum(lo, 0)
        u1, v1 = np.minimum(hi, [width, height])
        outer = (*np.maximum(lo, [-width, -height]), *np.minimum(hi, [2 * width, 2 * height]))
    if "scene" not in cache:
        cache["scene"] = _Scene([mesh_world])
    if u0 < u1 and v0 < v1:
        idx = (np.arange(v0, v1)[:, None] * width + np.arange(u0, u1)[None]).reshape(-1)
        mask[idx] = np.isfinite(cache["scene"].cast(rays[idx])["t_hit"])
    n_all = int(mask.sum()) + _beyond_border(cache["scene"], K, T_world_cam, width, height, outer)
    return mask.reshape(height, width), n_all


def _beyond_border(scene: _Scene, K, T_world_cam, width: int, height: int, box: tuple) -> int:
    """Silhouette pixels of the object alone in `scene` within box (u0, v0, u1, v1) but outside the image."""
    u0, v0, u1, v1 = (int(b) for b in box)
    if u0 >= 0 and v0 >= 0 and u1 <= width and v1 <= height:
        return 0
    grid_u, grid_v = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    u, v = grid_u.reshape(-1), grid_v.reshape(-1)
    outside = (u < 0) | (u >= width) | (v < 0) | (v >= height)
    if not outside.any():
        return 0
    hits = scene.cast(_pixel_rays(K, T_world_cam, u[outside], v[outside]))
    return int(np.isfinite(hits["t_hit"]).sum())


def render_view(objects: list[PosedObject], support: Support | float, K: np.ndarray, T_world_cam: np.ndarray,
                width: int, height: int, depth_noise: float = 0.0, rng: np.random.Generator | None = None,
                lighting: Lighting | None = None, noise: str = "none", max_depth: float = 5.0,
                background: np.ndarray | None = None, cache: dict | None = None) -> dict:
    """Render one view: rgb, depth [m], per-object visible and amodal masks, GT poses.

    Args:
        support: the table, or its side length [m] for the default look.
        depth_noise: legacy axial noise σ at 1 m [m] (grows with z², then 1 mm quantisation); 0 = exact.
        noise: sensor depth model: "none", "structured_light", "stereo" or "tof" (see synth.noise).
        max_depth: depth beyond this [m] is no measurement (0).
        cache: a dict kept across views of one static scene (ray-casting scenes are built once).

    Returns:
        dict with rgb (H, W, 3) uint8, depth (H, W) float32 [m], depth_clean (exact), K, T_world_cam,
        instances: [{obj_id, mask_visib, mask (amodal, in the image), px_count_all (its pixels, the
            part the image border cuts off included), T_cam_obj (4, 4) metres}].
    """
    rng = rng or np.random.default_rng(0)
    lighting = lighting or Lighting()
    support = support if isinstance(support, Support) else Support(float(support))
    rays = _camera_rays(K, T_world_cam, width, height)
    cache = {} if cache is None else cache
    if "world" not in cache:
        cache["world"] = [obj.mesh.copy().apply_transform(obj.T_world_obj) for obj in objects]
        cache["scene"] = _Scene([support.mesh()] + cache["world"])
    world, scene = cache["world"], cache["scene"]
    hits = scene.cast(rays)
    surfaces = [support] + list(objects)
    transforms = [np.eye(4)] + [o.T_world_obj for o in objects]
    albedo, normals, points, hit, gid = _albedo_and_normals(hits, rays, surfaces, transforms)
    radiance = _shade(scene, albedo, normals, points, hit, rays[:, 3:], lighting)
    if lighting.sensor_noise > 0:
        radiance += rng.normal(0, lighting.sensor_noise, radiance.shape)
    rgb = (np.clip(radiance, 0, 1) * 255).astype(np.uint8).reshape(height, width, 3)
    bg = np.array([40, 50, 70]) if background is None else np.asarray(background)
    rgb[~hit.reshape(height, width)] = bg
    depth = np.where(hit, hits["t_hit"], 0.0).reshape(height, width)
    depth[depth > max_depth] = 0.0
    clean = depth.astype(np.float32)
    if depth_noise > 0:
        noisy = depth + rng.normal(0, 1, depth.shape) * depth_noise * depth**2
        depth = np.where(depth > 0, np.round(noisy * 1000) / 1000, 0.0)
    if noise == "stereo":
        depth = _stereo_depth(scene, rays, hits, albedo, normals, K, T_world_cam, width, height, rng, max_depth)
    elif noise != "none":
        depth = depth_noise_models.apply(noise, depth, K, rng, normals=normals.reshape(height, width, 3),
                                         view_dirs=rays[:, 3:].reshape(height, width, 3))
    visible = [(hit & (gid == i + 1)).reshape(height, width) for i in range(len(objects))]
    return {"rgb": rgb, "depth": np.asarray(depth, np.float32), "depth_clean": clean, "K": K,
            "T_world_cam": T_world_cam, "instances": _instances(objects, world, visible, rays, K, T_world_cam, cache)}


def _instances(objects: list[PosedObject], world: list[trimesh.Trimesh], visible: list[np.ndarray], rays, K,
               T_world_cam, cache: dict) -> list[dict]:
    """render_view's instances: each object's visible and amodal masks, amodal pixel count and pose."""
    height, width = visible[0].shape if visible else (0, 0)
    instances = []
    T_cam_world = np.linalg.inv(T_world_cam)
    for i, (obj, m) in enumerate(zip(objects, world)):
        amodal, px_count_all = _amodal_mask(m, rays, K, T_world_cam, width, height, cache.setdefault(("alone", i), {}))
        instances.append({"obj_id": obj.obj_id, "mask_visib": visible[i], "mask": amodal,
                          "px_count_all": px_count_all, "T_cam_obj": T_cam_world @ obj.T_world_obj})
    return instances


def _stereo_depth(scene, rays, hits, albedo, normals, K, T_world_cam, width, height, rng, max_depth):
    """Active stereo: a dot projector at the left (= RGB) camera, IR pair, SGBM matching."""
    baseline = depth_noise_models.STEREO_BASELINE
    pattern = depth_noise_models.dot_pattern(width, height, rng)
    luma = albedo @ np.array([0.3, 0.5, 0.2])
    left_t = hits["t_hit"]
    hit = np.isfinite(left_t)
    # left IR: the pattern lands on every visible surface point at its own pixel
    ambient = 0.25 + 0.5 * luma
    left_ir = np.where(hit, ambient * (0.35 + pattern.reshape(-1)), 0.0)
    # right camera: shifted by the baseline along the left camera's x axis
    T_right = T_world_cam.copy()
    T_right[:3, 3] = T_world_cam[:3, 3] + T_world_cam[:3, 0] * baseline
    rays_r = _camera_rays(K, T_right, width, height)
    hits_r = scene.cast(rays_r)
    hit_r = np.isfinite(hits_r["t_hit"])
    pts = rays_r[:, :3] + rays_r[:, 3:] * np.where(hit_r, hits_r["t_hit"], 0)[:, None]
    T_cam_world = np.linalg.inv(T_world_cam)
    p_left = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = np.maximum(p_left[:, 2], 1e-6)
    u = p_left[:, 0] / z * K[0, 0] + K[0, 2]
    v = p_left[:, 1] / z * K[1, 1] + K[1, 2]
    ui, vi = np.clip(np.round(u).astype(int), 0, width - 1), np.clip(np.round(v).astype(int), 0, height - 1)
    lit_by_projector = hit_r & (np.abs(np.where(hit, left_t, np.inf).reshape(height, width)[vi, ui] - z) < 0.01 * z)
    dots = depth_noise_models.sample_bilinear(pattern, u, v)
    # albedo of the right hits: reuse the left albedo at the projected pixel (Lambertian, small baseline)
    luma_r = luma.reshape(height, width)[vi, ui]
    right_ir = np.where(hit_r, (0.25 + 0.5 * luma_r) * (0.35 + np.where(lit_by_projector, dots, 0.0)), 0.0)
    depth = depth_noise_models.stereo_match(left_ir.reshape(height, width), right_ir.reshape(height, width),
                                            K[0, 0], baseline, rng)
    depth[depth > max_depth] = 0.0
    return depth
