"""Closed, consistently wound, positive-volume meshes (manifold3d), simplified to a face budget."""

from __future__ import annotations

import numpy as np
import trimesh

from real2sim.errors import AssetError

SMOOTH_MAX_EDGE = 0.03  # smooth only meshes whose mean edge is below this fraction of their size


def to_manifold(mesh: trimesh.Trimesh):
    """manifold3d.Manifold of mesh, or None when it is not a closed 2-manifold."""
    import manifold3d

    rejected = getattr(manifold3d, "ManifoldError", ())  # manifold3d ≥ 4 raises; older ones set status()
    try:
        m = manifold3d.Manifold(
            manifold3d.Mesh(
                vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
            )
        )
    except rejected:
        return None
    if m.status() != manifold3d.Error.NoError or m.is_empty():
        return None
    return m


def from_manifold(m) -> trimesh.Trimesh:
    out = m.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)


FLAT_BASE_HEIGHT = 0.002
"""The bottom this far [m] of a free object's mesh becomes the prism of its cross-section there."""


def flat_base(mesh: trimesh.Trimesh, height: float = FLAT_BASE_HEIGHT) -> trimesh.Trimesh:
    """A closed world-frame mesh (z up) with the slab `height` [m] above its lowest point replaced by
    the prism of its cross-section at that height: the patch a resting object presses onto its
    support. A round bottom otherwise touches in one point, and the twin rolls where the object
    stood still; a flat bottom is unchanged. The mesh itself where it is not a closed manifold or
    the section is empty."""
    import manifold3d

    solid = to_manifold(mesh)
    if solid is None:
        return mesh
    lowest = float(mesh.bounds[0][2])
    section = solid.slice(lowest + height)
    if section.area() <= 0.0:
        return mesh
    top = solid.trim_by_plane((0.0, 0.0, 1.0), lowest + height)
    foot = manifold3d.Manifold.extrude(section, height).translate((0.0, 0.0, lowest))
    out = from_manifold(top + foot)
    return out if len(out.faces) else mesh


def _stitched(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with every boundary loop closed by a fan around an inserted centre vertex."""
    try:
        faces, centres = trimesh.repair.stitch(mesh, insert_vertices=True)
    except (ValueError, IndexError):  # trimesh fails on some boundary configurations
        return mesh
    if len(faces) == 0:
        return mesh
    vertices = np.vstack([mesh.vertices, centres]) if len(centres) else mesh.vertices
    out = trimesh.Trimesh(vertices, np.vstack([mesh.faces, faces]), process=True)
    trimesh.repair.fix_normals(out)
    return out


def _voxel_remesh(mesh: trimesh.Trimesh, cells: int = 64) -> trimesh.Trimesh:
    """Last resort for broken input: solid voxelisation, then marching cubes."""
    from skimage.measure import marching_cubes

    pitch = float(mesh.extents.max()) / cells
    vox = mesh.voxelized(pitch).fill()
    grid = np.pad(vox.matrix.astype(np.float32), 2)
    verts, faces, _, _ = marching_cubes(grid, level=0.5)
    verts = (verts - 2) @ vox.transform[:3, :3].T + vox.transform[:3, 3]
    out = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    if out.volume < 0:
        out.invert()
    return out


def make_watertight(mesh: trimesh.Trimesh, target_faces: int = 6000) -> trimesh.Trimesh:
    """Smooth lightly, simplify to about target_faces, and return a mesh with is_volume True.

    Raises:
        AssetError: when no closed mesh can be produced.
    """
    work = mesh.copy()
    work.merge_vertices()
    if not work.is_watertight:
        trimesh.repair.fill_holes(work)
    if not work.is_watertight:  # a slit fill_holes cannot close (marching cubes along a self-contact)
        work = _stitched(work)
    trimesh.repair.fix_normals(work)
    # Smoothing is for marching-cubes staircases (short edges); it would shrink a coarse CAD mesh.
    if len(work.faces) > 200 and work.edges_unique_length.mean() < SMOOTH_MAX_EDGE * work.extents.max():
        trimesh.smoothing.filter_taubin(work, iterations=6)
    candidates = [lambda: decimate(work, target_faces)] if len(work.faces) > target_faces else []
    candidates += [lambda: work, lambda: _voxel_remesh(mesh)]  # the slow last resort only when needed
    for make in candidates:
        cand = make()
        if cand is None:
            continue
        m = to_manifold(cand)
        if m is None:
            continue
        out = from_manifold(m)
        if out.is_volume:
            return out
    raise AssetError("could not make a closed 2-manifold mesh")


def decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh | None:
    import open3d as o3d

    o3 = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=np.float64)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)),
    )
    o3 = o3.simplify_quadric_decimation(target_number_of_triangles=int(target_faces))
    o3.remove_degenerate_triangles()
    o3.remove_duplicated_triangles()
    o3.remove_unreferenced_vertices()
    out = trimesh.Trimesh(np.asarray(o3.vertices), np.asarray(o3.triangles), process=True)
    return out if len(out.faces) >= 4 else None
