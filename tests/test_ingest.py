"""Captures as sensors write them (real2sim.ingest): reading RGB-D folders, masks from depth, registering
views without extrinsics, and `real2sim import` / `real2sim segment` as a user runs them."""

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import FIXTURE, run_cli
from PIL import Image

from real2sim.capture import load_capture
from real2sim.config import ImportConfig, RegisterConfig, SegmentConfig
from real2sim.errors import CaptureError, OutputError
from real2sim.geometry.sim3 import transform_points
from real2sim.ingest.importer import import_capture
from real2sim.ingest.realsense import align_depth
from real2sim.ingest.register import register_views, view_cloud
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


def test_frames_pair_by_their_number_without_the_stream_words_in_natural_order(tmp_path):
    views = [_view(_objects(), az) for az in (0, 20, 40)]
    root = _rgbd_folder(tmp_path / "raw", views)
    for i, number in enumerate((2, 10, 9)):  # "10" sorts before "2" and "9" as text
        (root / "color" / f"frame_{i:04d}.png").rename(root / "color" / f"Color_{number}.png")
        (root / "depth" / f"frame_{i:04d}.png").rename(root / "depth" / f"Depth_{number}.png")
    Image.fromarray(np.zeros((H, W), np.uint16)).save(root / "depth" / "Depth_77.png")  # a frame without colour
    raw = read_source(root, max_views=3)
    assert [v.name for v in raw.views] == ["Color_2", "Color_9", "Color_10"]
    for view, truth in zip(raw.views, (views[0], views[2], views[1]), strict=True):  # paired by number
        valid = truth["depth"] > 0
        assert np.abs(view.depth[valid] - truth["depth"][valid]).max() < 0.0006


def test_frames_of_another_size_than_the_intrinsics_or_a_colourised_depth_are_refused(tmp_path):
    root = _rgbd_folder(tmp_path / "raw", [_view(_objects(), 0)])
    (root / "intrinsics.json").write_text(json.dumps({"fx": 280, "fy": 280, "cx": 160, "cy": 120, "width": 640,
                                                      "height": 480}))
    with pytest.raises(CaptureError, match="frame_0000.png: image size 320x240 != the 640x480 of intrinsics.json"):
        read_source(root)
    (root / "intrinsics.json").write_text(json.dumps({"fx": 280, "fy": 280, "cx": 160, "cy": 120}))
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(root / "depth" / "frame_0000.png")
    with pytest.raises(CaptureError, match="frame_0000.png: depth must be a single-channel image.*colourised"):
        read_source(root)


