"""Frozen configuration dataclasses, one per stage, nested in BuildConfig (the CLI's flags)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

FORMATS = ("mjcf", "usd", "urdf")
"""Output formats of `real2sim build --format`."""
JointSource = Literal["capture", "estimate"]
ReconstructorName = Literal["geometric", "naive", "recgen", "import"]
"""The reconstruction backends (`recon.registry.BACKENDS`)."""


@dataclasses.dataclass(frozen=True)
class CaptureConfig:
    max_depth: float = 5.0
    """Depths beyond this are treated as no measurement [m]."""
    depth_8bit_mm: float | None = None
    """Accept 8-bit depth images, one unit being this many millimetres (default: 8-bit depth is an
    error, since it usually means a visualisation was saved instead of the depth)."""


@dataclasses.dataclass(frozen=True)
class SupportConfig:
    ransac_threshold: float = 0.008
    """Inlier distance of the support-plane RANSAC [m]."""
    ransac_iterations: int = 400
    """RANSAC hypotheses per plane."""
    margin: float = 0.10
    """The support box extends this far beyond the observed support points and the objects [m]."""
    thickness: float = 0.04
    """Thickness of the static support box [m]."""


@dataclasses.dataclass(frozen=True)
class ReconConfig:
    erosion: int = 3
    """Side of the square structuring element eroding each mask [px]."""
    grid_cells: int = 56
    """Voxel cells along the longest side of an object's working volume."""
    free_space_tolerance: float = 0.008
    """A completed point counts as seen-through only this far in front of the measured depth [m]."""
    silhouette_tolerance: float | None = 0.004
    """Past the object's outline (2 px beyond its mask, on no other object) a completed point counts
    as seen-through this far in front of the background's raw depth [m], where elsewhere
    `free_space_tolerance` holds; None: as elsewhere (geometric only)."""
    carve_tolerance: float | None = 0.002
    """Geometric, objects: a completion is carved away this far in front of the measured depth [m]
    (the inside of a bowl or a mug stays open down to its seen surface), while violations still count
    from `free_space_tolerance`; None: carve at `free_space_tolerance` too, as parts do."""
    free_space_weight: float = 0.1
    """Weight of the free-space-violation fraction (× object size) in the hypothesis score."""
    silhouette_weight: float = 0.4
    """Weight of the fraction seen through only past the outline (× object size; geometric only)."""
    completeness_weight: float = 0.04
    """Weight of the thin-shape penalty (× object size) in the hypothesis score."""
    trim: float = 0.1
    """Fraction of largest pointmap→mesh distances dropped by the alignment score."""
    silhouette_rim: bool = False
    """Geometric: add the mask's free outline at its nearest measured depth (wider completions; on the
    third-party set about even, on the procedural tabletop worse: off by default, see README)."""
    fuse_top: int = 3
    """Geometric: the best this many hypotheses also vote as one more ("fused": inside where most of
    them are); below 3 = off."""
    checkpoint: Path | None = None
    """--reconstructor recgen: checkpoint.safetensors (default: the shipped real2sim/recgen/weights/cpu-small)."""
    samples: int = 4
    """--reconstructor recgen: seeds sampled per object; the best by alignment score is kept."""
    steps: int = 50
    """--reconstructor recgen: Euler steps of the flow sampler."""
    cfg_scale: float = 3.0
    """--reconstructor recgen: classifier-free guidance scale."""
    refine: bool = True
    """--reconstructor recgen: register each sample's pose to the observations (cube-rotation
    starts + ICP + scale search) before choosing; off = the model's poses as sampled."""
    appearance: bool = False
    """--reconstructor recgen: stage-2 colours for surface no view sees (when the checkpoint has
    stage 2). Off by default: the shipped stage 2 is further from the truth on held-out data than
    copying the nearest seen colour (README, RecGen)."""
    appearance_steps: int = 25
    """--reconstructor recgen: Euler steps of the stage-2 sampler."""
    predictions: Path | None = None
    """--reconstructor import: a folder with predictions.json (per view: obj_id, mesh, R, t, s with
    x_cam = s·R·x + t in the OpenCV camera frame) and the meshes it names (README)."""

    def check(self) -> None:
        """The lengths and counts that must be positive (Real2SimError naming the --recon.* flag): a
        negative tolerance would carve into, or count as seen through, the object's own surface."""
        check_positive({name: getattr(self, name) for name in (
            "grid_cells", "free_space_tolerance", "silhouette_tolerance", "carve_tolerance", "samples", "steps",
            "appearance_steps")}, "recon.")


