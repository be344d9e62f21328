"""UV unwrapping (xatlas) and texture baking from the RGB views.

Each texel is placed on the surface, projected into every view and coloured from the view that
sees it most frontally (depth test against the measured depth, inside the object's mask).
Unseen texels take the colour of the nearest seen surface point.
"""

from __future__ import annotations

import numpy as np
import trimesh

from real2sim.geometry.pointmap import project
from real2sim.geometry.sim3 import transform_points
from real2sim.records import Observation, TexturedMesh

MIN_TEXTURE_SIZE = 64  # [px]
ATLAS_FILL = 0.5  # fraction of an xatlas texture its charts cover (0.33 sphere … 0.82 box, measured)


def texture_size_for(mesh_world: trimesh.Trimesh, observations: list[Observation], max_size: int) -> int:
    """Texture side [px] giving at least one texel per image pixel of the view that sees the object
    largest (the closest one, for equal focal lengths).

    The mesh's surface area [m²] at that view's pixel density (focal length / depth of the mesh's
    centre [px/m]) over the atlas fill, rounded up to a power of two in [MIN_TEXTURE_SIZE, max_size].
    A texture finer than the images adds baking time and no detail.
    """
    centre = np.asarray(mesh_world.bounding_box.centroid, dtype=float)[None]
    density = 0.0
    for obs in observations:
        depth = transform_points(np.linalg.inv(obs.T_world_cam), centre)[0, 2]
        if depth > 1e-3:
            density = max(density, 0.5 * (obs.K[0, 0] + obs.K[1, 1]) / depth)
    if density == 0.0:
        return max_size
    side = np.sqrt(float(mesh_world.area) * density**2 / ATLAS_FILL)
    power_of_two = 2 ** int(np.ceil(np.log2(max(side, 1.0))))
    return int(min(max(power_of_two, MIN_TEXTURE_SIZE), max_size))


def _rasterise_uv(uvs: np.ndarray, uv_faces: np.ndarray, size: int) -> np.ndarray:
    """(size, size) int32 image of the face index covering each texel (-1 = none)."""
    import cv2

    ids = np.full((size, size), -1, dtype=np.int32)
    px = np.empty_like(uvs)
    px[:, 0] = uvs[:, 0] * size - 0.5
    px[:, 1] = (1.0 - uvs[:, 1]) * size - 0.5
    tri = np.round(px[uv_faces] * 16).astype(np.int32)  # 4 fractional bits
    for i, poly in enumerate(tri):
        cv2.fillConvexPoly(ids, poly, int(i), lineType=cv2.LINE_8, shift=4)
    return ids