def test_poses_json_gives_the_extrinsics_and_a_frame_without_a_pose_is_an_error(tmp_path):
    views = [_view(_objects(), 10), _view(_objects(), 60)]
    root = _rgbd_folder(tmp_path / "raw", views)
    poses = {f"frame_{i:04d}": v["T_world_cam"].tolist() for i, v in enumerate(views)}
    (root / "poses.json").write_text(json.dumps(poses))
    result = import_capture(ImportConfig(source=root, out=tmp_path / "capture"))
    assert result.registration is None  # used as given, not registered
    capture = load_capture(tmp_path / "capture")
    T = np.linalg.inv(capture.views[0].T_world_cam) @ capture.views[1].T_world_cam
    assert np.allclose(T, np.linalg.inv(views[0]["T_world_cam"]) @ views[1]["T_world_cam"], atol=1e-6)
    del poses["frame_0001"]
    (root / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(CaptureError, match="poses.json: no pose for frame frame_0001"):
        read_source(root)
    poses["frame_0001"] = (np.eye(4) * [1, 1, 1, 1] + np.diag([0, 0, 0, 0])).tolist()
    poses["frame_0001"][0][3] = 1500.0  # millimetres
    (root / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(CaptureError, match="translation must lie within .* m \\(metres, not mm\\)"):
        read_source(root)


def test_intrinsics_files_as_open3d_realsense_and_text_write_them(tmp_path):
    o3d = tmp_path / "camera_intrinsic.json"  # Open3D's PinholeCameraIntrinsic: column-major
    o3d.write_text(json.dumps({"width": W, "height": H, "intrinsic_matrix": K.T.ravel().tolist()}))
    K1, unit1, size = read_intrinsics(o3d)
    assert np.allclose(K1, K) and unit1 == 0.001 and size == (W, H)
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


def test_masks_folders_per_object_files_id_images_and_colour_codes(tmp_path):
    views = [_view(_objects(), 0), _view(_objects(), 40)]
    root = _rgbd_folder(tmp_path / "raw", views, masks=True)
    masks = read_source(root).views[0].masks
    assert set(masks) == {f"thing{i}" for i in range(1, 5)}
    for inst in views[0]["instances"]:
        assert np.array_equal(masks[f"thing{inst['obj_id']}"], inst["mask_visib"])
    import shutil

    palette = {1: (200, 30, 30), 2: (30, 200, 30), 3: (30, 30, 200), 4: (200, 200, 30)}
    for kind in ("ids", "colours"):
        shutil.rmtree(root / "masks")
        (root / "masks").mkdir()
        for i, view in enumerate(views):
            shown = [inst for inst in view["instances"] if inst["obj_id"] != 2 * i + 1]  # one object out per frame
            if kind == "ids":
                image = np.zeros((H, W), np.uint8)
                for inst in shown:
                    image[inst["mask_visib"]] = inst["obj_id"]
            else:
                image = np.zeros((H, W, 3), np.uint8)
                for inst in shown:
                    image[inst["mask_visib"]] = palette[inst["obj_id"]]
            Image.fromarray(image).save(root / "masks" / f"frame_{i:04d}.png")
        read = [v.masks for v in read_source(root).views]
        # each name is one object in both frames, although a different object is missing from each
        which = [{name: next(inst["obj_id"] for inst in view["instances"] if np.array_equal(inst["mask_visib"], m))
                  for name, m in frame.items()} for frame, view in zip(read, views, strict=True)]
        assert len(which[0]) == len(which[1]) == 3
        assert all(which[0][name] == which[1][name] for name in set(which[0]) & set(which[1]))
        assert len(set(which[0]) & set(which[1])) == 2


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
    assert raw.kind == "realsense-recording"
    with sqlite3.connect(recording) as db:  # the framesets the recorder kept (it may drop the first)
        recorded = db.execute("SELECT COUNT(*) FROM messages JOIN topics ON topic_id = topics.id "
                              "WHERE topics.name LIKE '%Color_0/image/data%'").fetchone()[0]
    assert recorded >= 2 and raw.frame_count == recorded  # every one of them read, none let go
    assert np.allclose(raw.views[0].K, K)
    valid = view["depth"] > 0
    assert np.abs(raw.views[-1].depth[valid] - view["depth"][valid]).max() < 0.0006
    assert np.array_equal(raw.views[-1].rgb, view["rgb"])
    result = import_capture(ImportConfig(source=recording, out=tmp_path / "capture", max_views=1))
    assert result.objects == 4 and result.views == 1


def test_depth_is_moved_into_the_colour_camera_of_a_recording():
    """A plane seen by a depth camera 5 cm beside the colour camera and turned 3°: the reprojected
    depth is the colour camera's own view of the plane."""
    from scipy.spatial.transform import Rotation

    from real2sim.geometry.pointmap import backproject

    T_colour_depth = np.eye(4)
    T_colour_depth[:3, :3] = Rotation.from_euler("y", 3, degrees=True).as_matrix()
    T_colour_depth[:3, 3] = [0.05, 0.0, 0.0]
    normal, offset = np.array([0.0, -0.3, -1.0]) / np.linalg.norm([0.0, -0.3, -1.0]), 0.8  # n·x + d = 0 (colour)
    def plane_depth(T_cam_colour, K_cam, shape):
        rays = backproject(np.ones(shape, np.float32), K_cam).reshape(-1, 3).astype(float)
        n = T_cam_colour[:3, :3] @ normal
        d = offset - n @ T_cam_colour[:3, 3]
        return (-d / (rays @ n)).reshape(shape).astype(np.float32)
    K_depth = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    K_colour = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])  # twice the pixels: gaps to fill
    depth = plane_depth(np.linalg.inv(T_colour_depth), K_depth, (120, 160))
    aligned = align_depth(depth, K_depth, K_colour, T_colour_depth, (240, 320))
    truth = plane_depth(np.eye(4), K_colour, (240, 320))
    inner = (slice(40, 200), slice(80, 240))  # seen by both cameras
    assert (aligned[inner] > 0).mean() > 0.99  # the finer colour grid has no holes
    assert np.abs(aligned[inner] - truth[inner]).max() < 0.01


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


