"""The twin as a library: real2sim.load, robots attached, domain randomisation, MJCF that composes."""

import shutil
import textwrap

import mujoco
import numpy as np
import pytest

import real2sim
from real2sim.manifest import ManifestError

# A Menagerie-style arm: its own `visual` / `collision` default classes, a mesh asset beside it.
ROBOT = """<mujoco model="arm">
  <compiler meshdir="meshes"/>
  <default>
    <default class="visual"><geom type="mesh" contype="0" conaffinity="0" group="2"/></default>
    <default class="collision"><geom type="capsule" group="3"/></default>
  </default>
  <asset><mesh name="link" file="link.obj"/></asset>
  <worldbody>
    <body name="base">
      <geom class="visual" mesh="link"/>
      <geom class="collision" size="0.03" fromto="0 0 0 0 0 0.3"/>
      <body name="forearm" pos="0 0 0.3">
        <joint name="shoulder" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom class="collision" size="0.025" fromto="0 0 0 0.3 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator><position name="shoulder" joint="shoulder" kp="50"/></actuator>
</mujoco>
"""


@pytest.fixture
def robot_xml(tmp_path):
    import trimesh

    (tmp_path / "arm" / "meshes").mkdir(parents=True)
    trimesh.creation.box((0.06, 0.06, 0.06)).export(tmp_path / "arm" / "meshes" / "link.obj")
    (tmp_path / "arm" / "arm.xml").write_text(ROBOT)
    return tmp_path / "arm" / "arm.xml"


def test_load_lists_the_objects_with_their_numbers(example_build):
    out, _ = example_build
    twin = real2sim.load(out)
    assert sorted(o.id for o in twin.objects) == [1, 2, 3]
    can = twin.object("soup_can")
    assert can.mass > 0 and can.T_world_body.shape == (4, 4) and can.stable and not can.static
    assert can.parent is None and can.hulls and all(h.is_file() for h in can.hulls)
    model = twin.model()
    assert model.body("soup_can").id > 0
    np.testing.assert_allclose(model.body_mass[model.body("soup_can").id], can.mass, rtol=1e-5)  # 6 digits in the XML


def test_load_of_a_folder_that_is_not_a_build_is_one_clear_error(tmp_path):
    with pytest.raises(ManifestError, match="not a real2sim build"):
        real2sim.load(tmp_path)
    with pytest.raises(ManifestError, match="directory not found"):
        real2sim.load(tmp_path / "missing")


def test_attach_a_menagerie_style_robot_and_step(example_build, robot_xml):
    """The README's first script: load, attach, step — the robot stands on the ground beside the table."""
    out, _ = example_build
    twin = real2sim.load(out)
    spec = twin.attach_robot(robot_xml, pos=(-0.45, 0.0, -0.04))
    model = spec.compile()
    data = mujoco.MjData(model)
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert model.body("robot/base").id > 0 and model.actuator("robot/shoulder").id >= 0
    assert all(data.warning[i].number == 0 for i in range(len(data.warning)))
    can = model.body("soup_can").id
    assert np.linalg.norm(data.xpos[can] - twin.object("soup_can").T_world_body[:3, 3]) < 0.01
    # an MjSpec works as well as a path, and the robot's copy is not modified
    robot = mujoco.MjSpec.from_file(str(robot_xml))
    assert twin.attach_robot(robot, pos=(0.6, 0, -0.04), prefix="left/").compile().body("left/base").id > 0
    assert robot.body("base") is not None


def test_randomize_scales_masses_and_moves_free_objects_only_in_the_copy(example_build):
    out, _ = example_build
    twin = real2sim.load(out)
    before = (out / "scene.xml").read_bytes()
    model = twin.model()
    a = twin.randomize(np.random.default_rng(1), mass=0.3, friction=0.3, pose_noise=(0.02, 0.3)).compile()
    b = twin.randomize(np.random.default_rng(1), mass=0.3, friction=0.3, pose_noise=(0.02, 0.3)).compile()
    ids = [model.body(o.name).id for o in twin.objects]
    ratio = a.body_mass[ids] / model.body_mass[ids]
    assert np.all((ratio >= 0.7) & (ratio <= 1.3)) and not np.allclose(ratio, 1.0)
    np.testing.assert_array_equal(a.body_mass, b.body_mass)  # same seed, same copy
    moved = np.linalg.norm(a.body_pos[ids, :2] - model.body_pos[ids, :2], axis=1)
    assert np.all(moved <= 0.02 * np.sqrt(2) + 1e-9) and moved.max() > 0
    np.testing.assert_allclose(a.body_pos[ids, 2], model.body_pos[ids, 2])
    assert (out / "scene.xml").read_bytes() == before
    with pytest.raises(real2sim.twin.Real2SimError, match="mass must be in"):
        twin.randomize(np.random.default_rng(0), mass=1.5)


def test_object_files_load_on_their_own_and_the_scene_has_a_ground_plane(example_build):
    out, _ = example_build
    for path in sorted((out / "objects").glob("*.xml")):
        model = mujoco.MjModel.from_xml_path(str(path))  # own asset paths, no default classes needed
        assert model.nbody == 2 and model.ngeom >= 2, path
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    floor = model.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE
    support = model.geom("support")
    assert np.isclose(floor.pos[2], support.pos[2] - support.size[2])  # right under the slab


