import json

import numpy as np
import pytest
from conftest import make_capture
from PIL import Image

from real2sim.capture import load_capture, sanitize_name
from real2sim.errors import CaptureError


def test_reads_bop_scene_with_names_and_metres(tiny_capture):
    cap = load_capture(tiny_capture)
    assert [o.name for o in cap.objects.values()] == ["box", "can"]
    view = cap.views[0]
    assert view.depth.dtype == np.float32 and 0.2 < view.depth[view.depth > 0].min() < 1.5
    assert view.masks["1"].any() and view.masks["2"].any()


def test_saturated_and_far_depth_are_no_measurement(tiny_capture):
    path = tiny_capture / "depth" / "000000.png"
    raw = np.array(Image.open(path))
    raw[0, 0], raw[0, 1] = 65535, 60000  # 65535 saturated; 6000 mm beyond max range
    Image.fromarray(raw).save(path)
    view = load_capture(tiny_capture, max_depth=5.0).views[0]
    assert view.depth[0, 0] == 0 and view.depth[0, 1] == 0


def test_label_image_capture(tmp_path, tiny_capture):
    labels = np.zeros((120, 160), np.uint8)
    for gt_idx, obj_id in ((0, 1), (1, 2)):
        labels[np.array(Image.open(tiny_capture / "mask_visib" / f"000000_{gt_idx:06d}.png")) > 0] = obj_id * 7
    (tiny_capture / "labels").mkdir()
    Image.fromarray(labels).save(tiny_capture / "labels" / "000000.png")
    import shutil

    shutil.rmtree(tiny_capture / "mask_visib")
    cap = load_capture(tiny_capture)
    assert sorted(o.id for o in cap.objects.values()) == [7, 14]


def test_multi_view_extrinsics_registered(tmp_path):
    cap = load_capture(make_capture(tmp_path, n_views=2))
    assert len(cap.views) == 2 and all(v.T_world_cam is not None for v in cap.views)


def test_sanitize_name():
    assert sanitize_name("003 cracker box!") == "_003_cracker_box_"


@pytest.mark.parametrize(
    "damage, fragment",
    [
        (lambda d: (d / "depth" / "000000.png").write_bytes(b"not a png"), "depth/000000.png: unreadable image"),
        (lambda d: (d / "rgb" / "000000.png").unlink(), "rgb/000000.png: file not found"),
        (lambda d: Image.fromarray(np.zeros((60, 80), np.uint16)).save(d / "depth" / "000000.png"),
         "depth size 80x60 != rgb size 160x120"),
        (lambda d: (d / "scene_camera.json").write_text(json.dumps({"0": {"depth_scale": 0.1}})),
         "no intrinsics (cam_K)"),
    ],
)
def test_bad_input_names_the_file(tiny_capture, damage, fragment):
    damage(tiny_capture)
    with pytest.raises(CaptureError) as err:
        load_capture(tiny_capture)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_mask_without_valid_depth_skips_that_object(tiny_capture):
    path = tiny_capture / "depth" / "000000.png"
    raw = np.array(Image.open(path))
    raw[np.array(Image.open(tiny_capture / "mask_visib" / "000000_000001.png")) > 0] = 0
    Image.fromarray(raw).save(path)
    cap = load_capture(tiny_capture)
    assert list(cap.objects) == ["1"]
    assert "mask of object 2 has no valid depth" in cap.skipped["2"][1]


def test_unseen_objects_are_skipped_but_not_all(tiny_capture):
    Image.fromarray(np.zeros((120, 160), np.uint8)).save(tiny_capture / "mask_visib" / "000000_000000.png")
    cap = load_capture(tiny_capture)
    assert list(cap.objects) == ["2"] and "empty mask for object 1" in cap.skipped["1"][1]
    Image.fromarray(np.zeros((120, 160), np.uint8)).save(tiny_capture / "mask_visib" / "000000_000001.png")
    with pytest.raises(CaptureError, match="no object is visible"):
        load_capture(tiny_capture)


def test_several_views_without_extrinsics(tmp_path):
    scene = make_capture(tmp_path, n_views=2)
    cams = json.loads((scene / "scene_camera.json").read_text())
    for cam in cams.values():
        cam.pop("cam_R_w2c"), cam.pop("cam_t_w2c")
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    with pytest.raises(CaptureError, match="has no extrinsics"):
        load_capture(scene)