@dataclasses.dataclass(frozen=True)
class AssetConfig:
    density: float = 500.0
    """Default density when capture.json gives none [kg/m^3]."""
    friction: float = 0.8
    """Default sliding friction coefficient."""
    target_faces: int = 6000
    """Visual mesh face budget."""
    texture_size: int = 512
    """Largest baked texture side [px]; each texture is sized to about one texel per pixel of the
    closest view (a power of two, at least 64)."""
    collision_profile: Literal["default", "physx", "mjx"] = "default"
    """Collision budget for the target simulator: default (≤ 16 hulls of ≤ 64 vertices; box,
    cylinder and sphere as native geoms), physx (≤ 32 hulls of ≤ 255 vertices, PhysX's limit), mjx
    (≤ 8 hulls of ≤ 64 vertices, boxes and spheres preferred; MJX has no cylinder–box collision)."""
    collision_fidelity: float = 0.9
    """Volume IoU against the visual mesh at which the cheapest collision candidate is accepted
    (primitive, then one convex hull, then CoACD with 4, 8, 16 ... hulls)."""
    max_hulls: int | None = None
    """Override the profile's hull budget per object."""
    max_hull_vertices: int | None = None
    """Override the profile's vertex cap per hull (a capped hull encloses the surface pulled in by ≤ 1 mm)."""
    coacd_timeout: float = 60.0
    """Seconds of CoACD per object, all passes together; when they run out the most faithful
    candidate found so far is kept (and the object's collision message says so) [s]."""


@dataclasses.dataclass(frozen=True)
class VerifyConfig:
    duration: float = 2.0
    """Simulated time [s]."""
    max_drift: float = 0.01
    """Stable when no free body moves more than this [m]."""
    max_rotation_deg: float = 5.0
    """... and none turns more than this [deg]."""
    max_penetration: float = 0.001
    """Allowed initial interpenetration between any two bodies [m]."""


