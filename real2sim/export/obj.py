"""Wavefront OBJ + MTL of a textured mesh (the visual mesh of MJCF, URDF and preview)."""

from __future__ import annotations

from pathlib import Path

from real2sim.records import TexturedMesh


def write_obj(path: Path, textured: TexturedMesh, material_name: str, texture_file: str) -> None:
    """OBJ with shared positions (stays watertight) and separate UV indices, plus its MTL."""
    path = Path(path)
    mtl = path.with_suffix(".mtl")
    mtl.write_text(
        f"newmtl {material_name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {texture_file}\n"
    )
    lines = [f"mtllib {mtl.name}", f"usemtl {material_name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in textured.vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in textured.uvs]
    f, t = textured.faces + 1, textured.uv_faces + 1
    lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(f, t)]
    path.write_text("\n".join(lines) + "\n")
