"""Build the bundled capture, stand a Franka Panda beside its table and push one object.

    python examples/push_with_panda.py [--out out/example] [--object soup_can]

The arm is the Franka Panda MJCF that gymnasium-robotics ships (its kitchen environment's
`franka_assets`: meshes, position actuators); `pip install gymnasium-robotics` if it is missing.
The controller is scripted: damped least-squares inverse kinematics drives the fingertips, pointing
down, behind the object, down to its middle, then through it along the line from the robot.
Prints how far the object moved and the deepest penetration seen.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np

import real2sim
from real2sim.mujoco_setup import load_mujoco

mujoco = load_mujoco()  # MuJoCo's warnings to the `real2sim.mujoco` logger, not to MUJOCO_LOG.TXT

REPO = Path(__file__).resolve().parent.parent
CAPTURE = REPO / "examples" / "tabletop_capture" / "test" / "000001"
READY = np.array([0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.785])  # arm joints [rad]: elbow up, hand down
ARM = [f"robot/robot:panda0_joint{i}" for i in range(1, 8)]


def panda() -> mujoco.MjSpec:
    """The Franka Panda of gymnasium-robotics as one MjSpec (its files are include fragments)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("the Panda model comes from gymnasium-robotics: pip install gymnasium-robotics")
    root = Path(spec.submodule_search_locations[0]) / "envs" / "assets" / "kitchen_franka" / "franka_assets"
    robot = mujoco.MjSpec.from_string(
        f'<mujoco model="panda"><include file="{root}/assets.xml"/><compiler meshdir="{root}/meshes"/>'
        f'<worldbody><include file="{root}/chain.xml"/></worldbody><include file="{root}/actuator.xml"/>'
        "</mujoco>")
    robot.nuser_actuator = -1  # its actuators carry no user data; the scene's default then agrees
    return robot


def build(out: Path) -> None:
    """The bundled capture's twin in `out` (an earlier build there is reused)."""
    if (out / "manifest.json").is_file():
        return
    from real2sim.config import BuildConfig
    from real2sim.pipeline import build as build_twin

    build_twin(BuildConfig(capture=CAPTURE, out=out, preview_image=False))


class Pusher:
    """Fingertip position + hand-down orientation control of the attached Panda (position actuators)."""

    def __init__(self, model, data):
        self.model, self.data = model, data
        self.dofs = [model.joint(j).dofadr[0] for j in ARM]
        self.qpos = [model.joint(j).qposadr[0] for j in ARM]
        self.actuators = [model.actuator(f"robot/panda0_joint{i}").id for i in range(1, 8)]
        self.fingers = [model.body("robot/panda0_leftfinger").id, model.body("robot/panda0_rightfinger").id]
        self.hand = model.body("robot/panda0_link7").id

    def tip(self) -> np.ndarray:
        return self.data.xpos[self.fingers].mean(axis=0)

    def command(self, target: np.ndarray, gain: float = 0.5, damping: float = 0.05) -> None:
        """Arm joint targets one damped least-squares step towards the fingertip target [m]."""
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jac(self.model, self.data, jacp, jacr, self.tip(), self.fingers[0])
        z_hand = self.data.xmat[self.hand].reshape(3, 3)[:, 2]
        error = np.concatenate([target - self.tip(), np.cross(z_hand, [0.0, 0.0, -1.0])])
        J = np.vstack([jacp, jacr])[:, self.dofs]
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), gain * error)
        self.data.ctrl[self.actuators] = self.data.qpos[self.qpos] + dq


def push(out: Path, name: str | None = None, seconds_per_leg: float = 1.5) -> dict:
    """Attach the Panda beside the support, push object `name` (default: the first free one).

    Returns:
        {"object", "moved" [m], "along_push" (cosine between its displacement and the push
        direction), "max_penetration" [m], "tip_error" [m] at the end of each leg}.
    """
    twin = real2sim.load(out)
    obj = twin.object(name) if name else next(o for o in twin.objects if not o.static and o.parent is None)
    support_min = np.asarray(twin.manifest.support["min_xy"])
    start = obj.T_world_body[:3, 3].copy()
    base = np.array([support_min[0] - 0.12, start[1], -0.04])  # on the floor, just off the table's edge
    direction = np.append(start[:2] - base[:2], 0.0)
    direction /= np.linalg.norm(direction)
    yaw = np.arctan2(direction[1], direction[0])
    spec = twin.attach_robot(panda(), pos=base, quat=(np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)))
    model = spec.compile()
    data = mujoco.MjData(model)
    for joint, q in zip(ARM, READY):
        data.qpos[model.joint(joint).qposadr[0]] = q
    mujoco.mj_forward(model, data)
    arm = Pusher(model, data)
    data.ctrl[arm.actuators] = READY
    half_height = max(0.02, 0.5 * start[2])
    behind = start - 0.12 * direction
    legs = [behind + [0, 0, 0.25], np.append(behind[:2], half_height), np.append(start[:2] + 0.06 * direction[:2],
                                                                                  half_height)]
    body = model.body(obj.name).id
    robot_bodies = {model.body(b.name).id for b in spec.bodies if b.name.startswith("robot/")}
    deepest, errors = 0.0, []
    steps = int(seconds_per_leg / model.opt.timestep)
    tip = arm.tip()
    for leg in legs:
        for k in range(steps):
            if k % 10 == 0:  # 50 Hz control: a straight line from where the leg began
                arm.command(tip + (leg - tip) * min(1.0, (k + 10) / (0.8 * steps)))
            mujoco.mj_step(model, data)
            for c in data.contact[:data.ncon]:
                bodies = {model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]}
                if bodies & (robot_bodies | {body}):
                    deepest = max(deepest, -c.dist)
        tip = arm.tip()
        errors.append(float(np.linalg.norm(tip - leg)))
    displacement = data.xpos[body] - start
    moved = float(np.linalg.norm(displacement))
    along = float(displacement @ direction / moved) if moved > 0 else 0.0
    return {"object": obj.name, "moved": moved, "along_push": along, "max_penetration": deepest, "tip_error": errors}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "example")
    parser.add_argument("--object", default=None)
    args = parser.parse_args()
    build(args.out)
    result = push(args.out, args.object)
    print(f"pushed {result['object']}: moved {100 * result['moved']:.1f} cm, deepest penetration "
          f"{1000 * result['max_penetration']:.1f} mm, fingertip error per leg "
          f"{', '.join(f'{1000 * e:.0f} mm' for e in result['tip_error'])}")


if __name__ == "__main__":
    main()
