"""Many captures in one `real2sim build`, and the work spread over a Ray cluster (real2sim.cluster)."""

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, make_capture, run_cli

from real2sim.manifest import Manifest


def _split(tmp_path: Path) -> Path:
    """A BOP-split-like folder of two captures: the tiny box-and-can scene seen once and twice."""
    split = tmp_path / "test"
    split.mkdir()
    shutil.move(make_capture(tmp_path / "one"), split / "000001")
    shutil.move(make_capture(tmp_path / "two", n_views=2), split / "000002")
    return split


def _files(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def serial_build(tmp_path_factory):
    """(split, its twins, their cache): a folder of two good captures and a bad one built with
    `--workers 1`, as a user runs it; the bad capture is removed afterwards."""
    root = tmp_path_factory.mktemp("many")
    split = _split(root)
    bad = split / "000003"
    shutil.copytree(split / "000001", bad)
    (bad / "scene_camera.json").write_text("{not json")
    out = root / "twins"
    proc = run_cli("build", split, "--out", out, "--workers", "1", cache=root / "cache")
    assert proc.returncode == 2, proc.stderr[-3000:]  # one bad capture: reported, the others built
    assert "scene_camera.json" in proc.stderr and "2 built, 1 bad input" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["000001", "000002"]  # nothing of the bad one
    shutil.rmtree(bad)
    return split, out, root / "cache"


def test_a_folder_of_captures_builds_one_twin_each_and_skips_the_current_ones(serial_build, tmp_path):
    for name in ("000001", "000002"):
        manifest = Manifest.load(serial_build[1] / name)
        assert len(manifest.objects) == 2 and Path(manifest.capture).name == name
        assert json.loads((serial_build[1] / name / "report.json").read_text())["stable"]
    split, out, cache = (tmp_path / "test", tmp_path / "twins", tmp_path / "cache")
    for source, copy in zip(serial_build, (split, out, cache), strict=True):
        shutil.copytree(source, copy)
    before = _files(out)
    again = run_cli("build", split, "--out", out, "--workers", "2", cache=cache)  # --workers: same twins
    assert again.returncode == 0, again.stderr[-3000:]
    assert "2 up to date" in again.stderr
    assert _files(out) == before  # not rebuilt: not a file rewritten

    capture_json = json.loads((split / "000001" / "capture.json").read_text())
    capture_json["objects"]["1"]["density"] = 400.0  # the capture changed: its twin is stale
    (split / "000001" / "capture.json").write_text(json.dumps(capture_json))
    third = run_cli("build", split, "--out", out, cache=cache)
    assert third.returncode == 0, third.stderr[-3000:]
    assert "1 built, 1 up to date" in third.stderr
    after = _files(out)
    assert {k: v for k, v in after.items() if k.startswith("000002/")} == \
        {k: v for k, v in before.items() if k.startswith("000002/")}
    box = next(o for o in Manifest.load(out / "000001").objects if o.key == "1")
    assert box.density == pytest.approx(400.0)


def test_twin_folders_never_land_on_a_capture(tmp_path):
    split = tmp_path / "test"
    split.mkdir()
    shutil.move(make_capture(tmp_path), split / "000001")
    shutil.copytree(split / "000001", split / "000002")
    before = _files(split)
    proc = run_cli("build", split, "--out", split, cache=tmp_path / "cache")  # DIR/<name> is each capture
    assert proc.returncode == 2 and "2 refused" in proc.stderr
    assert "is, holds or lies inside the capture" in proc.stderr
    assert _files(split) == before
    twice = run_cli("build", split / "000001", split / "000001", "--out", tmp_path / "o", cache=tmp_path / "cache")
    assert twice.returncode == 2 and "the same capture given twice" in twice.stderr
    assert not (tmp_path / "o").exists()


def _poses(folder: Path) -> dict[str, np.ndarray]:
    manifest = Manifest.load(folder)
    return {o.name: np.asarray(o.T_world_body) for o in manifest.objects}


def _without_timings(report: dict) -> dict:
    report.pop("timings")
    for obj in report["objects"].values():
        obj.pop("timings")
        obj.get("collision", {}).pop("cached", None)
        for candidate in obj.get("collision", {}).get("tried", []):
            candidate.pop("seconds")
    return report


def test_a_ray_build_gives_the_twins_of_a_serial_build(serial_build, tmp_path):
    pytest.importorskip("ray")
    split, serial, _ = serial_build
    on_ray = run_cli("build", split, "--out", tmp_path / "ray", "--ray", "--workers", "2",
                     cache=tmp_path / "cache_ray")  # its own cache: every object is a Ray task
    assert on_ray.returncode == 0, on_ray.stderr[-3000:]
    assert "Ray: 6 tasks" in on_ray.stderr  # 4 objects and 2 twins, every one a task
    for name in ("000001", "000002"):
        a, b = _poses(serial / name), _poses(tmp_path / "ray" / name)
        assert a.keys() == b.keys()
        for key in a:
            assert np.abs(a[key] - b[key]).max() <= 1e-9
        files_a = json.loads((serial / name / "manifest.json").read_text())["files"]
        files_b = json.loads((tmp_path / "ray" / name / "manifest.json").read_text())["files"]
        del files_a["report.json"], files_b["report.json"]  # its timings differ
        assert files_a == files_b  # every asset, mesh and scene file byte for byte
        report_a, report_b = (_without_timings(json.loads((run / name / "report.json").read_text()))
                              for run in (serial, tmp_path / "ray"))
        assert report_a == report_b  # the same settling, drifts and collision choices


def _dataset_digest(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.name != "synth.json":  # (its timings and worker count differ)
            h.update(path.relative_to(root).as_posix().encode() + path.read_bytes())
    return h.hexdigest()


def test_on_ray_synth_writes_the_serial_dataset_and_a_task_whose_worker_dies_is_run_again(tmp_path):
    pytest.importorskip("ray")
    from real2sim.cluster import Cluster
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import ImageSpec, load_spec

    spec = dataclasses.replace(load_spec(REPO / "scenes" / "tabletop.yaml"), image=ImageSpec(160, 120, 150.0, 150.0))
    generate(spec, tmp_path / "serial", scenes=2, seed=5)
    marker = tmp_path / "attempts"

    def dies_the_first_time(x):  # nested: Ray ships it by value, the test module need not be importable
        import os

        with open(marker, "a") as f:
            f.write("x")
        if len(marker.read_text()) == 1:
            os._exit(1)  # the worker process dies mid-task, as when a node is lost
        return 2 * x

    with Cluster(num_cpus=2) as cluster:
        generate(spec, tmp_path / "ray", scenes=2, seed=5, executor=cluster)
        assert sum(cluster.tasks_per_node.values()) == 2  # one task a scene
        assert cluster.get(cluster.submit(dies_the_first_time, 21)) == 42
    assert marker.read_text() == "xx"  # run twice: the first worker died
    assert _dataset_digest(tmp_path / "ray") == _dataset_digest(tmp_path / "serial")


def _dies_the_first_time(marker: Path, x: int) -> int:
    with open(marker, "a") as f:
        f.write("x")
    if len(marker.read_text()) == 1:
        os._exit(1)  # as a segfault in native code: the process pool breaks
    return 2 * x


def _slow_double(x: int) -> int:
    time.sleep(0.5)
    return 2 * x


def test_a_local_worker_that_dies_costs_no_job():
    """One forked worker dies mid-job: the pool breaks, taking the other worker's job with it; both
    are run again and give their results."""
    from real2sim.pipeline import LocalPool

    with tempfile.TemporaryDirectory() as tmp, LocalPool(2) as pool:
        marker = Path(tmp) / "attempts"
        innocent = pool.submit(_slow_double, 5)
        dying = pool.submit(_dies_the_first_time, marker, 21)
        assert pool.get(dying) == 42 and pool.get(innocent) == 10
        assert marker.read_text() == "xx"
        assert pool.get(pool.submit(_slow_double, 1)) == 2  # the pool works on


def test_twin_folders_are_named_apart_by_as_many_parents_as_needed(tmp_path):
    from real2sim.errors import CaptureError
    from real2sim.pipeline import twin_names

    captures = [tmp_path / "ycbv" / "test" / "000048", tmp_path / "lmo" / "test" / "000048",
                tmp_path / "lmo" / "test" / "000049"]
    assert twin_names(captures) == ["ycbv_test_000048", "lmo_test_000048", "000049"]
    with pytest.raises(CaptureError, match="the same capture given twice"):
        twin_names([captures[0], tmp_path / "ycbv" / "test" / "000048"])


def test_a_ray_address_nobody_answers_is_one_line_at_once(tmp_path):
    pytest.importorskip("ray")
    capture = make_capture(tmp_path)
    t = time.perf_counter()
    proc = run_cli("build", capture, "--out", tmp_path / "out", "--ray-address", "127.0.0.1:1", cache=tmp_path / "c")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("error: --ray-address 127.0.0.1:1: no Ray cluster answers")
    assert time.perf_counter() - t < 60  # Ray alone retries for minutes
    assert not (tmp_path / "out").exists()