@dataclasses.dataclass(frozen=True)
class BuildConfig:
    """Build a simulation-ready digital twin from an RGB-D capture."""

    capture: Path
    """Capture directory (a BOP scene folder, or rgb/ depth/ labels/ with scene_camera.json). On the
    command line several may be given, or a folder of capture folders (a BOP split): each is built
    into --out/<capture name>/ (--out default: out), and a twin already up to date is not rebuilt."""
    format: str = "mjcf"
    """Comma-separated outputs: mjcf, usd, urdf (e.g. mjcf,usd)."""
    mjcf_single_file: bool = False
    """Write every object into scene.xml itself (no <include>s), for tools that cannot follow
    includes (objects/<name>.xml are written either way)."""
    out: Path | None = None
    """Output directory (default: out/<capture name>; with several captures, the folder of their
    twins, default out). Only a previous build is replaced (atomically); any other existing file or
    folder is an error unless --force."""
    force: bool = False
    """Replace an existing --out that is not a real2sim build (never the capture itself)."""
    reconstructor: ReconstructorName = "geometric"
    """Reconstruction backend: geometric (CPU amodal completion), naive (convex hull of the visible points),
    recgen (the learned RecGen model, --recon.checkpoint), import (predictions made elsewhere,
    --recon.predictions)."""
    joints: JointSource = "capture"
    """Parts' joints: capture (capture.json's joint where it gives a type and axis, else estimated from
    the parent's and the part's shapes) or estimate (always estimated; capture joints are ignored,
    "fixed" ones included)."""
    strict: bool = False
    """Exit non-zero when any object is unstable or failed."""
    workers: int = 2
    """Objects processed in parallel (processes; with --ray, the local cluster's CPUs)."""
    ray: bool = False
    """Spread objects and captures over a local Ray cluster started for this build."""
    ray_address: str | None = None
    """Spread them over a running Ray cluster: auto, HOST:6379 or ray://HOST:10001 (see README)."""
    cache_dir: Path | None = None
    """Cache for reconstructions and CoACD hulls (default: $REAL2SIM_CACHE or ~/.cache/real2sim)."""
    no_cache: bool = False
    """Ignore and do not write the cache."""
    preview_image: bool = True
    """Render preview.png (MuJoCo offscreen)."""
    preview: bool = False
    """After building, open the browser preview (viser) and serve it until Ctrl-C."""
    preview_host: str = "127.0.0.1"
    """--preview: interface to serve on."""
    preview_port: int = 8080
    """--preview: port to serve on."""
    capture_options: CaptureConfig = CaptureConfig()
    support: SupportConfig = SupportConfig()
    recon: ReconConfig = ReconConfig()
    assets: AssetConfig = AssetConfig()
    verify: VerifyConfig = VerifyConfig()

    def check(self) -> None:
        """Every numeric option finite and in range (Real2SimError naming the flag)."""
        from real2sim.errors import Real2SimError

        self.formats()
        positive = {"workers": self.workers, "capture-options.max-depth": self.capture_options.max_depth,
                    "capture-options.depth-8bit-mm": self.capture_options.depth_8bit_mm,
                    "assets.density": self.assets.density, "assets.friction": self.assets.friction,
                    "assets.target-faces": self.assets.target_faces, "assets.texture-size": self.assets.texture_size,
                    "assets.collision-fidelity": self.assets.collision_fidelity,
                    "assets.max-hulls": self.assets.max_hulls,
                    "assets.max-hull-vertices": self.assets.max_hull_vertices,
                    "assets.coacd-timeout": self.assets.coacd_timeout, "verify.duration": self.verify.duration,
                    "support.thickness": self.support.thickness,
                    "support.ransac-threshold": self.support.ransac_threshold}
        check_positive(positive, "")
        self.recon.check()
        if not self.assets.collision_fidelity <= 1.0:
            raise Real2SimError(f"--assets.collision-fidelity: must be in (0, 1], got {self.assets.collision_fidelity}")
        if self.assets.max_hull_vertices is not None and self.assets.max_hull_vertices < 8:
            raise Real2SimError(f"--assets.max-hull-vertices: must be at least 8, got {self.assets.max_hull_vertices}")
        if not 0 <= self.preview_port <= 65535:
            raise Real2SimError(f"--preview-port: must be 0-65535, got {self.preview_port}")

    def formats(self) -> tuple[str, ...]:
        names = tuple(f.strip().lower() for f in self.format.split(",") if f.strip())
        for name in names:
            if name not in FORMATS:
                from real2sim.errors import Real2SimError

                raise Real2SimError(f"--format: unknown format {name!r} (valid: {', '.join(FORMATS)})")
        if not names:
            from real2sim.errors import Real2SimError

            raise Real2SimError(f"--format: empty (valid: {', '.join(FORMATS)})")
        return names


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """`real2sim synth SPEC --out DIR`: a synthetic BOP dataset with ground truth."""

    spec: Path
    """Scene spec YAML (see scenes/)."""
    out: Path
    """Output dataset directory (written atomically)."""
    scenes: int = 10
    """Number of scenes (ids 1..N)."""
    seed: int = 0
    """Base seed; scene s uses (seed, s)."""
    workers: int = 2
    """Scenes generated in parallel (processes; with --ray, the local cluster's CPUs)."""
    ray: bool = False
    """Render the scenes as tasks of a local Ray cluster started for this run."""
    ray_address: str | None = None
    """... of a running Ray cluster: auto, HOST:6379 or ray://HOST:10001 (the same dataset either way)."""
    overwrite: bool = False
    """Replace a non-empty output directory."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """`real2sim eval DATASET --out DIR`: the paper's metrics on a BOP dataset."""

    dataset: Path
    """BOP dataset root (models/, test*/ scene folders) or a `real2sim synth` output."""
    out: Path | None = None
    """Output directory: builds/, baselines/, results.json/csv, table.md, plots (default: the --builds dir)."""
    builds: Path | None = None
    """Score the builds of an earlier run in this directory instead of building."""
    reconstructor: ReconstructorName = "geometric"
    """The evaluated reconstructor."""
    recon: ReconConfig = ReconConfig()
    """Options of the evaluated reconstructor (as `real2sim build --recon.*`)."""
    baselines: tuple[str, ...] = ("naive", "oracle")
    """Baselines in the same run: naive (visible-point hull), oracle (GT mesh at GT pose)."""
    views: tuple[int, ...] = (1,)
    """1 and/or 2 (2: consecutive image pairs, with the pose-selection variants)."""
    scenes: tuple[str, ...] = ()
    """Scene ids to evaluate (default: all)."""
    max_scenes: int | None = None
    """Evaluate at most this many scenes."""
    max_images: int | None = None
    """Use at most this many images per scene (BOP test scenes hold hundreds)."""
    split: str | None = None
    """Split folder (default: the first test* folder)."""
    cache_dir: Path | None = None
    """Build cache (default: $REAL2SIM_CACHE or ~/.cache/real2sim)."""
    joints: JointSource = "estimate"
    """Parts' joints in the builds: estimate (from the shapes; scored against capture.json's joints) or
    capture (taken from capture.json)."""
    diagnosis: bool = True
    """Score every completion hypothesis a build kept too (hypotheses.csv, the best-hypothesis rows):
    about two thirds of the scoring time."""
    workers: int = 2
    """Objects of all the view sets' builds processed in parallel (processes; with --ray, the local
    cluster's CPUs)."""
    ray: bool = False
    """Build the view sets on a local Ray cluster started for this run."""
    ray_address: str | None = None
    """... on a running Ray cluster: auto, HOST:6379 or ray://HOST:10001."""