def _red_box_behind_a_post():
    """A red box on the table split by a blue post in front of it; the box's part beyond the post
    without depth (a RealSense occlusion shadow). Returns (view, depth, red, blue, hidden)."""
    from real2sim.synth.render import PosedObject

    def standing(mesh, x, y, colour, i):
        T = np.eye(4)
        T[:3, 3] = [x, y, -mesh.bounds[0, 2]]
        return PosedObject(i, f"thing{i}", mesh, T, np.array(colour))

    box = standing(trimesh.creation.box((0.05, 0.12, 0.06)), -0.05, 0.0, (0.7, 0.1, 0.1), 1)
    post = standing(trimesh.creation.box((0.02, 0.05, 0.16)), 0.06, -0.01, (0.1, 0.2, 0.8), 2)
    view = _view([box, post], 0.0, distance=0.5, elevation_deg=20.0)
    red, blue = (inst["mask_visib"] for inst in view["instances"])
    hidden = red & (np.arange(W) < np.nonzero(blue.any(axis=0))[0].min())  # left of the post
    depth = view["depth"].copy()
    depth[hidden] = 0.0
    return view, depth, red, blue, hidden


def test_what_an_object_in_front_hides_without_depth_joins_the_object_behind_it():
    """The box's part beyond the post (as behind DexYCB's marker): its colour joins it to the box."""
    view, depth, red, blue, hidden = _red_box_behind_a_post()
    assert hidden.sum() > 200 and (red & ~hidden).sum() > 200
    seg = segment_view(view["rgb"], depth, K, SegmentConfig())
    box_mask = max(seg.masks, key=lambda m: (m & red).sum())
    assert (box_mask & hidden).sum() > 0.8 * hidden.sum()
    assert _best_iou(red, seg.masks) > 0.9 and _best_iou(blue, seg.masks) > 0.9


def test_a_pixel_two_masks_grow_over_goes_to_the_one_whose_colour_it_has_not_to_the_nearest_one():
    """DexYCB's bowl shows beside the mustard's red logo: a strip both masks grow over lies next to
    the bottle's pixels, but its colour is the bowl's; where the colours tie, the nearer seed takes it."""
    from real2sim.ingest.segment import _one_owner

    bottle, bowl, strip = (np.zeros((20, 40), bool) for _ in range(3))
    strip[:, 10:20] = True
    bottle[:, :10] = True
    bowl[:, 30:] = True
    grown = [bottle | strip, bowl | strip]
    likeness = [np.where(bottle, 0.0, np.where(strip, 0.8, np.inf)), np.where(bowl, 0.0, np.where(strip, 0.3, np.inf))]
    by_colour = _one_owner(grown, [bottle, bowl], likeness)
    assert by_colour[1][strip].all() and (by_colour[0] == bottle).all()
    tie = [np.where(bottle, 0.0, np.where(strip, 0.5, np.inf)), np.where(bowl, 0.0, np.where(strip, 0.5, np.inf))]
    nearest = _one_owner(grown, [bottle, bowl], tie)
    assert nearest[0][strip].all() and (nearest[1] == bowl).all()


