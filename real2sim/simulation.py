"""A built scene simulated in real time in a background thread, with spring pushes (no viewer).

The preview shows its poses in the browser; any other front end (a test, a script, a notebook) can
drive it the same way: play / pause / reset / push, and a callback with every body's pose.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from real2sim.errors import Real2SimError

STREAM_HZ = 60.0
PUSH_STIFFNESS = 60.0  # N/m per kg of the pushed body: the handle pulls like a spring ...
PUSH_DAMPING = 8.0  # ... with damping, so a drag never launches the object

Poses = dict[str, tuple[np.ndarray, np.ndarray]]
"""body name → (position (3,) [m], orientation quaternion (4,) wxyz), world frame."""


class SceneSimulation:
    """MuJoCo stepping `scene_xml` at wall-clock speed while playing, STREAM_HZ pose callbacks.

    Args:
        scene_xml: the build's scene.xml.
        bodies: names of the bodies to report and allow pushing (those the model lacks are ignored).
        on_poses: called from the simulation thread with (poses, simulated time [s]) after each
            frame while playing, and after reset.
    """

    def __init__(self, scene_xml: Path, bodies: list[str], on_poses: Callable[[Poses, float], None] | None = None):
        from real2sim.mujoco_setup import load_mujoco

        self._mujoco = mujoco = load_mujoco()
        try:
            self.model = mujoco.MjModel.from_xml_path(str(scene_xml))
        except ValueError as exc:
            raise Real2SimError(f"{scene_xml}: MuJoCo cannot load it ({str(exc).splitlines()[0]})") from None
        self.data = mujoco.MjData(self.model)
        self.body_ids = {name: body for name in bodies
                         if (body := mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)) >= 0}
        self.on_poses = on_poses
        self.running = False
        self.updates = 0
        """Pose callbacks made so far."""
        self._push_target: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="real2sim-sim", daemon=True)
        self._thread.start()

    def play(self) -> None:
        self.running = True

    def pause(self) -> None:
        self.running = False

    def reset(self) -> None:
        """Back to the initial state, paused, pushes released."""
        with self._lock:
            self._mujoco.mj_resetData(self.model, self.data)
            self._mujoco.mj_forward(self.model, self.data)
            self._push_target.clear()
        self.running = False
        self._report()

    def joint_limits(self, name: str) -> tuple[float, float] | None:
        """(low, high) [rad | m] of the hinge or slide part `name` moves on (None: it has none)."""
        joint = self._mujoco.mj_name2id(self.model, self._mujoco.mjtObj.mjOBJ_JOINT, f"{name}_joint")
        return None if joint < 0 else (float(self.model.jnt_range[joint, 0]), float(self.model.jnt_range[joint, 1]))

    def set_joint(self, name: str, value: float) -> None:
        """Move part `name` to `value` [rad | m] on its joint (clipped to the range), at rest there; the
        joint's friction holds it while the simulation plays."""
        mujoco = self._mujoco
        joint = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_joint")
        if joint < 0:
            raise Real2SimError(f"{name}: no hinge or slide joint named {name}_joint in this scene")
        low, high = self.model.jnt_range[joint]
        with self._lock:
            self.data.qpos[self.model.jnt_qposadr[joint]] = float(np.clip(value, low, high))
            self.data.qvel[self.model.jnt_dofadr[joint]] = 0.0
            mujoco.mj_forward(self.model, self.data)
        self._report()

    def push(self, name: str, target: np.ndarray | None) -> None:
        """Pull body `name` towards a world point [m] with a damped spring (None releases it)."""
        if target is None:
            self._push_target.pop(name, None)
        else:
            self._push_target[name] = np.asarray(target, float)

    def poses(self) -> Poses:
        return {name: (self.data.xpos[body].copy(), self.data.xquat[body].copy())
                for name, body in self.body_ids.items()}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def _apply_pushes(self) -> None:
        self.data.xfrc_applied[:] = 0
        for name, target in list(self._push_target.items()):
            body = self.body_ids.get(name)
            if body is None:
                continue
            mass = float(self.model.body_subtreemass[body])
            velocity = np.zeros(6)
            self._mujoco.mj_objectVelocity(self.model, self.data, self._mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
            force = mass * (PUSH_STIFFNESS * (target - self.data.xipos[body]) - PUSH_DAMPING * velocity[3:])
            self.data.xfrc_applied[body, :3] = force

    def _report(self) -> None:
        if self.on_poses is not None:
            self.on_poses(self.poses(), float(self.data.time))
        self.updates += 1

    def _run(self) -> None:
        period = 1.0 / STREAM_HZ
        steps = max(1, int(round(period / self.model.opt.timestep)))
        next_frame = time.perf_counter()
        while not self._stop.is_set():
            if self.running:
                with self._lock:
                    for _ in range(steps):
                        self._apply_pushes()
                        self._mujoco.mj_step(self.model, self.data)
                self._report()
            next_frame += period
            delay = next_frame - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                next_frame = time.perf_counter()