@dataclasses.dataclass(frozen=True)
class PreviewConfig:
    """`real2sim preview OUT`: look at a built scene in the browser and simulate it there."""

    build: Path
    """A `real2sim build` output directory."""
    host: str = "127.0.0.1"
    """Interface to serve on; 0.0.0.0 exposes the scene to the network (a warning is printed)."""
    port: int = 8080
    """Port to serve on (1-65535; 0 picks a free one and prints it). A port in use is an error."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """`real2sim train --config NAME --data DIR [DIR ...] --out RUN`: train RecGen (resumes RUN)."""

    data: tuple[Path, ...]
    """`real2sim synth` datasets (or any BOP datasets with models/); their samples are pooled."""
    out: Path
    """Run directory: checkpoint.safetensors, config.json, losses.png, state.pt (resume)."""
    config: Literal["cpu-small", "gpu-paper"] = "cpu-small"
    """Model size."""
    vae_steps: int = 1500
    """Structure VAE steps (first)."""
    flow_steps: int = 4000
    """Stage-1 flow transformer steps (after the VAE)."""
    appearance_steps: int = 1500
    """Stage-2 appearance flow steps (last; 0 leaves stage 2 untrained and the build bakes colours
    from the views only)."""
    batch: int = 32
    lr: float = 3e-4
    """Flow transformer learning rate (AdamW)."""
    seed: int = 0
    dinov2: Path | None = None
    """A local transformers DINOv2 checkpoint directory: the frozen image encoder (default: a small
    CNN trained from scratch). Nothing is downloaded."""
    device: str | None = None
    """torch device (default: cuda when available, else cpu)."""


@dataclasses.dataclass(frozen=True)
class SegmentConfig:
    """Object masks from depth (ingest/segment.py)."""

    plane_threshold: float = 0.01
    """RANSAC inlier distance of the support plane [m]."""
    min_height: float = 0.01
    """Object points lie at least this far above the support [m] (its depth noise); lower pixels join
    an object by their colour."""
    max_height: float = 0.5
    """... and at most this far [m]."""
    cluster_eps: float = 0.015
    """DBSCAN neighbourhood radius [m]; a depth step larger than this separates two objects."""
    min_pixels: int = 150
    """Smaller clusters are noise, not objects [px]."""
    max_extent: float = 0.6
    """Clusters wider than this are not tabletop objects (a person, a shelf) [m]."""
    base_height: float = 0.03
    """A cluster whose lowest point is higher than this above the support does not stand on it [m]."""
    refine: bool = True
    """Grow each mask by colour over the pixels the depth could not decide (no depth, near the support)."""


@dataclasses.dataclass(frozen=True)
class RegisterConfig:
    """Registration of views without extrinsics (ingest/register.py)."""

    voxel: float = 0.005
    """Voxel size of the registration clouds [m]."""
    min_fitness: float = 0.2
    """A view is registered when at least this fraction of its object points lie within
    `inlier_distance` of the first view's after alignment ..."""
    max_conflict: float = 0.1
    """... and, both ways, the objects' median fraction of points landing where the other view saw
    through (in front of its depth by more than `free_space_margin`) is at most this. Otherwise the
    import fails: a poor registration is an error, not a silent misfit."""
    inlier_distance: float = 0.01
    """[m]"""
    free_space_margin: float = 0.02
    """[m]"""


