"""`real2sim preview OUT`: a built scene in the browser (viser), simulated live with MuJoCo.

Scene tree: /support, /objects/<name> (a frame per body, moved by the simulation) with its
textured visual mesh, collision hulls (one colour per hull) and reconstruction hypotheses below it,
/estimated/<name> (the reconstruction's pose, before settling), /views/<im_id> (camera frustum
with its RGB image, and the view's coloured point cloud). A GUI panel lists every object and shows
the selected one's numbers; Play / Pause / Reset step MuJoCo in a background thread and stream the
body poses; dragging an object's push handle pulls it with a spring force.
"""

from __future__ import annotations

import colorsys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from real2sim.errors import Real2SimError
from real2sim.geometry.sim3 import matrix_to_quat_wxyz
from real2sim.manifest import Manifest, ObjectRecord, Report
from real2sim.simulation import SceneSimulation

if TYPE_CHECKING:
    import viser


class BuildDir:
    """A real2sim build folder: manifest.json, report.json, scene.xml and assets/."""

    def __init__(self, root: Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise Real2SimError(f"{self.root}: directory not found")
        self.manifest = Manifest.load(self.root)
        report = self.root / "report.json"
        self.report = Report.load(self.root) if report.is_file() else None
        self.scene_xml = self.root / "scene.xml"
        if not self.scene_xml.is_file():
            raise Real2SimError(f"{self.scene_xml}: not found (the preview simulates the MJCF; "
                                "build with --format mjcf)")
        self.objects = self.manifest.objects


def _load_mesh(path: Path) -> trimesh.Trimesh:
    mesh = trimesh.load(path, force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh):  # force="mesh" makes one; trimesh.load is annotated as any Geometry
        raise Real2SimError(f"{path}: not a triangle mesh")
    return mesh


def _hull_colour(i: int) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.65, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


def _fmt(v, digits=3) -> str:
    return " ".join(f"{x:+.{digits}f}" for x in np.ravel(v))


def _drop_test(result) -> str:
    if not isinstance(result, dict):
        return "?"
    flag = " ⚠" if result.get("flagged") else ""
    return f"{_number(result.get('position_mm')):.2f} mm, {_number(result.get('rotation_deg')):.2f}°{flag}"


def _number(value) -> float:
    """A figure from the build's JSON: null (strict JSON's NaN / infinity) and missing read as NaN."""
    return float("nan") if value is None else float(value)


def object_details(obj: ObjectRecord, report: Report | None, visual: trimesh.Trimesh | None) -> str:
    """Markdown panel of one object: identity, Sim(3), size, physics, stability, hypotheses."""
    from scipy.spatial.transform import Rotation

    T = obj.T_world_body_estimated
    euler = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    quat = matrix_to_quat_wxyz(T[:3, :3])
    size = visual.extents if visual is not None else np.zeros(3)
    stab = report.objects.get(obj.name) if report is not None else None
    collision = obj.collision
    parent = f", parent {obj.parent}" if obj.parent else ""
    lines = [
        f"**{obj.name}** (id {obj.id}, key {obj.key}{parent})",
        "",
        "| | |", "|---|---|",
        f"| R (Euler xyz, °) | {_fmt(euler, 1)} |",
        f"| R (quat wxyz) | {_fmt(quat, 4)} |",
        f"| t (m, world) | {_fmt(T[:3, 3])} |",
        f"| s (canonical → m) | {obj.scale:.4f} |",
        f"| size (m) | {_fmt(size)} |",
        f"| mass (kg) | {obj.mass:.4f} |",
        f"| collision | {collision.get('method', '?')}, {len(obj.hulls)} hulls, "
        f"≤ {collision.get('max_vertices', '?')} vertices ({collision.get('profile', '?')} profile) |",
        f"| collision fidelity | {_number(collision.get('fidelity')):.3f} |",
        f"| drop test vs dense | {_drop_test(collision.get('drop_test'))} |",
        f"| stable | {'?' if stab is None or stab.stable is None else stab.stable} |",
        f"| drift (mm) | {1000 * _number(stab and stab.drift):.2f} |",
        f"| rotation (°) | {_number(stab and stab.rotation_deg):.2f} |",
        *_joint_rows(obj, stab),
        "",
        "| hypothesis | score | alignment (mm) | free-space | past outline |", "|---|---|---|---|---|",
    ]
    for h in obj.hypotheses:
        mark = " ✓" if h["name"] == obj.selected_hypothesis else ""
        lines.append(f"| {h['name']}{mark} | {_number(h.get('score')):.4f} | "
                     f"{1000 * _number(h.get('alignment')):.2f} | {_number(h.get('free_space_violation')):.3f} | "
                     f"{_number(h.get('outline_violation')):.3f} |")
    return "\n".join(lines)


def _joint_rows(obj: ObjectRecord, stab) -> list[str]:
    """Table rows of a jointed part: its joint, how it was obtained, its sweep check."""
    joint = obj.joint
    if joint is None:
        return []
    unit, scale = ("°", float(np.degrees(1.0))) if joint.type == "hinge" else (" cm", 100.0)
    how = ("from capture.json" if joint.source == "given"
           else f"estimated ({joint.kind}, confidence {joint.confidence:.2f})")
    rows = [f"| joint | {joint.type}, {how} |",
            f"| joint value | {joint.value * scale:.1f}{unit} in [{joint.range[0] * scale:.1f}, "
            f"{joint.range[1] * scale:.1f}]{unit} |"]
    sweep = stab.joint_sweep if stab is not None else None
    if sweep:
        rows.append(f"| joint sweep | {'free of' if sweep['collision_free'] else 'overlaps'} its parent (worst "
                    f"{1000 * _number(sweep['worst_penetration']):.1f} mm), root "
                    f"{'steady' if sweep['root_stable'] else 'moved'} |")
    return rows


class ScenePreview:
    """A viser server showing one build, with a MuJoCo simulation thread.

    Args:
        build_dir: a `real2sim build` output folder.
        host, port: where to serve (127.0.0.1 by default: only this machine can connect).
        point_stride: keep every n-th pixel of each view in its point cloud.
    """

    def __init__(self, build_dir: Path, host: str = "127.0.0.1", port: int = 8080, point_stride: int = 3):
        from real2sim.mujoco_setup import load_mujoco

        t0 = time.perf_counter()
        self.build = BuildDir(build_dir)
        self._mujoco = load_mujoco()
        self.sim = SceneSimulation(self.build.scene_xml, [o.name for o in self.build.objects], self._stream)
        self.model, self.data = self.sim.model, self.sim.data
        self.server = start_server(host, port)
        self.server.scene.set_up_direction("+z")
        self.server.scene.configure_default_lights(True, cast_shadow=True)
        self.frames: dict[str, viser.FrameHandle] = {}
        self._visuals: dict[str, trimesh.Trimesh] = {}
        self.layers: dict[str, list] = {"hulls": [], "estimated": [], "camera": [], "points": []}
        self.visual_handles: dict[str, viser.GlbHandle] = {}
        self.hypothesis_handles: dict[tuple[str, str], viser.MeshHandle] = {}
        self._push_handle = None
        self.selected: str | None = None
        self.support = None
        self._add_support()
        self._add_objects()
        self._add_views(point_stride)
        self._add_gui()
        self._frame_camera()
        self.ready_seconds = time.perf_counter() - t0

    # ------------------------------------------------------------------ scene

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'localhost' if host in ('0.0.0.0', '127.0.0.1') else host}:{self.server.get_port()}"

    def _add_support(self) -> None:
        gid = self._mujoco.mj_name2id(self.model, self._mujoco.mjtObj.mjOBJ_GEOM, "support")
        if gid < 0:
            return
        size, position = self.model.geom_size[gid] * 2, self.model.geom_pos[gid].copy()
        if self.model.geom_type[gid] == self._mujoco.mjtGeom.mjGEOM_PLANE:  # the mjx profile's support
            size[2], position[2] = 0.01, -0.005
        self.support = self.server.scene.add_box("/support", dimensions=tuple(size), color=(150, 140, 128),
                                                 position=tuple(position))

    def _add_objects(self) -> None:
        scene = self.server.scene
        for obj in self.build.objects:
            name = obj.name
            T = obj.T_world_body
            frame = scene.add_frame(f"/objects/{name}", show_axes=False, position=T[:3, 3],
                                    wxyz=matrix_to_quat_wxyz(T[:3, :3]))
            self.frames[name] = frame
            visual_path = self.build.root / obj.visual_mesh
            if visual_path.is_file():
                visual = _load_mesh(visual_path)
                self._visuals[name] = visual
                self.visual_handles[name] = scene.add_mesh_trimesh(f"/objects/{name}/visual", visual)
            for i, hull_rel in enumerate(obj.hulls):
                hull = _load_mesh(self.build.root / hull_rel)
                self.layers["hulls"].append(scene.add_mesh_simple(
                    f"/objects/{name}/hulls/{i}", hull.vertices, hull.faces, color=_hull_colour(i), visible=False))
            for h in obj.hypotheses:
                path = self.build.root / h.get("mesh", "")
                if h.get("mesh") and path.is_file():
                    m = _load_mesh(path)
                    self.hypothesis_handles[(name, h["name"])] = scene.add_mesh_simple(
                        f"/objects/{name}/hypotheses/{h['name']}", m.vertices, m.faces, color=(255, 160, 60),
                        visible=False)
            T_est = obj.T_world_body_estimated
            if visual_path.is_file():
                self.layers["estimated"].append(scene.add_mesh_simple(
                    f"/estimated/{name}", self._visuals[name].vertices, self._visuals[name].faces, color=(80, 200, 255),
                    opacity=0.45, position=T_est[:3, 3], wxyz=matrix_to_quat_wxyz(T_est[:3, :3]), visible=False))

    def _add_views(self, stride: int) -> None:
        from real2sim.capture import CaptureError, load_capture
        from real2sim.geometry.pointmap import backproject

        views = self.build.manifest.views
        capture = None
        capture_path = Path(self.build.manifest.capture)
        if capture_path.is_dir():
            try:
                capture = load_capture(capture_path, im_ids=[int(k) for k in views])
            except CaptureError:
                capture = None
        self.has_capture = capture is not None
        by_id = {v.im_id: v for v in capture.views} if capture else {}
        for key, view in views.items():
            T, K, w, h = view.T_world_cam, view.K, view.width, view.height
            image = None
            if int(key) in by_id:
                rgb = by_id[int(key)].rgb
                step = max(1, w // 320)
                image = rgb[::step, ::step]
            self.layers["camera"].append(self.server.scene.add_camera_frustum(
                f"/views/{key}/camera", fov=float(2 * np.arctan(h / 2 / K[1, 1])), aspect=w / h, scale=0.08,
                image=image, position=T[:3, 3], wxyz=matrix_to_quat_wxyz(T[:3, :3]), visible=False))
            if int(key) in by_id:
                v = by_id[int(key)]
                pts = backproject(v.depth, v.K)[::stride, ::stride].reshape(-1, 3)
                cols = v.rgb[::stride, ::stride].reshape(-1, 3)
                keep = pts[:, 2] > 0
                world = pts[keep] @ T[:3, :3].T + T[:3, 3]
                self.layers["points"].append(self.server.scene.add_point_cloud(
                    f"/views/{key}/points", world.astype(np.float32), cols[keep], point_size=0.003, visible=False))

    def _frame_camera(self) -> None:
        """Start the browser camera at the first capture view, looking at the objects."""
        views = self.build.manifest.views
        centres = [o.T_world_body[:3, 3] for o in self.build.objects]
        target = np.mean(centres, axis=0) if centres else np.zeros(3)
        if views:
            eye = next(iter(views.values())).T_world_cam[:3, 3]
            eye = target + (eye - target) * 1.15
        else:
            eye = target + np.array([0.6, -0.6, 0.5])
        self.server.initial_camera.position = tuple(eye)
        self.server.initial_camera.look_at = tuple(target)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    # ------------------------------------------------------------------ GUI

    def _add_gui(self) -> None:
        gui = self.server.gui
        names = [o.name for o in self.build.objects]
        with gui.add_folder("Scene tree"):
            gui.add_markdown("Support and objects, as named in manifest.json:")
            self.visibility = {}
            support = gui.add_checkbox("support", True)
            support.on_update(lambda e: self._set_visible("/support", e.target.value))
            for name in names:
                box = gui.add_checkbox(name, True)
                box.on_update(lambda e, n=name: self._set_visible(f"/objects/{n}", e.target.value))
                self.visibility[name] = box
        with gui.add_folder("Show"):
            for label, prefix in [("collision hulls", "hulls"), ("reconstruction (estimated) poses", "estimated"),
                                  ("camera frustums + images", "camera"), ("input point clouds", "points")]:
                box = gui.add_checkbox(label, False, disabled=prefix == "points" and not self.has_capture)
                box.on_update(lambda e, p=prefix: self._toggle(p, e.target.value))
        with gui.add_folder("Object"):
            self.selector = gui.add_dropdown("object", tuple(names) or ("-",))
            self.hypothesis = gui.add_dropdown("hypothesis", ("selected",))
            self.details = gui.add_markdown("")
            self.selector.on_update(lambda e: self._select(e.target.value))
            self.hypothesis.on_update(lambda e: self._show_hypothesis(e.target.value))
        self.joint_sliders = {}
        jointed = [o for o in self.build.objects if o.joint is not None and self.sim.joint_limits(o.name)]
        if jointed:
            with gui.add_folder("Joints"):
                for obj in jointed:
                    self.joint_sliders[obj.name] = self._joint_slider(obj)
        with gui.add_folder("Simulate"):
            play, pause, reset = gui.add_button("Play"), gui.add_button("Pause"), gui.add_button("Reset")
            play.on_click(lambda e: self.play())
            pause.on_click(lambda e: self.pause())
            reset.on_click(lambda e: self.reset())
            gui.add_markdown("Drag the selected object's handle to push it.")
            self.status = gui.add_markdown("paused · t = 0.00 s")
        if names:
            self._select(names[0])

    def _joint_slider(self, obj: ObjectRecord):
        """A slider (degrees for a hinge, centimetres for a slide) that moves the part on its joint."""
        joint = obj.joint
        assert joint is not None
        scale, unit = (float(np.degrees(1.0)), "°") if joint.type == "hinge" else (100.0, "cm")
        low, high = self.sim.joint_limits(obj.name) or joint.range
        slider = self.server.gui.add_slider(f"{obj.name} ({unit})", min=round(low * scale, 2),
                                            max=round(high * scale, 2), step=0.1 if unit == "cm" else 1.0,
                                            initial_value=round(joint.value * scale, 2))
        slider.on_update(lambda e, n=obj.name, k=scale: self.set_joint(n, e.target.value / k))
        return slider

    def set_joint(self, name: str, value: float) -> None:
        """Move jointed part `name` to `value` [rad | m] (what its slider does)."""
        self.sim.set_joint(name, value)

    def _set_visible(self, node: str, visible: bool) -> None:
        if node == "/support":
            if self.support is not None:
                self.support.visible = visible
        else:
            self.frames[node.rsplit("/", 1)[-1]].visible = visible

    def _toggle(self, kind: str, visible: bool) -> None:
        for handle in self.layers[kind]:
            handle.visible = visible

    def _select(self, name: str) -> None:
        obj = next((o for o in self.build.objects if o.name == name), None)
        if obj is None:
            return
        self.selected = name
        self.details.content = object_details(obj, self.build.report, self._visuals.get(name))
        options = ["selected"] + [h["name"] for h in obj.hypotheses if (name, h["name"]) in self.hypothesis_handles]
        self.hypothesis.options = tuple(options)
        self.hypothesis.value = "selected"
        self._attach_push_handle(name)

    def _show_hypothesis(self, hypothesis: str) -> None:
        name = self.selected
        if name is None:
            return
        for (obj_name, h), handle in self.hypothesis_handles.items():
            if obj_name == name:
                handle.visible = h == hypothesis
        if name in self.visual_handles:
            self.visual_handles[name].visible = hypothesis == "selected"

    # ------------------------------------------------------------------ simulation

    def _attach_push_handle(self, name: str) -> None:
        if self._push_handle is not None:
            self._push_handle.remove()
        self._push_handle = None
        if name not in self.sim.body_ids:
            return
        frame = self.frames[name]
        handle = self.server.scene.add_transform_controls("/push", scale=0.12, disable_rotations=True,
                                                          position=frame.position)
        self._push_handle = handle

        @handle.on_update
        def _(event) -> None:
            if event.phase == "end":
                self.sim.push(name, None)
                handle.position = self.frames[name].position
            else:
                self.sim.push(name, np.asarray(handle.position, float))
                if not self.sim.running:
                    self.sim.play()

    # ------------------------------------------------------------------ simulation (SceneSimulation)

    def push(self, name: str, target: np.ndarray | None) -> None:
        """Pull object `name` towards a world point [m] with the handle's spring (None releases it)."""
        self.sim.push(name, target)

    def play(self) -> None:
        self.sim.play()

    def pause(self) -> None:
        self.sim.pause()

    def reset(self) -> None:
        self.sim.reset()
        for name, slider in self.joint_sliders.items():  # the parts are back where they were seen
            joint = next(o.joint for o in self.build.objects if o.name == name)
            if joint is not None:
                slider.value = round(joint.value * (float(np.degrees(1.0)) if joint.type == "hinge" else 100.0), 2)

    @property
    def pose_updates(self) -> int:
        """Pose frames streamed to the browser so far."""
        return self.sim.updates

    def _stream(self, poses, sim_time: float) -> None:
        if not hasattr(self, "status"):  # the simulation thread starts before the scene is complete
            return
        with self.server.atomic():
            for name, (position, wxyz) in poses.items():
                self.frames[name].position = position
                self.frames[name].wxyz = wxyz
        if self.sim.running and self.sim.updates % 15 == 0:
            self.status.content = f"playing · t = {sim_time:.2f} s"

    def close(self) -> None:
        self.sim.close()
        self.server.stop()


def start_server(host: str, port: int):
    """A viser server on exactly host:port (port 0: any free port, see get_port()).

    Raises:
        Real2SimError: the port is in use (viser itself would quietly move on to the next one).
    """
    import viser

    server = viser.ViserServer(host=host, port=port, verbose=False)
    if port != 0 and server.get_port() != port:
        taken = server.get_port()
        server.stop()
        raise Real2SimError(f"port {port} on {host} is in use (the next free one is {taken}); choose another "
                            "--port, or --port 0 for any free port")
    return server


def serve(build_dir: Path, host: str = "127.0.0.1", port: int = 8080, out=print) -> None:
    """Run the preview until Ctrl-C."""
    if host not in ("127.0.0.1", "localhost", "::1"):
        out(f"warning: serving on {host}: anyone who can reach this machine can view and control the scene")
    import signal

    def _terminate(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)  # `kill` stops it as cleanly as Ctrl-C
    preview = ScenePreview(build_dir, host, port)
    out(f"real2sim preview of {build_dir} ready in {preview.ready_seconds:.1f} s at {preview.url}  (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        out("stopping preview")
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not interrupt the shutdown
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        preview.close()
