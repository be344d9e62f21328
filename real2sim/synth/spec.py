"""Synthetic scene specs (`scenes/*.yaml`): what `real2sim synth` samples, as frozen dataclasses.

Ranges are [lo, hi] pairs sampled uniformly; sizes are the largest model extent [m]; angles in degrees.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import yaml
from pydantic import BeforeValidator, ConfigDict, Field, Strict

from real2sim.errors import SpecError
from real2sim.synth.articulated import ASSEMBLIES
from real2sim.synth.library import FAMILIES
from real2sim.synth.noise import MODELS

if TYPE_CHECKING:
    from pydantic_core import ErrorDetails

# Strict(): a YAML string is not a number ("640" stays an error, as before); ints are floats
Number = Annotated[float, Strict()]
Whole = Annotated[int, Strict()]
Positive = Annotated[float, Strict(), Field(gt=0)]
Fraction = Annotated[float, Strict(), Field(ge=0, le=1)]
Names = Annotated[tuple[str, ...], BeforeValidator(lambda v: [v] if isinstance(v, str) else v)]
"""A list of names (a single name is a list of one)."""
STRICT = ConfigDict(extra="forbid")


@dataclasses.dataclass(frozen=True)
class ImageSpec:
    __pydantic_config__ = STRICT
    width: Annotated[Whole, Field(ge=16)] = 640
    height: Annotated[Whole, Field(ge=16)] = 480
    fx: Positive = 600.0
    fy: Positive = 600.0


@dataclasses.dataclass(frozen=True)
class ViewSpec:
    __pydantic_config__ = STRICT
    count: tuple[Annotated[Whole, Field(ge=1)], Annotated[Whole, Field(ge=1)]] = (1, 2)
    azimuth_deg: tuple[Number, Number] = (0.0, 360.0)
    elevation_deg: tuple[Annotated[Number, Field(ge=-90, le=90)], Annotated[Number, Field(ge=-90, le=90)]] = (
        25.0, 65.0)
    distance: tuple[Positive, Positive] = (0.45, 0.8)
    """Camera distance to the main object [m]."""
    min_main_visible: Fraction = 0.3
    """A view is resampled until at least this fraction of the main object is visible."""


@dataclasses.dataclass(frozen=True)
class MainSpec:
    __pydantic_config__ = STRICT
    families: Names = tuple(FAMILIES)
    size: tuple[Positive, Positive] = (0.08, 0.22)
    articulated_probability: Fraction = 0.0
    """Chance that the main object is an articulated assembly instead."""
    articulated: Names = tuple(ASSEMBLIES)
    articulated_size: tuple[Positive, Positive] = (0.2, 0.4)


@dataclasses.dataclass(frozen=True)
class DistractorSpec:
    __pydantic_config__ = STRICT
    count: tuple[Annotated[Whole, Field(ge=0)], Annotated[Whole, Field(ge=0)]] = (3, 6)
    families: Names = tuple(FAMILIES)
    size: tuple[Positive, Positive] = (0.05, 0.14)
    gap: tuple[Annotated[Number, Field(ge=0)], Annotated[Number, Field(ge=0)]] = (0.01, 0.2)
    """Gap between the main object's footprint circle and a distractor's [m]."""


@dataclasses.dataclass(frozen=True)
class SynthSpec:
    __pydantic_config__ = STRICT
    name: str = "tabletop"
    image: ImageSpec = ImageSpec()
    views: ViewSpec = ViewSpec()
    main: MainSpec = MainSpec()
    distractors: DistractorSpec = DistractorSpec()
    support_size: tuple[Positive, Positive] = (0.9, 1.4)
    depth_noise: str = "structured_light"
    upright_probability: Fraction = 0.7
    """Chance that an object is dropped in its canonical upright pose (else a random rotation)."""
    user_meshes: str | None = None
    """Folder of OBJ/PLY/GLB meshes (relative to the spec file); with user_mesh_probability they replace
    procedural models."""
    user_mesh_probability: Fraction = 0.5


def _field_error(path: Path, error: ErrorDetails) -> SpecError:
    """One line naming the field of pydantic's first complaint."""
    loc = [str(part) for part in error["loc"]]
    while loc and loc[-1].isdigit():  # a pair's element: name the pair
        loc.pop()
    name = ".".join(loc) or "top level"
    if error["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
        section = {"image": ImageSpec, "views": ViewSpec, "main": MainSpec, "distractors": DistractorSpec}
        cls = section.get(loc[0], SynthSpec) if len(loc) > 1 else SynthSpec
        expected = ", ".join(f.name for f in dataclasses.fields(cls))
        return SpecError(f"{path}: unknown field {name} (expected one of {expected})")
    message = error["msg"][0].lower() + error["msg"][1:]
    return SpecError(f"{path}: {name}: {message} (got {error['input']!r})")


def _convert(path: Path, data: object) -> SynthSpec:
    import pydantic

    if not isinstance(data, dict):
        raise SpecError(f"{path}: a spec must be a mapping of fields")
    try:
        spec = pydantic.TypeAdapter(SynthSpec).validate_python(data)
    except pydantic.ValidationError as exc:
        raise _field_error(path, exc.errors()[0]) from None
    for section in ("", "image", "views", "main", "distractors"):
        values = getattr(spec, section) if section else spec
        for field in dataclasses.fields(values):
            value = getattr(values, field.name)
            if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value) \
                    and value[0] > value[1]:
                name = f"{section}.{field.name}" if section else field.name
                raise SpecError(f"{path}: {name}: lo {value[0]} > hi {value[1]}")
    return spec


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
    spec = _convert(path, data)
    for where, names, known in [("main.families", spec.main.families, FAMILIES),
                                ("distractors.families", spec.distractors.families, FAMILIES),
                                ("main.articulated", spec.main.articulated, ASSEMBLIES)]:
        for name in names:
            if name not in known:
                raise SpecError(f"{path}: {where}: unknown family {name!r} (known: {', '.join(known)})")
    if spec.depth_noise not in MODELS:
        raise SpecError(f"{path}: depth_noise {spec.depth_noise!r} is not one of {', '.join(MODELS)}")
    if spec.user_meshes is not None:
        spec = dataclasses.replace(spec, user_meshes=str((path.parent / spec.user_meshes).resolve()))
    return spec
