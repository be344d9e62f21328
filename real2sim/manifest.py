"""manifest.json and report.json as typed records (the product contract, docs/ARCHITECTURE.md §4).

The pipeline writes them through `Manifest.to_json` / `Report.to_json`; the preview, eval, the loader
API and tests read them back with `Manifest.load` / `Report.load`, so a field has one spelling and
one meaning. Units: metres, kilograms, seconds; poses are (4, 4) rigid transforms.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from real2sim.errors import Real2SimError
from real2sim.jsonfile import read_json

FORMAT_VERSION = 1
GENERATOR = "real2sim"
UNITS = "metres, kilograms, seconds; Sim(3): x_cam = s R x_canonical + t"
WORLD_FRAME = "z up, support plane at z = 0, origin below the object centroid, x along the first view's image right"
ATTACHMENTS = ("free", "welded", "static", "jointed")
JOINT_TYPES = ("hinge", "slide")
JOINT_SOURCES = ("given", "estimated")
CANONICAL_NOTE = "canonical mesh = visual_mesh vertices / scale (inside [-0.5, 0.5]^3)"


class ManifestError(Real2SimError):
    """A build folder's manifest.json or report.json is missing or malformed (bad input: exit code 2)."""


class _Fields:
    """Reads one JSON object's fields, naming the file and the key of anything wrong."""

    def __init__(self, path: Path | str, where: str, data: object):
        if not isinstance(data, dict):
            raise ManifestError(f"{path}: {where or 'top level'} must be a JSON object")
        self.path, self.where, self.data = path, where, data

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def get(self, key: str, default=dataclasses.MISSING):
        if key not in self.data:
            if default is dataclasses.MISSING:
                raise ManifestError(f"{self.path}: {self._name(key)} is missing")
            return default
        return self.data[key]

    def matrix(self, key: str, shape: tuple[int, ...], default=dataclasses.MISSING) -> np.ndarray:
        value = self.get(key, default)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            array = None
        if array is None or array.shape != shape or not np.isfinite(array).all():
            raise ManifestError(f"{self.path}: {self._name(key)} must be a finite {'x'.join(map(str, shape))} array")
        return array

    def _wrong(self, key: str, what: str, value: object) -> ManifestError:
        return ManifestError(f"{self.path}: {self._name(key)} must be {what}, got {value!r:.60}")

    def number(self, key: str, default=dataclasses.MISSING, low: float | None = None) -> float:
        """A finite JSON number (not a bool), at least `low` when given."""
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise self._wrong(key, "a finite number", value)
        if low is not None and value < low:
            raise self._wrong(key, f"at least {low:g}", value)
        return float(value)

    def optional_number(self, key: str) -> float | None:
        """A number, or None where strict JSON wrote NaN / infinity as null (or the key is absent)."""
        return None if self.get(key, None) is None else self.number(key)

    def integer(self, key: str, default=dataclasses.MISSING, low: int | None = None) -> int:
        value = self.get(key, default)
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int) or (low is not None and value < low):
            raise self._wrong(key, "an integer" + (f" ≥ {low}" if low is not None else ""), value)
        return value

    def boolean(self, key: str, default=dataclasses.MISSING) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self._wrong(key, "true or false", value)
        return value

    def text(self, key: str, default=dataclasses.MISSING, choices: tuple[str, ...] = ()) -> str:
        value = self.get(key, default)
        if not isinstance(value, str) or (choices and value not in choices):
            raise self._wrong(key, "one of " + ", ".join(choices) if choices else "a string", value)
        return value

    def key(self, key: str = "key") -> str:
        """An object key: a string ("3", "3_1"), or the integer obj_id a 0.1 manifest may hold."""
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise self._wrong(key, "an object key (a string)", value)
        return str(value)

    def strings(self, key: str, default=dataclasses.MISSING) -> list[str]:
        value = self.get(key, default)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self._wrong(key, "a list of strings", value)
        return list(value)

    def kind(self, key: str, types: type | tuple[type, ...], default=dataclasses.MISSING):
        value = self.get(key, default)
        if not isinstance(value, types):
            raise ManifestError(f"{self.path}: {self._name(key)} has the wrong type ({type(value).__name__})")
        return value


