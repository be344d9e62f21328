"""The hostile-input catalogue: mutations of the example capture and of --out.

Every bad value is exit 2 with one line naming the file, the key and the value; nothing is written
and the input is untouched. What the user already has on disk is never replaced without --force,
and the capture never.
"""

import hashlib
import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLE
from PIL import Image

from real2sim.cli import main


def tree_digest(root: Path) -> str:
    """Digest of every path, mode and content under root."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        h.update(str(path.relative_to(root)).encode() + oct(path.lstat().st_mode).encode())
        if path.is_file() and not path.is_symlink():
            h.update(path.read_bytes())
    return h.hexdigest()


@pytest.fixture
def capture(tmp_path) -> Path:
    dst = tmp_path / "capture"
    shutil.copytree(EXAMPLE, dst)
    return dst


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def camera(change):
    return lambda c: edit_json(c / "scene_camera.json", lambda d: change(d["0"]))


def obj(key, **fields):
    return lambda c: edit_json(c / "capture.json", lambda d: d["objects"].setdefault(key, {}).update(fields))


def raw_camera(text_of_K: str):
    """scene_camera.json written as text (JSON's non-standard NaN / Infinity, as some writers emit)."""
    return lambda c: (c / "scene_camera.json").write_text('{"0": {"cam_K": ' + text_of_K + ', "depth_scale": 0.1}}')


def raw_camera_scale(text: str):
    return lambda c: (c / "scene_camera.json").write_text(
        '{"0": {"cam_K": [300, 0, 160, 0, 300, 120, 0, 0, 1], "depth_scale": ' + text + '}}')


def nan_background_depth(c):
    """A float depth image whose table (everything outside the masks) is NaN: no support to find."""
    raw = np.array(Image.open(c / "depth" / "000000.png")).astype(np.float32)
    objects = np.zeros(raw.shape, bool)
    for mask in (c / "mask_visib").glob("*.png"):
        objects |= np.array(Image.open(mask)) > 0
    raw[~objects] = np.nan
    (c / "depth" / "000000.png").unlink()
    Image.fromarray(raw).save(c / "depth" / "000000.tif")


def eight_bit_depth(c):
    raw = np.array(Image.open(c / "depth" / "000000.png"))
    Image.fromarray((raw // 40).clip(0, 255).astype(np.uint8)).save(c / "depth" / "000000.png")


ROTATION_2X = [2.0, 0, 0, 0, 2.0, 0, 0, 0, 2.0]
BAD_CAPTURES = {
    # intrinsics and depth scale
    "fy inf": (raw_camera("[300, 0, 160, 0, Infinity, 120, 0, 0, 1]"),
               "scene_camera.json: view 0: cam_K[4] must be a finite number, got inf"),
    "cx NaN": (raw_camera("[300, 0, NaN, 0, 300, 120, 0, 0, 1]"), "cam_K[2] must be a finite number, got nan"),
    "cam_K string": (camera(lambda v: v.update(cam_K="300 0 160")),
                     "cam_K must be a list of 9 numbers, got '300 0 160'"),
    "cam_K 8 numbers": (camera(lambda v: v.update(cam_K=[300, 0, 160, 0, 300, 120, 0, 0])),
                        "cam_K must be a list of 9 numbers"),
    "cam_K negative f": (camera(lambda v: v["cam_K"].__setitem__(0, -300)), "cam_K: focal lengths must be positive"),
    "cam_K last row": (camera(lambda v: v["cam_K"].__setitem__(8, 0)), "cam_K must be [fx, s, cx, 0, fy, cy, 0, 0, 1]"),
    "depth_scale NaN": (camera(lambda v: v.update(depth_scale=float("nan"))),
                        "view 0: depth_scale must be a finite number, got nan"),
    "depth_scale abc": (camera(lambda v: v.update(depth_scale="abc")),
                        "view 0: depth_scale must be a number, got 'abc'"),
    "depth_scale 0": (camera(lambda v: v.update(depth_scale=0)), "view 0: depth_scale must be ≥ 1e-06, got 0"),
    "depth_scale bool": (camera(lambda v: v.update(depth_scale=True)), "depth_scale must be a number, got True"),
    # extrinsics
    "R not a rotation": (camera(lambda v: v.update(cam_R_w2c=ROTATION_2X, cam_t_w2c=[0, 0, 0])),
                         "cam_R_w2c is not a rotation matrix"),
    "t NaN": (camera(lambda v: v.update(cam_R_w2c=[1, 0, 0, 0, 1, 0, 0, 0, 1], cam_t_w2c=[0, float("nan"), 0])),
              "cam_t_w2c[1] must be a finite number"),
    "R without t": (camera(lambda v: v.update(cam_R_w2c=[1, 0, 0, 0, 1, 0, 0, 0, 1])),
                    "cam_R_w2c and cam_t_w2c come together"),
    # image ids
    "id not an integer": (lambda c: edit_json(c / "scene_camera.json", lambda d: d.update(abc=d["0"])),
                          "image id 'abc' is not a non-negative integer"),
    "id twice": (lambda c: edit_json(c / "scene_camera.json", lambda d: d.update({"000000": d["0"]})),
                 "image id 0 appears twice"),
    "obj_id string": (lambda c: edit_json(c / "scene_gt.json", lambda d: d["0"][0].update(obj_id="one")),
                      "scene_gt.json: image 0 instance 0: obj_id must be a non-negative integer, got 'one'"),
    # physical hints
    "density nan string": (obj("1", density="nan"), "capture.json: objects.1.density must be a number, got 'nan'"),
    "density NaN": (obj("1", density=float("nan")), "objects.1.density must be a finite number, got nan"),
    "density true": (obj("1", density=True), "objects.1.density must be a number, got True"),
    "density negative": (obj("1", density=-5), "objects.1.density must be ≥ 0.01, got -5"),
    "friction nan string": (obj("2", friction="nan"), "objects.2.friction must be a number, got 'nan'"),
    "friction huge": (obj("2", friction=1e6), "objects.2.friction must be ≤ 10"),
    "mass zero": (obj("3", mass=0), "objects.3.mass must be ≥ 1e-06, got 0"),
    "static string": (obj("1", static="false"), "objects.1.static must be true or false, got 'false'"),
    "name not a string": (obj("1", name=42), "objects.1.name must be a string with a visible character, got 42"),
    "joint number": (obj("2", parent="1", joint=5), "objects.2.joint must be \"fixed\", \"auto\" or an object, got 5"),
    # part hierarchy
    "parent itself": (obj("1", parent="1"), "objects.1.parent is the object itself"),
    "parent cycle": (lambda c: (obj("1", parent="2")(c), obj("2", parent="1")(c)),
                     "the parents form a cycle (1 → 2 → 1)"),
    "parent unknown": (obj("1", parent="9"), "objects.1.parent '9' is not an object of the capture"),
    "parent bool": (obj("1", parent=True), "objects.1.parent must be an object id, got True"),
    # images
    "8-bit depth": (eight_bit_depth, "depth/000000.png: 8-bit depth image"),
    # found by a hostile-input pass: overflow, far-away cameras, tiny masses, unused entries, joints
    "depth_scale 1e400 integer": (raw_camera_scale("1" + "0" * 400), "depth_scale must be a finite number"),
    "cam_K 1e308": (camera(lambda v: v["cam_K"].__setitem__(1, 1e308)), "cam_K entries must lie within"),
    "fx tiny": (camera(lambda v: v["cam_K"].__setitem__(0, 1e-300)), "cam_K entries must lie within"),
    "camera 1e308 m away": (camera(lambda v: v.update(cam_R_w2c=[1, 0, 0, 0, 1, 0, 0, 0, 1], cam_t_w2c=[1e308, 0, 0])),
                            "cam_t_w2c must lie within"),
    "superscript id": (lambda c: edit_json(c / "scene_camera.json", lambda d: d.update({"²": d["0"]})),
                       "image id '²' is not a non-negative integer"),
    "nested JSON": (lambda c: (c / "scene_camera.json").write_text("[" * 100000 + "]" * 100000),
                    "not readable JSON (nested too deeply)"),
    "mass 1e-300": (obj("1", mass=1e-300), "objects.1.mass must be ≥ 1e-06"),
    "unused entry": (obj("99", density=-5), "objects.99.density must be ≥ 0.01"),
    "unused garbage": (lambda c: edit_json(c / "capture.json", lambda d: d["objects"].update({"99": "garbage"})),
                       "objects.99 must be an object, got 'garbage'"),
    "key not an id": (obj("01", density=2), "objects key '01' is not an object id"),
    "joint type": (obj("2", parent="1", joint={"type": "teleport"}),
                   "objects.2.joint.type must be one of slide, hinge, fixed"),
    "joint axis": (obj("2", parent="1", joint={"type": "hinge", "axis": "zz"}),
                   "objects.2.joint.axis must be a list of 3 numbers"),
    "joint range empty": (obj("2", parent="1", joint={"type": "hinge", "range": [0.3, 0.3]}),
                          "objects.2.joint.range must be [low, high] with low < high"),
    "joint value out of range": (obj("2", parent="1", joint={"type": "slide", "range": [0, 0.1], "value": 0.5}),
                                 "objects.2.joint.value must lie in its range"),
    "dangling capture.json": (lambda c: ((c / "capture.json").unlink(),
                                         (c / "capture.json").symlink_to(c / "gone.json")),
                              "capture.json: file not found"),
    "name zero-width space": (obj("1", name="\u200b"), "objects.1.name must be a string with a visible character"),
    "two depth files": (lambda c: (c / "depth" / "000000.jpg").write_bytes(b"x"),
                        "000000.png and 000000.jpg both exist for image 0"),
    "mask is a folder": (lambda c: ((c / "mask_visib" / "000000_000001.png").unlink(),
                                    (c / "mask_visib" / "000000_000001.png").mkdir()),
                         "000000_000001.png: is a folder, not an image"),
    "table depth NaN": (nan_background_depth, "depth/000000.tif: too few valid unlabelled depth points"),
    "RGB 16-bit": (lambda c: Image.fromarray(np.zeros((240, 320), np.uint16)).save(c / "rgb" / "000000.png"),
                   "rgb/000000.png: colour must be an 8-bit image"),
    "objects not a dict": (lambda c: (c / "capture.json").write_text('{"objects": [1, 2]}'), "capture.json: expected"),
}


@pytest.mark.parametrize("case", list(BAD_CAPTURES))
def test_bad_capture_value_is_one_line_exit_2_nothing_written(case, capture, tmp_path, capsys):
    mutate, fragment = BAD_CAPTURES[case]
    mutate(capture)
    before = tree_digest(capture)
    out = tmp_path / "out"
    assert main(["build", str(capture), "--out", str(out), "--cache-dir", str(tmp_path / "cache")]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], lines
    assert str(capture) in lines[0]  # names the file
    assert not out.exists() and tree_digest(capture) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["capture"]


def test_zero_padded_image_ids_are_integers(capture):
    from real2sim.capture import load_capture
    from real2sim.eval.harness import view_sets

    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        edit_json(capture / name, lambda d: d.update({"000000": d.pop("0")}))
    cap = load_capture(capture)
    assert [v.im_id for v in cap.views] == [0] and len(cap.objects) == 3
    assert [vs.im_ids for vs in view_sets(capture, 1, None)] == [(0,)]


def test_eight_bit_depth_accepted_when_the_unit_is_given(capture):
    from real2sim.capture import load_capture

    raw = np.array(Image.open(capture / "depth" / "000000.png"))
    eight_bit_depth(capture)
    view = load_capture(capture, depth_8bit_mm=4.0).views[0]  # 40 units of 0.1 mm = 4 mm per 8-bit unit
    valid = (raw > 0) & (raw // 40 < 255) & (raw // 40 > 0)
    np.testing.assert_allclose(view.depth[valid], (raw[valid] // 40) * 0.004, rtol=1e-6)


@pytest.mark.parametrize("args, fragment", [
    (["--workers", "0"], "--workers: must be a positive finite number, got 0"),
    (["--capture-options.max-depth", "nan"], "--capture-options.max-depth: must be a positive finite number"),
    (["--assets.density", "-1"], "--assets.density: must be a positive finite number"),
    (["--recon.carve-tolerance", "-0.002"], "--recon.carve-tolerance: must be a positive finite number, got -0.002"),
    (["--preview-port", "70000"], "--preview-port: must be 0-65535"),
    (["--format", "obj"], "--format: unknown format 'obj'"),
])
def test_bad_option_is_one_line_exit_2(args, fragment, capture, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["build", str(capture), "--out", str(out), *args]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], lines
    assert not out.exists()


# ---------------------------------------------------------------------------------- --out


def user_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("months of work")
    return folder


@pytest.mark.parametrize("where, force, fragment", [
    ("user folder", False, "exists and is not a real2sim build; choose another --out or pass --force"),
    ("user file", False, "exists (a file) and is not a real2sim build"),
    ("the capture", False, "is the capture folder"),
    ("the capture", True, "is the capture folder"),
    ("above the capture", True, "is the capture folder’s parent"),
    ("inside the capture", True, "is inside the capture folder"),
    ("cwd", False, "exists and is not a real2sim build"),
    ("under a file", False, "not a directory"),
    ("unwritable", False, "cannot write there"),
    ("build with user files", False, "is a real2sim build with files it did not write (notes.txt)"),
    ("deeply nested manifest", False, "exists and is not a real2sim build"),  # was a RecursionError traceback
])
def test_out_that_would_lose_user_files_is_refused(where, force, fragment, capture, tmp_path, capsys, monkeypatch):
    folder = user_folder(tmp_path)
    (tmp_path / "results.csv").write_text("a,b\n1,2\n")
    built = tmp_path / "old_build"
    built.mkdir()
    (built / "manifest.json").write_text(json.dumps({"generator": "real2sim", "format_version": 1, "objects": []}))
    (built / "notes.txt").write_text("mine")
    nested = tmp_path / "nested"
    nested.mkdir()
    (nested / "manifest.json").write_text("[" * 100_000)
    monkeypatch.chdir(folder)
    out = {"user folder": folder, "user file": tmp_path / "results.csv", "the capture": capture,
           "above the capture": tmp_path,
           "inside the capture": capture / "twin", "cwd": Path("."), "under a file": tmp_path / "results.csv" / "out",
           "unwritable": Path("/proc/real2sim-test/out"), "build with user files": built,
           "deeply nested manifest": nested}[where]
    before = tree_digest(tmp_path)
    args = ["build", str(capture), "--out", str(out), "--cache-dir", str(tmp_path / "cache")]
    assert main(args + (["--force"] if force else [])) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], lines
    assert tree_digest(tmp_path) == before  # nothing touched, nothing written (not even the cache)


def test_force_replaces_a_folder_and_a_build_is_replaced_atomically(capture, tmp_path, capsys):
    """--force replaces a non-build folder; a later build replaces the build; both follow the umask."""
    import os

    folder = user_folder(tmp_path)
    args = ["build", str(capture), "--reconstructor", "naive", "--no-preview-image",
            "--cache-dir", str(tmp_path / "cache")]
    assert main(args + ["--out", str(folder), "--force"]) == 0
    assert not (folder / "chapter1.tex").exists() and (folder / "scene.xml").is_file()
    umask = os.umask(0o022)
    os.umask(umask)
    assert (folder.stat().st_mode & 0o777) == 0o777 & ~umask
    first = json.loads((folder / "manifest.json").read_text())
    assert first["generator"] == "real2sim"
    assert main(args + ["--out", str(folder)]) == 0  # a previous build: replaced without --force
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "capture", "thesis"]  # no staging left


def test_stale_staging_of_a_dead_build_is_removed(tmp_path):
    import subprocess

    from real2sim.outdir import PARTIAL_MARK, Staging

    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".twin.tmp-{dead.pid}-0badc0de"
    stale.mkdir()
    (stale / PARTIAL_MARK).touch()
    (stale / "scene.xml").write_text("<mujoco/>")
    live = tmp_path / f".twin.tmp-{__import__('os').getpid()}-00000001"  # a build still running
    live.mkdir()
    (live / PARTIAL_MARK).touch()
    mine = tmp_path / f".mine.tmp-{dead.pid}-12345678"  # not ours: no marker
    mine.mkdir()
    with Staging(tmp_path / "twin") as staging:
        assert staging.path.is_dir()
    assert not stale.exists() and live.exists() and mine.exists()
    assert not staging.path.exists()  # an uncommitted staging is discarded


# ------------------------------------------------------------------------ builds that succeed


def build_quick(capture: Path, out: Path, *extra: str) -> int:
    return main(["build", str(capture), "--out", str(out), "--reconstructor", "naive", "--no-preview-image",
                 "--no-cache", "--format", "mjcf,usd", *extra])


def test_static_object_builds_and_prints(capture, tmp_path, capsys):
    obj("3", static=True)(capture)
    assert build_quick(capture, tmp_path / "out") == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "static" in err
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["objects"]["wood_block"]["static"] is True
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert {o["name"]: o["attachment"] for o in manifest["objects"]}["wood_block"] == "static"


def test_names_long_duplicate_and_clashing_are_unique_everywhere(capture, tmp_path):
    """A 300-character name, two objects named alike (one skipped), and 'box' beside 'box_physics'."""
    from pxr import Usd

    long_name = "a very long object name " * 12
    obj("1", name=long_name)(capture)
    obj("2", name="box")(capture)
    obj("3", name="box_physics")(capture)
    extra = json.loads((capture / "scene_gt.json").read_text())
    extra["0"].append(dict(extra["0"][1], obj_id=4))  # a 4th instance named "box" too, with an empty mask
    (capture / "scene_gt.json").write_text(json.dumps(extra))
    Image.fromarray(np.zeros((240, 320), np.uint8)).save(capture / "mask_visib" / "000000_000003.png")
    obj("4", name="Box")(capture)
    out = tmp_path / "out"
    assert build_quick(capture, out) == 0
    report = json.loads((out / "report.json").read_text(), parse_constant=pytest.fail)  # strict JSON
    manifest = json.loads((out / "manifest.json").read_text(), parse_constant=pytest.fail)
    names = [o["name"] for o in manifest["objects"]]
    assert len(names) == 3 and all(len(n) <= 48 for n in names)
    assert report["objects"]["box"]["built"] is True and report["objects"]["Box_2"]["built"] is False
    assert names[0] != "box" and names[0].startswith("a_very_long_object_name")
    stage = Usd.Stage.Open(str(out / "scene.usda"))
    prims = [str(p.GetPath()) for p in stage.Traverse()]
    assert len(prims) == len(set(prims))
    assert "/World/Looks/box_physics" in prims and "/World/PhysicsMaterials/box" in prims


def test_nothing_is_written_outside_out(capture, tmp_path, monkeypatch):
    """Run from a user's folder: MuJoCo's MUJOCO_LOG.TXT (warnings) must not land there."""
    from real2sim.mujoco_setup import load_mujoco

    work = user_folder(tmp_path)
    monkeypatch.chdir(work)
    mujoco = load_mujoco()
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size=".1"/></body></worldbody>'
                                           '</mujoco>')
    data = mujoco.MjData(model)
    data.qvel[:] = np.nan  # a warning: "Nan, Inf or huge value in QVEL"
    mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 1
    assert sorted(p.name for p in work.iterdir()) == ["chapter1.tex"]


def test_strict_json_has_no_nan_or_infinity(tmp_path):
    from real2sim.outdir import write_json

    write_json(tmp_path / "r.json", {"drift": float("inf"), "x": [np.float32(1.5), float("nan")], "n": np.int64(3)})
    assert json.loads((tmp_path / "r.json").read_text(), parse_constant=pytest.fail) == {
        "drift": None, "x": [1.5, None], "n": 3}


def test_wide_capture_gets_a_scaled_preview(tmp_path):
    from real2sim.verify import render_preview

    xml = tmp_path / "s.xml"
    xml.write_text('<mujoco><visual><global offwidth="640" offheight="480"/></visual><worldbody>'
                   '<camera name="c" pos="0 0 1"/><geom size=".1"/></worldbody></mujoco>')
    wide = np.full((1080, 3840, 3), 128, np.uint8)
    render_preview(xml, tmp_path / "preview.png", "c", wide)
    assert Image.open(tmp_path / "preview.png").size == (2 * 640, 180)


# ---------------------------------------------------------------------------------- preview


def test_preview_port_out_of_range_busy_or_any(tmp_path, capsys):
    from real2sim.errors import Real2SimError
    from real2sim.preview import start_server

    assert main(["preview", str(tmp_path), "--port", "70000"]) == 2
    assert "--port: must be 0-65535" in capsys.readouterr().err
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        with pytest.raises(Real2SimError, match=f"port {port} on 127.0.0.1 is in use"):
            start_server("127.0.0.1", port)
    finally:
        busy.close()
    server = start_server("127.0.0.1", 0)  # --port 0: a free port, reported
    try:
        assert server.get_port() > 0
    finally:
        server.stop()


def test_rebuild_refuses_a_build_with_added_or_changed_files(capture, tmp_path, capsys):
    out = tmp_path / "twin"
    assert build_quick(capture, out) == 0
    extra = out / "assets" / "my_texture.png"
    extra.write_bytes(b"mine")
    assert build_quick(capture, out) == 2
    assert "files it did not write (assets/my_texture.png)" in capsys.readouterr().err
    extra.unlink()
    scene = out / "scene.xml"
    scene.write_text(scene.read_text().replace("<mujoco", "<mujoco ", 1))  # a hand edit
    assert build_quick(capture, out) == 2
    assert "files were changed since (scene.xml)" in capsys.readouterr().err
    assert build_quick(capture, out, "--force") == 0


def test_out_under_a_dangling_link_is_refused_before_work(capture, tmp_path, capsys):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    assert main(["build", str(capture), "--out", str(tmp_path / "dangling" / "x")]) == 2
    assert "dangling: not a directory" in capsys.readouterr().err


def test_staging_removes_the_parents_it_made(tmp_path):
    from real2sim.outdir import Staging

    with Staging(tmp_path / "a" / "b" / "twin"):
        assert (tmp_path / "a" / "b").is_dir()
    assert list(tmp_path.iterdir()) == []


def test_grey_alpha_colour_and_palette_masks_are_read_by_their_meaning(capture):
    from real2sim.capture import load_capture

    rgb = Image.open(capture / "rgb" / "000000.png").convert("LA")
    rgb.save(capture / "rgb" / "000000.png")
    path = capture / "mask_visib" / "000000_000000.png"
    mask = np.array(Image.open(path)) > 0
    palette = Image.fromarray((~mask).astype(np.uint8), mode="P")  # index 0 = the object, drawn white
    palette.putpalette([255, 255, 255, 0, 0, 0])
    palette.save(path)
    cap = load_capture(capture)
    assert cap.views[0].rgb.shape == (240, 320, 3) and cap.views[0].rgb.dtype == np.uint8
    np.testing.assert_array_equal(cap.views[0].masks["1"], mask)


def test_out_that_changes_during_the_build_is_left_alone(tmp_path):
    from real2sim.errors import OutputError
    from real2sim.outdir import Staging

    out = tmp_path / "twin"
    # --out did not exist when the build started ...
    with pytest.raises(OutputError, match="changed during the build"), Staging(out) as staging:
        (staging.path / "scene.xml").write_text("<mujoco/>")
        out.mkdir()  # ... and meanwhile someone saved work there
        (out / "notes.txt").write_text("mine")
        staging.commit()
    assert (out / "notes.txt").read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["twin"]


def test_staging_of_another_host_is_not_removed(tmp_path):
    import subprocess

    from real2sim.outdir import PARTIAL_MARK, remove_stale

    dead = subprocess.Popen(["true"])
    dead.wait()
    other = tmp_path / f".twin.tmp-{dead.pid}-0badc0de"  # a pid of another machine sharing the disk
    other.mkdir()
    (other / PARTIAL_MARK).write_text("another-host")
    assert remove_stale(tmp_path) == [] and other.exists()


def test_other_legitimate_layouts_load(capture):
    """Nested cam_K, an integral float obj_id and a 1-bit label image are valid captures."""
    from real2sim.capture import load_capture

    camera(lambda v: v.update(cam_K=[v["cam_K"][0:3], v["cam_K"][3:6], v["cam_K"][6:9]]))(capture)
    edit_json(capture / "scene_gt.json", lambda d: d["0"][0].update(obj_id=1.0))
    cap = load_capture(capture)
    assert cap.views[0].K[0, 0] == 300 and "1" in cap.objects
    labels = capture / "labels"
    labels.mkdir()
    mask = np.array(Image.open(capture / "mask_visib" / "000000_000000.png")) > 0
    Image.fromarray(mask).save(labels / "000000.png")  # mode "1"
    shutil.rmtree(capture / "mask_visib")
    assert list(load_capture(capture).objects) == ["1"]


def test_preview_reads_null_figures_of_strict_json():
    """NaN and infinity are written as null (strict JSON); the typed records and the preview read them back."""
    from real2sim.manifest import ObjectRecord, Report
    from real2sim.preview import object_details

    obj = ObjectRecord.from_json("manifest.json", "objects[0]", {
        "name": "a", "id": 1, "key": "1", "T_world_body": np.eye(4).tolist(), "scale": 0.1, "mass": 0.2,
        "inertia": np.eye(3).tolist(), "com": [0, 0, 0], "visual_mesh": "a.obj", "collision": {"fidelity": None},
        "hypotheses": [{"name": "h", "score": None, "alignment": None, "free_space_violation": None}]})
    report = Report.from_json({"stable": False, "built": 1, "objects": {"a": {"key": "1", "built": True, "drift": None,
                                                                              "rotation_deg": None}}})
    text = object_details(obj, report, None)
    assert "nan" in text
