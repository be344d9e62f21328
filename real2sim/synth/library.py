"""Procedural object library for synthetic scenes, plus user mesh folders.

Every model is a closed mesh in its model frame (metres, origin at the bounding-box centre, z up in
its canonical resting pose) with an appearance: a function from surface points to colours, so that
symmetric shapes can carry asymmetric prints (the paper's symmetric-shape / asymmetric-texture case).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from real2sim.assets.watertight import from_manifold, to_manifold
from real2sim.capture import read_mesh
from real2sim.errors import CaptureError

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")

# colours(points_obj (N, 3) m, normals_obj (N, 3), face_ids (N,), barycentric (N, 3)) -> (N, 3) in [0, 1]
Appearance = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass
class SynthModel:
    """One object instance's model: family name, closed mesh [m] and appearance."""

    family: str
    mesh: trimesh.Trimesh
    appearance: Appearance

    def vertex_colours(self) -> np.ndarray:
        """(V, 3) uint8 appearance sampled at the vertices (for the BOP model PLY)."""
        v = np.asarray(self.mesh.vertices)
        faces = np.asarray(self.mesh.faces)
        face_of_vertex = np.zeros(len(v), dtype=np.int64)
        face_of_vertex[faces.reshape(-1)] = np.repeat(np.arange(len(faces)), 3)
        bary = np.zeros((len(v), 3))
        corner = np.zeros(len(v), dtype=np.int64)
        corner[faces.reshape(-1)] = np.tile(np.arange(3), len(faces))
        bary[np.arange(len(v)), corner] = 1.0
        rgb = self.appearance(v, np.asarray(self.mesh.vertex_normals), face_of_vertex, bary)
        return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)


# --------------------------------------------------------------------------------------- textures


def random_colour(rng: np.random.Generator) -> np.ndarray:
    import colorsys

    return np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.3, 0.95), rng.uniform(0.35, 0.95)))


def _grain(points: np.ndarray, freq: float, seed: int) -> np.ndarray:
    """Cheap deterministic band-limited noise in [-1, 1] (sum of random sinusoids)."""
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(6, 3))
    phase = rng.uniform(0, 2 * np.pi, 6)
    return np.mean(np.sin(points @ dirs.T * freq + phase), axis=1)


def solid(colour: np.ndarray, grain: float = 0.06, seed: int = 0) -> Appearance:
    def fn(p, n, f, b):
        return colour[None] * (1.0 + grain * _grain(p, 180.0, seed)[:, None])

    return fn


def stripes(colours: np.ndarray, period: float, axis: np.ndarray, seed: int = 0) -> Appearance:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)

    def fn(p, n, f, b):
        band = (np.floor(p @ axis / period).astype(np.int64)) % len(colours)
        return colours[band] * (1.0 + 0.05 * _grain(p, 180.0, seed)[:, None])

    return fn


def checker(colours: np.ndarray, period: float) -> Appearance:
    def fn(p, n, f, b):
        idx = (np.floor(p / period).astype(np.int64).sum(axis=1)) % 2
        return colours[idx]

    return fn


def label(body: np.ndarray, band: np.ndarray, logo: np.ndarray, z_range: tuple[float, float],
          logo_start: float, logo_width: float, seed: int = 0) -> Appearance:
    """A printed label around z: a band with a logo patch at one azimuth (breaks the symmetry)."""

    def fn(p, n, f, b):
        out = np.repeat(body[None], len(p), axis=0)
        in_band = (p[:, 2] > z_range[0]) & (p[:, 2] < z_range[1])
        theta = np.mod(np.arctan2(p[:, 1], p[:, 0]) - logo_start, 2 * np.pi)
        in_logo = in_band & (theta < logo_width)
        out[in_band] = band
        # the logo: two-tone text-like bars
        bars = (np.floor((p[:, 2] - z_range[0]) / max(z_range[1] - z_range[0], 1e-6) * 7) % 2 == 0)
        out[in_logo & bars] = logo
        out[in_logo & ~bars] = 1.0 - logo
        return out * (1.0 + 0.04 * _grain(p, 200.0, seed)[:, None])

    return fn