@dataclasses.dataclass(frozen=True)
class ImportConfig:
    """`real2sim import SRC --out CAPTURE`: a capture as a sensor wrote it → a BOP capture with masks
    and extrinsics, ready for `real2sim build`."""

    source: Path
    """A folder of RGB-D frames (color/ + depth/ + intrinsics.json), a BOP scene folder, or a RealSense
    .bag / .db3 recording."""
    out: Path
    """The BOP capture to write (must not exist, or be empty; written atomically)."""
    frames: tuple[int, ...] = ()
    """Frames to use, by index in file order (default: --max-views evenly spaced)."""
    max_views: int = 4
    """Frames taken from a longer sequence when --frames is not given."""
    max_depth: float = 5.0
    """Depths beyond this are no measurement [m]."""
    segment: SegmentConfig = SegmentConfig()
    register: RegisterConfig = RegisterConfig()

    def check(self) -> None:
        """Every numeric option finite and in range (Real2SimError naming the flag)."""
        check_positive({"max-views": self.max_views, "max-depth": self.max_depth}, "")
        check_positive(dataclasses.asdict(self.segment), "segment.")
        check_positive(dataclasses.asdict(self.register), "register.")


def check_positive(values: dict, prefix: str) -> None:
    """Each number of `values` (booleans aside) positive and finite, else Real2SimError naming --PREFIX<flag>."""
    from real2sim.errors import Real2SimError

    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not (value > 0 and value != float("inf")):
            raise Real2SimError(f"--{prefix}{name.replace('_', '-')}: must be a positive finite number, got {value}")


@dataclasses.dataclass(frozen=True)
class SegmentCommandConfig:
    """`real2sim segment CAPTURE`: find the objects of a capture without masks from its depth and write
    their masks into it (mask_visib/, scene_gt.json, segmentation/ pictures), to inspect, correct and build."""

    capture: Path
    """A BOP scene folder (scene_camera.json, rgb/, depth/) without masks; nothing in it is changed,
    files are only added."""
    max_depth: float = 5.0
    """Depths beyond this are no measurement [m]."""
    segment: SegmentConfig = SegmentConfig()

    def check(self) -> None:
        """Every numeric option finite and in range (Real2SimError naming the flag)."""
        check_positive({"max-depth": self.max_depth}, "")
        check_positive(dataclasses.asdict(self.segment), "segment.")
