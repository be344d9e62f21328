"""Scene composition: a main object and distractors dropped onto the table and settled in MuJoCo.

Objects are dropped a few millimetres above the table at non-overlapping footprints, then simulated
until at rest; their resting poses are the ground truth. An object that ends off the table or out of
contact is removed, so nothing floats; contacts deeper than 1 mm reject the layout.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from real2sim.synth.articulated import ASSEMBLIES, Part
from real2sim.synth.library import SynthModel, load_user_meshes, make_model, user_model
from real2sim.synth.spec import SynthSpec

MAX_PENETRATION = 0.001  # m


@dataclasses.dataclass
class Instance:
    """One object or part of a scene: its model and its resting pose (model → world)."""

    obj_id: int
    name: str
    model: SynthModel
    T_world_obj: np.ndarray
    role: str  # "main", "distractor" or "part"
    parent: int | None = None  # obj_id of the parent part
    joint: dict | None = None


@dataclasses.dataclass
class _Item:
    """A rigid group dropped as one body: one object, or an articulated assembly at fixed joint values."""

    name: str
    role: str
    parts: list[Part]
    T_world_item: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))

    def vertices(self) -> np.ndarray:
        return np.vstack([trimesh.transform_points(p.model.mesh.vertices, p.T_assembly_part) for p in self.parts])


def _uniform(rng, lo_hi) -> float:
    return float(rng.uniform(*lo_hi))


class ModelSource:
    """Draws models: procedural families, or the spec's user meshes with their probability."""

    def __init__(self, spec: SynthSpec):
        self.spec = spec
        self.user = load_user_meshes(spec.user_meshes) if spec.user_meshes else []

    def draw(self, rng: np.random.Generator, families: tuple[str, ...], size: float) -> SynthModel:
        if self.user and rng.uniform() < self.spec.user_mesh_probability:
            name, mesh = self.user[int(rng.integers(len(self.user)))]
            return user_model(name, mesh, rng, size)
        return make_model(str(rng.choice(families)), rng, size)


def _orientation(rng: np.random.Generator, upright_probability: float) -> np.ndarray:
    if rng.uniform() < upright_probability:
        return Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    return Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()


def _place(item: _Item, R: np.ndarray, xy: np.ndarray, lift: float) -> None:
    T = np.eye(4)
    T[:3, :3] = R
    v = item.vertices() @ R.T
    T[:3, 3] = [xy[0], xy[1], lift - v[:, 2].min()]
    item.T_world_item = T


def _footprint(item: _Item, R: np.ndarray) -> float:
    v = item.vertices() @ R.T
    return float(np.linalg.norm(v[:, :2] - v[:, :2].mean(axis=0), axis=1).max())


def compose(spec: SynthSpec, rng: np.random.Generator, source: ModelSource) -> list[_Item]:
    """Sample the main object (or assembly) and distractors at free footprints on the table."""
    items: list[_Item] = []
    if rng.uniform() < spec.main.articulated_probability:
        kind = str(rng.choice(spec.main.articulated))
        parts = ASSEMBLIES[kind](rng, _uniform(rng, spec.main.articulated_size))
        main = _Item(kind, "main", parts)
        R_main = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    else:
        model = source.draw(rng, spec.main.families, _uniform(rng, spec.main.size))
        main = _Item(model.family, "main", [Part(model.family, model, np.eye(4))])
        R_main = _orientation(rng, spec.upright_probability)
    _place(main, R_main, rng.uniform(-0.02, 0.02, 2), 0.002)
    items.append(main)
    circles = [(main.T_world_item[:2, 3], _footprint(main, R_main))]
    half_table = spec.support_size[0] / 2 - 0.05
    for _k in range(int(rng.integers(spec.distractors.count[0], spec.distractors.count[1] + 1))):
        model = source.draw(rng, spec.distractors.families, _uniform(rng, spec.distractors.size))
        item = _Item(model.family, "distractor", [Part(model.family, model, np.eye(4))])
        R = _orientation(rng, spec.upright_probability)
        radius = _footprint(item, R)
        for _ in range(40):
            angle = rng.uniform(0, 2 * np.pi)
            dist = circles[0][1] + radius + _uniform(rng, spec.distractors.gap)
            xy = circles[0][0] + dist * np.array([np.cos(angle), np.sin(angle)])
            if np.abs(xy).max() + radius > half_table:
                continue
            if all(np.linalg.norm(xy - c) > r + radius + 0.003 for c, r in circles):
                _place(item, R, xy, 0.002 + rng.uniform(0, 0.01))
                items.append(item)
                circles.append((xy, radius))
                break
    return items


