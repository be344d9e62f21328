"""The in-memory scene description that both exporters read."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import trimesh

from real2sim.manifest import Joint
from real2sim.records import MassProperties, TexturedMesh


def template_path(*parts: str) -> Path:
    """A file of the scene templates: the package real2sim.templates (the repository's templates/
    folder, installed into a wheel or mapped in place by an editable install)."""
    from importlib.resources import files

    try:
        root = Path(str(files("real2sim.templates")))
    except ModuleNotFoundError:  # a source checkout on PYTHONPATH, not installed
        root = Path(__file__).resolve().parent.parent / "templates"
    path = root.joinpath(*parts)
    if not path.is_file():
        from real2sim.errors import ExportError

        raise ExportError(f"{path}: template not found")
    return path


@dataclasses.dataclass
class SceneObject:
    """One built object or part.

    Attributes:
        key: capture key (obj_id, or obj_id_k for repeated instances).
        id: the capture's object id.
        name: sanitised unique name (files, XML, USD prims).
        T_world_body: (4, 4) rigid body pose in the world frame [m].
        visual: textured watertight mesh in the body frame [m].
        hulls: convex collision pieces in the body frame [m].
        mass: inertial properties (body frame).
        scale: Sim(3) scale of the reconstruction (canonical mesh = visual vertices / scale).
        reconstructor: the backend that built it; selected_hypothesis / hypotheses: the chosen
            completion and every candidate's scores (Hypothesis.to_json()).
        hypothesis_meshes: candidate name → its mesh in the body frame [m] (for inspection).
        collision: CollisionResult.summary() with its profile; collision_candidates: {"cached",
            "tried"} (report.json only).
        texture_seen_fraction: fraction of texels coloured from a view.
        views: the image ids it was seen in; border_views: those whose border cuts its mask off.
        joint_hint: the capture's joint description of a part ("auto", "fixed", a dict or None);
            joint: the joint it moves on (parent body frame), None for a root or a welded part.
        observed_points: how many fused observed points the reconstruction used; observed: up to
            4000 of them (N, 3), world frame as reconstructed [m] (joint estimation reads them).
    """

    key: str
    id: int
    name: str
    display_name: str
    parent: str | None
    static: bool
    T_world_body: np.ndarray
    visual: TexturedMesh
    hulls: list[trimesh.Trimesh]
    mass: MassProperties
    scale: float = 1.0
    reconstructor: str = ""
    selected_hypothesis: str | None = None
    hypotheses: list[dict] = dataclasses.field(default_factory=list)
    hypothesis_meshes: dict[str, trimesh.Trimesh] = dataclasses.field(default_factory=dict)
    collision: dict = dataclasses.field(default_factory=dict)
    collision_candidates: dict = dataclasses.field(default_factory=dict)
    texture_seen_fraction: float = 0.0
    views: list[int] = dataclasses.field(default_factory=list)
    border_views: list[int] = dataclasses.field(default_factory=list)
    joint_hint: dict | str | None = None
    joint: Joint | None = None
    observed_points: int = 0
    observed: np.ndarray | None = None


@dataclasses.dataclass
class CameraView:
    im_id: int
    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray


@dataclasses.dataclass
class Scene:
    name: str
    objects: list[SceneObject]
    support_min: np.ndarray
    support_max: np.ndarray
    support_thickness: float
    support_friction: float
    cameras: list[CameraView]
    T_world_capture: np.ndarray
    display_name: str = ""
    """The capture's own name (the MJCF model name); `name` is its sanitised form."""
    support_plane: bool = False
    """MJCF: the support is a plane at z = 0 instead of a box (MJX: its box–mesh contacts are
    unreliable, a plane's are not); USD and URDF keep the box."""

    def support_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) and half-size (3,) of the static support box (top face at z = 0) [m]."""
        lo, hi = self.support_min, self.support_max
        centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -self.support_thickness / 2])
        half = np.array([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, self.support_thickness / 2])
        return centre, half

    def by_key(self) -> dict[str, SceneObject]:
        return {o.key: o for o in self.objects}

    def parent_of(self, obj: SceneObject) -> SceneObject | None:
        """The built parent of a part (None for roots, or when the parent was not built)."""
        return self.by_key().get(obj.parent) if obj.parent is not None else None

    def roots(self) -> list[SceneObject]:
        return [o for o in self.objects if self.parent_of(o) is None]

    def children(self, obj: SceneObject) -> list[SceneObject]:
        return [o for o in self.objects if o.parent == obj.key and o is not obj]

    def subtree(self, obj: SceneObject) -> list[SceneObject]:
        out = [obj]
        for child in self.children(obj):
            out += self.subtree(child)
        return out

    def root_of(self, obj: SceneObject) -> SceneObject:
        seen = set()
        while (parent := self.parent_of(obj)) is not None and parent.key not in seen:
            seen.add(obj.key)
            obj = parent
        return obj

    def hull_vertices_world(self, obj: SceneObject) -> np.ndarray:
        pts = np.concatenate([h.vertices for h in obj.hulls])
        return pts @ obj.T_world_body[:3, :3].T + obj.T_world_body[:3, 3]
