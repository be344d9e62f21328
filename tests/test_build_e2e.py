"""End to end: the CLI on the bundled example capture, the outputs stepped and validated."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import EXAMPLE, FIXTURE, REPO, articulated_capture, make_capture, run_cli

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
    _assert_primitive_colliders_match_their_mesh_form(stage, out)


def _assert_primitive_colliders_match_their_mesh_form(stage, out):
    """The fitted box and can are USD's own Cube / Cylinder (PhysX collides them analytically), where
    their mesh form (the hull file, body frame) says they are; the wood block stays a hull mesh."""
    import trimesh
    from pxr import UsdGeom, UsdPhysics

    kinds = {}
    for name in ("cracker_box", "soup_can", "wood_block"):
        colliders = [p for p in stage.GetPrimAtPath(f"/World/Objects/{name}/collision").GetChildren()
                     if p.HasAPI(UsdPhysics.CollisionAPI)]
        kinds[name] = [p.GetTypeName() for p in colliders]
        if kinds[name] != ["Cube"] and kinds[name] != ["Cylinder"]:
            continue
        body, geom = stage.GetPrimAtPath(f"/World/Objects/{name}"), colliders[0]
        to_world = lambda prim: np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0))  # noqa: E731
        body_from_geom = to_world(geom) @ np.linalg.inv(to_world(body))  # USD: row vectors
        hull = trimesh.load(out / "assets" / name / f"{name}_collision_0.obj", force="mesh")
        homogeneous = np.c_[hull.vertices, np.ones(len(hull.vertices))]
        local = (homogeneous @ np.linalg.inv(body_from_geom))[:, :3]  # hull vertices in the gprim's frame
        if kinds[name] == ["Cube"]:  # size 2: every corner at ±1 on every axis
            assert UsdGeom.Cube(geom).GetSizeAttr().Get() == 2.0
            assert [tuple(c) for c in UsdGeom.Cube(geom).GetExtentAttr().Get()] == [(-1, -1, -1), (1, 1, 1)]
            np.testing.assert_allclose(np.abs(local), 1.0, atol=1e-4)
        else:
            cylinder = UsdGeom.Cylinder(geom)
            radius, height = cylinder.GetRadiusAttr().Get(), cylinder.GetHeightAttr().Get()
            assert cylinder.GetAxisAttr().Get() == "Z"
            assert np.allclose(np.abs(local[:, 2]), height / 2, atol=1e-4)
            assert np.all(np.hypot(local[:, 0], local[:, 1]) <= radius * 1.001)
            assert np.hypot(local[:, 0], local[:, 1]).max() > 0.98 * radius
    assert kinds["cracker_box"] == ["Cube"] and kinds["soup_can"] == ["Cylinder"]
    assert kinds["wood_block"] and set(kinds["wood_block"]) == {"Mesh"}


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
    """DexYCB frame: all 4 objects built, stable, USD clean, every centre within 0.15 × diameter
    (issue 18's no-regression goal; the bowl, 0.136, was 0.266 until cavities were carved to 2 mm)."""
    out = tmp_path / "dex"
    proc = run_cli("build", FIXTURE, "--format", "mjcf,usd", "--out", out, cache=tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["built"] == 4 and report["stable"] and not report["usd_validation"]
    from real2sim.eval.harness import centre_errors

    errors = centre_errors(FIXTURE, out)
    assert all(e < 0.15 for e in errors.values()), errors


def _pose(model, data, name):
    T = np.eye(4)
    T[:3, :3] = data.xmat[model.body(name).id].reshape(3, 3)
    T[:3, 3] = data.xpos[model.body(name).id]
    return T


def test_parts_move_on_their_joints_in_every_format(articulated_build):
    """An articulated synthetic capture with its joints in capture.json: each part is a child body on a
    hinge or slide at its observed value (MJCF), a revolute / prismatic joint (USD, URDF); driven to the
    end of its range it moves exactly as the manifest's joint says, and the sweep finds no overlap."""
    import mujoco

    from real2sim.export.usd import validate_usd
    from real2sim.manifest import Joint

    out = articulated_build
    manifest = json.loads((out / "manifest.json").read_text())
    by_key = {o["key"]: o for o in manifest["objects"]}
    parts = [o for o in manifest["objects"] if o["parent"]]
    assert parts and all(o["attachment"] == "jointed" and o["joint"]["source"] == "given" for o in parts)
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    report = json.loads((out / "report.json").read_text())
    assert report["joints_ok"] and report["stable"]
    for part in parts:
        joint = Joint.from_json("manifest.json", part["name"], part["joint"])
        parent = by_key[part["parent"]]["name"]
        body = model.body(part["name"])
        assert model.body(int(body.parentid[0])).name == parent
        mj_joint = model.joint(f"{part['name']}_joint")
        kinds = {"hinge": mujoco.mjtJoint.mjJNT_HINGE, "slide": mujoco.mjtJoint.mjJNT_SLIDE}
        assert int(mj_joint.type[0]) == int(kinds[joint.type])
        np.testing.assert_allclose(mj_joint.range, joint.range, rtol=1e-5)
        assert model.qpos0[mj_joint.qposadr[0]] == pytest.approx(joint.value, rel=1e-5)  # where it was seen
        mujoco.mj_resetData(model, data)
        mujoco.mj_forward(model, data)
        T_parent_part = np.linalg.inv(_pose(model, data, parent)) @ _pose(model, data, part["name"])
        data.qpos[mj_joint.qposadr[0]] = joint.range[1]
        mujoco.mj_forward(model, data)
        opened = np.linalg.inv(_pose(model, data, parent)) @ _pose(model, data, part["name"])
        np.testing.assert_allclose(opened, joint.motion(joint.range[1] - joint.value) @ T_parent_part, atol=1e-6)
        sweep = report["objects"][part["name"]]["joint_sweep"]
        assert sweep["collision_free"] and sweep["worst_penetration"] <= 1e-3 and sweep["root_stable"]
        assert report["objects"][part["name"]]["stable"]
    usda = (out / "scene.usda").read_text()
    assert usda.count("PhysicsRevoluteJoint") + usda.count("PhysicsPrismaticJoint") == len(parts)
    assert "PhysicsArticulationRootAPI" in usda and "PhysicsFixedJoint" not in usda
    assert validate_usd(out / "scene.usda") == []
    _check_usd_joint_frames(out / "scene.usda", manifest)
    import yourdfpy

    for part in parts:
        root = by_key[part["parent"]]
        urdf = yourdfpy.URDF.load(str(out / "urdf" / f"{root['name']}.urdf"))
        joint = urdf.joint_map[f"{part['name']}_joint"]
        assert joint.type == ("revolute" if part["joint"]["type"] == "hinge" else "prismatic")
        np.testing.assert_allclose([joint.limit.lower, joint.limit.upper], part["joint"]["range"])
        urdf.update_cfg({f"{p['name']}_joint": p["joint"]["value"] for p in parts})
        T_link = np.array(root["T_world_body"]) @ urdf.get_transform(part["name"], root["name"])
        np.testing.assert_allclose(T_link @ urdf.link_map[part["name"]].visuals[0].origin,
                                   np.array(part["T_world_body"]), atol=1e-6)


def _check_usd_joint_frames(path, manifest):
    """Each USD joint's two frames, placed through its bodies, differ by the joint's value along X."""
    from pxr import Gf, Usd, UsdPhysics

    stage = Usd.Stage.Open(str(path))
    poses = {o["name"]: np.array(o["T_world_body"]) for o in manifest["objects"]}
    for o in manifest["objects"]:
        if not o["joint"]:
            continue
        joint = UsdPhysics.Joint(stage.GetPrimAtPath(f"/World/Joints/{o['name']}_joint"))
        frames = []
        for body, pos, rot in ((joint.GetBody0Rel(), joint.GetLocalPos0Attr(), joint.GetLocalRot0Attr()),
                               (joint.GetBody1Rel(), joint.GetLocalPos1Attr(), joint.GetLocalRot1Attr())):
            T = np.eye(4)
            T[:3, :3] = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Quatd(rot.Get()))).GetTranspose())
            T[:3, 3] = np.array(pos.Get())
            frames.append(poses[body.GetTargets()[0].name] @ T)
        relative = np.linalg.inv(frames[0]) @ frames[1]
        value = o["joint"]["value"]
        expected = np.eye(4)
        if o["joint"]["type"] == "hinge":
            expected[1:3, 1:3] = [[np.cos(value), -np.sin(value)], [np.sin(value), np.cos(value)]]
        else:
            expected[0, 3] = value
        np.testing.assert_allclose(relative, expected, atol=1e-5)


