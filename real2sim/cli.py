"""Command line: thin; parses frozen configs, calls the library, maps errors to exit codes.

Exit codes: 0 ok, 1 build failed or (--strict) unstable, 2 bad input.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from real2sim.config import (
    BuildConfig,
    EvalConfig,
    ImportConfig,
    PreviewConfig,
    SegmentCommandConfig,
    SynthConfig,
    TrainConfig,
)
from real2sim.errors import BuildError, CaptureError, Real2SimError

if TYPE_CHECKING:
    from real2sim.manifest import Report


class RichProgress:
    """Per-object stage display on the terminal (rich)."""

    def __init__(self, console):
        from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console = console
        self.queue = None
        self.progress = Progress(SpinnerColumn(), TextColumn("{task.description:<28}"), BarColumn(bar_width=20),
                                 TextColumn("{task.fields[stage]}"), TimeElapsedColumn(), console=console,
                                 transient=False)
        self.tasks: dict[str, int] = {}
        self.stages = ["reconstruct", "watertight", "texture", "collision", "physics", "done"]

    def __enter__(self):
        self.progress.start()
        self.scene_task = self.progress.add_task("scene", total=None, stage="")
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:  # the error is the one line the user gets, not a half-drawn progress display
            self.progress.live.transient = True
        self.progress.stop()

    def stage(self, text: str) -> None:
        self.progress.update(self.scene_task, stage=text)

    def start(self, key: str, name: str) -> None:
        self.tasks[key] = self.progress.add_task(name, total=len(self.stages) - 1, stage="queued")

    def _event(self, key: str, stage: str) -> None:
        if key in self.tasks:
            done = self.stages.index(stage) if stage in self.stages else 0
            self.progress.update(self.tasks[key], completed=done, stage=stage)

    def events(self, events) -> None:
        """Show (key, stage) events as they came from the workers."""
        for event in events:
            self._event(*event)

    def finish(self, key: str, result) -> None:
        if key in self.tasks:
            stage = "[green]done" if result.ok else f"[red]failed: {result.error[:60]}"
            self.progress.update(self.tasks[key], completed=len(self.stages) - 1, stage=stage)


def _summary(console, report: Report, strict: bool) -> int:
    from rich.table import Table

    table = Table(title=f"real2sim build → {report.out}")
    for col in ("object", "status", "drift [mm]", "rotation [°]", "time [s]"):
        table.add_column(col)
    for name, o in report.objects.items():
        if not o.built:
            table.add_row(name, f"[red]failed: {o.error or ''}", "-", "-", "-")
            continue
        status = "[green]stable" if o.stable else "[yellow]unstable"
        if o.static:
            status = "[green]static"
        elif o.welded_to:
            status += f" (welded to {o.welded_to})"
        table.add_row(name, status, "-" if o.drift is None else f"{1000 * o.drift:.1f}",
                      "-" if o.rotation_deg is None else f"{o.rotation_deg:.2f}", f"{sum(o.timings.values()):.1f}")
    console.print(table)
    for name, o in report.objects.items():
        if o.built and o.cut_off_views:
            views = ("view " if len(o.cut_off_views) == 1 else "views ") + ", ".join(str(v) for v in o.cut_off_views)
            console.print(f"[yellow]{name}: the image border cuts it off ({views}): its extent beyond the "
                          "frame is a guess; a view that sees all of it fixes that")
    if report.warnings:
        console.print(f"[yellow]MuJoCo warnings: {report.warnings}")
    if report.usd_validation:
        console.print(f"[yellow]USD validation: {len(report.usd_validation)} issue(s), see report.json")
    console.print(f"total {report.timings['total']:.1f} s; scene {'stable' if report.stable else 'NOT stable'}")
    if strict and (not report.stable or report.failed):
        return 1
    return 0


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that the build cleans up like on Ctrl-C."""