def test_a_strip_of_undecided_pixels_along_an_objects_edge_joins_it_by_its_colour():
    """Two rows of the object's colour along its lower edge, which the depth cannot tell from the
    support (below min_height, as an object's base): thinner than the speckle filter, they join it."""
    from real2sim.ingest.segment import _refine

    h, w = 60, 80
    rgb = np.full((h, w, 3), (140, 128, 115), np.uint8)  # the table
    depth = np.full((h, w), 0.5, np.float32)
    own = np.zeros((h, w), bool)
    own[20:40, 25:55] = True
    strip = np.zeros((h, w), bool)
    strip[40:42, 25:55] = True
    rgb[own | strip] = (150, 20, 20)
    undecided = strip | (np.arange(h)[:, None] >= 40)  # all that is this low is undecided
    support = ~own & ~strip
    grown, likeness = _refine(rgb, depth, undecided, support, [own])
    assert grown[0][strip].mean() > 0.85 and not grown[0][42:].any()  # the corners may go
    assert (likeness[0][own] == 0).all() and (likeness[0][strip] < 1).all()


def test_the_objects_colour_on_an_occluder_in_front_does_not_join_it_but_what_the_occluder_hides_does():
    """A red box behind a blue board with a red stripe low on it (undecided: near the support): the
    stripe's colour is the box's and it is reached across the board, but its depth puts it in front
    of the box (the orbit set's can took a stripe of the bowl in front of it); the box's part beyond
    the board, without depth, still joins."""
    from real2sim.ingest.segment import _refine

    h, w = 100, 160
    rgb = np.full((h, w, 3), (140, 128, 115), np.uint8)  # the table
    depth = np.full((h, w), 0.8, np.float32)
    box, board, stripe, beyond = (np.zeros((h, w), bool) for _ in range(4))
    box[30:60, 20:60] = True
    board[20:80, 60:110] = True
    stripe[65:72, 75:95] = True
    beyond[30:60, 110:118] = True
    rgb[box | stripe | beyond], rgb[board & ~stripe] = (150, 20, 20), (20, 40, 160)
    depth[box], depth[board], depth[beyond] = 0.6, 0.5, 0.0
    undecided = stripe | beyond | (np.arange(h)[:, None] >= 80)
    support = ~box & ~board & ~beyond
    grown, _ = _refine(rgb, depth, undecided, support, [box, board & ~stripe])
    assert grown[0][beyond].mean() > 0.9
    assert not grown[0][stripe].any()


def test_a_view_without_a_support_or_without_objects_says_so(tmp_path):
    rng = np.random.default_rng(0)
    clutter = rng.uniform(0.4, 3.0, (H, W)).astype(np.float32)  # no plane anywhere
    with pytest.raises(CaptureError, match="clutter.png: no support plane found"):
        segment_view(np.zeros((H, W, 3), np.uint8), clutter, K, SegmentConfig(), where="clutter.png")
    bare = _view([], 30)  # the table alone
    with pytest.raises(CaptureError, match="no objects found standing on the support"):
        import_capture(ImportConfig(source=_rgbd_folder(tmp_path / "bare", [bare]), out=tmp_path / "capture"))


# ---------------------------------------------------------------------------- registration


def _cloud(view: dict):
    return view_cloud(view["rgb"], view["depth"], K, segment_view(view["rgb"], view["depth"], K, SegmentConfig()), "v")


