"""`--reconstructor import`: predictions made elsewhere, read, chosen by the alignment score, built."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, make_capture

from real2sim.cli import main as cli_main
from real2sim.recon.imported import (
    Prediction,
    load_predictions,
    opencv_to_sam3d,
    sam3d_to_opencv,
    write_predictions,
)


def _ground_truth_predictions(scene: Path, models: Path, root: Path, decoy_shift: float | None = None) -> Path:
    """predictions.json of a BOP scene's ground truth (models in mm, so s = 0.001), plus, with
    decoy_shift, a second entry per object moved that far [m] along the camera's x."""
    (root / "meshes").mkdir(parents=True, exist_ok=True)
    predictions = []
    for im_id, entries in json.loads((scene / "scene_gt.json").read_text()).items():
        for e in entries:
            mesh = root / "meshes" / f"obj_{e['obj_id']:06d}.ply"
            shutil.copy(models / mesh.name, mesh)
            R, t = np.reshape(e["cam_R_m2c"], (3, 3)), np.asarray(e["cam_t_m2c"]) / 1000.0
            predictions.append(Prediction(int(im_id), e["obj_id"], mesh, R, t, 0.001))
            if decoy_shift is not None:
                predictions.append(Prediction(int(im_id), e["obj_id"], mesh, R, t + [decoy_shift, 0.0, 0.0], 0.001))
    return write_predictions(root, predictions)


def test_ground_truth_imported_as_predictions_scores_at_the_metric_floor(tmp_path):
    """The ground truth of two scenes written as predictions (a folder per scene), each beside a decoy
    5 cm off, is chosen over the decoy by the alignment score and scores at the metric floor (ADD-SB
    <= 0.01, every object @0.05)."""
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ImageSpec, ViewSpec, load_spec

    spec = load_spec(REPO / "scenes" / "tabletop.yaml")
    spec = dataclasses.replace(spec, image=ImageSpec(200, 150, 190.0, 190.0), depth_noise="none",
                               views=ViewSpec(count=(1, 1), elevation_deg=(35, 55), distance=(0.45, 0.6)),
                               distractors=DistractorSpec(count=(1, 1), gap=(0.05, 0.1)))
    generate(spec, tmp_path / "ds", scenes=2, seed=2)
    predictions = tmp_path / "predictions"  # one folder per scene: both number their image 0
    for scene in ("000001", "000002"):
        _ground_truth_predictions(tmp_path / "ds" / "test" / scene, tmp_path / "ds" / "models", predictions / scene,
                                  0.05)
    out = tmp_path / "eval"
    assert cli_main(["eval", str(tmp_path / "ds"), "--out", str(out), "--reconstructor", "import",
                     "--recon.predictions", str(predictions), "--baselines", "oracle",
                     "--cache-dir", str(tmp_path / "cache")]) == 0
    summary = json.loads((out / "results.json").read_text())["summary"]["import"]
    assert summary["n"] >= 2 and summary["failed"] == 0
    assert summary["add_sb"] <= 0.01 and summary["add_sb@0.05"] == 1.0
    for scene in ("000001", "000002"):
        manifest = json.loads((out / "builds" / scene / "im0" / "manifest.json").read_text())
        for obj in manifest["objects"]:
            assert obj["reconstructor"] == "import"
            assert obj["selected_hypothesis"].endswith("_0"), obj["name"]  # the ground truth, not its decoy


def _box_only_predictions(capture: Path, root: Path) -> Path:
    import trimesh

    root.mkdir()
    trimesh.creation.box((0.08, 0.06, 0.08)).export(root / "box.obj")
    gt = json.loads((capture / "scene_gt.json").read_text())["0"]
    box = next(e for e in gt if e["obj_id"] == 1)
    return write_predictions(root, [Prediction(0, 1, root / "box.obj", np.reshape(box["cam_R_m2c"], (3, 3)),
                                               np.asarray(box["cam_t_m2c"]) / 1000.0, 1.0)])


