"""End to end: the CLI on the bundled example capture, the outputs stepped and validated."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import EXAMPLE, FIXTURE, REPO, make_capture, run_cli

from real2sim.cli import main


def test_outputs_and_manifest_contract(example_build):
    out, _ = example_build
    for name in ("scene.xml", "scene.usda", "manifest.json", "report.json", "preview.png"):
        assert (out / name).is_file(), name
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["views"]) == {"0"}
    assert sorted(o["id"] for o in manifest["objects"]) == [1, 2, 3]
    for obj in manifest["objects"]:
        mesh = trimesh.load(out / obj["visual_mesh"], process=False, force="mesh")
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        assert mesh.is_volume, obj["name"]
        assert obj["hulls"] and all((out / h).is_file() for h in obj["hulls"])
        collision = obj["collision"]  # the default profile's budget, a measured fidelity and drop test
        assert len(obj["hulls"]) == collision["hulls"] <= 16 and collision["max_vertices"] <= 64
        assert 0 < collision["fidelity"] <= 1 and not collision["drop_test"]["flagged"], collision
        assert obj["mass"] > 0 and len(obj["hypotheses"]) >= 3
        T = np.array(obj["T_world_body"])
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)  # rigid
        # sim3_cam composes T_cam_world with T_world_body and the canonical scale.
        T_world_cam = np.array(manifest["views"]["0"]["T_world_cam"])
        sim3 = obj["sim3_cam"]["0"]
        T_cam_body = np.linalg.inv(T_world_cam) @ T
        np.testing.assert_allclose(np.array(sim3["R"]), T_cam_body[:3, :3], atol=1e-9)
        assert np.isclose(sim3["s"], np.ptp(mesh.vertices @ np.eye(3), axis=0).max(), rtol=0.05)


def test_typed_records_read_and_write_the_files_exactly(example_build, tmp_path):
    """Manifest / Report read a build back and write the same JSON; a broken field is one clear error."""
    from real2sim.manifest import Manifest, ManifestError, Report

    out, _ = example_build
    manifest_json = json.loads((out / "manifest.json").read_text())
    manifest = Manifest.load(out)
    assert json.loads(json.dumps(manifest.to_json())) == manifest_json
    report_json = json.loads((out / "report.json").read_text())
    report = Report.load(out)
    assert json.loads(json.dumps(report.to_json())) == report_json
    first = manifest.objects[0]
    assert manifest.object_named(first.name) is first and first.T_world_body.shape == (4, 4)
    assert report.objects[first.name].built and report.objects[first.name].stable
    broken = json.loads(json.dumps(manifest_json))
    broken["objects"][1]["T_world_body"] = [[1, 0, 0]]
    (tmp_path / "manifest.json").write_text(json.dumps(broken))
    with pytest.raises(ManifestError, match=r"manifest.json: objects\[1\].T_world_body must be a finite 4x4 array"):
        Manifest.load(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ManifestError, match="empty: not a real2sim build"):
        Manifest.load(tmp_path / "empty")


def test_mjcf_steps_without_warnings_and_is_stable(example_build):
    import mujoco

    out, _ = example_build
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    start = data.qpos.copy()
    for _ in range(int(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert all(data.warning[i].number == 0 for i in range(len(data.warning)))
    free = [model.jnt_qposadr[j] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert len(free) == 3
    for adr in free:
        assert np.linalg.norm(data.qpos[adr : adr + 3] - start[adr : adr + 3]) < 0.01
    report = json.loads((out / "report.json").read_text())
    assert report["stable"] and report["failed"] == 0
    assert {"objects", "verify", "total"} <= set(report["timings"])


ROBOT = """<mujoco model="arm">
  <default>
    <default class="visual"><geom type="capsule" contype="0" conaffinity="0" group="2"/></default>
    <default class="collision"><geom type="capsule" group="3"/></default>
  </default>
  <worldbody>
    <body name="arm_base" pos="0.5 0 0.05">
      <geom class="visual" size="0.03" fromto="0 0 0 0 0 0.3"/>
      <geom class="collision" size="0.03" fromto="0 0 0 0 0 0.3"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_scene_composes_with_a_menagerie_style_robot(example_build, tmp_path):
    """A wrapper that <include>s the scene and a robot with its own visual/collision classes compiles:
    real2sim's geoms carry their settings themselves and define no default class."""
    import shutil

    import mujoco

    out, _ = example_build
    twin = tmp_path / "twin"
    shutil.copytree(out, twin)
    (twin / "arm.xml").write_text(ROBOT)
    (twin / "with_arm.xml").write_text('<mujoco model="twin_with_arm">\n  <include file="scene.xml"/>\n'
                                       '  <include file="arm.xml"/>\n</mujoco>\n')
    model = mujoco.MjModel.from_xml_path(str(twin / "with_arm.xml"))
    assert model.body("arm_base").id > 0 and model.body("cracker_box").id > 0
    assert model.geom("cracker_box_visual").group[0] == 2 and model.geom("cracker_box_collision_0").group[0] == 3
    assert model.geom("cracker_box_visual").contype[0] == 0
    assert 'model="000001"' in (out / "scene.xml").read_text()  # the capture's name, not "_000001"


