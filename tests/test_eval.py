"""real2sim eval: metrics against independent formulas, and the harness end to end on synthetic data."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import trimesh
from conftest import REPO
from scipy.spatial.transform import Rotation

from real2sim.cli import main as cli_main
from real2sim.eval import metrics


def _brute_force_adi(gt, pred):
    """BOP toolkit `adi`, written out: for every GT point the distance to its nearest predicted point."""
    d = np.sqrt(((gt[:, None, :] - pred[None, :, :]) ** 2).sum(-1))
    return d.min(axis=1).mean()


def test_one_way_adds_is_bop_adi():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(400, 3))
    pred = gt @ Rotation.from_euler("z", 30, degrees=True).as_matrix().T + [0.1, 0, 0] + rng.normal(0, 0.01, gt.shape)
    assert metrics.adi(gt, pred) == pytest.approx(_brute_force_adi(gt, pred), rel=1e-12)
    assert metrics.adi(pred, gt) == pytest.approx(_brute_force_adi(pred, gt), rel=1e-12)


@pytest.mark.parametrize("mesh", [trimesh.creation.box((0.1, 0.06, 0.04)), trimesh.creation.cylinder(0.03, 0.12),
                                  trimesh.creation.icosphere(3, 0.05), trimesh.creation.cylinder(0.1, 0.01)])
def test_add_sb_of_a_mesh_with_itself_is_at_the_sampling_floor(mesh):
    s = metrics.score(mesh, mesh, seed=3)  # independent samplings of the same surface
    assert 0 < s.add_sb <= 0.005 and s.cd_norm <= 0.005 and s.dre < 1e-9


@pytest.mark.parametrize("angle, shift", [(10, [0.02, 0, 0]), (-8, [0, 0.015, -0.01]), (5, [0, 0, 0.02])])
def test_cd_norm_ignores_rigid_pose_error(angle, shift):
    gt = trimesh.creation.box((0.1, 0.06, 0.04))
    pred = trimesh.creation.box((0.1, 0.06, 0.05))  # a shape error of 1 cm in height
    base = metrics.score(gt, pred)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(angle) * np.array([0.3, 0.5, 0.8])
                                     / np.linalg.norm([0.3, 0.5, 0.8])).as_matrix()
    T[:3, 3] = shift
    moved = metrics.score(gt, pred.copy().apply_transform(T))
    assert abs(moved.cd_norm - base.cd_norm) <= 0.002
    assert moved.add_sb > base.add_sb + 0.02  # the pose metric does see it


def test_dre_exact_on_boxes():
    gt = trimesh.creation.box((0.1, 0.06, 0.04))
    pred = trimesh.creation.box((0.12, 0.06, 0.04))
    d_gt, d_pred = np.sqrt(0.1**2 + 0.06**2 + 0.04**2), np.sqrt(0.12**2 + 0.06**2 + 0.04**2)
    assert metrics.diameter(gt) == pytest.approx(d_gt, rel=1e-12)
    assert metrics.score(gt, pred).dre == pytest.approx(abs(d_pred - d_gt) / d_gt, rel=1e-9)


def test_bins_and_summary():
    assert metrics.occlusion_bin(0.0) == "0-3%" and metrics.occlusion_bin(0.25) == "20-40%"
    assert metrics.occlusion_bin(0.75) is None
    rows = [{"add_sb": 0.04, "cd_norm": 0.02, "dre": 0.01}, {"add_sb": 0.08, "cd_norm": 0.04, "dre": 0.2},
            {**dataclasses.asdict(metrics.FAILED), "failed": True}]
    s = metrics.summarise(rows)
    assert s["n"] == 3 and s["failed"] == 1
    assert s["add_sb@0.05"] == pytest.approx(1 / 3) and s["add_sb@0.1"] == pytest.approx(2 / 3)
    assert s["add_sb"] == pytest.approx((0.04 + 0.08 + 1.0) / 3)


def test_the_table_says_where_the_reconstructor_is_behind_the_naive_hull():
    """Issue 18's goal is 'ahead of the naive hull in every occlusion bin and on every metric': the
    table names each (bin, metric) where it is not, for the estimate and the twin as written alike."""
    from types import SimpleNamespace

    from real2sim.eval.report import assemble, by_bin_table, markdown_table

    def sample(method, bin_, add_sb, dre):
        return {"method": method, "bin": bin_, "object": "mug", "add_sb": add_sb, "cd_norm": add_sb, "dre": dre}

    samples = [sample("geometric", "0-3%", 0.03, 0.01), sample("naive", "0-3%", 0.06, 0.01),
               sample("geometric", "40-70%", 0.08, 0.01), sample("naive", "40-70%", 0.04, 0.2),
               sample("geometric · as written", "0-3%", 0.03, 0.01), sample("naive · as written", "0-3%", 0.06, 0.01)]
    results = assemble(SimpleNamespace(reconstructor="geometric", dataset="set", views=[1]), samples,
                       {"occluded_70_or_more": 0, "out_of_image": 0})
    table = markdown_table(results)
    behind = table.split("- geometric against naive: ")[1].splitlines()[0]
    assert behind.startswith("behind in 5 of 15") and "40-70% ADD-SB@0.05 0.0% vs 100.0%" in behind
    assert "all CD_norm 0.055 vs 0.050" in behind  # the means too
    assert "0-3%" not in behind and "DRE" not in behind  # level or ahead there
    assert ("- geometric · as written against naive · as written: ahead or level in all 10 (bin, metric) cells, "
            "all samples included") in table
    assert "| naive | 40-70% | 1 | 0.040 | 0.040 | 100.0% | 100.0% | 0.0% |" in by_bin_table(results)


def test_the_table_claims_nothing_against_a_baseline_that_was_never_built():
    """`eval --builds DIR` of a run without the naive builds scores every naive sample as failed: the
    table says it did not compare, instead of 'ahead or level in all cells'."""
    from types import SimpleNamespace

    from real2sim.eval.report import assemble, markdown_table

    failed = {**dataclasses.asdict(metrics.FAILED), "failed": True}
    samples = [{"method": "geometric", "bin": "0-3%", "object": "mug", "add_sb": 0.03, "cd_norm": 0.03, "dre": 0.01},
               {"method": "naive", "bin": "0-3%", "object": "mug", **failed}]
    results = assemble(SimpleNamespace(reconstructor="geometric", dataset="set", views=[1]), samples,
                       {"occluded_70_or_more": 0, "out_of_image": 0})
    table = markdown_table(results)
    assert "- geometric against naive: not compared, every naive build failed or is missing" in table
    assert "ahead or level" not in table


def test_eval_end_to_end_on_synthetic_data(tmp_path):
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ImageSpec, ViewSpec, load_spec

    spec = load_spec(REPO / "scenes" / "tabletop.yaml")
    spec = dataclasses.replace(spec, image=ImageSpec(200, 150, 190.0, 190.0), depth_noise="none",
                               views=ViewSpec(count=(2, 2), elevation_deg=(35, 55), distance=(0.45, 0.6)),
                               distractors=DistractorSpec(count=(1, 1), gap=(0.05, 0.1)))
    generate(spec, tmp_path / "ds", scenes=1, seed=2)
    out = tmp_path / "eval"
    argv = ["eval", str(tmp_path / "ds"), "--out", str(out), "--reconstructor", "naive", "--baselines", "oracle",
            "--views", "1", "2", "--cache-dir", str(tmp_path / "cache")]
    assert cli_main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["reconstructor"] == "naive"
    s = results["summary"]
    for method in ("oracle", "naive", "naive · 2 views · fused", "naive · 2 views · first",
                   "naive · 2 views · single-view align", "naive · 2 views · cross-view align",
                   "naive · 2 views · oracle select"):
        assert s[method]["n"] >= 2, method
        assert set(s[method]) >= {"n", "cd_norm", "add_sb", "add_sb@0.1", "add_sb@0.05", "dre@0.05"}
    assert s["oracle"]["add_sb"] <= 0.005 and s["oracle"]["add_sb@0.05"] == 1.0
    assert s["naive"]["add_sb"] > s["oracle"]["add_sb"]
    # oracle selection is never worse than either single-view choice
    assert s["naive · 2 views · oracle select"]["add_sb"] <= s["naive · 2 views · first"]["add_sb"] + 1e-12
    # the twin as written is scored beside the estimate; the kept hypotheses are scored too
    for method in ("naive · as written", "naive · 2 views · fused · as written", "naive · best hypothesis"):
        base = method.replace(" · as written", "").replace(" · best hypothesis", "")
        assert s[method]["n"] == s[base]["n"], method
    with open(out / "hypotheses.csv") as f:
        hyps = list(csv.DictReader(f))
    assert hyps and {h["hypothesis"] for h in hyps} == {"visible_hull"} and all(h["selected"] == "True" for h in hyps)
    best_rows = {(r["scene"], tuple(r["im_ids"]), r["key"]): r["add_sb"] for r in results["samples"]
                 if r["method"] == "naive · best hypothesis"}
    for h in hyps:
        if h["views"] == "1":
            key = (h["scene"], tuple(int(i) for i in h["im_ids"].split()), h["key"])
            assert best_rows[key] == pytest.approx(float(h["add_sb"]))
    assert "Hypothesis choice" in (out / "table.md").read_text()
    assert (out / "builds" / "000001" / "im0" / "manifest.json").is_file()
    assert (out / "builds" / "000001" / "im0-1" / "manifest.json").is_file()
    for name in ("results.csv", "table.md", "occlusion_bins.png", "per_object.png"):
        assert (out / name).stat().st_size > 100
    with open(out / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == len(results["samples"])
    # scoring the same builds again reuses them and gives the same numbers
    again = tmp_path / "again"
    assert cli_main(["eval", str(tmp_path / "ds"), "--builds", str(out), "--out", str(again),
                     "--reconstructor", "naive", "--baselines", "oracle", "--views", "1", "2"]) == 0
    assert json.loads((again / "results.json").read_text())["summary"]["naive"] == s["naive"]


def test_failed_build_counts_as_failure(tmp_path):
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ImageSpec, ViewSpec, load_spec

    spec = load_spec(REPO / "scenes" / "tabletop.yaml")
    spec = dataclasses.replace(spec, image=ImageSpec(160, 120, 150.0, 150.0), depth_noise="none",
                               views=ViewSpec(count=(1, 1)), distractors=DistractorSpec(count=(1, 1)))
    generate(spec, tmp_path / "ds", scenes=1, seed=4)
    # no builds exist in --builds: every sample is a failure, not missing
    assert cli_main(["eval", str(tmp_path / "ds"), "--builds", str(tmp_path / "none"), "--out", str(tmp_path / "o"),
                     "--reconstructor", "naive", "--baselines", "oracle"]) == 0
    s = json.loads((tmp_path / "o" / "results.json").read_text())["summary"]["naive"]
    assert s["n"] >= 1 and s["failed"] == s["n"] and s["add_sb@0.1"] == 0.0


def test_eval_bad_dataset_exit_2(tmp_path, capsys):
    assert cli_main(["eval", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "dataset directory not found" in capsys.readouterr().err


def test_eval_bad_recon_option_exit_2(tmp_path, capsys):
    assert cli_main(["eval", str(tmp_path / "missing"), "--out", str(tmp_path / "o"),
                     "--recon.free-space-tolerance", "-0.008"]) == 2
    assert "--recon.free-space-tolerance: must be a positive finite number, got -0.008" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_predicted_meshes_pose_at_the_estimate_or_as_written(tmp_path):
    import trimesh

    from real2sim.eval.harness import predicted_meshes
    from real2sim.manifest import Manifest

    trimesh.creation.box((0.1, 0.1, 0.1)).export(tmp_path / "a.obj")
    estimated, written = np.eye(4), np.eye(4)
    written[:3, 3] = [0.04, 0.0, 0.0]  # pushed 4 cm by interpenetration resolution
    manifest = Manifest.from_json({
        "T_world_capture": np.eye(4).tolist(),
        "views": {"0": {"T_world_cam": np.eye(4).tolist(), "K": np.eye(3).tolist(), "width": 4, "height": 3}},
        "objects": [{"id": 7, "key": "7", "name": "a", "visual_mesh": "a.obj", "T_world_body": written.tolist(),
                     "T_world_body_estimated": estimated.tolist(), "mass": 1.0, "inertia": np.eye(3).tolist(),
                     "com": [0, 0, 0]}]})
    at_estimate = predicted_meshes(manifest, tmp_path, 0)["7"]
    as_written = predicted_meshes(manifest, tmp_path, 0, written=True)["7"]
    assert np.allclose(at_estimate.centroid, 0.0, atol=1e-9)
    assert np.allclose(as_written.centroid, [0.04, 0.0, 0.0], atol=1e-9)


def test_joint_errors_measure_type_axis_pivot_range_and_value():
    from real2sim.eval.metrics import joint_errors
    from real2sim.eval.report import joint_summary, joint_table

    T_world_capture = np.eye(4)
    T_world_capture[:3, 3] = [0.5, 0.0, 0.0]
    T_world_parent = np.eye(4)
    T_world_parent[:3, 3] = [0.5, 0.1, 0.2]  # the parent body sits at capture (0, 0.1, 0.2)
    truth = {"type": "hinge", "axis": [0, 0, 1], "pos": [0.1, 0.1, 0.2], "range": [0, 2.0], "value": 1.0}
    tilt = np.radians(10)
    estimate = {"type": "hinge", "axis": [np.sin(tilt), 0, np.cos(tilt)], "pos": [0.1, 0.02, 0.5],
                "range": [0, 2.1], "value": 0.9}
    e = joint_errors(estimate, T_world_parent, truth, T_world_capture)
    assert e["type_correct"] and e["axis_deg"] == pytest.approx(10.0)
    # the GT pivot (world 0.6, 0.1, 0.2) against the estimated axis through (0.6, 0.12, 0.7)
    offset = np.array([0.0, -0.02, -0.5])
    axis = np.array([np.sin(tilt), 0, np.cos(tilt)])
    assert e["pivot_cm"] == pytest.approx(100 * np.linalg.norm(offset - offset @ axis * axis))
    assert e["range_error"] == pytest.approx(np.degrees(0.1)) and e["value_error"] == pytest.approx(np.degrees(0.1))
    wrong_type = joint_errors({**estimate, "type": "slide"}, T_world_parent, truth, T_world_capture)
    assert wrong_type == {"type_correct": False}
    rows = [{"type_truth": "hinge", "type_correct": True, **e, "collision_free": True, "root_stable": True},
            {"type_truth": "slide", "type_correct": False, "collision_free": False, "root_stable": True}]
    summary = joint_summary(rows)
    assert summary["n"] == 2 and summary["type_accuracy"] == 0.5 and summary["collision_free"] == 0.5
    assert summary["axis_deg"] == pytest.approx(10.0) and summary["slide_range_cm"] is None
    assert "50.0%" in joint_table({"joints": summary})
