"""Synthetic scene specs (`scenes/*.yaml`): what `real2sim synth` samples, as frozen dataclasses.

Ranges are [lo, hi] pairs sampled uniformly; sizes are the largest model extent [m]; angles in degrees.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from real2sim.errors import SpecError
from real2sim.synth.articulated import ASSEMBLIES
from real2sim.synth.library import FAMILIES
from real2sim.synth.noise import MODELS


@dataclasses.dataclass(frozen=True)
class ImageSpec:
    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0


@dataclasses.dataclass(frozen=True)
class ViewSpec:
    count: tuple[int, int] = (1, 2)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    elevation_deg: tuple[float, float] = (25.0, 65.0)
    distance: tuple[float, float] = (0.45, 0.8)
    """Camera distance to the main object [m]."""
    min_main_visible: float = 0.3
    """A view is resampled until at least this fraction of the main object is visible."""


@dataclasses.dataclass(frozen=True)
class MainSpec:
    families: tuple[str, ...] = tuple(FAMILIES)
    size: tuple[float, float] = (0.08, 0.22)
    articulated_probability: float = 0.0
    """Chance that the main object is an articulated assembly instead."""
    articulated: tuple[str, ...] = tuple(ASSEMBLIES)
    articulated_size: tuple[float, float] = (0.2, 0.4)


@dataclasses.dataclass(frozen=True)
class DistractorSpec:
    count: tuple[int, int] = (3, 6)
    families: tuple[str, ...] = tuple(FAMILIES)
    size: tuple[float, float] = (0.05, 0.14)
    gap: tuple[float, float] = (0.01, 0.2)
    """Gap between the main object's footprint circle and a distractor's [m]."""


@dataclasses.dataclass(frozen=True)
class SynthSpec:
    name: str = "tabletop"
    image: ImageSpec = ImageSpec()
    views: ViewSpec = ViewSpec()
    main: MainSpec = MainSpec()
    distractors: DistractorSpec = DistractorSpec()
    support_size: tuple[float, float] = (0.9, 1.4)
    depth_noise: str = "structured_light"
    upright_probability: float = 0.7
    """Chance that an object is dropped in its canonical upright pose (else a random rotation)."""
    user_meshes: str | None = None
    """Folder of OBJ/PLY/GLB meshes (relative to the spec file); with user_mesh_probability they replace
    procedural models."""
    user_mesh_probability: float = 0.5


_SECTIONS = {"image": ImageSpec, "views": ViewSpec, "main": MainSpec, "distractors": DistractorSpec}


def _convert(path: Path, where: str, cls, data: dict):
    if not isinstance(data, dict):
        raise SpecError(f"{path}: {where} must be a mapping")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise SpecError(f"{path}: unknown field {where + '.' if where else ''}{unknown[0]} "
                        f"(expected one of {', '.join(fields)})")
    values = {}
    for key, value in data.items():
        name = f"{where}.{key}" if where else key
        default = getattr(cls(), key)
        if key in _SECTIONS and not where:
            values[key] = _convert(path, key, _SECTIONS[key], value)
        elif isinstance(default, tuple) and default and isinstance(default[0], str):
            items = [value] if isinstance(value, str) else value
            if not isinstance(items, list) or not all(isinstance(v, str) for v in items):
                raise SpecError(f"{path}: {name} must be a list of names")
            values[key] = tuple(items)
        elif isinstance(default, tuple):
            if not isinstance(value, list) or len(value) != 2 or not all(isinstance(v, (int, float)) for v in value):
                raise SpecError(f"{path}: {name} must be a [lo, hi] pair of numbers, got {value!r}")
            if value[0] > value[1]:
                raise SpecError(f"{path}: {name}: lo {value[0]} > hi {value[1]}")
            values[key] = tuple(type(default[0])(v) for v in value)
        elif isinstance(default, (int, float)) and not isinstance(default, bool):
            if not isinstance(value, (int, float)):
                raise SpecError(f"{path}: {name} must be a number, got {value!r}")
            values[key] = type(default)(value)
        else:
            values[key] = value
    return cls(**values)


def load_spec(path: Path) -> SynthSpec:
    """Read and check a spec YAML.

    Raises:
        SpecError: missing file, bad YAML, unknown field, bad value; the message names the field.
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{path}: spec file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise SpecError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    spec = _convert(path, "", SynthSpec, data)
    for where, names, known in [("main.families", spec.main.families, FAMILIES),
                                ("distractors.families", spec.distractors.families, FAMILIES),
                                ("main.articulated", spec.main.articulated, ASSEMBLIES)]:
        for name in names:
            if name not in known:
                raise SpecError(f"{path}: {where}: unknown family {name!r} (known: {', '.join(known)})")
    if spec.depth_noise not in MODELS:
        raise SpecError(f"{path}: depth_noise {spec.depth_noise!r} is not one of {', '.join(MODELS)}")
    if spec.views.count[0] < 1:
        raise SpecError(f"{path}: views.count must be at least 1")
    if spec.image.width < 16 or spec.image.height < 16:
        raise SpecError(f"{path}: image is too small ({spec.image.width}x{spec.image.height})")
    if spec.user_meshes is not None:
        spec = dataclasses.replace(spec, user_meshes=str((path.parent / spec.user_meshes).resolve()))
    return spec