def _raise_terminated(signum, frame):
    raise _Terminated


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM raises _Terminated in the main thread while inside (cleaned up like Ctrl-C)."""
    import signal

    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def build_main(config: BuildConfig, captures: tuple[Path, ...] = ()) -> int:
    """`real2sim build CAPTURE [CAPTURE ...]`: one capture into --out, or several (or a folder of
    capture folders) each into --out/<capture name>/."""
    try:
        with _sigterm_raises():
            return _build_main(config, captures or (config.capture,))
    except (KeyboardInterrupt, _Terminated) as exc:
        print("error: build interrupted; its workers were stopped and nothing half-written was left (of many "
              "captures, the twins already finished stay)", file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else 143


def _check_backend(reconstructor: str, recon) -> None:
    """What the backend needs from disk, before any work: a RecGen checkpoint, a predictions folder."""
    if reconstructor == "recgen":
        from real2sim.recgen.backend import WEIGHTS

        checkpoint = recon.checkpoint or WEIGHTS
        if not Path(checkpoint).is_file():
            raise Real2SimError(f"{checkpoint}: RecGen checkpoint not found (train one with `real2sim train`)")
    elif reconstructor == "import":
        from real2sim.recon.imported import check_predictions

        if recon.predictions is None:
            raise Real2SimError("--reconstructor import needs --recon.predictions DIR (a folder with predictions.json)")
        check_predictions(recon.predictions)


def _build_main(config: BuildConfig, captures: tuple[Path, ...]) -> int:
    from rich.console import Console

    from real2sim.capture import capture_folders, is_capture
    from real2sim.pipeline import build, build_many

    console = Console(stderr=True)
    try:
        config.check()
        if config.preview and "mjcf" not in config.formats():
            raise Real2SimError("--preview needs the MJCF output (--format mjcf or mjcf,usd)")
        _check_backend(config.reconstructor, config.recon)
        many = None
        if len(captures) > 1:
            many = capture_folders(list(captures))
        elif not is_capture(captures[0]):
            with contextlib.suppress(CaptureError):  # else build() names what the capture lacks
                many = capture_folders(list(captures))
        if many is not None and config.preview:
            raise Real2SimError("--preview builds one capture; preview a twin of this build afterwards")
        with contextlib.ExitStack() as stack:
            executor = _cluster(config, stack)
            with RichProgress(console) as progress:  # build() checks --out, then the capture, before any work
                if many is not None:
                    outcomes = build_many(config, many, Path(config.out or "out"), progress, executor)
                else:
                    report = build(config, progress, executor=executor)
            if executor is not None:
                console.print(executor.summary())
    except CaptureError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except Real2SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if many is not None:
        return _many_summary(console, outcomes, config.strict)
    code = _summary(console, report, config.strict)
    if config.preview:
        if report.out is None:  # build() always sets it
            raise RuntimeError("build() returned a report without its output directory")
        return preview_main(PreviewConfig(Path(report.out), config.preview_host, config.preview_port)) or code
    return code


def _cluster(config: BuildConfig | SynthConfig | EvalConfig, stack: contextlib.ExitStack):
    """The Ray cluster of --ray (local, --workers CPUs) or --ray-address, connected until `stack`
    closes; None without either."""
    if not (config.ray or config.ray_address):
        return None
    from real2sim.cluster import Cluster

    return stack.enter_context(Cluster(config.ray_address, num_cpus=None if config.ray_address else config.workers))


def _many_summary(console, outcomes, strict: bool) -> int:
    """One row per capture; exit 2 if any was bad input or refused, else 1 if any failed (or, --strict, is
    unstable)."""
    from rich.table import Table

    table = Table(title=f"real2sim build: {len(outcomes)} captures")
    for col in ("capture", "status", "objects", "stable", "time [s]", "twin"):
        table.add_column(col)
    for o in outcomes:
        r = o.report
        if r is None:
            table.add_row(str(o.capture), f"[red]{o.status}", "-", "-", "-", "-")
            continue
        status = "[green]built" if o.status == "built" else "[cyan]up to date (not rebuilt)"
        objects = f"{r.built} built" + (f", [red]{r.failed} failed" if r.failed else "")
        table.add_row(str(o.capture), status, objects, "[green]yes" if r.stable else "[yellow]no",
                      f"{r.timings.get('total', 0.0):.1f}" if o.status == "built" else "-", str(o.out))
    console.print(table)
    for o in outcomes:
        if o.report is None:
            print(f"error: {o.error}", file=sys.stderr)  # whole, one line each, as a single build's
    counts = {s: sum(o.status == s for o in outcomes) for s in ("built", "current", "failed", "bad input", "refused")}
    console.print(", ".join(f"{n} {s if s != 'current' else 'up to date'}" for s, n in counts.items() if n))
    if counts["bad input"] or counts["refused"]:
        return 2
    if counts["failed"] or (strict and any(not o.report.stable or o.report.failed for o in outcomes if o.report)):
        return 1
    return 0


def preview_main(config: PreviewConfig) -> int:
    from real2sim.preview import serve

    if not 0 <= config.port <= 65535:
        print(f"error: --port: must be 0-65535 (0 = any free port), got {config.port}", file=sys.stderr)
        return 2
    try:
        serve(config.build, config.host, config.port, out=lambda msg: print(msg, file=sys.stderr, flush=True))
    except Real2SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # port in use, cannot bind
        print(f"error: cannot serve on {config.host}:{config.port} ({exc.strerror or exc})", file=sys.stderr)
        return 2
    return 0


def synth_main(config: SynthConfig) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from real2sim.synth.generate import generate
    from real2sim.synth.spec import load_spec

    console = Console(stderr=True)
    try:
        spec = load_spec(config.spec)
        with contextlib.ExitStack() as stack:
            executor = _cluster(config, stack)
            with Progress(TextColumn("synth {task.fields[name]}"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("scenes · {task.fields[views]} views"), TimeElapsedColumn(),
                          console=console) as bar:
                task = bar.add_task("scenes", total=config.scenes, name=spec.name, views=0)
                summary = generate(spec, config.out, config.scenes, config.seed, config.workers, config.overwrite,
                                   progress=lambda done, total, views: bar.update(task, completed=done, views=views),
                                   executor=executor)
    except Real2SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    console.print(f"wrote {summary['scenes']} scenes, {summary['views']} views, {summary['objects']} objects to "
                  f"{config.out} in {summary['seconds']:.1f} s ({summary['views_per_second']:.2f} views/s)")
    return 0


def eval_main(config: EvalConfig) -> int:
    import dataclasses

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from real2sim.capture import GroundTruthModels, find_split, list_scenes
    from real2sim.eval.harness import evaluate
    from real2sim.eval.report import markdown_table

    console = Console(stderr=True)
    if config.out is None and config.builds is None:
        print("error: --out DIR is required (or --builds DIR to score an earlier run)", file=sys.stderr)
        return 2
    if any(v not in (1, 2) for v in config.views):
        print(f"error: --views: only 1 and 2 are supported, got {list(config.views)}", file=sys.stderr)
        return 2
    unknown = [b for b in config.baselines if b not in ("naive", "oracle", "geometric")]
    if unknown:
        print(f"error: --baselines: unknown baseline {unknown[0]!r} (valid: naive, oracle, geometric)", file=sys.stderr)
        return 2
    config = dataclasses.replace(config, out=config.out or config.builds)
    try:
        config.recon.check()
        _check_backend(config.reconstructor, config.recon)
        list_scenes(find_split(config.dataset, config.split), tuple(config.scenes), config.max_scenes)
        GroundTruthModels(config.dataset)  # bad input: before any display
        with contextlib.ExitStack() as stack:
            executor = _cluster(config, stack)
            with Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[what]}"),
                          TimeElapsedColumn(), console=console) as bar:
                task = bar.add_task("eval", total=None, what="")
                results = evaluate(config, lambda done, total, what: bar.update(task, completed=done, total=total,
                                                                                 what=what), executor)
    except Real2SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(results))
    console.print(f"results in {config.out}: results.json, results.csv, table.md, occlusion_bins.png, per_object.png")
    return 0


def train_main(config: TrainConfig) -> int:
    from real2sim.recgen.train import train

    for root in config.data:
        if not (Path(root) / "models").is_dir():
            print(f"error: {root}: not a BOP / real2sim synth dataset (no models/)", file=sys.stderr)
            return 2
    try:
        summary = train(config.config, config.data, config.out, config.vae_steps, config.flow_steps, config.batch,
                        config.lr, config.seed, config.appearance_steps, config.dinov2, config.device,
                        log=lambda msg: print(msg, file=sys.stderr, flush=True))
    except (Real2SimError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"trained {summary['steps']} steps on {summary['samples']} samples in {summary['seconds']:.0f} s; "
          f"checkpoint in {config.out}/checkpoint.safetensors", file=sys.stderr)
    return 0


def _ingest(run, config, next_step: str) -> int:
    """Run an ingest command: its progress on stderr, one line on error, Ctrl-C / SIGTERM clean."""
    try:
        with _sigterm_raises():
            result = run(config, log=lambda msg: print(msg, file=sys.stderr, flush=True))
    except Real2SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, _Terminated) as exc:
        print("error: interrupted; nothing was written", file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else 143
    if result.registration is not None:
        for view, fitness, rmse, method in zip(result.report["views"], result.registration.fitness,
                                               result.registration.rmse, result.registration.method, strict=True):
            if method != "first":
                print(f"view {view['frame']}: registered ({method}), {fitness:.0%} of its object points within "
                      f"1 cm, RMS {1000 * rmse:.1f} mm", file=sys.stderr)
    print(next_step.format(out=result.out), file=sys.stderr)
    return 0


def import_main(config: ImportConfig) -> int:
    from real2sim.ingest.importer import import_capture

    return _ingest(import_capture, config, "next: look at {out}/segmentation, then `real2sim build {out}`")


def segment_main(config: SegmentCommandConfig) -> int:
    from real2sim.ingest.importer import segment_capture

    return _ingest(segment_capture, config, "next: look at {out}/segmentation (edit mask_visib/ and scene_gt.json "
                                            "if needed), then `real2sim build {out}`")


def _with_positional(cls: type, field: str, many: bool = False) -> type:
    """`cls` with `field` a positional argument, one or (many) several paths (tyro stays out of the
    library's config module)."""
    import dataclasses

    import tyro

    kind = tyro.conf.Positional[tuple[Path, ...]] if many else tyro.conf.Positional[Path]
    return dataclasses.make_dataclass(cls.__name__, [(field, kind)], bases=(cls,), frozen=True)


class _Command(NamedTuple):
    """A subcommand: its frozen config class, the function that runs it, its one-line help."""

    config: type
    run: Callable[..., int]
    """Takes an instance of `config` (the pairing differs per command, so the type cannot say which)."""
    description: str


COMMANDS = {
    "build": _Command(BuildConfig, build_main, "Build a MuJoCo / USD digital twin from an RGB-D capture."),
    "eval": _Command(EvalConfig, eval_main, "Score reconstructions on a BOP dataset with the paper's metrics."),
    "train": _Command(TrainConfig, train_main, "Train the RecGen reconstructor on real2sim synth data."),
    "preview": _Command(PreviewConfig, preview_main, "Look at a built scene in the browser (viser) and simulate it."),
    "synth": _Command(SynthConfig, synth_main, "Generate a synthetic BOP dataset with ground truth from a scene spec."),
    "import": _Command(ImportConfig, import_main,
                       "Turn RGB-D frames as a sensor wrote them into a capture: masks and registration found."),
    "segment": _Command(SegmentCommandConfig, segment_main,
                        "Find the objects of a capture without masks from its depth; write their masks."),
}

POSITIONAL = {"build": "capture", "eval": "dataset", "preview": "build", "synth": "spec", "import": "source",
              "segment": "capture"}


def main(argv: list[str] | None = None) -> int:
    import dataclasses

    import tyro

    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        usage = f"usage: real2sim {{{','.join(COMMANDS)}}} ...\n\n" + "\n".join(
            f"  {k:8s}{v.description}" for k, v in COMMANDS.items())
        print(usage, file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    cls, run, description = COMMANDS[argv[0]]
    if argv[0] in POSITIONAL:
        many = argv[0] == "build"  # build CAPTURE [CAPTURE ...]
        parsed: object = tyro.cli(_with_positional(cls, POSITIONAL[argv[0]], many), args=argv[1:],
                                  prog=f"real2sim {argv[0]}", description=description)
        values = {f.name: getattr(parsed, f.name) for f in dataclasses.fields(cls)}
        if many:
            captures = values["capture"]
            if not captures:
                print("error: real2sim build: give a capture folder (or several, or a folder of them)", file=sys.stderr)
                return 2
            config = cls(**{**values, "capture": captures[0]})  # picklable again
            return build_main(config, captures)
        config = cls(**values)
    else:
        config = tyro.cli(cls, args=argv[1:], prog=f"real2sim {argv[0]}", description=description)
    return run(config)


if __name__ == "__main__":
    sys.exit(main())


def entry_point() -> None:
    sys.exit(main())
