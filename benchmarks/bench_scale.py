"""Scale-out: many captures in one build, and synth, on 1 vs 2 workers, on a local Ray cluster, and
on a two-node Ray cluster started on this machine.

    python benchmarks/bench_scale.py [--captures 4] [--synth-scenes 8] [--out bench_out/scale]
                                     [--skip-two-node] [--skip-synth]

Captures: `real2sim synth scenes/third_party.yaml --scenes N --seed 0` (the third-party meshes are
downloaded once, see benchmarks/third_party_meshes.py). Every build is cold (its own empty cache),
through the CLI as a user runs it:

- `real2sim build DATA/test --out ... --workers 1`, `--workers 2`, `--ray --workers 2`;
- `ray start --head --num-cpus 1` + `ray start --address HEAD --num-cpus 1` (two nodes on this
  machine), then `--ray-address HEAD`: which node ran how many tasks, and whether every twin is
  the serial build's (every file but report.json byte for byte, poses to 1e-9).

Prints Markdown tables; the per-object scheduling overhead is (Ray wall − 2-worker pool wall) /
objects, start-up of the local cluster included.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "osmesa")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
MARK = ".bench_scale"


def real2sim(*args, env: dict | None = None) -> tuple[float, str]:
    """(wall seconds, stderr) of `real2sim ARGS`; exits on failure."""
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "real2sim.cli", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "200", **(env or {})})
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"real2sim {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall, proc.stderr


def build(data: Path, out: Path, *flags) -> float:
    shutil.rmtree(out, ignore_errors=True)
    wall, _ = real2sim("build", data / "test", "--out", out / "twins", *flags,
                       env={"REAL2SIM_CACHE": str(out / "cache")})
    return wall


def same_twins(a: Path, b: Path) -> tuple[int, int, float]:
    """(twins compared, twins identical, largest pose difference) between two build-many outputs."""
    names = sorted(p.name for p in a.iterdir())
    identical, worst = 0, 0.0
    for name in names:
        ma, mb = (json.loads((root / name / "manifest.json").read_text()) for root in (a, b))
        fa, fb = ({k: v for k, v in m["files"].items() if k != "report.json"} for m in (ma, mb))
        poses = [np.abs(np.array(oa["T_world_body"]) - np.array(ob["T_world_body"])).max()
                 for oa, ob in zip(ma["objects"], mb["objects"], strict=True)]
        worst = max([worst, *poses])
        identical += fa == fb and max(poses, default=0.0) <= 1e-9
    return len(names), identical, worst


def objects_in(twins: Path) -> int:
    return sum(len(json.loads((p / "manifest.json").read_text())["objects"]) for p in twins.iterdir())


def two_node_build(data: Path, out: Path, port: int) -> tuple[float, str]:
    """A build on a head and a worker node of this machine (1 CPU each); (wall, the nodes line)."""
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or "ray"
    subprocess.run([ray, "stop", "--force"], capture_output=True)
    head = f"127.0.0.1:{port}"
    try:
        subprocess.run([ray, "start", "--head", "--port", str(port), "--num-cpus", "1", "--include-dashboard",
                        "false", "--disable-usage-stats"], check=True, capture_output=True)
        subprocess.run([ray, "start", "--address", head, "--num-cpus", "1", "--disable-usage-stats"], check=True,
                       capture_output=True)
        shutil.rmtree(out, ignore_errors=True)
        t = time.perf_counter()
        _, stderr = real2sim("build", data / "test", "--out", out / "twins", "--ray-address", head,
                             env={"REAL2SIM_CACHE": str(out / "cache")})
        wall = time.perf_counter() - t
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True)
    nodes = re.search(r"Ray: .*", stderr)
    return wall, nodes.group(0) if nodes else "(no node summary printed)"


def ray_overheads(data: Path, tasks: int = 30) -> tuple[float, float, float]:
    """(local cluster start-up [s], a no-op task's round trip [s], an object job's round trip [s]:
    its observations to a worker and an ObjectResult-sized value back, nothing computed)."""
    from real2sim.capture import load_capture
    from real2sim.cluster import Cluster
    from real2sim.config import BuildConfig
    from real2sim.pipeline import object_jobs
    from real2sim.support import estimate_support

    capture_dir = sorted((data / "test").iterdir())[0]
    config = BuildConfig(capture=capture_dir)
    capture = load_capture(capture_dir)
    jobs = object_jobs(capture, config, estimate_support(capture, config.support).T_world_capture, None)
    t = time.perf_counter()
    with Cluster(num_cpus=2) as cluster:
        cluster.get(cluster.submit(_noop))  # the first worker started
        start = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(tasks):
            cluster.get(cluster.submit(_noop))
        noop = (time.perf_counter() - t) / tasks
        t = time.perf_counter()
        for i in range(tasks):
            cluster.get(cluster.submit(_echo_size, jobs[i % len(jobs)]))
        job = (time.perf_counter() - t) / tasks
    return start, noop, job


def _noop() -> None:
    return None


def _echo_size(job) -> int:
    return sum(o.rgb.nbytes + o.depth.nbytes for o in job.observations)


def synth_rate(spec: Path, out: Path, scenes: int, *flags) -> tuple[float, float]:
    shutil.rmtree(out, ignore_errors=True)
    wall, _ = real2sim("synth", spec, "--out", out, "--scenes", scenes, "--seed", 0, *flags)
    summary = json.loads((out / "synth.json").read_text())
    return wall, summary["views"] / wall


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--captures", type=int, default=4)
    parser.add_argument("--synth-scenes", type=int, default=8)
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "scale")
    parser.add_argument("--port", type=int, default=6399)
    parser.add_argument("--skip-two-node", action="store_true")
    parser.add_argument("--skip-synth", action="store_true")
    parser.add_argument("--overheads-only", action="store_true", help="only the Ray task overheads (needs DATA)")
    args = parser.parse_args()
    out = args.out.resolve()
    if out.exists() and any(out.iterdir()) and not (out / MARK).exists():
        sys.exit(f"{out}: exists and was not written by this benchmark; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / MARK).touch()

    from benchmarks.third_party_meshes import prepare

    data = out / "data"
    if not args.overheads_only:
        prepare(REPO / "bench_out" / "third_party_meshes")
        shutil.rmtree(data, ignore_errors=True)
        real2sim("synth", REPO / "scenes" / "third_party.yaml", "--out", data, "--scenes", args.captures, "--seed", 0)
    start, noop, job = ray_overheads(data)
    print(f"\nRay, local cluster of 2 CPUs: start-up (to the first task's result) {start:.1f} s; a task's round "
          f"trip {1000 * noop:.1f} ms empty, {1000 * job:.1f} ms with an object's observations")
    if args.overheads_only:
        return

    walls = {"1 worker": build(data, out / "serial", "--workers", 1),
             "2 workers (local processes)": build(data, out / "pool", "--workers", 2),
             "2 workers (--ray, local cluster)": build(data, out / "ray", "--ray", "--workers", 2)}
    objects = objects_in(out / "serial" / "twins")
    print(f"\nbuild {args.captures} third-party captures ({objects} objects), cold:\n")
    print("| run | wall [s] | speed-up | twins identical to the serial build |")
    print("|---|---|---|---|")
    for run, wall in walls.items():
        folder = {"1 worker": "serial", "2 workers (local processes)": "pool",
                  "2 workers (--ray, local cluster)": "ray"}[run]
        n, same, worst = same_twins(out / "serial" / "twins", out / folder / "twins")
        print(f"| {run} | {wall:.1f} | {walls['1 worker'] / wall:.2f}× | {same}/{n} (max pose Δ {worst:.1e}) |")
    overhead = (walls["2 workers (--ray, local cluster)"] - walls["2 workers (local processes)"]) / objects
    print(f"\nRay's extra wall time per object over the local processes (start-up included): {overhead:.2f} s")

    if not args.skip_two_node:
        wall, nodes = two_node_build(data, out / "two_node", args.port)
        n, same, worst = same_twins(out / "serial" / "twins", out / "two_node" / "twins")
        print(f"\ntwo-node Ray cluster on this machine (1 CPU each): {wall:.1f} s; {nodes}; "
              f"{same}/{n} twins identical to the serial build (max pose Δ {worst:.1e})")

    if not args.skip_synth:
        spec = REPO / "scenes" / "tabletop.yaml"
        rates = {"1 worker": synth_rate(spec, out / "synth1", args.synth_scenes, "--workers", 1),
                 "2 workers": synth_rate(spec, out / "synth2", args.synth_scenes, "--workers", 2),
                 "--ray (2 CPUs)": synth_rate(spec, out / "synth_ray", args.synth_scenes, "--ray", "--workers", 2)}
        print(f"\nsynth scenes/tabletop.yaml, {args.synth_scenes} scenes:\n")
        print("| run | wall [s] | views/s | speed-up |")
        print("|---|---|---|---|")
        for run, (wall, rate) in rates.items():
            print(f"| {run} | {wall:.1f} | {rate:.2f} | {rates['1 worker'][0] / wall:.2f}× |")


if __name__ == "__main__":
    main()
