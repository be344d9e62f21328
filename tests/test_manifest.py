"""manifest.json / report.json records: what they accept, what they refuse, how they name it."""

import copy

import numpy as np
import pytest

from real2sim.manifest import Manifest, ManifestError, ObjectReport, Report

OBJECT = {"id": 3, "key": "3", "name": "mug", "visual_mesh": "assets/mug/mug.obj", "T_world_body": np.eye(4).tolist(),
          "mass": 0.3, "inertia": (np.eye(3) * 1e-4).tolist(), "com": [0, 0, 0.01], "hulls": ["assets/mug/h0.obj"]}
MANIFEST = {"format_version": 1, "T_world_capture": np.eye(4).tolist(), "objects": [OBJECT],
            "views": {"0": {"T_world_cam": np.eye(4).tolist(), "K": np.eye(3).tolist(), "width": 64, "height": 48}}}


def edited(path: str, value):
    """MANIFEST with one field (dotted path; a list index as a number) replaced, or removed (value=...)."""
    data = copy.deepcopy(MANIFEST)
    *parents, last = path.split(".")
    node = data
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize("path, value, message", [
    ("objects.0.key", None, "objects[0].key must be an object key"),
    ("objects.0.static", "false", "objects[0].static must be true or false"),
    ("objects.0.id", 3.7, "objects[0].id must be an integer"),
    ("objects.0.mass", -1, "objects[0].mass must be at least 0"),
    ("objects.0.mass", ..., "objects[0].mass is missing"),
    ("objects.0.attachment", "banana", "objects[0].attachment must be one of free, welded, static"),
    ("objects.0.hulls", [1, 2], "objects[0].hulls must be a list of strings"),
    ("objects.0.T_world_body", (np.eye(4) * 2).tolist(), "objects[0].T_world_body must be a rigid transform"),
    ("views.0.width", -5, "views.0.width must be an integer ≥ 1"),
    ("format_version", True, "format_version True: this real2sim reads version 1"),
    ("format_version", 2, "format_version 2"),
])
def test_a_malformed_field_is_one_error_naming_it(path, value, message):
    with pytest.raises(ManifestError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Manifest.from_json(edited(path, value), "OUT/manifest.json")


def test_a_0_1_manifest_reads_with_the_attachment_its_fields_imply():
    """0.1 wrote no `attachment` (nor format checks of ours): a part is welded, a static object static."""
    part = {**OBJECT, "id": 4, "key": "4", "name": "lid", "parent": "3"}
    fixed = {**OBJECT, "id": 5, "key": 5, "name": "shelf", "static": True}
    manifest = Manifest.from_json({**MANIFEST, "objects": [OBJECT, part, fixed]})
    assert [o.attachment for o in manifest.objects] == ["free", "welded", "static"]
    assert manifest.objects[2].key == "5" and manifest.objects[0].T_world_body_estimated.shape == (4, 4)


def test_report_lines_read_nulls_and_refuse_wrong_types():
    line = {"key": "3", "built": True, "timings": {"reconstruct": 1.0}, "drift": None, "rotation_deg": 0.5,
            "initial_penetration": 0.0, "stable": True, "collision": {"method": "box"}}
    report = Report.from_json({"stable": True, "built": 1, "objects": {"mug": line}})
    assert report.objects["mug"].drift is None and report.objects["mug"].rotation_deg == 0.5
    assert list(report.objects["mug"].to_json()) == ["key", "built", "timings", "rotation_deg", "initial_penetration",
                                                     "stable", "collision"]  # the order 0.1 wrote
    for field, value, message in [("stable", "no", "stable must be true or false"),
                                  ("built", "yes", "built must be true or false"),
                                  ("drift", "x", "drift must be a finite number")]:
        with pytest.raises(ManifestError, match=message):
            Report.from_json({"stable": True, "built": 1, "objects": {"mug": {**line, field: value}}})
    with pytest.raises(ManifestError, match="objects.mug.built is missing"):
        ObjectReport.from_json("report.json", "objects.mug", {"key": "3"})
    with pytest.raises(ManifestError, match="stable must be true or false"):
        Report.from_json({"stable": "no", "built": 1, "objects": {}})


def test_an_unreadable_manifest_is_one_error_naming_it(tmp_path):
    (tmp_path / "manifest.json").write_text("[" * 100_000)  # a RecursionError in json, before
    with pytest.raises(ManifestError, match="manifest.json: not readable JSON \\(nested too deeply\\)"):
        Manifest.load(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ManifestError, match="manifest.json: not readable JSON"):
        Manifest.load(tmp_path)
