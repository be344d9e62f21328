"""real2sim synth: ground-truth consistency, read-back, determinism, physics, occlusion coverage."""

import dataclasses
import hashlib
import json
import re

import numpy as np
import pytest
import trimesh
from conftest import REPO
from PIL import Image

from real2sim.capture import load_capture, load_ground_truth
from real2sim.cli import main as cli_main
from real2sim.errors import SpecError
from real2sim.synth.articulated import ASSEMBLIES
from real2sim.synth.generate import generate, render_scene
from real2sim.synth.layout import ModelSource, compose, settle
from real2sim.synth.library import FAMILIES, make_model
from real2sim.synth.spec import ImageSpec, ViewSpec, load_spec


def small(name: str, **changes):
    spec = load_spec(REPO / "scenes" / f"{name}.yaml")
    changes.setdefault("image", ImageSpec(320, 240, 300.0, 300.0))
    spec = dataclasses.replace(spec, **changes)
    return spec


@pytest.fixture(scope="module")
def clean_dataset(tmp_path_factory):
    """Two scenes × two views, exact depth, with an articulated scene among them."""
    root = tmp_path_factory.mktemp("synth") / "ds"
    spec = small("tabletop", depth_noise="none", views=ViewSpec(count=(2, 2), min_main_visible=0.5))
    generate(spec, root, scenes=2, seed=3)
    art = small("articulated", depth_noise="none")
    generate(art, root.parent / "art", scenes=1, seed=1)
    return root, root.parent / "art"


def _model(root, obj_id):
    mesh = trimesh.load(root / "models" / f"obj_{obj_id:06d}.ply", process=False)
    mesh.apply_scale(0.001)
    return mesh