def printed_faces(face_colours: np.ndarray, half_extents: np.ndarray, seed: int = 0) -> Appearance:
    """A box with a different print on each of its six faces (a colour and a pattern per face)."""
    rng = np.random.default_rng(seed)
    patterns = rng.integers(0, 3, 6)
    freq = rng.uniform(3, 8, 6)

    def fn(p, n, f, b):
        axis = np.argmax(np.abs(n), axis=1)
        sign = (np.take_along_axis(n, axis[:, None], axis=1)[:, 0] > 0).astype(np.int64)
        face = axis * 2 + sign
        out = face_colours[face].copy()
        # in-face coordinates in [0, 1]
        uv = (p / (2 * half_extents) + 0.5)
        u = np.where(axis == 0, uv[:, 1], uv[:, 0])
        v = np.where(axis == 2, uv[:, 1], uv[:, 2])
        kind = patterns[face]
        fr = freq[face]
        mark = np.where(kind == 0, np.sin(u * fr * np.pi) > 0.3,
                        np.where(kind == 1, (np.abs(u - 0.5) < 0.2) & (np.abs(v - 0.5) < 0.2),
                                 np.sin(v * fr * np.pi) > 0.5))
        out[mark] = 1.0 - out[mark] * 0.8
        return out

    return fn


def random_appearance(rng: np.random.Generator, extents: np.ndarray) -> Appearance:
    c1, c2 = random_colour(rng), random_colour(rng)
    seed = int(rng.integers(1 << 30))
    kind = rng.choice(["solid", "solid", "stripes", "checker"])
    if kind == "stripes":
        axis = np.eye(3)[rng.integers(3)] + 0.2 * rng.normal(size=3)
        return stripes(np.stack([c1, c2]), float(extents.max() * rng.uniform(0.08, 0.3)), axis, seed)
    if kind == "checker":
        return checker(np.stack([c1, c2]), float(extents.max() * rng.uniform(0.1, 0.3)))
    return solid(c1, seed=seed)


# --------------------------------------------------------------------------------------- shapes


def closed_manifold(mesh: trimesh.Trimesh):
    """The manifold3d solid of a closed primitive mesh (ValueError when it is not closed)."""
    m = to_manifold(mesh)
    if m is None:
        raise ValueError("primitive is not a closed manifold")
    return m


def _revolved(profile: np.ndarray, sections: int = 64) -> trimesh.Trimesh:
    """Closed solid of revolution about z from a (radius, z) profile that starts and ends on the axis."""
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.merge_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def make_box(rng, size):
    e = np.array([1.0, rng.uniform(0.4, 1.0), rng.uniform(0.3, 1.2)]) * size
    return trimesh.creation.box(e), None


def make_printed_box(rng, size):
    e = np.array([1.0, rng.uniform(0.3, 0.8), rng.uniform(0.5, 1.3)]) * size
    colours = np.stack([random_colour(rng) for _ in range(6)])
    return trimesh.creation.box(e), printed_faces(colours, e / 2, int(rng.integers(1 << 30)))


def make_cylinder(rng, size):
    r = 0.5 * size * rng.uniform(0.3, 0.9)
    return trimesh.creation.cylinder(radius=r, height=size * rng.uniform(0.4, 1.0), sections=64), None


def make_can(rng, size):
    h = size
    r = h * rng.uniform(0.25, 0.45)
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=64)
    body, band, logo = random_colour(rng), random_colour(rng), random_colour(rng)
    z0 = -h / 2 + h * rng.uniform(0.08, 0.2)
    z1 = h / 2 - h * rng.uniform(0.08, 0.2)
    return mesh, label(body, band, logo, (z0, z1), rng.uniform(0, 2 * np.pi),
                       rng.uniform(0.6, 1.6), int(rng.integers(1 << 30)))


