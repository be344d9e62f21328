"""real2sim preview: a real browser sees the scene; Play streams poses; a push moves an object."""

import io
import json
import socket
import time

import numpy as np
import pytest
from browser import Browser, chromium_path
from conftest import make_capture
from PIL import Image

from real2sim.cli import main as cli_main


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def built_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("preview")
    capture = make_capture(root)
    out = root / "build"
    assert cli_main(["build", str(capture), "--out", str(out), "--reconstructor", "naive", "--no-cache",
                     "--no-preview-image"]) == 0
    return out


@pytest.fixture(scope="module")
def preview(built_scene):
    from real2sim.preview import ScenePreview

    p = ScenePreview(built_scene, port=_free_port())
    yield p
    p.close()


@pytest.mark.skipif(chromium_path() is None, reason="needs Debian's chromium (make test installs it)")
def test_browser_shows_every_object_and_renders(preview, built_scene, tmp_path):
    names = [o["name"] for o in json.loads((built_scene / "manifest.json").read_text())["objects"]]
    browser = Browser()
    try:
        browser.open(preview.url)
        text = ""
        for _ in range(120):
            text = browser.evaluate("document.body ? document.body.innerText : ''") or ""
            if all(n in text for n in names) and "Scene tree" in text:
                break
            time.sleep(0.25)
        assert "Scene tree" in text and "support" in text
        for name in names:
            assert name in text, f"{name} missing from the page's scene tree"
        time.sleep(2.0)  # let WebGL draw the meshes
        png = browser.screenshot(tmp_path / "preview.png")
    finally:
        browser.close()
    image = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    canvas = image[:, : int(image.shape[1] * 0.7)]  # the 3D view, left of the GUI panel
    assert canvas.std() > 8.0, "the 3D canvas is blank"


def test_play_streams_poses_and_push_moves_an_object(preview):
    name = preview.build.objects[0].name
    preview.reset()
    start = np.asarray(preview.frames[name].position, float).copy()
    before = preview.pose_updates
    preview.play()
    preview.push(name, start + np.array([0.08, 0.0, 0.0]))
    time.sleep(1.5)
    preview.push(name, None)
    preview.pause()
    assert preview.pose_updates - before >= 10
    moved = np.asarray(preview.frames[name].position, float) - start
    assert moved[0] > 0.01, moved
    preview.reset()
    np.testing.assert_allclose(preview.frames[name].position, start, atol=1e-6)


def test_panel_shows_numbers_and_hypotheses(preview):
    name = preview.build.objects[0].name
    preview._select(name)
    text = preview.details.content
    for field in ("R (Euler xyz", "R (quat wxyz)", "t (m, world)", "s (canonical", "mass", "hulls",
                  "collision fidelity", "drift", "visible_hull"):
        assert field in text, field
    assert "visible_hull" in preview.hypothesis.options
    preview._show_hypothesis("visible_hull")
    assert preview.hypothesis_handles[(name, "visible_hull")].visible
    assert not preview.visual_handles[name].visible
    preview._show_hypothesis("selected")
    assert preview.visual_handles[name].visible


def test_not_a_build_is_one_line_exit_2(tmp_path, capsys):
    assert cli_main(["preview", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "not a real2sim build" in err and "\n" not in err


def test_a_joint_slider_moves_its_part_as_the_joint_says(articulated_build):
    """Each jointed part gets a slider (° or cm); moving it puts the part where the manifest's joint
    puts it, the parent stays, and Reset brings the part back to where it was seen."""
    from real2sim.preview import ScenePreview

    preview = ScenePreview(articulated_build, port=_free_port())
    try:
        parts = [o for o in preview.build.objects if o.joint is not None]
        assert parts and set(preview.joint_sliders) == {o.name for o in parts}
        by_key = {o.key: o for o in preview.build.objects}
        for part in parts:
            joint, parent = part.joint, by_key[part.parent]
            slider = preview.joint_sliders[part.name]
            scale = np.degrees(1.0) if joint.type == "hinge" else 100.0
            assert slider.max == pytest.approx(joint.range[1] * scale, abs=0.01)
            slider.value = round(joint.range[1] * scale, 2)  # what dragging it to the end does
            expected = parent.T_world_body @ joint.motion(round(joint.range[1] * scale, 2) / scale - joint.value) \
                @ np.linalg.inv(parent.T_world_body) @ part.T_world_body
            for _ in range(50):  # the slider's callback runs on viser's thread
                if np.allclose(preview.frames[part.name].position, expected[:3, 3], atol=1e-4):
                    break
                time.sleep(0.05)
            np.testing.assert_allclose(preview.frames[part.name].position, expected[:3, 3], atol=1e-4)
            np.testing.assert_allclose(preview.frames[parent.name].position, parent.T_world_body[:3, 3], atol=1e-4)
        preview._select(parts[0].name)
        assert "joint value" in preview.details.content and "joint sweep" in preview.details.content
        preview.reset()
        np.testing.assert_allclose(preview.frames[parts[0].name].position, parts[0].T_world_body[:3, 3], atol=1e-4)
    finally:
        preview.close()