def _mjcf(items: list[_Item], table_half: float) -> str:
    assets, bodies = [], []
    for i, item in enumerate(items):
        geoms = []
        for j, part in enumerate(item.parts):
            hull = trimesh.transform_points(part.model.mesh.vertices, part.T_assembly_part)
            hull = trimesh.convex.convex_hull(hull).vertices
            assets.append(f'<mesh name="m{i}_{j}" vertex="{" ".join(f"{x:.6f}" for x in hull.reshape(-1))}"/>')
            geoms.append(f'<geom type="mesh" mesh="m{i}_{j}"/>')
        T = item.T_world_item
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
        bodies.append(f'<body name="b{i}" pos="{T[0, 3]:.6f} {T[1, 3]:.6f} {T[2, 3]:.6f}" '
                      f'quat="{q[3]:.8f} {q[0]:.8f} {q[1]:.8f} {q[2]:.8f}"><freejoint/>{"".join(geoms)}</body>')
    return f"""<mujoco>
  <option timestep="0.002" noslip_iterations="2"/>
  <default><geom density="400" friction="0.9 0.02 0.002" condim="6" solref="0.004 1"/></default>
  <asset>{''.join(assets)}</asset>
  <worldbody>
    <geom name="table" type="box" size="{table_half} {table_half} 0.02" pos="0 0 -0.02"/>
    {''.join(bodies)}
  </worldbody>
</mujoco>"""


def settle(items: list[_Item], table_size: float, max_time: float = 3.0) -> tuple[list[_Item], float]:
    """Simulate until at rest; returns the items still on the table and the deepest contact [m]."""
    from real2sim.mujoco_setup import load_mujoco

    mujoco = load_mujoco()
    model = mujoco.MjModel.from_xml_string(_mjcf(items, table_size / 2))
    data = mujoco.MjData(model)
    steps_at_rest = 0
    while data.time < max_time:
        mujoco.mj_step(model, data)
        if data.time > 0.3 and np.abs(data.qvel).max() < 0.005:
            steps_at_rest += 1
            if steps_at_rest > 50:
                break
        else:
            steps_at_rest = 0
    touching = set()
    deepest = 0.0
    for c in data.contact[: data.ncon]:
        deepest = max(deepest, -float(c.dist))
        for g in (c.geom1, c.geom2):
            touching.add(int(model.geom_bodyid[g]))
    kept = []
    for i, item in enumerate(items):
        body = model.body(f"b{i}").id
        T = np.eye(4)
        T[:3, :3] = data.xmat[body].reshape(3, 3)
        T[:3, 3] = data.xpos[body]
        item.T_world_item = T
        on_table = np.abs(T[:2, 3]).max() < table_size / 2 and T[2, 3] > -0.01
        if on_table and body in touching:
            kept.append(item)
    return kept, deepest


def make_layout(spec: SynthSpec, rng: np.random.Generator, source: ModelSource, support_size: float,
                first_obj_id: int, attempts: int = 6) -> list[Instance]:
    """Compose and settle a scene; the instances (objects and parts) with their GT poses."""
    for _ in range(attempts):
        items = compose(spec, rng, source)
        kept, deepest = settle(items, support_size)
        if deepest > MAX_PENETRATION or not kept or kept[0].role != "main":
            continue
        if len(kept) < len(items):  # something fell off: settle again without it
            kept, deepest = settle(kept, support_size)
            if deepest > MAX_PENETRATION or not kept or kept[0].role != "main":
                continue
        return _instances(kept, first_obj_id)
    from real2sim.errors import SpecError

    raise SpecError(f"no stable layout in {attempts} attempts (too many or too large objects for the table?)")


def _instances(items: list[_Item], first_obj_id: int) -> list[Instance]:
    out: list[Instance] = []
    names: dict[str, int] = {}
    obj_id = first_obj_id
    for item in items:
        ids: list[int] = []
        for part in item.parts:
            base = item.name if part.parent is None else f"{item.name}_{part.name}"
            names[base] = names.get(base, 0) + 1
            name = base if names[base] == 1 else f"{base}_{names[base]}"
            parent = ids[part.parent] if part.parent is not None else None
            role = item.role if len(item.parts) == 1 else ("part" if parent is not None else item.role)
            out.append(Instance(obj_id, name, part.model, item.T_world_item @ part.T_assembly_part, role, parent,
                                part.joint))
            ids.append(obj_id)
            obj_id += 1
    return out