def make_bottle(rng, size):
    h = size
    r = h * rng.uniform(0.14, 0.25)
    neck = r * rng.uniform(0.3, 0.5)
    shoulder = h * rng.uniform(0.55, 0.7)
    zs = np.array([0, 0, 0.02 * h, shoulder, shoulder + 0.12 * h, h * 0.92, h, h])
    rs = np.array([0, r * 0.9, r, r, neck, neck, neck * 1.1, 0])
    profile = np.stack([rs, zs - h / 2], axis=1)
    body, band, logo = random_colour(rng), random_colour(rng), random_colour(rng)
    return _revolved(profile), label(body, band, logo, (-h / 2 + 0.15 * h, shoulder - h / 2 - 0.05 * h),
                                     rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 1.5), int(rng.integers(1 << 30)))


def make_mug(rng, size):
    h = size * rng.uniform(0.7, 1.0)
    r = size * rng.uniform(0.3, 0.4)
    wall = max(0.004, r * 0.1)
    outer = trimesh.creation.cylinder(radius=r, height=h, sections=64)
    inner = trimesh.creation.cylinder(radius=r - wall, height=h, sections=64)
    inner.apply_translation([0, 0, wall + 1e-4])
    handle_r = h * 0.28
    handle = trimesh.creation.torus(handle_r, wall * 0.9, major_sections=48, minor_sections=16)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([r, 0, 0])
    m = (closed_manifold(outer) + closed_manifold(handle)) - closed_manifold(inner)
    return from_manifold(m), None


def make_bowl(rng, size):
    r = size / 2
    h = size * rng.uniform(0.25, 0.45)
    t = max(0.003, r * 0.06)
    s = np.linspace(0, 1, 12)
    outer = np.stack([r * 0.45 + (r - r * 0.45) * np.sin(s * np.pi / 2), h * (1 - np.cos(s * np.pi / 2))], axis=1)
    inner = np.stack([np.maximum(outer[::-1, 0] - t, 0), np.maximum(outer[::-1, 1], t)], axis=1)
    profile = np.vstack([[0, 0], outer, [[r - t, h]], inner[1:], [[0, t]]])
    profile[:, 1] -= h / 2
    return _revolved(profile), None


def make_plate(rng, size):
    r = size / 2
    h = size * rng.uniform(0.04, 0.08)
    t = h * 0.4
    profile = np.array([[0, 0], [r * 0.7, 0], [r, h], [r - t, h], [r * 0.68, t], [0, t]])
    profile[:, 1] -= h / 2
    return _revolved(profile), None


def make_cone(rng, size):
    h = size
    r = h * rng.uniform(0.25, 0.5)
    mesh = trimesh.creation.cone(radius=r, height=h, sections=64)
    mesh.apply_translation([0, 0, -h / 2])
    return mesh, None


def make_torus(rng, size):
    minor = size * rng.uniform(0.08, 0.15)
    return trimesh.creation.torus(size / 2 - minor, minor, major_sections=64, minor_sections=24), None


def make_l_shape(rng, size):
    a = np.array([size, size * rng.uniform(0.3, 0.5), size * rng.uniform(0.15, 0.3)])
    b = np.array([a[1], size * rng.uniform(0.6, 1.0), a[2]])
    long = trimesh.creation.box(a)
    arm = trimesh.creation.box(b)
    arm.apply_translation([-(a[0] - b[0]) / 2, (b[1] - a[1]) / 2, 0])
    return from_manifold(closed_manifold(long) + closed_manifold(arm)), None


