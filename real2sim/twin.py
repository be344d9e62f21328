"""The twin as a library: `real2sim.load(out_dir)` for policy-learning code.

    import real2sim
    twin = real2sim.load("out/example")
    spec = twin.attach_robot("panda.xml", pos=(-0.5, 0, 0))
    model = spec.compile()

Everything is read from the build folder through its manifest; the folder is never written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from real2sim.errors import Real2SimError
from real2sim.manifest import Joint, Manifest, ManifestError, ObjectRecord, Report
from real2sim.mujoco_setup import load_mujoco


@dataclasses.dataclass(frozen=True)
class TwinObject:
    """One object or part of a twin (body frame = the manifest's; SI units).

    Attributes:
        name: MJCF body / USD prim name; id: the capture's obj_id; key: its instance key.
        mass [kg]; T_world_body: (4, 4) pose as written; static: held in place; parent: the parent
        object's key for a part, else None; joint: the hinge or slide a part moves on (parent body
        frame), None for a root or a welded part; joint_name: its MJCF joint's name ("<name>_joint").
        hulls: absolute paths of its collision meshes (body frame); collision: how they were made.
        stable: whether it settled in the build's 2 s check (None when the build has no report).
        record: the full manifest entry (scale, inertia, sim3_cam, hypotheses, …).
    """

    name: str
    id: int
    key: str
    mass: float
    T_world_body: np.ndarray
    static: bool
    parent: str | None
    hulls: tuple[Path, ...]
    collision: dict
    stable: bool | None
    record: ObjectRecord
    joint: Joint | None = None

    @property
    def joint_name(self) -> str | None:
        return f"{self.name}_joint" if self.joint is not None else None


class Twin:
    """A built digital twin: its objects and fresh MuJoCo specs of its scene.

    Args:
        out_dir: a `real2sim build` output folder (with --format mjcf).

    Raises:
        ManifestError: the folder is not a build, or its manifest is malformed.
        Real2SimError: the build has no MJCF scene.
    """

    def __init__(self, out_dir: Path | str):
        self.root = Path(out_dir).resolve()
        self.manifest = Manifest.load(self.root)
        self.report = Report.load(self.root) if (self.root / "report.json").is_file() else None
        self.scene_xml = self.root / "scene.xml"
        if not self.scene_xml.is_file():
            raise Real2SimError(f"{self.scene_xml}: not found (build with --format mjcf to simulate the twin)")
        stable = {name: o.stable for name, o in self.report.objects.items()} if self.report else {}
        self.objects = [
            TwinObject(o.name, o.id, o.key, o.mass, o.T_world_body, o.static, o.parent,
                       tuple(self.root / h for h in o.hulls), o.collision, stable.get(o.name), o, o.joint)
            for o in self.manifest.objects
        ]

    def __repr__(self) -> str:
        return f"Twin({str(self.root)!r}, objects={[o.name for o in self.objects]})"

    def object(self, name: str) -> TwinObject:
        """The object called `name` (KeyError listing the names there are)."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(f"{self.root}: no object {name!r} (objects: {', '.join(o.name for o in self.objects)})")

    def spec(self):
        """A fresh mujoco.MjSpec of scene.xml (edit it freely; the files are not touched)."""
        return load_mujoco().MjSpec.from_file(str(self.scene_xml))

    def model(self):
        """The compiled mujoco.MjModel of the scene."""
        return self.spec().compile()

    def attach_robot(self, robot, pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0), prefix: str = "robot/"):
        """The scene with a robot attached at a world pose, as a new mujoco.MjSpec.

        Args:
            robot: an MJCF file path or a mujoco.MjSpec (a MuJoCo Menagerie model works as is: its
                names, default classes and assets are prefixed, so nothing clashes with the twin's).
            pos: (3,) where the robot's base frame goes [m], world frame (the support top is z = 0,
                the ground plane is under the support).
            quat: (4,) its orientation (w, x, y, z).
            prefix: prepended to every name of the robot (non-empty: MuJoCo cannot save a model
                whose attached names are not prefixed).
        """
        mujoco = load_mujoco()
        if not prefix:
            raise Real2SimError("attach_robot: prefix must not be empty (the robot's names would clash)")
        if isinstance(robot, mujoco.MjSpec):
            robot_spec = robot.copy()
        else:
            path = Path(robot)
            if not path.is_file():
                raise Real2SimError(f"{path}: robot MJCF not found")
            try:
                robot_spec = mujoco.MjSpec.from_file(str(path))
            except ValueError as exc:
                raise Real2SimError(f"{path}: MuJoCo cannot read it ({str(exc).splitlines()[0]})") from None
        spec = self.spec()
        frame = spec.worldbody.add_frame(pos=np.asarray(pos, float), quat=np.asarray(quat, float))
        spec.attach(robot_spec, prefix=prefix, frame=frame)
        return spec

    def randomize(self, rng: np.random.Generator, mass: float = 0.0, friction: float = 0.0,
                  pose_noise: tuple[float, float] = (0.0, 0.0), spec=None):
        """A domain-randomised copy of the scene as a new mujoco.MjSpec (the twin on disk is untouched).

        Args:
            rng: the random generator (same seed, same copy).
            mass: each object's mass and inertia scale by a factor drawn from [1 − mass, 1 + mass].
            friction: each object's sliding friction scales by a factor from [1 − friction, 1 + friction].
            pose_noise: (xy [m], yaw [rad]): each free object moves by a uniform offset in ±xy and
                turns about z by ±yaw (parts move with their object; static objects stay).
            spec: randomise a copy of this spec (e.g. one with a robot attached) instead of a fresh
                one; the spec passed in is not changed.
        """
        for name, value in (("mass", mass), ("friction", friction)):
            if not 0.0 <= value < 1.0:
                raise Real2SimError(f"randomize: {name} must be in [0, 1), got {value}")
        mujoco = load_mujoco()
        spec = self.spec() if spec is None else spec.copy()
        for obj in self.objects:
            body = spec.body(obj.name)
            if body is None:
                continue
            k = rng.uniform(1 - mass, 1 + mass)
            body.mass = body.mass * k
            body.fullinertia = np.asarray(body.fullinertia) * k
            body.inertia = np.asarray(body.inertia) * k
            f = rng.uniform(1 - friction, 1 + friction)
            for geom in body.geoms:
                if geom.name.startswith(f"{obj.name}_collision"):
                    geom.friction = np.asarray(geom.friction) * np.array([f, 1.0, 1.0])
            if obj.static or obj.parent is not None:
                continue
            xy, yaw = pose_noise
            body.pos = np.asarray(body.pos) + np.append(rng.uniform(-xy, xy, 2), 0.0)
            half = rng.uniform(-yaw, yaw) / 2
            turn = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, turn, np.asarray(body.quat, float))
            body.quat = quat
        return spec


def load(out_dir: Path | str) -> Twin:
    """The twin built into out_dir (ManifestError naming the folder when it is not a build)."""
    return Twin(out_dir)


__all__ = ["ManifestError", "Twin", "TwinObject", "load"]