def _unwrap(mesh_world: trimesh.Trimesh, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """xatlas UV atlas of mesh_world for a (size, size) texture.

    Returns:
        vertices (V, 3) float32 [m], vmapping (U,) atlas vertex → mesh vertex, uv_faces (F, 3) and
        uvs (U, 2) in [0, 1].
    """
    import xatlas

    vertices = np.asarray(mesh_world.vertices, dtype=np.float32)
    faces = np.asarray(mesh_world.faces, dtype=np.uint32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(vertices, faces)
    pack = xatlas.PackOptions()
    pack.padding = 2
    pack.resolution = size
    atlas.generate(pack_options=pack)
    vmapping, uv_faces, uvs = atlas[0]
    return vertices, vmapping, uv_faces, uvs


def _place_texels(vertices: np.ndarray, vmapping: np.ndarray, uv_faces: np.ndarray, uvs: np.ndarray,
                  ids: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The surface point of each covered texel centre (barycentric in its UV triangle).

    Returns:
        rows, cols (T,) texel indices, face (T,) face index and points (T, 3) world points [m].
    """
    rows, cols = np.nonzero(ids >= 0)
    face = ids[rows, cols]
    # Barycentric coordinates of texel centres in their UV triangle.
    p = np.stack([(cols + 0.5) / size, 1.0 - (rows + 0.5) / size], axis=1)
    a, b, c = (uvs[uv_faces[face, k]] for k in range(3))
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.clip(np.stack([1 - w1 - w2, w1, w2], axis=1), 0, 1)
    bary /= bary.sum(axis=1, keepdims=True)
    corners = vertices[vmapping[uv_faces[face]]]  # (T, 3, 3)
    points = np.einsum("tk,tkd->td", bary, corners)
    return rows, cols, face, points


def _colour_from_views(points: np.ndarray, normals: np.ndarray,
                       observations: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
    """Colour each point from the view that sees it most frontally.

    Args:
        points: (T, 3) world points [m].
        normals: (T, 3) unit world normals of their faces.

    Returns:
        colour (T, 3) float32 RGB 0–255 (0 where unseen) and best (T,) cosine of the chosen view's
        angle to the normal (-inf where no view sees the point).
    """
    colour = np.zeros((len(points), 3), dtype=np.float32)
    best = np.full(len(points), -np.inf)
    for obs in observations:
        T_cam_world = np.linalg.inv(obs.T_world_cam)
        cam = transform_points(T_cam_world, points)
        uv, z = project(cam, obs.K)
        h, w = obs.depth.shape
        u = np.round(uv[:, 0]).astype(int)
        v = np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        uu, vv = np.where(inside, u, 0), np.where(inside, v, 0)
        to_cam = obs.T_world_cam[:3, 3] - points
        facing = np.einsum("td,td->t", normals, to_cam) / (np.linalg.norm(to_cam, axis=1) + 1e-12)
        measured = obs.depth[vv, uu]
        visible = inside & obs.mask[vv, uu] & (facing > 0.1) & ((measured <= 0) | (np.abs(measured - z) < 0.015))
        better = visible & (facing > best)
        colour[better] = obs.rgb[vv[better], uu[better]]
        best[better] = facing[better]
    return colour, best


def _fill_unseen(colour: np.ndarray, seen: np.ndarray, points: np.ndarray, unseen_colour) -> None:
    """Colour (in place) the texels no view sees: unseen_colour, else the nearest seen texel, else grey.

    Args:
        colour: (T, 3) float32 RGB 0–255.
        seen: (T,) bool.
        points: (T, 3) world points [m].
    """
    from scipy.spatial import cKDTree

    if unseen_colour is not None and (~seen).any():
        colour[~seen] = unseen_colour(points[~seen])
    elif seen.any() and (~seen).any():
        # Unseen surface: colour of the nearest seen surface point (mirror side for a symmetric object).
        # (A few thousand seen samples suffice; far queries into a full tree are slow.)
        seen_idx = np.nonzero(seen)[0]
        if len(seen_idx) > 4000:
            seen_idx = seen_idx[np.random.default_rng(0).choice(len(seen_idx), 4000, replace=False)]
        _, nearest = cKDTree(points[seen_idx]).query(points[~seen], workers=-1)
        colour[~seen] = colour[seen_idx][nearest]
    elif not seen.any():
        colour[:] = 160.0


def _texture_image(ids: np.ndarray, rows: np.ndarray, cols: np.ndarray, colour: np.ndarray,
                   size: int) -> np.ndarray:
    """(size, size, 3) float32 texture of the texel colours, the gutter between charts filled."""
    from scipy import ndimage

    texture = np.zeros((size, size, 3), dtype=np.float32)
    texture[rows, cols] = colour
    # Fill the gutter between charts with the nearest chart texel (no dark seams when mip-mapped).
    empty = ids < 0
    if empty.any() and (~empty).any():
        _, (ri, ci) = ndimage.distance_transform_edt(empty, return_indices=True)
        texture = texture[ri, ci]
    return texture


def bake_texture(mesh_world: trimesh.Trimesh, T_body_world: np.ndarray, observations: list[Observation],
                 max_size: int = 512, unseen_colour=None) -> TexturedMesh:
    """Unwrap mesh_world and bake a texture from the observations, sized by texture_size_for.

    Args:
        mesh_world: watertight mesh in the world frame.
        T_body_world: (4, 4) world → body transform applied to the returned vertices.
        observations: the object's views (world-frame extrinsics).
        max_size: largest texture side [px].
        unseen_colour: optional (N, 3) world points [m] → (N, 3) RGB 0–255 for texels no view
            sees (a generated appearance); by default they copy the nearest seen texel.
    """
    size = texture_size_for(mesh_world, observations, max_size)
    vertices, vmapping, uv_faces, uvs = _unwrap(mesh_world, size)
    ids = _rasterise_uv(uvs, uv_faces, size)
    rows, cols, face, points = _place_texels(vertices, vmapping, uv_faces, uvs, ids, size)
    normals = np.asarray(mesh_world.face_normals)[face]
    colour, best = _colour_from_views(points, normals, observations)
    seen = np.isfinite(best)
    _fill_unseen(colour, seen, points, unseen_colour)
    texture = _texture_image(ids, rows, cols, colour, size)
    tex_uvs = np.asarray(uvs, dtype=np.float64)
    body_vertices = transform_points(T_body_world, vertices.astype(np.float64))
    return TexturedMesh(
        vertices=body_vertices,
        faces=np.asarray(vmapping[uv_faces], dtype=np.int64),
        uvs=tex_uvs,
        uv_faces=np.asarray(uv_faces, dtype=np.int64),
        texture=np.clip(texture, 0, 255).astype(np.uint8),
        seen_fraction=float(seen.mean()) if len(seen) else 0.0,
    )