def test_parts_with_fixed_joints_are_welded(tmp_path):
    """"joint": "fixed" in capture.json: the part nests in its parent's body with no joint and stays put."""
    import mujoco

    capture = articulated_capture(tmp_path)
    meta = json.loads((capture / "capture.json").read_text())
    for entry in meta["objects"].values():
        if "parent" in entry:
            entry["joint"] = "fixed"
    (capture / "capture.json").write_text(json.dumps(meta))
    out = tmp_path / "out"
    assert main(["build", str(capture), "--out", str(out), "--reconstructor", "naive", "--no-cache",
                 "--no-preview-image"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    by_key = {o["key"]: o for o in manifest["objects"]}
    parts = [o for o in manifest["objects"] if o["parent"]]
    assert parts and all(o["attachment"] == "welded" and o["joint"] is None for o in parts)
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    def relative(p):
        return np.linalg.inv(_pose(model, data, by_key[p["parent"]]["name"])) @ _pose(model, data, p["name"])

    before = {p["name"]: relative(p) for p in parts}
    assert all(model.body(p["name"]).jntnum[0] == 0 for p in parts)
    for _ in range(500):
        mujoco.mj_step(model, data)
    for p in parts:
        np.testing.assert_allclose(relative(p), before[p["name"]], atol=1e-6)
    report = json.loads((out / "report.json").read_text())
    assert all(report["objects"][p["name"]]["welded_to"] == by_key[p["parent"]]["name"] for p in parts)


def test_estimated_joints_on_a_synthetic_cabinet(articulated_root, articulated_build, tmp_path):
    """--joints estimate: every part's joint comes from the shapes (none from capture.json), of the
    right type, its axis near the ground truth's, and every sweep free of the parent."""
    from real2sim.eval.metrics import joint_errors

    capture, cache = articulated_root
    out = tmp_path / "estimated"
    assert main(["build", str(capture), "--out", str(out), "--joints", "estimate", "--cache-dir", str(cache),
                 "--no-preview-image"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    report = json.loads((out / "report.json").read_text())
    truth = json.loads((capture / "capture.json").read_text())["objects"]
    by_key = {o["key"]: o for o in manifest["objects"]}
    parts = [o for o in manifest["objects"] if o["parent"]]
    assert parts and all(o["joint"]["source"] == "estimated" and 0 < o["joint"]["confidence"] <= 1 for o in parts)
    for part in parts:
        errors = joint_errors(part["joint"], np.array(by_key[part["parent"]]["T_world_body_estimated"]),
                              truth[part["key"]]["joint"], np.array(manifest["T_world_capture"]))
        # types must be right; a door's axis is vertical, a drawer's follows the parent's walls, whose
        # reconstructed yaw errs by tens of degrees on some views (benchmarks/bench_joints.py measures it)
        assert errors["type_correct"], (part["name"], errors)
        assert errors["axis_deg"] < (5 if part["joint"]["type"] == "hinge" else 45), (part["name"], errors)
        assert report["objects"][part["name"]]["joint_sweep"]["collision_free"]


def test_a_closed_drawer_seen_by_its_front_opens_with_a_tray_that_holds_a_ball(tmp_path):
    """A drawer seen closed is only its front in the views: the twin completes the tray behind it, so
    that driven open in MuJoCo it slides out of a cabinet whose bay is free, and a ball dropped into
    it stays in it instead of falling through to the shelf or the floor."""
    import mujoco

    capture = articulated_capture(tmp_path, seed=12)
    out = tmp_path / "out"
    assert main(["build", str(capture), "--out", str(out), "--cache-dir", str(tmp_path / "cache"),
                 "--no-preview-image"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    report = json.loads((out / "report.json").read_text())
    drawer = next(o for o in manifest["objects"] if o["joint"] and o["joint"]["type"] == "slide")
    assert drawer["collision"]["drawer_tray"] == 4 and len(drawer["hulls"]) == drawer["collision"]["hulls"]
    mesh = trimesh.load(out / drawer["visual_mesh"], process=False, force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    assert mesh.is_volume and np.abs(mesh.vertices).max() <= 0.505 * drawer["scale"]  # canonical in [-½, ½]³
    sweep = report["objects"][drawer["name"]]["joint_sweep"]
    assert sweep["collision_free"] and sweep["root_stable"] and report["stable"]
    spec = mujoco.MjSpec.from_file(str(out / "scene.xml"))
    ball = spec.worldbody.add_body(name="ball", pos=[0, 0, 2])
    ball.add_freejoint()
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], mass=0.02)
    model = spec.compile()
    data = mujoco.MjData(model)
    qpos = model.joint(f"{drawer['name']}_joint").qposadr[0]
    data.qpos[qpos] = drawer["joint"]["range"][1]  # pulled out all the way
    mujoco.mj_forward(model, data)
    T_drawer = _pose(model, data, drawer["name"])
    world = mesh.vertices @ T_drawer[:3, :3].T + T_drawer[:3, 3]
    T_parent = _pose(model, data, next(o["name"] for o in manifest["objects"] if o["key"] == drawer["parent"]))
    out_axis = T_parent[:3, :3] @ np.array(drawer["joint"]["axis"])
    behind_front = (world @ out_axis).max() - 0.035 - T_drawer[:3, 3] @ out_axis  # in the tray, out of the bay
    above = T_drawer[:3, 3] + out_axis * behind_front + np.array([0.0, 0.0, np.ptp(world[:, 2]) / 2 + 0.03])
    ball_qpos = model.joint(model.body("ball").jntadr[0]).qposadr[0]
    data.qpos[ball_qpos:ball_qpos + 3] = above  # 3 cm over the tray, 3.5 cm behind its front
    for _ in range(1000):  # 2 s
        mujoco.mj_step(model, data)
    in_drawer = np.linalg.inv(_pose(model, data, drawer["name"])) @ np.append(data.xpos[model.body("ball").id], 1.0)
    low, high = mesh.bounds
    assert np.all(in_drawer[:3] > low) and np.all(in_drawer[:3] < high), in_drawer  # in the tray
    assert data.qpos[qpos] > 0.9 * drawer["joint"]["range"][1]  # and the drawer stayed open


def test_an_object_the_image_border_cuts_is_reported(tmp_path):
    """A capture cropped through the can (intrinsics shifted with it, so the geometry is exact): the
    build says that the can's extent beyond the frame is a guess, and says nothing of the box."""
    from PIL import Image

    scene = make_capture(tmp_path)
    can = np.array(Image.open(scene / "mask_visib" / "000000_000001.png")) > 0
    cols = np.nonzero(can.any(axis=0))[0]
    right = int(cols.min() + cols.max()) // 2  # the crop's right edge runs through the can
    for folder in ("rgb", "depth", "mask", "mask_visib"):
        for path in (scene / folder).glob("*.png"):
            image = Image.open(path)
            image.crop((0, 0, right, image.height)).save(path)
    cameras = json.loads((scene / "scene_camera.json").read_text())  # cx is unchanged: the crop starts at column 0
    assert cameras["0"]["cam_K"][2] < right
    out = tmp_path / "out"
    proc = run_cli("build", scene, "--out", out, "--no-cache")
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["objects"]["can"]["cut_off_views"] == [0]
    assert "cut_off_views" not in report["objects"]["box"]
    assert "can: the image border cuts it off (view 0)" in " ".join(proc.stderr.split())  # the summary
