"""Makes the bundled example capture `examples/tabletop_capture/`: three objects on a table, one
320x240 RGB-D view with mild depth noise, in BOP layout with ground truth (scene_gt.json, models/).

    python examples/make_tabletop_capture.py [OUT_DIR]
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from real2sim.capture import write_bop_scene
from real2sim.synth.render import PosedObject, look_at, render_view


def main(out: Path) -> None:
    box = trimesh.creation.box((0.08, 0.06, 0.10))
    can = trimesh.creation.cylinder(radius=0.035, height=0.12, sections=48)
    block = trimesh.creation.box((0.12, 0.05, 0.04))
    objects = []
    for obj_id, name, mesh, xy, yaw, colour in [
        (1, "cracker_box", box, (-0.09, 0.02), 0.4, (0.85, 0.25, 0.15)),
        (2, "soup_can", can, (0.05, -0.02), 0.0, (0.2, 0.45, 0.85)),
        (3, "wood_block", block, (0.02, 0.12), -0.3, (0.8, 0.65, 0.3)),
    ]:
        T = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = [xy[0], xy[1], mesh.extents[2] / 2]
        objects.append(PosedObject(obj_id, name, mesh, T, np.array(colour)))
    K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])
    T_world_cam = look_at(np.array([0.05, -0.55, 0.40]), np.array([0.0, 0.03, 0.03]))
    view = render_view(objects, 1.2, K, T_world_cam, 320, 240, depth_noise=0.0015, rng=np.random.default_rng(7))
    view["im_id"] = 0
    view["T_world_cam"] = None  # one view: the camera frame is the capture frame
    scene = out / "test" / "000001"
    write_bop_scene(scene, [view], {o.obj_id: {"name": o.name} for o in objects})
    models = out / "models"
    models.mkdir(parents=True, exist_ok=True)
    info = {}
    for o in objects:
        mm = o.mesh.copy()
        mm.apply_scale(1000.0)
        mm.export(models / f"obj_{o.obj_id:06d}.ply")
        lo, size = mm.bounds[0], mm.extents
        info[str(o.obj_id)] = {"diameter": float(np.linalg.norm(size)), "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
                               "size_x": size[0], "size_y": size[1], "size_z": size[2]}
    (models / "models_info.json").write_text(json.dumps(info, indent=2))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "tabletop_capture")