def test_an_object_without_a_prediction_fails_alone(tmp_path):
    """The box has a prediction, the can none: the twin holds the box at its pose and names the can's
    failure; the build still succeeds."""
    capture = make_capture(tmp_path)
    predictions = tmp_path / "predictions"
    _box_only_predictions(capture, predictions)
    out = tmp_path / "twin"
    assert cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "import", "--recon.predictions",
                     str(predictions), "--no-preview-image", "--cache-dir", str(tmp_path / "cache")]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert [o["name"] for o in manifest["objects"]] == ["box"]
    report = json.loads((out / "report.json").read_text())
    assert report["failed"] == 1 and "no entry for obj_id 2" in json.dumps(report["failures"])
    box = manifest["objects"][0]
    gt = next(e for e in json.loads((capture / "scene_gt.json").read_text())["0"] if e["obj_id"] == 1)
    T_world_capture = np.array(manifest["T_world_capture"])
    centre = T_world_capture[:3, :3] @ (np.asarray(gt["cam_t_m2c"]) / 1000.0) + T_world_capture[:3, 3]
    np.testing.assert_allclose(np.array(box["T_world_body_estimated"])[:3, 3], centre, atol=0.003)
    assert box["scale"] == pytest.approx(0.08, abs=0.004)  # the box as predicted (its longest side), not completed


@pytest.mark.parametrize("entry,message", [
    ({"obj_id": 1, "mesh": "box.obj", "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "t": [0, 0, 0.5]}, "R: not a rotation"),
    ({"obj_id": 1, "mesh": "box.obj", "R": [1, 0, 0], "t": [0, 0, 0.5]}, "R: expected a 3x3 rotation"),
    ({"obj_id": 1, "mesh": "missing.obj", "R": np.eye(3).tolist(), "t": [0, 0, 0.5]}, "missing.obj not found"),
    ({"obj_id": 1, "mesh": "box.obj", "R": np.eye(3).tolist(), "t": [0, 0, 0.5], "s": -1}, "s positive"),
    ({"obj_id": 1, "mesh": "box.obj", "t": [0, 0, 0.5]}, "missing R"),
    ({"obj_id": 1, "mesh": "box.obj", "rotation": [[1, 0, 0, 0]], "translation": [[0, 0, 0.5]],
      "scale": [[0.1, 0.2, 0.1]]}, "scale: expected one positive number, or three equal ones"),
    ({"obj_id": 1, "mesh": "box.obj", "rotation": [0, 0, 0, 0], "translation": [0, 0, 0.5], "scale": 1},
     "rotation: not a quaternion"),
    ({"obj_id": 1, "mesh": "box.obj", "rotation": [1, 0, 0, 0], "scale": 1}, "missing translation"),
    ({"obj_id": 1, "mesh": "box.obj", "R": np.eye(3).tolist(), "t": [0, 0, 0.5], "rotation": [1, 0, 0, 0]},
     "both R and rotation"),
])
def test_bad_predictions_are_refused_before_any_work_naming_the_entry(tmp_path, capsys, entry, message):
    capture = make_capture(tmp_path)
    predictions = tmp_path / "predictions"
    _box_only_predictions(capture, predictions)
    (predictions / "predictions.json").write_text(json.dumps({"0": [entry]}))
    out = tmp_path / "twin"
    assert cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "import", "--recon.predictions",
                     str(predictions)]) == 2
    err = capsys.readouterr().err
    assert "predictions.json: ['0'][0]" in err and message in err
    assert not out.exists()


def test_import_without_a_predictions_folder_is_an_error(tmp_path, capsys):
    capture = make_capture(tmp_path)
    assert cli_main(["build", str(capture), "--out", str(tmp_path / "twin"), "--reconstructor", "import"]) == 2
    assert "--reconstructor import needs --recon.predictions DIR" in capsys.readouterr().err
    assert cli_main(["build", str(capture), "--out", str(tmp_path / "twin"), "--reconstructor", "import",
                     "--recon.predictions", str(tmp_path / "nowhere")]) == 2
    assert "predictions.json: not found" in capsys.readouterr().err