def make_superquadric(rng, size):
    e1, e2 = rng.uniform(0.3, 1.6, 2)
    abc = np.array([1.0, rng.uniform(0.5, 1.0), rng.uniform(0.4, 1.0)]) * size / 2
    sphere = trimesh.creation.icosphere(subdivisions=4)
    d = sphere.vertices / abc
    f = (np.abs(d[:, 0]) ** (2 / e2) + np.abs(d[:, 1]) ** (2 / e2)) ** (e2 / e1) + np.abs(d[:, 2]) ** (2 / e1)
    radius = f ** (-e1 / 2)
    bump = 1.0 + 0.08 * _grain(sphere.vertices, 3.0, int(rng.integers(1 << 30)))  # a blob, not a primitive
    return trimesh.Trimesh(sphere.vertices * (radius * bump)[:, None], sphere.faces, process=True), None


FAMILIES: dict[str, Callable] = {
    "box": make_box,
    "printed_box": make_printed_box,
    "cylinder": make_cylinder,
    "can": make_can,
    "bottle": make_bottle,
    "mug": make_mug,
    "bowl": make_bowl,
    "plate": make_plate,
    "cone": make_cone,
    "torus": make_torus,
    "l_shape": make_l_shape,
    "superquadric": make_superquadric,
}


def make_model(family: str, rng: np.random.Generator, size: float) -> SynthModel:
    """A random instance of a procedural family, largest extent about `size` [m]."""
    mesh, appearance = FAMILIES[family](rng, size)
    centre = mesh.bounds.mean(axis=0)
    scale = size / mesh.extents.max()
    mesh = mesh.copy()
    mesh.apply_translation(-centre)
    mesh.apply_scale(scale)
    appearance = (random_appearance(rng, mesh.extents) if appearance is None
                  else _in_frame(appearance, centre, scale))  # prints are laid out in the construction frame
    return SynthModel(family, mesh, appearance)


def _in_frame(appearance: Appearance, centre: np.ndarray, scale: float) -> Appearance:
    def fn(p, n, f, b):
        return appearance(p / scale + centre, n, f, b)

    return fn


# --------------------------------------------------------------------------------------- user meshes


def _mesh_appearance(mesh: trimesh.Trimesh, fallback: Appearance) -> Appearance:
    """Appearance from a loaded mesh's texture image (UV) or vertex colours; fallback otherwise."""
    visual = mesh.visual
    faces = np.asarray(mesh.faces)
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        material = visual.material
        image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
        if image is not None:
            tex = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
            uv = np.asarray(visual.uv)

            def fn(p, n, f, b):
                st = np.einsum("nk,nkj->nj", b, uv[faces[f]])
                x = np.clip((st[:, 0] % 1.0) * (tex.shape[1] - 1), 0, tex.shape[1] - 1).astype(int)
                y = np.clip((1 - st[:, 1] % 1.0) * (tex.shape[0] - 1), 0, tex.shape[0] - 1).astype(int)
                return tex[y, x]

            return fn
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        vc = np.asarray(visual.vertex_colors)[:, :3] / 255.0

        def fn(p, n, f, b):
            return np.einsum("nk,nkj->nj", b, vc[faces[f]])

        return fn
    return fallback


def load_user_meshes(folder: Path | str) -> list[tuple[str, trimesh.Trimesh]]:
    """Every mesh file in folder (OBJ/PLY/GLB...), as single meshes with their visuals kept.

    Raises:
        CaptureError: the folder is missing, holds no mesh, or a file is unreadable.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: mesh folder not found")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise CaptureError(f"{folder}: no mesh files ({', '.join(MESH_SUFFIXES)})")
    return [(path.stem, read_mesh(path)) for path in files]


def user_model(name: str, mesh: trimesh.Trimesh, rng: np.random.Generator, size: float) -> SynthModel:
    """A user mesh scaled so its largest extent is `size` [m], centred, with its texture kept."""
    mesh = mesh.copy()
    appearance = _mesh_appearance(mesh, random_appearance(rng, mesh.extents))
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(size / mesh.extents.max())
    return SynthModel(f"user:{name}", mesh, appearance)