def _registration_error(views: list[dict], reg) -> tuple[float, float]:
    """(rotation error [deg], error [m] at about where the objects are in the second camera) of the
    second view's registration."""
    T_true = np.linalg.inv(views[0]["T_world_cam"]) @ views[1]["T_world_cam"]
    delta = np.linalg.inv(T_true) @ reg.T_world_cam[1]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1))))
    centre = np.array([[0.0, 0.0, 0.55]])
    return angle, float(np.linalg.norm(transform_points(reg.T_world_cam[1], centre) - transform_points(T_true, centre)))


def test_two_views_without_extrinsics_register_within_a_centimetre_and_a_degree():
    views = [_view(_objects(), 10), _view(_objects(), 60, distance=0.6)]
    reg = register_views([_cloud(v) for v in views], RegisterConfig())
    angle, offset = _registration_error(views, reg)
    assert angle < 1.0 and offset < 0.01
    assert reg.fitness[1] > 0.5 and reg.conflict[1] < 0.05


def test_registration_is_held_by_the_objects_not_pulled_by_the_support_around_them():
    """The support's points outnumber the objects' and pulled the turn 0.3° off on these views (up to
    1.6° on the orbit set); the last, level ICP on the objects alone takes it to a few hundredths."""
    views = [_view(_objects(), 30), _view(_objects(), 80, distance=0.6)]
    reg = register_views([_cloud(v) for v in views], RegisterConfig())
    angle, offset = _registration_error(views, reg)
    assert angle < 0.1 and offset < 0.0005


def test_views_of_two_different_scenes_are_refused_not_forced_together():
    views = [_view(_objects(0), 10), _view(_objects(1), 40)]
    with pytest.raises(CaptureError, match="view 1: could not be registered to view 0"):
        register_views([_cloud(v) for v in views], RegisterConfig())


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


def test_import_keeps_given_masks_and_names_and_drops_empty_ones(tmp_path):
    src = _rgbd_folder(tmp_path / "raw", [_view(_objects(), 20)], masks=True)
    Image.fromarray(np.zeros((H, W), np.uint8)).save(src / "masks" / "frame_0000" / "out_of_view.png")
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
    with pytest.raises(OutputError, match="is inside the capture folder"):
        import_capture(ImportConfig(source=src, out=src / "capture"))
    (tmp_path / "link").symlink_to(src)
    with pytest.raises(OutputError, match="is inside the capture folder"):
        import_capture(ImportConfig(source=src, out=tmp_path / "link" / "capture"))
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


def test_segment_keeps_the_image_ids_of_a_capture_with_several_registered_views(tmp_path):
    from real2sim.capture import write_bop_scene

    views = [_view(_objects(), 30), _view(_objects(), 80, distance=0.6)]
    for view, im_id in zip(views, (3, 7), strict=True):
        view["im_id"], view["instances"] = im_id, []
    root = tmp_path / "capture"
    write_bop_scene(root, views)
    for name in ("mask_visib", "scene_gt.json", "scene_gt_info.json"):
        p = root / name
        p.rmdir() if p.is_dir() else p.unlink()
    assert run_cli("segment", root).returncode == 0
    capture = load_capture(root)
    assert [v.im_id for v in capture.views] == [3, 7] and len(capture.objects) == 4
    assert all(len(v.masks) == 4 for v in capture.views)  # one identity per object across the views
    assert sorted(p.name for p in (root / "segmentation").iterdir()) == ["000003.png", "000007.png"]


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
    the bowl (a third of it without depth, behind the marker and the mustard) is found, not yet at
    0.8 (0.568 before its part beyond the marker could join it by colour, 0.613 now)."""
    capture = load_capture(FIXTURE)
    view = capture.views[0]
    seg = segment_view(view.rgb, view.depth, view.K, SegmentConfig())
    ious = {capture.objects[k].name: _best_iou(m, seg.masks) for k, m in view.masks.items()}
    assert all(ious[n] >= 0.8 for n in ("mustard_bottle", "tuna_fish_can", "large_marker")), ious
    assert ious["bowl"] >= 0.6, ious
    assert len(seg.masks) == 4  # not the person, the hand or the background