def test_predictions_round_trip_through_the_file(tmp_path):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    written = [Prediction(3, 7, tmp_path / "m.obj", R, np.array([0.1, -0.2, 0.9]), 0.5)]
    write_predictions(tmp_path, written)
    (read,) = load_predictions(tmp_path)
    assert (read.im_id, read.obj_id, read.mesh, read.s) == (3, 7, tmp_path / "m.obj", 0.5)
    np.testing.assert_allclose(read.T_cam_obj(), written[0].T_cam_obj())
    np.testing.assert_allclose(read.T_cam_obj()[:3, :3] @ [1.0, 0.0, 0.0] + read.t, [0.1, 0.3, 0.9])


def test_a_prediction_in_another_camera_frame_fails_its_object_saying_so(tmp_path, capsys):
    """The box's pose given in PyTorch3D's camera frame (x left, y up) instead of OpenCV's lands far
    from what the views saw: the box fails with a message pointing at the frame (not a twin off by
    centimetres); with the can unpredicted too, nothing is built and nothing written."""
    capture = make_capture(tmp_path)
    predictions = tmp_path / "predictions"
    _box_only_predictions(capture, predictions)
    data = json.loads((predictions / "predictions.json").read_text())
    flip = np.diag([-1.0, -1.0, 1.0])
    entry = data["0"][0]
    entry["R"], entry["t"] = (flip @ np.array(entry["R"])).tolist(), (flip @ np.array(entry["t"])).tolist()
    (predictions / "predictions.json").write_text(json.dumps(data))
    out = tmp_path / "twin"
    code = cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "import", "--recon.predictions",
                     str(predictions), "--no-preview-image", "--cache-dir", str(tmp_path / "cache")])
    err = capsys.readouterr().err
    assert code == 1 and "obj_id 1: its best prediction" in err and "a wrong frame or unit?" in err
    assert not out.exists()  # nothing built, nothing written


def test_the_build_cache_follows_the_predictions(tmp_path):
    """Moving the box's prediction 1 cm (same capture, same cache) moves the built box 1 cm: the cache
    key follows predictions.json (here in the per-capture layout, DIR/<capture name>/)."""
    capture = make_capture(tmp_path)
    root = tmp_path / "predictions"
    root.mkdir()
    _box_only_predictions(capture, root / capture.name)
    positions = []
    for shift in (0.0, 0.01):
        data = json.loads((root / capture.name / "predictions.json").read_text())
        data["0"][0]["t"][0] += shift
        (root / capture.name / "predictions.json").write_text(json.dumps(data))
        out = tmp_path / f"twin{shift}"
        assert cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "import", "--recon.predictions",
                         str(root), "--no-preview-image", "--cache-dir", str(tmp_path / "cache")]) == 0
        box = json.loads((out / "manifest.json").read_text())["objects"][0]
        positions.append(np.array(box["T_world_body_estimated"])[:3, 3])
    assert np.linalg.norm(positions[1] - positions[0]) == pytest.approx(0.01, abs=0.002)


def _p3d_quaternion_to_matrix(q):
    """PyTorch3D's `quaternion_to_matrix` (w, x, y, z), written out as it is there."""
    r, i, j, k = q
    two_s = 2.0 / np.dot(q, q)
    return np.array([[1 - two_s * (j * j + k * k), two_s * (i * j - k * r), two_s * (i * k + j * r)],
                     [two_s * (i * j + k * r), 1 - two_s * (i * i + k * k), two_s * (j * k - i * r)],
                     [two_s * (i * k - j * r), two_s * (j * k + i * r), 1 - two_s * (i * i + j * j)]])


SAM3D_TO_GLB = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""`to_glb`'s matrix as SAM 3D's code writes it: vertices @ this, "from z-up to y-up"."""


def _sam3d_camera_points(glb_vertices, q, translation, scale):
    """SAM 3D Objects' own chain for a GLB's vertices (row vectors): undo `to_glb`'s y-up turn (as its
    `get_mesh` does, @ the matrix's transpose), then Transform3d().scale(s).rotate(R).translate(t)
    (x @ R), then its PyTorch3D camera (x left, y up) to OpenCV's."""
    z_up = glb_vertices @ SAM3D_TO_GLB.T
    p3d = (scale * z_up) @ _p3d_quaternion_to_matrix(np.asarray(q, float)) + translation
    return p3d * [-1.0, -1.0, 1.0]