def _read(path: Path) -> object:
    if not path.is_file():
        raise ManifestError(f"{path.parent}: not a real2sim build (no {path.name}; run `real2sim build` first)")
    return read_json(path, ManifestError)


@dataclasses.dataclass(frozen=True)
class CameraRecord:
    """One input view: T_world_cam (4, 4) camera → world [m], K (3, 3) [px], image size [px]."""

    T_world_cam: np.ndarray
    K: np.ndarray
    width: int
    height: int

    def to_json(self) -> dict:
        return {"T_world_cam": self.T_world_cam.tolist(), "K": self.K.tolist(), "width": self.width,
                "height": self.height}

    @classmethod
    def from_json(cls, path, where: str, data: object) -> CameraRecord:
        f = _Fields(path, where, data)
        return cls(f.matrix("T_world_cam", (4, 4)), f.matrix("K", (3, 3)), f.integer("width", low=1),
                   f.integer("height", low=1))


@dataclasses.dataclass(frozen=True)
class Joint:
    """A part's joint to its parent, in the parent's body frame.

    Attributes:
        type: "hinge" (about `axis` through `pos`) or "slide" (along `axis`).
        axis: (3,) unit vector; a positive value opens the part (right hand about it for a hinge).
        pos: (3,) a point on a hinge's axis [m] (a slide's: where its axis is drawn).
        range: (low, high) [rad | m]; 0 is the closed state.
        value: the state the part was observed in [rad | m] (the MJCF joint's ref, the initial qpos).
        source: "given" (capture.json) or "estimated" (from the parent's and the part's shapes).
        confidence: in [0, 1]: 1 for a given joint; for an estimate, how well the geometry fit it.
        kind: what the estimator took the part for ("drawer", "door", "lid"; "" when given).
        damping [N·m·s/rad | N·s/m], armature [kg·m² | kg], frictionloss [N·m | N]: the joint's
            dynamics; the friction holds the part where it was seen against gravity.
    """

    type: str
    axis: np.ndarray
    pos: np.ndarray
    range: tuple[float, float]
    value: float
    source: str
    confidence: float = 1.0
    kind: str = ""
    damping: float = 0.0
    armature: float = 0.0
    frictionloss: float = 0.0

    def motion(self, delta: float) -> np.ndarray:
        """(4, 4) in the parent's body frame: the part moved by `delta` [rad | m] along its joint."""
        T = np.eye(4)
        axis = self.axis / np.linalg.norm(self.axis)
        if self.type == "slide":
            T[:3, 3] = axis * delta
            return T
        from scipy.spatial.transform import Rotation

        T[:3, :3] = Rotation.from_rotvec(axis * delta).as_matrix()
        T[:3, 3] = self.pos - T[:3, :3] @ self.pos
        return T

    def to_json(self) -> dict:
        return {"type": self.type, "axis": self.axis.tolist(), "pos": self.pos.tolist(), "range": list(self.range),
                "value": self.value, "source": self.source, "confidence": self.confidence, "kind": self.kind,
                "damping": self.damping, "armature": self.armature, "frictionloss": self.frictionloss}

    @classmethod
    def from_json(cls, path, where: str, data: object) -> Joint:
        f = _Fields(path, where, data)
        axis = f.matrix("axis", (3,))
        if not np.linalg.norm(axis) > 0:
            raise ManifestError(f"{path}: {where}.axis must not be zero")
        low, high = f.matrix("range", (2,))
        if low > high:
            raise ManifestError(f"{path}: {where}.range must be [low, high] with low ≤ high")
        return cls(f.text("type", choices=JOINT_TYPES), axis / np.linalg.norm(axis), f.matrix("pos", (3,)),
                   (float(low), float(high)), f.number("value"), f.text("source", choices=JOINT_SOURCES),
                   f.number("confidence", 1.0, low=0.0), f.text("kind", ""), f.number("damping", 0.0, low=0.0),
                   f.number("armature", 0.0, low=0.0), f.number("frictionloss", 0.0, low=0.0))