def test_usd_passes_validators_with_rigid_bodies(example_build):
    from pxr import Usd, UsdGeom, UsdPhysics

    from real2sim.export.usd import validate_usd

    out, _ = example_build
    assert validate_usd(out / "scene.usda") == []
    stage = Usd.Stage.Open(str(out / "scene.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    bodies = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.RigidBodyAPI)]
    assert len(bodies) == 3 and all(p.HasAPI(UsdPhysics.MassAPI) for p in bodies)


def test_second_build_hits_cache(example_build, tmp_path):
    _, cache = example_build
    proc = run_cli("build", EXAMPLE, "--out", tmp_path / "again", cache=cache)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((tmp_path / "again" / "report.json").read_text())
    assert all(o["collision"]["cached"] for o in report["objects"].values() if o["built"])
    assert not (tmp_path / "again" / "scene.usda").exists()  # only what --format asked for


def test_installed_wheel_builds_the_example(example_build, tmp_path):
    """`pip install` of a wheel (not editable) carries the templates and builds MJCF + USD."""
    import shutil

    _, cache = example_build
    src = tmp_path / "src"  # a copy: building a wheel writes build/ and *.egg-info beside the sources
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("real2sim", "templates"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run(pip + ["wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist")],
                   check=True, capture_output=True, timeout=300)
    wheel = next((tmp_path / "dist").glob("real2sim-*.whl"))
    site = tmp_path / "site"
    subprocess.run(pip + ["install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], check=True,
                   capture_output=True, timeout=300)
    env = dict(os.environ, PYTHONPATH=str(site), MUJOCO_GL="osmesa", REAL2SIM_CACHE=str(cache))
    where = subprocess.run([sys.executable, "-c", "import real2sim; print(real2sim.__file__)"], env=env,
                           cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(site)), where  # the wheel's copy, not the checkout
    assert (site / "real2sim" / "py.typed").is_file()
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, str(site / "bin" / "real2sim"), "build", str(EXAMPLE), "--format",
                           "mjcf,usd", "--out", str(out)], env=env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "scene.xml").is_file() and (out / "scene.usda").is_file()
    assert json.loads((out / "report.json").read_text())["stable"]


def test_corrupt_depth_exit_2_one_line_no_output(tmp_path):
    scene = make_capture(tmp_path)
    (scene / "depth" / "000000.png").write_bytes(b"\x89PNG garbage")
    out = tmp_path / "out"
    proc = run_cli("build", scene, "--out", out)
    assert proc.returncode == 2
    lines = [l for l in proc.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "depth/000000.png" in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_failing_object_is_reported_and_rest_built(tmp_path):
    from PIL import Image

    scene = make_capture(tmp_path)
    # Object 2 keeps only a few pixels of valid depth: too few points to reconstruct.
    mask = np.array(Image.open(scene / "mask_visib" / "000000_000001.png")) > 0
    depth = np.array(Image.open(scene / "depth" / "000000.png"))
    rows, cols = np.nonzero(mask)
    keep = np.zeros_like(mask)
    keep[rows[:5], cols[:5]] = True
    depth[mask & ~keep] = 0
    Image.fromarray(depth).save(scene / "depth" / "000000.png")
    out = tmp_path / "out"
    proc = run_cli("build", scene, "--out", out, "--no-cache")
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["built"] == 1 and report["failed"] == 1
    assert "error" in report["objects"]["can"]
    proc = run_cli("build", scene, "--out", tmp_path / "strict", "--no-cache", "--strict")
    assert proc.returncode == 1


@pytest.mark.skipif(not FIXTURE.is_dir(), reason="shared fixture not present")
def test_real_capture_acceptance(tmp_path):
    """DexYCB frame: all 4 objects built, stable, USD clean, ≥ 3 centres within 0.15 × diameter."""
    out = tmp_path / "dex"
    proc = run_cli("build", FIXTURE, "--format", "mjcf,usd", "--out", out, cache=tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["built"] == 4 and report["stable"] and not report["usd_validation"]
    from real2sim.eval.harness import centre_errors

    errors = centre_errors(FIXTURE, out)
    assert sum(e < 0.15 for e in errors.values()) >= 3, errors


def test_parts_are_welded_to_their_parent(tmp_path):
    """An articulated synthetic capture: parts nest in the parent body (MJCF) / get a fixed joint (USD,
    URDF: a child link of the parent's file)."""
    import dataclasses

    import mujoco

    from real2sim.export.usd import validate_usd
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ImageSpec, ViewSpec, load_spec

    spec = load_spec(REPO / "scenes" / "articulated.yaml")
    spec = dataclasses.replace(spec, image=ImageSpec(240, 180, 225.0, 225.0), depth_noise="none",
                               views=ViewSpec(count=(1, 1), azimuth_deg=(-120, -60), elevation_deg=(20, 35),
                                              distance=(0.8, 1.0), min_main_visible=0.5),
                               distractors=DistractorSpec(count=(1, 1)))
    generate(spec, tmp_path / "ds", scenes=1, seed=3)
    out = tmp_path / "out"
    assert main(["build", str(tmp_path / "ds" / "test" / "000001"), "--out", str(out), "--format", "mjcf,usd,urdf",
                 "--reconstructor", "naive", "--no-cache", "--no-preview-image"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    by_key = {o["key"]: o for o in manifest["objects"]}
    parts = [o for o in manifest["objects"] if o["parent"]]
    assert parts and all(o["attachment"] == "welded" and o["joint_hint"]["type"] in ("slide", "hinge") for o in parts)
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    for part in parts:
        body = model.body(part["name"])
        assert model.body(int(body.parentid[0])).name == by_key[part["parent"]]["name"]
        assert body.jntnum[0] == 0  # no joint: welded
    mujoco.mj_forward(model, data)

    def relative(name, parent):
        T = np.eye(4), np.eye(4)
        for M, n in zip(T, (parent, name)):
            M[:3, :3] = data.xmat[model.body(n).id].reshape(3, 3)
            M[:3, 3] = data.xpos[model.body(n).id]
        return np.linalg.inv(T[0]) @ T[1]

    before = {p["name"]: relative(p["name"], by_key[p["parent"]]["name"]) for p in parts}
    for _ in range(500):
        mujoco.mj_step(model, data)
    for p in parts:
        np.testing.assert_allclose(relative(p["name"], by_key[p["parent"]]["name"]), before[p["name"]], atol=1e-6)
    report = json.loads((out / "report.json").read_text())
    assert all(report["objects"][p["name"]]["welded_to"] == by_key[p["parent"]]["name"] for p in parts)
    usda = (out / "scene.usda").read_text()
    assert usda.count("PhysicsFixedJoint") == len(parts)
    assert validate_usd(out / "scene.usda") == []
    import yourdfpy

    for part in parts:
        root = by_key[part["parent"]]
        while root["parent"]:
            root = by_key[root["parent"]]
        assert not (out / "urdf" / f"{part['name']}.urdf").exists()  # inside its root's file
        urdf = yourdfpy.URDF.load(str(out / "urdf" / f"{root['name']}.urdf"))
        joint = urdf.joint_map[f"{part['name']}_weld"]
        assert joint.type == "fixed" and joint.child == part["name"]
        T_parent = np.array(next(o for o in manifest["objects"] if o["name"] == joint.parent)["T_world_body"])
        np.testing.assert_allclose(T_parent @ joint.origin, np.array(part["T_world_body"]), atol=1e-6)