def test_sam3d_poses_convert_both_ways():
    """A known SAM 3D pose by hand (90° about its camera's z, x left / y up), SAM 3D's own chain on
    random poses, and OpenCV → SAM 3D → OpenCV round trips."""
    q = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]
    R, t = sam3d_to_opencv(q, [0.1, 0.2, 0.8])
    # GLB +x is the decoder's +x; x @ R(q) turns it to PyTorch3D's -y (down), which is OpenCV's +y.
    np.testing.assert_allclose(0.5 * R @ [1.0, 0.0, 0.0] + t, [-0.1, 0.3, 0.8], atol=1e-12)
    # GLB +y (up) is the decoder's +z, which the rotation about z keeps: forward, away from the camera.
    np.testing.assert_allclose(0.5 * R @ [0.0, 1.0, 0.0] + t, [-0.1, -0.2, 1.3], atol=1e-12)
    # GLB +z is the decoder's -y, which x @ R(q) turns to PyTorch3D's -x (right): OpenCV's +x.
    np.testing.assert_allclose(0.5 * R @ [0.0, 0.0, 1.0] + t, [-0.1 + 0.5, -0.2, 0.8], atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        translation, scale, points = rng.normal(size=3), float(rng.uniform(0.05, 2.0)), rng.normal(size=(5, 3))
        R, t = sam3d_to_opencv(q, translation)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(scale * points @ R.T + t, _sam3d_camera_points(points, q, translation, scale),
                                   atol=1e-9)
        for axes in ("y-up", "z-up"):
            q_back, t_back = opencv_to_sam3d(*sam3d_to_opencv(q, translation, axes), axes)
            assert abs(np.dot(q_back, q)) == pytest.approx(1.0)  # q and -q are one rotation
            np.testing.assert_allclose(t_back, translation, atol=1e-12)


def test_a_sam3d_output_is_built_where_it_puts_the_object(tmp_path):
    """The box's ground truth written as SAM 3D Objects writes it (a y-up GLB of the decoder's z-up
    mesh, its rotation / translation / scale keys as dumped from the output dict, (1, 4) and (1, 3))
    is built at the ground-truth pose."""
    import trimesh

    capture = make_capture(tmp_path)
    root = tmp_path / "sam3d"
    root.mkdir()
    box = trimesh.creation.box((0.08, 0.06, 0.08))
    box.vertices = np.asarray(box.vertices) @ SAM3D_TO_GLB  # what `to_glb` does to the decoder's mesh
    box.export(root / "box.glb")
    gt = next(e for e in json.loads((capture / "scene_gt.json").read_text())["0"] if e["obj_id"] == 1)
    q, translation = opencv_to_sam3d(np.reshape(gt["cam_R_m2c"], (3, 3)), np.asarray(gt["cam_t_m2c"]) / 1000.0, "z-up")
    entry = {"obj_id": 1, "mesh": "box.glb", "rotation": [q.tolist()], "translation": [translation.tolist()],
             "scale": [[1.0, 1.0, 1.0]]}
    (root / "predictions.json").write_text(json.dumps({"0": [entry]}))
    out = tmp_path / "twin"
    assert cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "import", "--recon.predictions",
                     str(root), "--no-preview-image", "--cache-dir", str(tmp_path / "cache")]) == 0
    (built,) = json.loads((out / "manifest.json").read_text())["objects"]
    manifest = json.loads((out / "manifest.json").read_text())
    T_world_capture = np.array(manifest["T_world_capture"])
    centre = T_world_capture[:3, :3] @ (np.asarray(gt["cam_t_m2c"]) / 1000.0) + T_world_capture[:3, 3]
    np.testing.assert_allclose(np.array(built["T_world_body_estimated"])[:3, 3], centre, atol=0.003)
    assert built["hypotheses"][0]["alignment"] < 0.003  # on the seen points, not merely near them