def test_single_file_scene_needs_no_includes(example_build, tmp_path):
    """--mjcf-single-file: every body in scene.xml itself, the same model as the include layout."""
    from conftest import EXAMPLE, run_cli

    out, cache = example_build
    flat = tmp_path / "flat"
    proc = run_cli("build", EXAMPLE, "--out", flat, "--mjcf-single-file", "--no-preview-image", cache=cache)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = (flat / "scene.xml").read_text()
    assert "<include" not in text and text.count("<freejoint") == 3
    # the file alone with the assets it names (what a tool that cannot follow includes gets)
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(flat / "scene.xml", alone / "scene.xml")
    shutil.copytree(flat / "assets", alone / "assets")
    model = mujoco.MjModel.from_xml_path(str(alone / "scene.xml"))
    layout = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    assert (model.nbody, model.ngeom, model.nmesh) == (layout.nbody, layout.ngeom, layout.nmesh)
    np.testing.assert_allclose(model.body_mass, layout.body_mass)


def test_readme_first_script_runs(example_build, robot_xml, tmp_path, monkeypatch):
    """The README's "Use it from Python" script, as written there, with the example and the test arm."""
    import re

    from conftest import REPO

    out, _ = example_build
    readme = (REPO / "README.md").read_text()
    script = re.search(r"<!-- first-script -->\s*```python\n(.*?)```", readme, re.S).group(1)
    assert len(script.strip().splitlines()) <= 10
    shutil.copytree(out, tmp_path / "out" / "example")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(textwrap.dedent(script).replace("panda.xml", "arm/arm.xml"), "README", "exec"), namespace)
    assert namespace["data"].time > 0.5


def test_urdf_loads_in_yourdfpy_and_rests_in_pybullet_at_the_manifest_poses(example_build):
    """--format urdf: one URDF per object (link frame = body frame) and a fixed support."""
    import pybullet
    import yourdfpy
    from scipy.spatial.transform import Rotation

    out, _ = example_build
    twin = real2sim.load(out)
    assert sorted(p.name for p in (out / "urdf").glob("*.urdf")) == sorted(
        [f"{o.name}.urdf" for o in twin.objects] + ["support.urdf"])
    for obj in twin.objects:
        urdf = yourdfpy.URDF.load(str(out / "urdf" / f"{obj.name}.urdf"))
        assert urdf.validate() and len(urdf.scene.geometry) >= 1  # the visual mesh found and read
        link = urdf.link_map[obj.name]
        assert np.isclose(link.inertial.mass, obj.mass) and link.collisions
    client = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        pybullet.loadURDF(str(out / "urdf" / "support.urdf"), useFixedBase=True, physicsClientId=client)
        bodies = {o.name: pybullet.loadURDF(str(out / "urdf" / f"{o.name}.urdf"), basePosition=o.T_world_body[:3, 3],
                                            baseOrientation=Rotation.from_matrix(o.T_world_body[:3, :3]).as_quat(),
                                            physicsClientId=client) for o in twin.objects}
        def position(body):
            return np.array(pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[0])

        start = {name: position(body) for name, body in bodies.items()}
        for _ in range(480):  # 2 s at PyBullet's 240 Hz
            pybullet.stepSimulation(physicsClientId=client)
        drift = {name: np.linalg.norm(position(body) - start[name]) for name, body in bodies.items()}
        assert max(drift.values()) < 0.01, drift
        for name, body in bodies.items():
            assert np.isclose(pybullet.getDynamicsInfo(body, -1, physicsClientId=client)[0], twin.object(name).mass)
    finally:
        pybullet.disconnect(client)


def test_example_panda_pushes_an_object_without_penetration(example_build):
    """examples/push_with_panda.py: a real arm (gymnasium-robotics' Franka Panda) beside the table
    pushes an object more than 2 cm; no contact of the arm or the object goes deeper than 5 mm."""
    import importlib.util

    from conftest import REPO

    spec = importlib.util.spec_from_file_location("push_with_panda", REPO / "examples" / "push_with_panda.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out, _ = example_build
    result = example.push(out)
    assert result["moved"] > 0.02, result
    assert result["max_penetration"] < 0.005, result
    assert result["tip_error"][0] < 0.03, result  # the fingertips reached the approach point above the object
    assert result["along_push"] > 0.8, result  # and it moved away from the robot, as pushed


def test_mjx_steps_a_twin_built_with_the_mjx_profile(tiny_capture, tmp_path):
    """MJX: a twin built with --assets.collision-profile mjx goes through put_model and a jitted step,
    and its objects stay on the support (the default profile's native cylinders would stop put_model)."""
    jax = pytest.importorskip("jax")
    from conftest import run_cli
    from mujoco import mjx

    out = tmp_path / "twin"
    proc = run_cli("build", tiny_capture, "--out", out, "--assets.collision-profile", "mjx", "--no-preview-image",
                   cache=tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr[-2000:]
    twin = real2sim.load(out)
    model = twin.model()
    mx = mjx.put_model(model)
    dx = mjx.put_data(model, mujoco.MjData(model))
    step = jax.jit(mjx.step)
    for _ in range(100):  # 0.2 s
        dx = step(mx, dx)
    qpos = np.asarray(dx.qpos)
    assert np.isfinite(qpos).all()
    for obj in twin.objects:
        adr = model.jnt_qposadr[model.body(obj.name).jntadr[0]]
        assert np.linalg.norm(qpos[adr:adr + 3] - obj.T_world_body[:3, 3]) < 0.005, obj.name


def test_a_part_carries_its_joint_into_the_twin(articulated_build):
    twin = real2sim.load(articulated_build)
    parts = [o for o in twin.objects if o.parent is not None]
    assert parts and all(o.joint is not None for o in parts)
    model = twin.model()
    for part in parts:
        joint = model.joint(part.joint_name)
        assert model.qpos0[joint.qposadr[0]] == pytest.approx(part.joint.value, rel=1e-5)
        np.testing.assert_allclose(joint.range, part.joint.range, rtol=1e-5)
