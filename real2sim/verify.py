"""MuJoCo checks of a built scene: initial interpenetration, 2 s stability, warnings, preview."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from real2sim.config import VerifyConfig
from real2sim.mujoco_setup import load_mujoco as _mujoco
from real2sim.records import BodyStability, StabilityResult


def free_bodies(model) -> dict[str, int]:
    """name → qpos address of every body with a free joint."""
    mujoco = _mujoco()
    out = {}
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.jnt_bodyid[j])] = int(model.jnt_qposadr[j])
    return out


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
    return StabilityResult(all(o.stable for o in objects.values()) and not warnings, config.duration, warnings,
                           max(initial_pen.values(), default=0.0), objects)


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
