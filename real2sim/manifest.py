"""manifest.json and report.json as typed records (the product contract, docs/ARCHITECTURE.md §4).

The pipeline writes them through `Manifest.to_json` / `Report.to_json`; the preview, eval, the loader
API and tests read them back with `Manifest.load` / `Report.load`, so a field has one spelling and
one meaning. Units: metres, kilograms, seconds; poses are (4, 4) rigid transforms.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from real2sim.errors import Real2SimError

FORMAT_VERSION = 1
GENERATOR = "real2sim"
UNITS = "metres, kilograms, seconds; Sim(3): x_cam = s R x_canonical + t"
WORLD_FRAME = "z up, support plane at z = 0, origin below the object centroid, x along the first view's image right"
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

    def number(self, key: str, default=dataclasses.MISSING) -> float:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ManifestError(f"{self.path}: {self._name(key)} must be a number, got {value!r}")
        return float(value)

    def kind(self, key: str, types: type | tuple[type, ...], default=dataclasses.MISSING):
        value = self.get(key, default)
        if not isinstance(value, types):
            raise ManifestError(f"{self.path}: {self._name(key)} has the wrong type ({type(value).__name__})")
        return value


def _read(path: Path) -> object:
    if not path.is_file():
        raise ManifestError(f"{path.parent}: not a real2sim build (no {path.name}; run `real2sim build` first)")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: not readable JSON ({exc})") from None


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
        return cls(f.matrix("T_world_cam", (4, 4)), f.matrix("K", (3, 3)), int(f.number("width")),
                   int(f.number("height")))


@dataclasses.dataclass(frozen=True)
class ObjectRecord:
    """One object or part of the twin. Paths are relative to the build folder.

    Attributes:
        id: the capture's obj_id; key: its instance key ("3", "3_1"); name: MJCF body / USD prim /
            file name; display_name: the capture's name.
        parent: the parent object's key (a part) or None.
        attachment: "free", "welded" (a part, fixed to its parent) or "static" (held in place).
        joint_hint: the capture's joint description of a part (not simulated yet), or None.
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

    def to_json(self) -> dict:
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            out[field.name] = value.tolist() if isinstance(value, np.ndarray) else value
            if field.name == "scale":
                out["canonical_note"] = CANONICAL_NOTE
        return out

    @classmethod
    def from_json(cls, path, where: str, data: object) -> ObjectRecord:
        f = _Fields(path, where, data)
        T = f.matrix("T_world_body", (4, 4))
        return cls(
            id=int(f.number("id")), key=str(f.get("key")), name=f.kind("name", str),
            display_name=str(f.get("display_name", f.get("name"))), parent=f.kind("parent", (str, type(None)), None),
            attachment=f.kind("attachment", str, "free"), joint_hint=f.get("joint_hint", None),
            static=bool(f.get("static", False)), visual_mesh=f.kind("visual_mesh", str),
            texture=f.kind("texture", str, ""),
            T_world_body=T, T_world_body_estimated=f.matrix("T_world_body_estimated", (4, 4), T.tolist()),
            scale=f.number("scale", 1.0), sim3_cam=f.kind("sim3_cam", dict, {}), mass=f.number("mass"),
            inertia=f.matrix("inertia", (3, 3)), com=f.matrix("com", (3,)), density=f.number("density", 0.0),
            friction=f.number("friction", 1.0), hulls=list(f.kind("hulls", list, [])),
            collision=f.kind("collision", dict, {}), reconstructor=str(f.get("reconstructor", "")),
            selected_hypothesis=f.get("selected_hypothesis", None), hypotheses=list(f.kind("hypotheses", list, [])),
            texture_seen_fraction=f.number("texture_seen_fraction", 0.0),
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
        version = f.get("format_version", None)
        if version is not None and version != FORMAT_VERSION:
            raise ManifestError(f"{path}: format_version {version!r}: this real2sim reads version {FORMAT_VERSION}")
        views = f.kind("views", dict)
        objects = f.kind("objects", list)
        return cls(
            capture=str(f.get("capture", "")), formats=list(f.kind("formats", list, ["mjcf"])),
            T_world_capture=f.matrix("T_world_capture", (4, 4)), support=f.kind("support", dict, {}),
            views={str(k): CameraRecord.from_json(path, f"views.{k}", v) for k, v in views.items()},
            objects=[ObjectRecord.from_json(path, f"objects[{i}]", o) for i, o in enumerate(objects)],
            files=f.kind("files", dict, {}), generator=str(f.get("generator", GENERATOR)),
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
    stable: bool | None = None
    drift: float | None = None
    """Displacement after the simulated settle [m] (a welded part: its root's)."""
    rotation_deg: float | None = None
    initial_penetration: float | None = None
    """Deepest initial contact with any other body [m]."""
    static: bool = False
    welded_to: str | None = None
    collision: dict | None = None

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
        known = {field.name for field in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in f.data.items() if k in known and k != "key"}, key=str(f.get("key", "")))


@dataclasses.dataclass(frozen=True)
class Report:
    """report.json: how the build went.

    Attributes:
        stable: every free body settled within the limits and MuJoCo raised no warning.
        built / failed: object counts; failures: key (or "preview.png") → why.
        warnings: MuJoCo warning name → count; initial_penetration: the deepest [m].
        usd_validation: the USD checker's messages; objects: name → its ObjectReport.
        timings: stage → seconds.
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
            stable=bool(f.get("stable")), built=int(f.number("built")), failed=int(f.number("failed", 0)),
            warnings=f.kind("warnings", dict, {}), initial_penetration=f.number("initial_penetration", 0.0),
            failures=f.kind("failures", dict, {}), usd_validation=list(f.kind("usd_validation", list, [])),
            objects={k: ObjectReport.from_json(path, f"objects.{k}", v) for k, v in objects.items()},
            timings=f.kind("timings", dict, {}),
        )

    @classmethod
    def load(cls, build_dir: Path) -> Report:
        path = Path(build_dir) / "report.json"
        return cls.from_json(_read(path), path)
