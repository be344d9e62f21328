"""Many captures in one `real2sim build`, and the work spread over a Ray cluster (real2sim.cluster)."""

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLE, REPO, make_capture, run_cli

from real2sim.manifest import Manifest


def _split(tmp_path: Path) -> Path:
    """A BOP-split-like folder of two captures: the tiny box-and-can scene and the bundled example."""
    split = tmp_path / "test"
    split.mkdir()
    shutil.move(make_capture(tmp_path), split / "000001")
    shutil.copytree(EXAMPLE, split / "000002")
    return split


def _files(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def test_a_folder_of_captures_builds_one_twin_each_and_skips_the_current_ones(tmp_path):
    split = _split(tmp_path)
    bad = split / "000003"
    shutil.copytree(split / "000001", bad)
    (bad / "scene_camera.json").write_text("{not json")
    out = tmp_path / "twins"
    proc = run_cli("build", split, "--out", out, "--workers", "2", cache=tmp_path / "cache")
    assert proc.returncode == 2, proc.stderr[-3000:]  # one bad capture: reported, the others built
    assert "scene_camera.json" in proc.stderr and "2 built" in proc.stderr and "1 bad input" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["000001", "000002"]  # nothing of the bad one
    for name, objects in (("000001", 2), ("000002", 3)):
        manifest = Manifest.load(out / name)
        assert len(manifest.objects) == objects and Path(manifest.capture).name == name
        assert json.loads((out / name / "report.json").read_text())["stable"]
    before = _files(out)

    shutil.rmtree(bad)
    again = run_cli("build", split, "--out", out, cache=tmp_path / "cache")
    assert again.returncode == 0, again.stderr[-3000:]
    assert "2 up to date" in again.stderr
    assert _files(out) == before  # not rebuilt: not a file rewritten

    camera = json.loads((split / "000001" / "scene_camera.json").read_text())
    camera["0"]["cam_K"][0] *= 1.01  # the capture changed: its twin is stale
    (split / "000001" / "scene_camera.json").write_text(json.dumps(camera))
    third = run_cli("build", split, "--out", out, cache=tmp_path / "cache")
    assert third.returncode == 0, third.stderr[-3000:]
    assert "1 built, 1 up to date" in third.stderr
    after = _files(out)
    assert {k: v for k, v in after.items() if k.startswith("000002/")} == \
        {k: v for k, v in before.items() if k.startswith("000002/")}
    assert after["000001/manifest.json"] != before["000001/manifest.json"]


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
    assert twice.returncode == 2 and "a capture given twice" in twice.stderr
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


def test_a_ray_build_gives_the_twins_of_a_serial_build(tmp_path):
    pytest.importorskip("ray")
    split = _split(tmp_path)
    serial = run_cli("build", split, "--out", tmp_path / "serial", "--workers", "1", cache=tmp_path / "cache_serial")
    assert serial.returncode == 0, serial.stderr[-3000:]
    on_ray = run_cli("build", split, "--out", tmp_path / "ray", "--ray", "--workers", "2",
                     cache=tmp_path / "cache_ray")  # its own cache: every object is a Ray task
    assert on_ray.returncode == 0, on_ray.stderr[-3000:]
    for name in ("000001", "000002"):
        a, b = _poses(tmp_path / "serial" / name), _poses(tmp_path / "ray" / name)
        assert a.keys() == b.keys()
        for key in a:
            assert np.abs(a[key] - b[key]).max() <= 1e-9
        files_a = json.loads((tmp_path / "serial" / name / "manifest.json").read_text())["files"]
        files_b = json.loads((tmp_path / "ray" / name / "manifest.json").read_text())["files"]
        del files_a["report.json"], files_b["report.json"]  # its timings differ
        assert files_a == files_b  # every asset, mesh and scene file byte for byte
        report_a, report_b = (_without_timings(json.loads((tmp_path / run / name / "report.json").read_text()))
                              for run in ("serial", "ray"))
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
        assert cluster.get(cluster.submit(dies_the_first_time, 21)) == 42
    assert marker.read_text() == "xx"  # run twice: the first worker died
    assert _dataset_digest(tmp_path / "ray") == _dataset_digest(tmp_path / "serial")