@dataclasses.dataclass(frozen=True)
class ObjectRecord:
    """One object or part of the twin. Paths are relative to the build folder.

    Attributes:
        id: the capture's obj_id; key: its instance key ("3", "3_1"); name: MJCF body / USD prim /
            file name; display_name: the capture's name.
        parent: the parent object's key (a part) or None.
        attachment: "free", "welded" (a part fixed to its parent), "jointed" (a part moving on
            `joint`) or "static" (held in place).
        joint_hint: the capture's joint description of a part ("auto", "fixed", a dict), or None.
        joint: the joint a jointed part moves on (parent body frame), or None.
        T_world_body: (4, 4) body → world as written; T_world_body_estimated: the reconstruction's
            estimate before resting and interpenetration resolution.
        scale: Sim(3) scale: canonical mesh = visual mesh vertices / scale.
        sim3_cam: im_id → {"R" (3, 3), "t" (3,), "s"}: canonical → camera.
        mass [kg], com (3,) [m] and inertia (3, 3) [kg m²] about the com, body frame; density
            [kg/m³]; friction: sliding coefficient.
        hulls: collision mesh files (body frame); collision: how they were made (method, fidelity,
            hulls, max_vertices, primitive, drop_test, message, profile).
        hypotheses: every completion hypothesis with its scores (and its mesh file when kept).
    """

    id: int
    key: str
    name: str
    display_name: str
    parent: str | None
    attachment: str
    joint_hint: dict | str | None
    static: bool
    visual_mesh: str
    texture: str
    T_world_body: np.ndarray
    T_world_body_estimated: np.ndarray
    scale: float
    sim3_cam: dict[str, dict]
    mass: float
    inertia: np.ndarray
    com: np.ndarray
    density: float
    friction: float
    hulls: list[str]
    collision: dict
    reconstructor: str
    selected_hypothesis: str | None
    hypotheses: list[dict]
    texture_seen_fraction: float
    joint: Joint | None = None

    def to_json(self) -> dict:
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            out[field.name] = value.tolist() if isinstance(value, np.ndarray) else value
            if isinstance(value, Joint):
                out[field.name] = value.to_json()
            if field.name == "scale":
                out["canonical_note"] = CANONICAL_NOTE
        return out

    @classmethod
    def from_json(cls, path, where: str, data: object) -> ObjectRecord:
        f = _Fields(path, where, data)
        T = f.matrix("T_world_body", (4, 4))
        if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ManifestError(f"{path}: {where}.T_world_body must be a rigid transform")
        name = f.text("name")
        parent = f.get("parent", None)
        parent = None if parent is None else f.key("parent")
        static = f.boolean("static", False)
        implied = "static" if static else ("welded" if parent is not None else "free")  # 0.1 wrote no attachment
        return cls(
            id=f.integer("id", low=0), key=f.key(), name=name, display_name=f.text("display_name", name),
            parent=parent, attachment=f.text("attachment", implied, ATTACHMENTS), joint_hint=f.get("joint_hint", None),
            static=static, visual_mesh=f.text("visual_mesh"), texture=f.text("texture", ""),
            T_world_body=T, T_world_body_estimated=f.matrix("T_world_body_estimated", (4, 4), T.tolist()),
            scale=f.number("scale", 1.0, low=0.0), sim3_cam=f.kind("sim3_cam", dict, {}),
            mass=f.number("mass", low=0.0), inertia=f.matrix("inertia", (3, 3)), com=f.matrix("com", (3,)),
            density=f.number("density", 0.0, low=0.0), friction=f.number("friction", 1.0, low=0.0),
            hulls=f.strings("hulls", []), collision=f.kind("collision", dict, {}),
            reconstructor=f.text("reconstructor", ""),
            selected_hypothesis=f.kind("selected_hypothesis", (str, type(None)), None),
            hypotheses=list(f.kind("hypotheses", list, [])),
            texture_seen_fraction=f.number("texture_seen_fraction", 0.0),
            joint=None if f.get("joint", None) is None else Joint.from_json(path, f"{where}.joint", f.get("joint")),
        )


