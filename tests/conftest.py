import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

os.environ.setdefault("MUJOCO_GL", "osmesa")

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "tabletop_capture" / "test" / "000001"
FIXTURE = REPO.parent / "shared" / "fixtures" / "dexycb_tabletop" / "test" / "000001"


def make_capture(tmp_path: Path, n_views: int = 1, size=(160, 120), extrinsics: bool = True) -> Path:
    """A tiny synthetic BOP capture: a box and a cylinder on a table."""
    from real2sim.capture import write_bop_scene
    from real2sim.synth.render import PosedObject, look_at, render_view

    box = trimesh.creation.box((0.08, 0.06, 0.08))
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    objs = []
    for obj_id, mesh, xy in [(1, box, (-0.06, 0.0)), (2, can, (0.07, 0.02))]:
        T = np.eye(4)
        T[:3, 3] = [xy[0], xy[1], mesh.extents[2] / 2]
        objs.append(PosedObject(obj_id, f"thing{obj_id}", mesh, T, np.array([0.8, 0.3, 0.2])))
    w, h = size
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    views = []
    eyes = [np.array([0.0, -0.5, 0.35]), np.array([0.4, 0.3, 0.35])]
    for i in range(n_views):
        view = render_view(objs, 1.0, K, look_at(eyes[i], np.array([0, 0, 0.03])), w, h)
        view["im_id"] = i
        if n_views == 1 or not extrinsics:
            view["T_world_cam"] = None  # a lone view's camera frame is the capture frame
        views.append(view)
    scene = tmp_path / "capture"
    write_bop_scene(scene, views, {1: {"name": "box"}, 2: {"name": "can"}})
    return scene


@pytest.fixture
def tiny_capture(tmp_path):
    return make_capture(tmp_path)


@pytest.fixture
def cache_dir(tmp_path):
    return tmp_path / "cache"


def run_cli(*args, cache=None):
    """`real2sim ARGS` in a fresh interpreter (as a user runs it), with its own cache folder."""
    env = dict(os.environ, MUJOCO_GL="osmesa")
    if cache is not None:
        env["REAL2SIM_CACHE"] = str(cache)
    return subprocess.run([sys.executable, "-m", "real2sim.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=900)


@pytest.fixture(scope="session")
def example_build(tmp_path_factory):
    """The bundled example built once per test session (mjcf, usd, urdf): (out dir, its cache dir). Read-only."""
    out = tmp_path_factory.mktemp("build") / "example"
    cache = tmp_path_factory.mktemp("cache")
    proc = run_cli("build", EXAMPLE, "--format", "mjcf,usd,urdf", "--out", out, cache=cache)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, cache


def articulated_capture(root: Path, seed: int = 3) -> Path:
    """One small synthetic articulated scene (a cabinet or a lidded box and a distractor), exact depth,
    its GT joints in capture.json. Seed 3: a cabinet, its drawer open 4 cm; 12: a cabinet, its drawer
    closed (seen by its front alone), its door open."""
    import dataclasses

    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ImageSpec, ViewSpec, load_spec

    spec = load_spec(REPO / "scenes" / "articulated.yaml")
    spec = dataclasses.replace(spec, image=ImageSpec(240, 180, 225.0, 225.0), depth_noise="none",
                               views=ViewSpec(count=(1, 1), azimuth_deg=(-120, -60), elevation_deg=(20, 35),
                                              distance=(0.8, 1.0), min_main_visible=0.5),
                               distractors=DistractorSpec(count=(1, 1)))
    generate(spec, root / "ds", scenes=1, seed=seed)
    return root / "ds" / "test" / "000001"


@pytest.fixture(scope="session")
def articulated_root(tmp_path_factory):
    """articulated_capture with its cache folder: (capture, cache)."""
    root = tmp_path_factory.mktemp("articulated")
    return articulated_capture(root), root / "cache"


@pytest.fixture(scope="session")
def articulated_build(articulated_root):
    """articulated_capture built once per session with the default reconstructor (mjcf, usd, urdf), its
    joints from capture.json. Read-only."""
    from real2sim.cli import main

    capture, cache = articulated_root
    out = capture.parent.parent.parent / "out"
    assert main(["build", str(capture), "--out", str(out), "--format", "mjcf,usd,urdf", "--cache-dir", str(cache),
                 "--no-preview-image"]) == 0
    return out
