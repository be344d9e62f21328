"""The asset stage (watertight + collision with its drop tests) on third-party object meshes.

    python benchmarks/bench_assets.py [--profile default|physx|mjx] [--meshes rs_can,ms_bowl]
        [--baseline] [--obj2mjcf] [--mjx] [--csv OUT.csv]

Meshes: robosuite's and ManiSkill's object models (benchmarks/third_party_meshes.py fetches them
once), each scaled to 12 cm. Per mesh: seconds for the watertight step and for collision (every
candidate, CoACD included, nothing cached), the chosen candidate, hull count, largest hull vertex
count, fidelity (volume IoU against the watertight mesh) and the drop test against the dense
hulls. --baseline adds real2sim 0.1's collision (one CoACD run, threshold 0.08, ≤ 12 hulls, 60 s
timeout, then the convex hull). --obj2mjcf adds `obj2mjcf --decompose` (CoACD defaults) run on
the same watertight meshes, installed once into its own virtual environment under bench_out/.
--mjx builds the bundled example (and the DexYCB fixture when ../shared is there) with
`--assets.collision-profile mjx` and times `mjx.put_model`, the first `jax.jit(mjx.step)` and
steps/s (benchmarks/mjx_step.py, in a virtual environment with mujoco-mjx and jax, created once).
Texture baking needs views: its time is in `make bench` (the example build's report timings).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import statistics
import subprocess
import sys
import time
import venv
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import third_party_meshes

from real2sim.assets.cache import Cache
from real2sim.assets.collision import (
    Fidelity,
    _hulls,
    _normalise,
    decompose,
    profile_for,
    run_coacd_isolated,
)
from real2sim.assets.drop_test import ball_rest_position
from real2sim.assets.watertight import make_watertight

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "bench_out" / "assets"
SIZE = 0.12  # m, longest side of every mesh
BASELINE = {"threshold": 0.08, "max_convex_hull": 12, "preprocess_mode": "off", "resolution": 1000,
            "mcts_iterations": 60, "mcts_max_depth": 2, "mcts_nodes": 12, "seed": 0}


def load(path: Path) -> trimesh.Trimesh:
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(SIZE / float(mesh.extents.max()))
    return mesh


def ball_height(mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh], primitive) -> float:
    """Where a ball (radius 8% of the mesh's size) dropped onto the middle of the mesh's top comes to
    rest, as a fraction of the mesh's height: ≥ 1 on top, below 1 inside a cavity it kept, nan when
    it rolls off."""
    radius = 0.08 * float(mesh.extents.max())
    top = np.r_[mesh.bounds.mean(axis=0)[:2], mesh.bounds[1][2] + 2 * radius]
    rest = ball_rest_position(hulls, primitive, top, radius)
    if np.any(rest[:2] < mesh.bounds[0][:2]) or np.any(rest[:2] > mesh.bounds[1][:2]):
        return float("nan")  # rolled off (a rounded top)
    return float(rest[2] - radius - mesh.bounds[0][2]) / float(mesh.extents[2])


def surface_height(mesh: trimesh.Trimesh) -> float:
    """The height (fraction of the mesh's) of the first surface straight down through the middle of
    its top: where the ball of ball_height should come to rest on the mesh itself."""
    top = np.r_[mesh.bounds.mean(axis=0)[:2], mesh.bounds[1][2] + 1.0]
    hits, _, _ = mesh.ray.intersects_location([top], [[0.0, 0.0, -1.0]])
    return float(hits[:, 2].max() - mesh.bounds[0][2]) / float(mesh.extents[2]) if len(hits) else 0.0


def baseline(mesh: trimesh.Trimesh) -> dict:
    """real2sim 0.1: one CoACD run, the convex hull on failure or timeout."""
    t = time.perf_counter()
    unit, centre, scale = _normalise(mesh)
    try:
        hulls = _hulls(run_coacd_isolated(unit, np.asarray(mesh.faces), BASELINE, 60.0), centre, scale)
        note = ""
    except RuntimeError as exc:
        hulls, note = [], str(exc)
    hulls = hulls or [mesh.convex_hull]
    return {"base_s": time.perf_counter() - t, "base_hulls": len(hulls),
            "base_max_v": max(len(h.vertices) for h in hulls), "base_fidelity": Fidelity(mesh)(hulls),
            "base_note": note}


def obj2mjcf_python() -> Path:
    """obj2mjcf in its own virtual environment (created once)."""
    return _venv("obj2mjcf-venv", ["obj2mjcf==0.0.25"])


def obj2mjcf(mesh: trimesh.Trimesh, name: str, python: Path) -> dict:
    """`obj2mjcf --decompose` on the watertight mesh (an OBJ with an MTL beside it, as it needs)."""
    folder = OUT / "obj2mjcf" / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    mesh.export(folder / f"{name}.obj")
    text = (folder / f"{name}.obj").read_text()
    (folder / f"{name}.mtl").write_text("newmtl material_0\nKd 0.8 0.8 0.8\n")
    (folder / f"{name}.obj").write_text(f"mtllib {name}.mtl\nusemtl material_0\n{text}")
    t = time.perf_counter()
    proc = subprocess.run([str(python.parent / "obj2mjcf"), "--obj-dir", str(folder), "--decompose"],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t
    parts = sorted((folder / name).glob(f"{name}_collision_*.obj"))
    hulls = [trimesh.load(p, force="mesh") for p in parts]
    return {"o2m_s": seconds, "o2m_hulls": len(hulls),
            "o2m_max_v": max((len(h.vertices) for h in hulls), default=0),
            "o2m_fidelity": Fidelity(mesh)(hulls) if hulls else float("nan"),
            "o2m_note": "" if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["failed"])[-1]}


def _venv(name: str, packages: list[str]) -> Path:
    """A virtual environment under bench_out/assets with these packages (created once)."""
    env = OUT / name
    python = env / "bin" / "python"
    if not python.exists():
        print("installing", " ".join(packages), "into", env, flush=True)
        venv.create(env, with_pip=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *packages], check=True)
    return python


def mjx_figures() -> None:
    """MJX compile time and steps/s of the example (and fixture) built with the mjx profile."""
    import json
    import os
    import tempfile

    python = _venv("mjx-venv", ["mujoco-mjx", "jax"])
    scenes = [REPO / "examples" / "tabletop_capture" / "test" / "000001",
              REPO.parent / "shared" / "fixtures" / "dexycb_tabletop" / "test" / "000001"]
    for scene in [s for s in scenes if s.is_dir()]:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "build"
            subprocess.run([sys.executable, "-m", "real2sim.cli", "build", str(scene), "--out", str(out), "--no-cache",
                            "--no-preview-image", "--assets.collision-profile", "mjx"], check=True,
                           capture_output=True, env={**os.environ, "MUJOCO_GL": "osmesa"})
            proc = subprocess.run([str(python), str(REPO / "benchmarks" / "mjx_step.py"), str(out / "scene.xml")],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"{scene}: MJX failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"{scene.parent.parent.name}/{scene.name}: put_model {r['put_model_s']:.1f} s, first jit(mjx.step) "
                  f"{r['compile_s']:.1f} s, {r['steps_per_s']:.0f} steps/s, max drift over 1 s "
                  f"{r['max_drift_mm_1s']:.2f} mm (mujoco {r['mjx']})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--profile", default="default", choices=["default", "physx", "mjx"])
    parser.add_argument("--meshes", default="", help="comma-separated names (default: all)")
    parser.add_argument("--fidelity", type=float, default=0.9)
    parser.add_argument("--baseline", action="store_true")
    parser.add_argument("--obj2mjcf", action="store_true")
    parser.add_argument("--mjx", action="store_true")
    parser.add_argument("--csv", type=Path, default=None)
    args = parser.parse_args()
    if args.mjx:
        mjx_figures()
    paths = third_party_meshes.prepare(third_party_meshes.DEFAULT_OUT)
    if args.meshes:
        wanted = set(args.meshes.split(","))
        paths = [p for p in paths if p.stem in wanted]
    profile = profile_for(args.profile)
    python = obj2mjcf_python() if args.obj2mjcf else None
    rows = []
    print(f"{'mesh':12s} {'watertight s':>12s} {'collision s':>11s}  chosen        hulls  max v  fidelity  drop mm / °")
    for path in paths:
        raw = load(path)
        t = time.perf_counter()
        mesh = make_watertight(raw, 6000)
        mesh.apply_translation([0.0, 0.0, -mesh.bounds[0][2]])
        t_watertight = time.perf_counter() - t
        t = time.perf_counter()
        result = decompose(mesh, profile, args.fidelity, 60.0, Cache(None))
        drop = result.drop_test
        t_collision = time.perf_counter() - t
        ball_chosen, ball_mesh = ball_height(mesh, result.hulls, result.primitive), surface_height(mesh)
        row = {"mesh": path.stem, "faces": len(mesh.faces), "watertight_s": t_watertight, "collision_s": t_collision,
               "asset_s": t_watertight + t_collision, "method": result.method, "hulls": len(result.hulls),
               "max_v": result.max_vertices, "fidelity": result.fidelity, "drop_mm": drop["position_mm"],
               "drop_deg": drop["rotation_deg"], "flagged": drop["flagged"], "message": result.message,
               "ball": ball_chosen, "ball_mesh": ball_mesh}
        if args.baseline:
            row.update(baseline(mesh))
        if python is not None:
            row.update(obj2mjcf(mesh, path.stem, python))
        rows.append(row)
        print(f"{row['mesh']:12s} {t_watertight:12.2f} {t_collision:11.2f}  {row['method']:12s} {row['hulls']:5d} "
              f"{row['max_v']:6d}  {row['fidelity']:8.3f}  {row['drop_mm']:.2f} / {row['drop_deg']:.2f}"
              f"{' FLAG' if row['flagged'] else ''}  ball {ball_chosen:.2f} (mesh {ball_mesh:.2f})"
              + (f"   | 0.1: {row['base_s']:.1f} s, {row['base_hulls']} hulls, ≤ {row['base_max_v']} v, "
                 f"fid {row['base_fidelity']:.3f}" if args.baseline else "")
              + (f"   | obj2mjcf: {row['o2m_s']:.1f} s, {row['o2m_hulls']} hulls, ≤ {row['o2m_max_v']} v, "
                 f"fid {row['o2m_fidelity']:.3f}" if python is not None else ""), flush=True)

    def median(key):
        return statistics.median(r[key] for r in rows)

    print(f"\nmedian asset stage (watertight + collision + drop test) {median('asset_s'):.2f} s, fidelity "
          f"{median('fidelity'):.3f} (min {min(r['fidelity'] for r in rows):.3f}), max hulls "
          f"{max(r['hulls'] for r in rows)}, max vertices {max(r['max_v'] for r in rows)}, "
          f"flagged {sum(r['flagged'] for r in rows)}/{len(rows)}")
    if args.baseline:
        print(f"0.1 collision: median {median('base_s'):.2f} s, fidelity {median('base_fidelity'):.3f}, "
              f"max vertices {max(r['base_max_v'] for r in rows)}")
    if python is not None:
        print(f"obj2mjcf --decompose: median {median('o2m_s'):.2f} s, fidelity {median('o2m_fidelity'):.3f}; "
              f"speed-up (median of per-mesh ratios) {statistics.median(r['o2m_s'] / r['asset_s'] for r in rows):.1f}×")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