@dataclasses.dataclass(frozen=True)
class Manifest:
    """manifest.json: what was built, where, in which frame.

    Attributes:
        capture: the capture folder it was built from; formats: "mjcf", "usd".
        T_world_capture: (4, 4) the capture's frame → the twin's world frame (z up, support at 0).
        support: {"min_xy", "max_xy" [m], "inliers", "residual" [m]} of the support plane.
        views: im_id (a string, as in JSON) → its camera.
        files: relative path → sha256 of every file the build wrote (what a rebuild may replace).
    """

    capture: str
    formats: list[str]
    T_world_capture: np.ndarray
    support: dict
    views: dict[str, CameraRecord]
    objects: list[ObjectRecord]
    files: dict[str, str] = dataclasses.field(default_factory=dict)
    generator: str = GENERATOR
    format_version: int = FORMAT_VERSION

    def object_named(self, name: str) -> ObjectRecord:
        """The object called `name` (KeyError naming the ones there are)."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(f"no object {name!r} (objects: {', '.join(o.name for o in self.objects)})")

    def to_json(self) -> dict:
        return {
            "generator": self.generator, "format_version": self.format_version, "capture": self.capture,
            "formats": list(self.formats), "units": UNITS, "world_frame": WORLD_FRAME,
            "T_world_capture": self.T_world_capture.tolist(), "support": self.support,
            "views": {k: v.to_json() for k, v in self.views.items()},
            "objects": [o.to_json() for o in self.objects], "files": self.files,
        }

    @classmethod
    def from_json(cls, data: object, path: Path | str = "manifest.json") -> Manifest:
        f = _Fields(path, "", data)
        version = f.get("format_version", FORMAT_VERSION)
        if isinstance(version, bool) or version != FORMAT_VERSION or not isinstance(version, int):
            raise ManifestError(f"{path}: format_version {version!r}: this real2sim reads version {FORMAT_VERSION}")
        views = f.kind("views", dict)
        objects = f.kind("objects", list)
        return cls(
            capture=f.text("capture", ""), formats=f.strings("formats", ["mjcf"]),
            T_world_capture=f.matrix("T_world_capture", (4, 4)), support=f.kind("support", dict, {}),
            views={str(k): CameraRecord.from_json(path, f"views.{k}", v) for k, v in views.items()},
            objects=[ObjectRecord.from_json(path, f"objects[{i}]", o) for i, o in enumerate(objects)],
            files=f.kind("files", dict, {}), generator=f.text("generator", GENERATOR),
            format_version=FORMAT_VERSION,
        )

    @classmethod
    def load(cls, build_dir: Path) -> Manifest:
        """manifest.json of a build folder (ManifestError naming the file when it is not one)."""
        build_dir = Path(build_dir)
        if not build_dir.is_dir():
            raise ManifestError(f"{build_dir}: directory not found")
        path = build_dir / "manifest.json"
        return cls.from_json(_read(path), path)


@dataclasses.dataclass(frozen=True)
class ObjectReport:
    """One object's line of report.json: built or why not, stability, timings [s], collision."""

    key: str
    built: bool
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    error: str | None = None
    drift: float | None = None
    """Displacement after the simulated settle [m] (a welded part: its root's)."""
    rotation_deg: float | None = None
    initial_penetration: float | None = None
    """Deepest initial contact with any other body [m]."""
    stable: bool | None = None
    static: bool = False
    welded_to: str | None = None
    collision: dict | None = None
    joint_sweep: dict | None = None
    """A jointed part's sweep through its range: worst_penetration [m] into its parent, root_drift
    [m], root_rotation_deg [deg], collision_free, root_stable."""
    cut_off_views: list[int] | None = None
    """The views it was seen in, when the image border cuts its mask off in every one of them: its
    extent beyond the frame is completed, not seen. None: some view sees all of it."""

    def to_json(self) -> dict:
        out = {"key": self.key, "built": self.built, "timings": self.timings}
        for field in dataclasses.fields(self)[3:]:
            value = getattr(self, field.name)
            if value is not None and not (field.name == "static" and not value):
                out[field.name] = value
        return out

    @classmethod
    def from_json(cls, path, where: str, data: object) -> ObjectReport:
        f = _Fields(path, where, data)
        stable = f.get("stable", None)
        welded_to, error = f.get("welded_to", None), f.get("error", None)
        return cls(
            key=f.key(), built=f.boolean("built"), timings=f.kind("timings", dict, {}),
            error=None if error is None else f.text("error"), drift=f.optional_number("drift"),
            rotation_deg=f.optional_number("rotation_deg"),
            initial_penetration=f.optional_number("initial_penetration"),
            stable=None if stable is None else f.boolean("stable"), static=f.boolean("static", False),
            welded_to=None if welded_to is None else f.text("welded_to"),
            collision=f.kind("collision", (dict, type(None)), None),
            joint_sweep=f.kind("joint_sweep", (dict, type(None)), None),
            cut_off_views=f.kind("cut_off_views", (list, type(None)), None),
        )