def _project_silhouette(mesh, T_cam_obj, K, shape):
    """Pixel centres inside any projected triangle (an independent rasteriser: barycentric tests)."""
    v = mesh.vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    uv = v[:, :2] / v[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    mask = np.zeros(shape, bool)
    for a, b, c in uv[mesh.faces]:
        tri = np.stack([a, b, c])
        lo = np.maximum(np.ceil(tri.min(0)).astype(int), 0)
        hi = np.minimum(np.floor(tri.max(0)).astype(int), [shape[1] - 1, shape[0] - 1])
        det = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if (hi < lo).any() or abs(det) < 1e-12:
            continue
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        x, y = xs.ravel() - c[0], ys.ravel() - c[1]
        l1 = ((b[1] - c[1]) * x + (c[0] - b[0]) * y) / det
        l2 = ((c[1] - a[1]) * x + (a[0] - c[0]) * y) / det
        inside = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
        mask[ys.ravel()[inside], xs.ravel()[inside]] = True
    return mask


def _scenes(root):
    return sorted(p for p in (root / "test").iterdir() if p.is_dir())


def test_bop_layout_and_models_info(clean_dataset):
    root, _ = clean_dataset
    info = json.loads((root / "models" / "models_info.json").read_text())
    scene = _scenes(root)[0]
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        assert (scene / sub).is_dir()
    gt = json.loads((scene / "scene_gt.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    for im_id, insts in gt.items():
        assert {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"} <= set(cams[im_id])
        depth = np.array(Image.open(scene / "depth" / f"{int(im_id):06d}.png"))
        assert depth.dtype == np.uint16
        for inst in insts:
            entry = info[str(inst["obj_id"])]
            mesh = trimesh.load(root / "models" / f"obj_{inst['obj_id']:06d}.ply", process=False)
            assert entry["diameter"] == pytest.approx(np.linalg.norm(mesh.extents), rel=0.35)
            assert entry["size_x"] == pytest.approx(mesh.extents[0], rel=1e-4)
    gt_info = json.loads((scene / "scene_gt_info.json").read_text())
    assert {"px_count_all", "px_count_visib", "visib_fract", "bbox_obj", "bbox_visib"} <= set(gt_info["0"][0])


def test_ground_truth_is_consistent(clean_dataset):
    for root in clean_dataset:
        checked = 0
        for scene in _scenes(root):
            cams = json.loads((scene / "scene_camera.json").read_text())
            gt = load_ground_truth(scene)
            for im_id, insts in gt.items():
                K = np.asarray(cams[str(im_id)]["cam_K"]).reshape(3, 3)
                depth = np.array(Image.open(scene / "depth" / f"{im_id:06d}.png")).astype(float) * 0.1 / 1000
                for gt_idx, inst in enumerate(insts):
                    amodal = np.array(Image.open(scene / "mask" / f"{im_id:06d}_{gt_idx:06d}.png")) > 0
                    visib = np.array(Image.open(scene / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png")) > 0
                    assert not (visib & ~amodal).any(), "visible mask outside the amodal mask"
                    mesh = _model(root, inst.obj_id)
                    T = inst.T_cam_obj
                    v_cam = mesh.vertices @ T[:3, :3].T + T[:3, 3]
                    if amodal.sum() < 300 or v_cam[:, 2].min() < 0.05:
                        continue
                    projected = _project_silhouette(mesh, T, K, amodal.shape)
                    iou = (projected & amodal).sum() / (projected | amodal).sum()
                    assert iou >= 0.97, (scene.name, im_id, gt_idx, iou)
                    sel = visib & (depth > 0)
                    if sel.sum() < 50:
                        continue
                    vs, us = np.nonzero(sel)
                    z = depth[sel]
                    pts_cam = np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], axis=1)
                    pts_obj = (pts_cam - T[:3, 3]) @ T[:3, :3]
                    _, dist, _ = trimesh.proximity.closest_point(mesh, pts_obj[:: max(1, len(pts_obj) // 400)])
                    assert np.median(dist) <= 0.001, (scene.name, im_id, gt_idx, np.median(dist))
                    checked += 1
        assert checked >= 4


def test_read_back_through_capture_reader(clean_dataset):
    root, art = clean_dataset
    for scene in _scenes(root) + _scenes(art):
        cams = json.loads((scene / "scene_camera.json").read_text())
        meta = json.loads((scene / "capture.json").read_text())["objects"]
        cap = load_capture(scene)
        assert [v.im_id for v in cap.views] == sorted(int(k) for k in cams)
        for view in cap.views:
            cam = cams[str(view.im_id)]
            np.testing.assert_allclose(view.K.reshape(-1), cam["cam_K"])
            T_cam_world = np.eye(4)
            T_cam_world[:3, :3] = np.reshape(cam["cam_R_w2c"], (3, 3))
            T_cam_world[:3, 3] = np.asarray(cam["cam_t_w2c"]) / 1000
            np.testing.assert_allclose(view.T_world_cam, np.linalg.inv(T_cam_world), atol=1e-9)
        for key, obj in cap.objects.items():
            assert obj.name == meta[key]["name"]
            assert obj.parent == meta[key].get("parent")
            assert obj.joint == meta[key].get("joint")
        assert set(cap.objects) | set(cap.skipped) == set(meta)
    # poses: regenerate the first scene in memory and compare with the written ground truth
    spec = small("tabletop", depth_noise="none", views=ViewSpec(count=(2, 2), min_main_visible=0.5))
    views, instances = render_scene(spec, 1, 3)
    gt = load_ground_truth(_scenes(root)[0])
    by_id = {i.obj_id: i for i in instances}
    for view in views:
        for row in gt[view["im_id"]]:
            expected = np.linalg.inv(view["T_world_cam"]) @ by_id[row.obj_id].T_world_obj
            np.testing.assert_allclose(row.T_cam_obj, expected, atol=1e-6)


def test_articulated_parts_have_parents_joints_and_masks(clean_dataset):
    _, art = clean_dataset
    scene = _scenes(art)[0]
    meta = json.loads((scene / "capture.json").read_text())["objects"]
    parts = {k: v for k, v in meta.items() if v.get("parent")}
    assert parts, "no parts in the articulated scene"
    for part in parts.values():
        assert part["parent"] in meta and part["joint"]["type"] in ("slide", "hinge")
        lo, hi = part["joint"]["range"]
        assert lo <= part["joint"]["value"] <= hi
    gt = load_ground_truth(scene)
    ids = {row.obj_id for rows in gt.values() for row in rows}
    assert {int(k) for k in parts} <= ids


def test_deterministic_per_seed(tmp_path):
    spec = small("tabletop", image=ImageSpec(160, 120, 150.0, 150.0))

    def digest(root):
        h = hashlib.sha256()
        for path in sorted(root.rglob("*")):
            if path.is_file() and path.name != "synth.json":
                h.update(path.relative_to(root).as_posix().encode() + path.read_bytes())
        return h.hexdigest()

    generate(spec, tmp_path / "a", scenes=2, seed=5)
    generate(spec, tmp_path / "b", scenes=2, seed=5, workers=2)
    generate(spec, tmp_path / "c", scenes=2, seed=6)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    assert digest(tmp_path / "a") != digest(tmp_path / "c")


def test_resting_poses_settled_no_float_no_penetration():
    spec = small("clutter_heavy")
    source = ModelSource(spec)
    for s in range(3):
        rng = np.random.default_rng([11, s])
        items, _ = settle(compose(spec, rng, source), 1.0)
        before = [it.T_world_item.copy() for it in items]
        kept, deepest = settle(items, 1.0, max_time=0.5)  # settled already: a re-run must not move it
        assert len(kept) == len(items) and deepest <= 0.001
        for T0, it in zip(before, kept):
            assert np.linalg.norm(it.T_world_item[:3, 3] - T0[:3, 3]) < 0.002
            assert it.vertices().dot(it.T_world_item[:3, :3].T)[:, 2].min() + it.T_world_item[2, 3] > -0.001


def test_clutter_heavy_covers_every_occlusion_bin(tmp_path):
    spec = small("clutter_heavy", image=ImageSpec(240, 180, 225.0, 225.0), depth_noise="none")
    generate(spec, tmp_path / "c", scenes=6, seed=0, workers=2)
    occlusions = []
    for scene in _scenes(tmp_path / "c"):
        for rows in json.loads((scene / "scene_gt_info.json").read_text()).values():
            occlusions += [1 - r["visib_fract"] for r in rows if r["px_count_all"] > 100]
    occlusions = np.array(occlusions)
    for lo, hi in [(0, 0.03), (0.03, 0.2), (0.2, 0.4), (0.4, 0.7)]:
        assert ((occlusions >= lo) & (occlusions < hi)).any(), (lo, hi, np.round(occlusions, 2))


def test_every_family_and_assembly_is_a_closed_mesh():
    rng = np.random.default_rng(0)
    for family in FAMILIES:
        model = make_model(family, rng, 0.1)
        assert model.mesh.is_volume, family
        assert model.mesh.extents.max() == pytest.approx(0.1)
        assert model.vertex_colours().shape == (len(model.mesh.vertices), 3)
    for kind, make in ASSEMBLIES.items():
        parts = make(rng, 0.3)
        assert len(parts) >= 2 and all(p.model.mesh.is_volume for p in parts), kind
        assert all(p.parent == 0 and p.joint for p in parts[1:])


def test_user_mesh_folder_keeps_texture(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    mesh = trimesh.creation.box((2.0, 1.0, 1.0))  # big, in arbitrary units: must be scaled into range
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([10, 200, 30, 255], (len(mesh.vertices), 1)))
    mesh.export(folder / "green_brick.ply")
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text("name: user\nimage: {width: 160, height: 120, fx: 150, fy: 150}\n"
                         "views: {count: [1, 1]}\nmain: {size: [0.1, 0.12]}\ndistractors: {count: [1, 1]}\n"
                         "user_meshes: meshes\nuser_mesh_probability: 1.0\ndepth_noise: none\n")
    spec = load_spec(spec_path)
    generate(spec, tmp_path / "ds", scenes=1, seed=0)
    meta = json.loads((tmp_path / "ds" / "test" / "000001" / "capture.json").read_text())["objects"]
    assert all(v["family"] == "user:green_brick" for v in meta.values())
    model = trimesh.load(tmp_path / "ds" / "models" / "obj_000101.ply", process=False)
    assert 100 <= model.extents.max() <= 120  # mm
    rgb = np.array(Image.open(tmp_path / "ds" / "test" / "000001" / "rgb" / "000000.png"))
    visib = np.array(Image.open(tmp_path / "ds" / "test" / "000001" / "mask_visib" / "000000_000000.png")) > 0
    r, g, b = rgb[visib].mean(axis=0)
    assert g > r and g > b  # the mesh's own colour


@pytest.mark.parametrize("model", ["structured_light", "tof", "stereo"])
def test_depth_models_are_noisy_but_close(model):
    spec = small("tabletop", depth_noise=model)
    view = render_scene(spec, 1, 0)[0][0]
    clean = view["depth_clean"]
    both = (view["depth"] > 0) & (clean > 0)
    err = np.abs(view["depth"][both] - clean[both])
    assert both.sum() > 0.5 * (clean > 0).sum()
    assert 0.0002 < np.median(err) < 0.006


@pytest.mark.parametrize("text, message", [
    ("user_meshes: 5", "user_meshes: input should be a valid string"),  # was a TypeError traceback
    ("upright_probability: 7", "upright_probability: input should be less than or equal to 1"),
    ("views: {min_main_visible: -3}", "views.min_main_visible: input should be greater than or equal to 0"),
    ("views: {count: [0, 2]}", "views.count: input should be greater than or equal to 1"),
    ("distractors: {count: [1.5, 2]}", "distractors.count: input should be a valid integer"),
    ("image: {width: 8}", "image.width: input should be greater than or equal to 16"),
    ("main: {size: [0.3, 0.1]}", "main.size: lo 0.3 > hi 0.1"),
    ("main: {size: 0.3}", "main.size: input should be a valid tuple"),
    ("[1, 2]", "a spec must be a mapping"),
    ("image: {width: '640'}", "image.width: input should be a valid integer"),  # a string is not a number
    ("support_size: ['0.9', '1.4']", "support_size: input should be a valid number"),
])
def test_spec_values_out_of_range_are_named(tmp_path, text, message):
    (tmp_path / "spec.yaml").write_text(text)
    with pytest.raises(SpecError, match=re.escape(message)):
        load_spec(tmp_path / "spec.yaml")


def test_bad_spec_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nviews: {count: [1, 2], elevation: [10, 20]}\n")
    with pytest.raises(SpecError, match="unknown field views.elevation"):
        load_spec(bad)
    assert cli_main(["synth", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "views.elevation" in err and "\n" not in err
    assert not (tmp_path / "o").exists()
    bad.write_text("main: {families: [box, teapot]}\n")
    with pytest.raises(SpecError, match="unknown family 'teapot'"):
        load_spec(bad)


def test_an_object_the_image_border_cuts_counts_as_occluded(tmp_path):
    """BOP's px_count_all counts the whole silhouette, the part beyond the image border included: a
    plate half out of the frame is about half occluded, not 0% (the eval's occlusion bins use it)."""
    from real2sim.synth.render import PosedObject, look_at, render_view

    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    T_world_cam = look_at(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0]), up=(0.0, 1.0, 0.0))
    half_width_m = 80 / 200.0  # the image's left and right edges at 1 m depth
    placed = {}
    for name, x in (("inside", 0.0), ("cut", half_width_m)):
        T = np.eye(4)
        T[:3, 3] = [x, 0.0, 0.002]  # a thin plate: its silhouette is the same square wherever it lies
        box = PosedObject(1, "plate", trimesh.creation.box((0.1, 0.1, 0.002)), T, colour=np.array([0.8, 0.2, 0.2]))
        view = render_view([box], 2.0, K, T_world_cam, 160, 120)
        placed[name] = view["instances"][0]
        placed[name + "_view"] = view
    inside, cut = placed["inside"], placed["cut"]
    assert inside["px_count_all"] == inside["mask"].sum()
    assert abs(cut["px_count_all"] / inside["px_count_all"] - 1.0) < 0.05  # the whole silhouette
    assert abs(cut["mask"].sum() / cut["px_count_all"] - 0.5) < 0.05  # half of it in the image
    from real2sim.capture import write_bop_scene

    view = {**placed["cut_view"], "im_id": 0}
    write_bop_scene(tmp_path / "scene", [view], {1: {"name": "plate"}})
    info = json.loads((tmp_path / "scene" / "scene_gt_info.json").read_text())["0"][0]
    assert info["px_count_all"] == cut["px_count_all"] and abs(info["visib_fract"] - 0.5) < 0.05
