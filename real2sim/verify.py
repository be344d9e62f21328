"""MuJoCo checks of a built scene: initial interpenetration, 2 s stability, warnings, preview."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from real2sim.config import VerifyConfig
from real2sim.mujoco_setup import load_mujoco as _mujoco
from real2sim.records import BodyStability, JointSweep, StabilityResult


def free_bodies(model) -> dict[str, int]:
    """name → qpos address of every body with a free joint."""
    mujoco = _mujoco()
    out = {}
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.jnt_bodyid[j])] = int(model.jnt_qposadr[j])
    return out


def part_joints(model) -> dict[str, int]:
    """part body name → id of the hinge or slide joint it moves on."""
    mujoco = _mujoco()
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.jnt_bodyid[j]): j
            for j in range(model.njnt) if int(model.jnt_type[j]) in kinds}


def _pose(data, body: int) -> np.ndarray:
    return np.concatenate([data.xpos[body], data.xquat[body]])


def penetrations(model, data) -> list[tuple[str, str, float, np.ndarray]]:
    """Contacts with negative distance: (root body 1, root body 2, depth [m], normal (3,)).

    A welded part's contacts count for the free root body it is nested in.
    """
    mujoco = _mujoco()
    out = []
    for i in range(data.ncon):
        c = data.contact[i]
        if c.dist >= 0:
            continue
        r1, r2 = (int(model.body_rootid[model.geom_bodyid[g]]) for g in (c.geom1, c.geom2))
        b1 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, r1) or "world"
        b2 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, r2) or "world"
        out.append((b1, b2, float(-c.dist), np.array(c.frame[:3])))
    return out


def resolve_interpenetration(xml_path: Path, max_penetration: float, iterations: int = 200) -> dict[str, np.ndarray]:
    """Push overlapping free bodies apart horizontally and lift bodies out of the support.

    Returns:
        body name → (3,) world translation to add to its initial position [m].
    """
    mujoco = _mujoco()
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    data = mujoco.MjData(model)
    bodies = free_bodies(model)
    start = {n: data.qpos[a : a + 3].copy() for n, a in bodies.items()}
    target = 0.5 * max_penetration
    for _ in range(iterations):
        mujoco.mj_forward(model, data)
        moved = False
        worst: dict[tuple[str, str], tuple[float, np.ndarray]] = {}
        for b1, b2, depth, normal in penetrations(model, data):
            if depth <= target:
                continue
            pair = (b1, b2)
            if pair not in worst or depth > worst[pair][0]:
                worst[pair] = (depth, normal)
        for (b1, b2), (depth, normal) in worst.items():
            push = depth - target + 1e-4
            if b1 in bodies and b2 in bodies:
                horizontal = np.array([normal[0], normal[1], 0.0])
                if np.linalg.norm(horizontal) < 1e-6:
                    horizontal = data.qpos[bodies[b2] : bodies[b2] + 3] - data.qpos[bodies[b1] : bodies[b1] + 3]
                    horizontal[2] = 0.0
                horizontal /= np.linalg.norm(horizontal) + 1e-12
                # contact normal points from geom1 to geom2
                data.qpos[bodies[b1] : bodies[b1] + 3] -= 0.5 * push * horizontal
                data.qpos[bodies[b2] : bodies[b2] + 3] += 0.5 * push * horizontal
                moved = True
            else:
                body = b1 if b1 in bodies else b2 if b2 in bodies else None
                if body is not None:
                    data.qpos[bodies[body] + 2] += push
                    moved = True
        if not moved:
            break
    return {n: data.qpos[a : a + 3] - start[n] for n, a in bodies.items()}


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    dot = abs(float(np.dot(q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2))))
    return float(np.degrees(2 * np.arccos(min(1.0, dot))))


def check_stability(xml_path: Path, config: VerifyConfig) -> StabilityResult:
    """Simulate config.duration seconds from the initial state."""
    mujoco = _mujoco()
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    initial_pen: dict[str, float] = {}
    for b1, b2, depth, _ in penetrations(model, data):
        for b in (b1, b2):
            initial_pen[b] = max(initial_pen.get(b, 0.0), depth)
    bodies = free_bodies(model)
    start = {n: data.qpos[a : a + 7].copy() for n, a in bodies.items()}
    parts = {name: int(model.jnt_bodyid[j]) for name, j in part_joints(model).items()}
    part_start = {name: _pose(data, b) for name, b in parts.items()}
    steps = int(round(config.duration / model.opt.timestep))
    for _ in range(steps):
        mujoco.mj_step(model, data)
    warnings = {}
    for name, value in mujoco.mjtWarning.__members__.items():
        if name == "mjNWARNING":
            continue
        count = int(data.warning[int(value)].number)
        if count:
            warnings[name] = count
    objects = {}
    for name, adr in bodies.items():
        q = data.qpos[adr : adr + 7]
        ok_values = bool(np.all(np.isfinite(q)))
        drift = float(np.linalg.norm(q[:3] - start[name][:3])) if ok_values else float("inf")
        rot = _angle_between(q[3:], start[name][3:]) if ok_values else float("inf")
        pen = initial_pen.get(name, 0.0)
        stable = drift <= config.max_drift and rot <= config.max_rotation_deg and pen <= config.max_penetration
        objects[name] = BodyStability(drift, rot, pen, stable)
    for name, body in parts.items():  # a part on a joint: where it went, root motion included
        pose = _pose(data, body)
        ok_values = bool(np.all(np.isfinite(pose)))
        drift = float(np.linalg.norm(pose[:3] - part_start[name][:3])) if ok_values else float("inf")
        rot = _angle_between(pose[3:], part_start[name][3:]) if ok_values else float("inf")
        objects[name] = BodyStability(drift, rot, 0.0, drift <= config.max_drift and rot <= config.max_rotation_deg)
    return StabilityResult(all(o.stable for o in objects.values()) and not warnings, config.duration, warnings,
                           max(initial_pen.values(), default=0.0), objects)


def _collision_geoms(model, body: int) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


def _worst_overlap(model, data, part_geoms: list[int], parent_geoms: list[int]) -> float:
    """The deepest overlap of the part's collision geoms with its parent's at the current qpos [m]."""
    mujoco = _mujoco()
    mujoco.mj_kinematics(model, data)
    worst = 0.0
    for g1 in part_geoms:
        for g2 in parent_geoms:
            worst = max(worst, -mujoco.mj_geomDistance(model, data, g1, g2, 0.01, None))
    return worst


def sweep_joints(xml_path: Path, config: VerifyConfig, samples: int = 25,
                 sweep_s: float = 2.0) -> dict[str, JointSweep]:
    """Each part's joint through its range: its overlap with its parent at `samples` values
    (kinematically), and its object's root while a servo drives the joint from where it was seen to
    closed → open → back over `sweep_s` seconds of simulation (everything else free)."""
    mujoco = _mujoco()
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    data = mujoco.MjData(model)
    free = free_bodies(model)
    out = {}
    for name, j in part_joints(model).items():
        part = int(model.jnt_bodyid[j])
        adr, dof = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        low, high = (float(v) for v in model.jnt_range[j])
        value = float(model.qpos0[adr])
        geoms = _collision_geoms(model, part), _collision_geoms(model, int(model.body_parentid[part]))
        worst = 0.0
        for q in np.linspace(low, high, samples):
            mujoco.mj_resetData(model, data)
            data.qpos[adr] = q
            worst = max(worst, _worst_overlap(model, data, *geoms))
        root = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.body_rootid[part])
        drift, rotation = _driven_root_motion(model, data, adr, dof, (value, low, high, value), sweep_s,
                                              free.get(root))
        out[name] = JointSweep(worst, drift, rotation, worst <= config.max_penetration,
                               drift <= config.max_drift and rotation <= config.max_rotation_deg)
    return out


def _driven_root_motion(model, data, adr: int, dof: int, waypoints: tuple[float, ...], duration: float,
                        root_adr: int | None) -> tuple[float, float]:
    """(largest root displacement [m], rotation [deg]) while a stiff joint servo (5 Hz, critically
    damped) pulls the joint along the waypoints; contacts with anything else push back as they would
    on a hand opening it."""
    mujoco = _mujoco()
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    if root_adr is None:  # a static object: held in place by construction
        return 0.0, 0.0
    start = data.qpos[root_adr : root_adr + 7].copy()
    steps = max(2, int(round(duration / model.opt.timestep)))
    times = np.linspace(0.0, 1.0, len(waypoints))
    inertia = 1.0 / max(float(model.dof_invweight0[dof]), 1e-12)  # the joint's effective inertia
    omega = 2 * np.pi * 5.0
    drift = rotation = 0.0
    for i in range(steps):
        target = float(np.interp((i + 1) / steps, times, waypoints))
        data.qfrc_applied[dof] = inertia * (omega**2 * (target - data.qpos[adr]) - 2 * omega * data.qvel[dof])
        mujoco.mj_step(model, data)
        now = data.qpos[root_adr : root_adr + 7]
        if not np.all(np.isfinite(now)):
            return float("inf"), float("inf")
        drift = max(drift, float(np.linalg.norm(now[:3] - start[:3])))
        rotation = max(rotation, _angle_between(now[3:], start[3:]))
    data.qfrc_applied[dof] = 0.0
    return drift, rotation


def render_preview(xml_path: Path, out_png: Path, camera: str | None, reference_rgb: np.ndarray | None,
                   width: int = 640, height: int = 480) -> None:
    """preview.png: the input RGB (when given) beside a MuJoCo render from the same camera."""
    mujoco = _mujoco()
    from PIL import Image

    model = mujoco.MjModel.from_xml_path(str(xml_path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    if reference_rgb is not None:
        height, width = reference_rgb.shape[:2]
    # The offscreen framebuffer is bounded (visual/global offwidth x offheight): a wider capture is
    # rendered, and shown, scaled down to fit, with the camera's field of view unchanged.
    fit = min(1.0, model.vis.global_.offwidth / width, model.vis.global_.offheight / height)
    if fit < 1.0:
        width, height = max(1, int(width * fit)), max(1, int(height * fit))
        if reference_rgb is not None:
            resized = Image.fromarray(reference_rgb[..., :3]).resize((width, height), Image.Resampling.LANCZOS)
            reference_rgb = np.asarray(resized)
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        if camera is not None:
            renderer.update_scene(data, camera=camera)
        else:
            renderer.update_scene(data)
        image = renderer.render()
    if reference_rgb is not None:
        image = np.concatenate([reference_rgb[..., :3], image], axis=1)
    Image.fromarray(image).save(out_png)
