"""Captures as sensors write them (real2sim.ingest): reading RGB-D folders, masks from depth, registering
views without extrinsics, and `real2sim import` / `real2sim segment` as a user runs them."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import FIXTURE, run_cli
from PIL import Image

from real2sim.capture import load_capture
from real2sim.config import ImportConfig, RegisterConfig, SegmentConfig
from real2sim.errors import CaptureError, OutputError
from real2sim.geometry.pointmap import backproject
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.importer import import_capture
from real2sim.ingest.register import ViewCloud, register_views, support_frame
from real2sim.ingest.segment import segment_view
from real2sim.ingest.sources import read_intrinsics, read_source

W, H = 320, 240
K = np.array([[280.0, 0, W / 2], [0, 280.0, H / 2], [0, 0, 1]])


def _objects(layout: int = 0):
    """Four objects on a table (a box, a can, a cone, a tall box); `layout` 1 moves them around."""
    from real2sim.synth.render import PosedObject

    meshes = [trimesh.creation.box((0.08, 0.06, 0.07)), trimesh.creation.cylinder(radius=0.03, height=0.11),
              trimesh.creation.cone(radius=0.035, height=0.08), trimesh.creation.box((0.04, 0.05, 0.14))]
    places = [[(-0.10, 0.0), (0.06, 0.05), (0.02, -0.09), (0.12, -0.06)],
              [(0.09, 0.08), (-0.12, -0.02), (0.10, -0.10), (-0.02, 0.11)]][layout]
    colours = [(0.8, 0.2, 0.2), (0.2, 0.7, 0.3), (0.2, 0.3, 0.8), (0.9, 0.8, 0.2)]
    out = []
    for i, (mesh, (x, y), colour) in enumerate(zip(meshes, places, colours, strict=True)):
        T = np.eye(4)
        T[:3, 3] = [x, y, -mesh.bounds[0, 2]]
        T[:3, :3] = trimesh.transformations.rotation_matrix(0.4 * i, [0, 0, 1])[:3, :3]
        out.append(PosedObject(i + 1, f"thing{i + 1}", mesh, T, np.array(colour)))
    return out


def _view(objects, azimuth_deg: float, distance: float = 0.55, elevation_deg: float = 40.0) -> dict:
    from real2sim.synth.render import look_at, render_view

    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return render_view(objects, 1.2, K, look_at(eye, np.array([0.0, 0.0, 0.03])), W, H)


def _rgbd_folder(root: Path, views: list[dict], masks: bool = False) -> Path:
    """The views as a plain RGB-D folder: color/ + depth/ (uint16 mm) + intrinsics.json (RealSense names)."""
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i, view in enumerate(views):
        Image.fromarray(view["rgb"]).save(root / "color" / f"frame_{i:04d}.png")
        Image.fromarray(np.round(view["depth"] * 1000).astype(np.uint16)).save(root / "depth" / f"frame_{i:04d}.png")
        if masks:
            (root / "masks" / f"frame_{i:04d}").mkdir(parents=True)
            for inst in view["instances"]:
                Image.fromarray(inst["mask_visib"].astype(np.uint8) * 255).save(
                    root / "masks" / f"frame_{i:04d}" / f"thing{inst['obj_id']}.png")
    (root / "intrinsics.json").write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2], "ppy": K[1, 2],
                                                      "depth_scale": 0.001}))
    return root


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file()}


def _best_iou(gt: np.ndarray, masks) -> float:
    return max(((gt & m).sum() / (gt | m).sum() for m in masks), default=0.0)


# ---------------------------------------------------------------------------- reading


def test_rgbd_folder_pairs_frames_reads_depth_in_metres_and_picks_evenly_spaced_frames(tmp_path):
    views = [_view(_objects(), az) for az in (0, 20, 40)]
    root = _rgbd_folder(tmp_path / "raw", views)
    raw = read_source(root, max_views=2)
    assert raw.kind == "rgbd-folder" and raw.frame_count == 3
    assert [v.name for v in raw.views] == ["frame_0000", "frame_0002"]
    assert np.allclose(raw.views[0].K, K)
    valid = views[0]["depth"] > 0
    assert np.abs(raw.views[0].depth[valid] - views[0]["depth"][valid]).max() < 0.0006  # mm rounding
    assert raw.views[0].T_world_cam is None and raw.views[0].masks is None
    assert [v.name for v in read_source(root, frames=(1,)).views] == ["frame_0001"]
    with pytest.raises(CaptureError, match="--frames 5 is out of range"):
        read_source(root, frames=(5,))


def test_rs_convert_names_pair_by_their_number(tmp_path):
    view = _view(_objects(), 0)
    root = _rgbd_folder(tmp_path / "raw", [view])
    (root / "color" / "frame_0000.png").rename(root / "color" / "_Color_1650000000123.png")
    (root / "depth" / "frame_0000.png").rename(root / "depth" / "_Depth_1650000000123.png")
    raw = read_source(root)
    assert raw.views[0].name == "_Color_1650000000123" and raw.views[0].depth.max() > 0


def test_intrinsics_files_as_open3d_realsense_and_text_write_them(tmp_path):
    o3d = tmp_path / "camera_intrinsic.json"  # Open3D's PinholeCameraIntrinsic: column-major
    o3d.write_text(json.dumps({"width": W, "height": H, "intrinsic_matrix": K.T.ravel().tolist()}))
    K1, unit1 = read_intrinsics(o3d)
    assert np.allclose(K1, K) and unit1 == 0.001
    scaled = tmp_path / "intrinsics.json"
    scaled.write_text(json.dumps({"K": K.tolist(), "depth_scale": 4000.0}))  # Open3D: units per metre
    assert read_intrinsics(scaled)[1] == pytest.approx(0.00025)
    text = tmp_path / "cam_K.txt"
    np.savetxt(text, K)
    assert np.allclose(read_intrinsics(text)[0], K)
    ambiguous = tmp_path / "camera.json"
    ambiguous.write_text(json.dumps({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "depth_scale": 1.0}))
    with pytest.raises(CaptureError, match=r"camera.json: depth_scale 1 is ambiguous.*depth_unit_m"):
        read_intrinsics(ambiguous)
    missing = tmp_path / "intrinsic.json"
    missing.write_text(json.dumps({"fx": 280, "fy": 280, "cx": 160}))
    with pytest.raises(CaptureError, match="intrinsic.json: no cy"):
        read_intrinsics(missing)


def test_masks_folders_per_object_files_and_id_images(tmp_path):
    view = _view(_objects(), 0)
    root = _rgbd_folder(tmp_path / "raw", [view], masks=True)
    masks = read_source(root).views[0].masks
    assert set(masks) == {f"thing{inst['obj_id']}" for inst in view["instances"] if inst["mask_visib"].any()} | {
        f"thing{inst['obj_id']}" for inst in view["instances"]}
    ids = np.zeros((H, W), np.uint8)
    for inst in view["instances"]:
        ids[inst["mask_visib"]] = inst["obj_id"]
    import shutil

    shutil.rmtree(root / "masks")
    (root / "masks").mkdir()
    Image.fromarray(ids).save(root / "masks" / "frame_0000.png")
    by_id = read_source(root).views[0].masks
    assert {k: int(m.sum()) for k, m in by_id.items()} == {
        str(i["obj_id"]): int(i["mask_visib"].sum()) for i in view["instances"] if i["mask_visib"].any()}


def test_a_folder_that_is_no_capture_names_what_it_expected(tmp_path):
    (tmp_path / "photos").mkdir()
    with pytest.raises(CaptureError, match="photos: not a capture: expected scene_camera.json"):
        read_source(tmp_path / "photos")
    root = _rgbd_folder(tmp_path / "raw", [_view(_objects(), 0)])
    (root / "intrinsics.json").unlink()
    with pytest.raises(CaptureError, match="raw: no intrinsics file"):
        read_source(root)


def _record(path: Path, views: list[dict]) -> Path:
    """The views as a RealSense recording: pyrealsense2's software device (z16 depth in mm, rgb8)
    through its recorder, as the RealSense Viewer writes one."""
    import time

    rs = pytest.importorskip("pyrealsense2")
    device = rs.software_device()
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    sensors, profiles = [], []
    for uid, (name, kind, fmt, bpp) in enumerate([("Depth", rs.stream.depth, rs.format.z16, 2),
                                                   ("Color", rs.stream.color, rs.format.rgb8, 3)]):
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid, stream.width, stream.height = kind, 0, uid, W, H
        stream.fps, stream.bpp, stream.fmt, stream.intrinsics = 30, bpp, fmt, intr
        sensor = device.add_sensor(name)
        sensors.append(sensor)
        profiles.append(sensor.add_video_stream(stream))
    sensors[0].add_read_only_option(rs.option.depth_units, 0.001)
    aligned = rs.extrinsics()  # depth registered to colour, as the D400 "aligned" streams are
    aligned.rotation, aligned.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    profiles[0].register_extrinsics_to(profiles[1], aligned)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(64)
    for sensor, profile in zip(sensors, profiles, strict=True):
        sensor.open(profile)
        sensor.start(queue)
    for i, view in enumerate([views[0], *views]):  # the first frameset is a warm-up the recorder may drop
        images = (np.round(view["depth"] * 1000).astype(np.uint16), view["rgb"])
        for sensor, profile, image, bpp in zip(sensors, profiles, images, (2, 3), strict=True):
            frame = rs.software_video_frame()
            frame.pixels, frame.bpp, frame.stride = np.ascontiguousarray(image).tobytes(), bpp, W * bpp
            frame.timestamp, frame.frame_number = 33.0 * i, i
            frame.domain, frame.profile = rs.timestamp_domain.hardware_clock, profile.as_video_stream_profile()
            sensor.on_video_frame(frame)
        time.sleep(0.05)
    for sensor in sensors:
        sensor.stop()
        sensor.close()
    del recorder
    return path


def test_realsense_recording_imports_with_its_intrinsics_and_depth_units(tmp_path):
    view = _view(_objects(), 20)
    recording = _record(tmp_path / "table.db3", [view, view])
    raw = read_source(recording)
    assert raw.kind == "realsense-recording" and raw.frame_count >= 2
    assert np.allclose(raw.views[0].K, K)
    valid = view["depth"] > 0
    assert np.abs(raw.views[-1].depth[valid] - view["depth"][valid]).max() < 0.0006
    assert np.array_equal(raw.views[-1].rgb, view["rgb"])
    result = import_capture(ImportConfig(source=recording, out=tmp_path / "capture", max_views=1))
    assert result.objects == 4 and result.views == 1


# ---------------------------------------------------------------------------- masks from depth


def test_segmentation_finds_each_object_on_the_table_and_nothing_else():
    view = _view(_objects(), 30)
    seg = segment_view(view["rgb"], view["depth"], K, SegmentConfig())
    visible = [inst["mask_visib"] for inst in view["instances"] if inst["mask_visib"].sum() > 200]
    assert len(visible) == 4
    assert len(seg.masks) == 4
    for gt in visible:
        assert _best_iou(gt, seg.masks) > 0.85
    assert seg.plane[:3] @ view["T_world_cam"][:3, :3].T @ [0, 0, 1] == pytest.approx(1.0, abs=1e-3)  # table up


def test_a_view_without_a_support_or_without_objects_says_so(tmp_path):
    rng = np.random.default_rng(0)
    clutter = rng.uniform(0.4, 3.0, (H, W)).astype(np.float32)  # no plane anywhere
    with pytest.raises(CaptureError, match="clutter.png: no support plane found"):
        segment_view(np.zeros((H, W, 3), np.uint8), clutter, K, SegmentConfig(), where="clutter.png")
    bare = _view([], 30)  # the table alone
    with pytest.raises(CaptureError, match="no objects found standing on the support"):
        import_capture(ImportConfig(source=_rgbd_folder(tmp_path / "bare", [bare]), out=tmp_path / "capture"))
    assert not (tmp_path / "capture").exists()


# ---------------------------------------------------------------------------- registration


def _cloud(view: dict, seg) -> ViewCloud:
    labels = np.full((H, W), -1)
    for i, m in enumerate(seg.masks):
        labels[m] = i
    chosen = (labels >= 0) & (view["depth"] > 0)
    points = backproject(view["depth"], K)[chosen].astype(float)
    T = support_frame(seg.plane, np.median(points, axis=0))
    table = seg.support_pixels & (view["depth"] > 0)
    table_points = transform_points(T, backproject(view["depth"], K)[table].astype(float))
    return ViewCloud(transform_points(T, points), view["rgb"][chosen] / 255.0, labels[chosen], table_points,
                     view["rgb"][table] / 255.0, T, view["depth"], K)


def test_two_views_without_extrinsics_register_within_a_centimetre_and_a_degree():
    views = [_view(_objects(), 10), _view(_objects(), 60, distance=0.6)]
    clouds = [_cloud(v, segment_view(v["rgb"], v["depth"], K, SegmentConfig())) for v in views]
    reg = register_views(clouds, RegisterConfig())
    T_true = np.linalg.inv(views[0]["T_world_cam"]) @ views[1]["T_world_cam"]
    delta = np.linalg.inv(T_true) @ reg.T_world_cam[1]
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    centre = np.array([0.0, 0.0, 0.55])  # about where the objects are in the second camera
    offset = np.linalg.norm(transform_points(reg.T_world_cam[1], centre[None]) - transform_points(T_true, centre[None]))
    assert angle < 1.0 and offset < 0.01
    assert reg.fitness[1] > 0.5 and reg.conflict[1] < 0.05


def test_views_of_two_different_scenes_are_refused_not_forced_together():
    views = [_view(_objects(0), 10), _view(_objects(1), 40)]
    clouds = [_cloud(v, segment_view(v["rgb"], v["depth"], K, SegmentConfig())) for v in views]
    with pytest.raises(CaptureError, match="view 1: could not be registered to view 0"):
        register_views(clouds, RegisterConfig())


# ---------------------------------------------------------------------------- import / segment as a user runs them


def test_import_of_a_raw_rgbd_folder_builds_and_leaves_the_source_as_it_was(tmp_path):
    views = [_view(_objects(), 30), _view(_objects(), 80, distance=0.6)]  # every object seen by both
    src = _rgbd_folder(tmp_path / "raw", views)
    before = _digests(src)
    out = tmp_path / "capture"
    proc = run_cli("import", src, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "registered" in proc.stderr and f"real2sim build {out}" in proc.stderr
    assert _digests(src) == before
    capture = load_capture(out)
    assert len(capture.views) == 2 and capture.views[1].T_world_cam is not None
    assert len(capture.objects) == 4
    assert all(len(v.masks) == 4 for v in capture.views)  # one identity per object in both views
    report = json.loads((out / "import.json").read_text())
    assert report["registered"] and report["views"][1]["registration"]["fitness"] > 0.5
    assert sorted(p.name for p in (out / "segmentation").iterdir()) == ["000000.png", "000001.png"]
    build = run_cli("build", out, "--out", tmp_path / "twin", "--no-preview-image", cache=tmp_path / "cache")
    assert build.returncode == 0, build.stderr
    assert len(json.loads((tmp_path / "twin" / "manifest.json").read_text())["objects"]) == 4


def test_import_keeps_given_masks_and_names(tmp_path):
    src = _rgbd_folder(tmp_path / "raw", [_view(_objects(), 20)], masks=True)
    result = import_capture(ImportConfig(source=src, out=tmp_path / "capture"))
    assert result.masks == "given"
    names = sorted(o.name for o in load_capture(tmp_path / "capture").objects.values())
    assert names == ["thing1", "thing2", "thing3", "thing4"]


def test_import_never_writes_over_a_folder_or_into_its_source(tmp_path):
    src = _rgbd_folder(tmp_path / "raw", [_view(_objects(), 20)])
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="taken: exists and is not empty"):
        import_capture(ImportConfig(source=src, out=taken))
    with pytest.raises(OutputError, match="is the source, inside it"):
        import_capture(ImportConfig(source=src, out=src / "capture"))
    assert (taken / "notes.txt").read_text() == "mine" and not (src / "capture").exists()
    proc = run_cli("import", tmp_path / "nothing", "--out", tmp_path / "x")
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "nothing: capture not found" in proc.stderr


def test_segment_adds_masks_to_a_capture_without_them_and_changes_nothing_it_had(tmp_path):
    from real2sim.capture import write_bop_scene

    view = _view(_objects(), 25)
    view["im_id"], view["T_world_cam"] = 0, None
    gt_masks = [inst["mask_visib"] for inst in view["instances"]]
    view["instances"] = []
    root = tmp_path / "capture"
    write_bop_scene(root, [view])
    for name in ("mask_visib", "scene_gt.json", "scene_gt_info.json"):  # a capture as a sensor script writes it
        p = root / name
        p.rmdir() if p.is_dir() else p.unlink()
    before = _digests(root)
    proc = run_cli("segment", root)
    assert proc.returncode == 0, proc.stderr
    after = _digests(root)
    assert {k: v for k, v in after.items() if k in before} == before
    assert (root / "segmentation" / "000000.png").is_file() and (root / "capture.json").is_file()
    capture = load_capture(root)
    assert len(capture.objects) == 4
    for gt in gt_masks:
        assert _best_iou(gt, capture.views[0].masks.values()) > 0.85
    again = run_cli("segment", root)
    assert again.returncode == 2 and "already has masks" in again.stderr
    assert _digests(root) == after


def test_build_of_a_capture_without_masks_says_how_to_get_them(tmp_path):
    from real2sim.capture import write_bop_scene

    view = _view(_objects(), 25)
    view["im_id"], view["T_world_cam"], view["instances"] = 0, None, []
    write_bop_scene(tmp_path / "capture", [view])
    (tmp_path / "capture" / "mask_visib").rmdir()
    with pytest.raises(CaptureError, match="real2sim segment"):
        load_capture(tmp_path / "capture")


@pytest.mark.skipif(not FIXTURE.is_dir(), reason="needs ../shared/fixtures/dexycb_tabletop")
def test_dexycb_objects_found_without_their_masks():
    """The real RealSense frame with its masks ignored: three objects at IoU ≥ 0.8 against mask_visib;
    the bowl (a third of it without depth, behind the marker) is found, not yet at 0.8."""
    capture = load_capture(FIXTURE)
    view = capture.views[0]
    seg = segment_view(view.rgb, view.depth, view.K, SegmentConfig())
    ious = {capture.objects[k].name: _best_iou(m, seg.masks) for k, m in view.masks.items()}
    assert all(ious[n] >= 0.8 for n in ("mustard_bottle", "tuna_fish_can", "large_marker")), ious
    assert ious["bowl"] >= 0.5, ious
    assert len(seg.masks) == 4  # not the person, the hand or the background