@dataclasses.dataclass(frozen=True)
class Report:
    """report.json: how the build went.

    Attributes:
        stable: every free body (and jointed part) settled within the limits and MuJoCo raised no
            warning; joints_ok: every jointed part swept its range free of its parent with its root
            steady (true when there are none).
        built / failed: object counts; failures: key (or "preview.png") → why.
        warnings: MuJoCo warning name → count; initial_penetration: the deepest [m].
        usd_validation: the USD checker's messages; objects: name → its ObjectReport.
        timings: stage → seconds.
        inputs: digest of what the build read (the capture's files, the options that shape the
            twin, real2sim's version): a rebuild of many captures skips a twin whose inputs match.
    """

    stable: bool
    built: int
    failed: int
    warnings: dict[str, int]
    initial_penetration: float
    failures: dict[str, str]
    usd_validation: list[str]
    objects: dict[str, ObjectReport]
    timings: dict[str, float]
    joints_ok: bool = True
    inputs: str = ""
    out: Path | None = None
    """Where the build was written (not part of report.json)."""

    def to_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "out"}
        out["objects"] = {name: o.to_json() for name, o in self.objects.items()}
        return out

    @classmethod
    def from_json(cls, data: object, path: Path | str = "report.json") -> Report:
        f = _Fields(path, "", data)
        objects = f.kind("objects", dict, {})
        return cls(
            stable=f.boolean("stable"), built=f.integer("built", low=0), failed=f.integer("failed", 0, low=0),
            warnings=f.kind("warnings", dict, {}), initial_penetration=f.number("initial_penetration", 0.0),
            failures=f.kind("failures", dict, {}), usd_validation=list(f.kind("usd_validation", list, [])),
            objects={k: ObjectReport.from_json(path, f"objects.{k}", v) for k, v in objects.items()},
            timings=f.kind("timings", dict, {}), joints_ok=f.boolean("joints_ok", True),
            inputs=f.text("inputs", ""),
        )

    @classmethod
    def load(cls, build_dir: Path) -> Report:
        path = Path(build_dir) / "report.json"
        return cls.from_json(_read(path), path)
