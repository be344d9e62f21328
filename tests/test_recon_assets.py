import numpy as np
import pytest
import trimesh

from real2sim.assets.physics import mass_properties
from real2sim.assets.watertight import flat_base, make_watertight
from real2sim.capture import load_capture
from real2sim.config import ReconConfig, SupportConfig
from real2sim.pipeline import observations_for
from real2sim.recon.geometric import GeometricReconstructor, NaiveHullReconstructor
from real2sim.recon.hypotheses import fit_circle, hull_sdf
from real2sim.recon.select import alignment_score
from real2sim.support import estimate_support


def _world_gt_centre(cap, support, key):
    import json

    gt = json.loads((cap.root / "scene_gt.json").read_text())["0"][int(key) - 1]
    t_cam = np.array(gt["cam_t_m2c"]) / 1000.0
    return support.T_world_capture[:3, :3] @ t_cam + support.T_world_capture[:3, 3]


def test_support_plane_is_the_table(tiny_capture):
    cap = load_capture(tiny_capture)
    support = estimate_support(cap, SupportConfig())
    # The table is z = 0 in the generator's world; the camera sits 0.35 m above it.
    cam_height = support.T_world_capture[2, 3]
    assert abs(cam_height - 0.35) < 0.01 and support.residual < 0.003


def test_completion_beats_visible_hull_on_object_centre(tiny_capture):
    cap = load_capture(tiny_capture)
    support = estimate_support(cap, SupportConfig())
    for key, true_size in (("1", 0.08), ("2", 0.06)):
        obs = observations_for(cap, key, support.T_world_capture)
        rec = GeometricReconstructor(ReconConfig()).reconstruct(obs)
        naive = NaiveHullReconstructor(ReconConfig()).reconstruct(obs)
        gt = _world_gt_centre(cap, support, key)
        err = np.linalg.norm(rec.world_mesh().bounds.mean(axis=0) - gt)
        err_naive = np.linalg.norm(naive.world_mesh().bounds.mean(axis=0) - gt)
        assert err < 0.15 * true_size * 1.5 and err < err_naive
        assert {h.name for h in rec.hypotheses} >= {"extrusion", "mirror", "box"}
        assert rec.selected in {h.name for h in rec.hypotheses}
        assert np.all(np.abs(rec.mesh.vertices) <= 0.5 + 1e-6)
        # Sim(3) per view maps the canonical mesh onto the observed points.
        pose = rec.poses_cam[0]
        cam_pts = pose.apply(rec.mesh.vertices)
        assert cam_pts[:, 2].min() > 0.2


def test_circle_fit_recovers_radius():
    theta = np.linspace(-1.0, 1.0, 200)
    xy = np.stack([0.3 + 0.05 * np.cos(theta), -0.1 + 0.05 * np.sin(theta)], axis=1)
    centre, radius, resid = fit_circle(xy)
    np.testing.assert_allclose(centre, [0.3, -0.1], atol=1e-6)
    assert abs(radius - 0.05) < 1e-6 and resid < 1e-6


def test_alignment_score_is_zero_on_the_surface_and_grows_off_it():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    on = box.sample(500, seed=1) if hasattr(box, "sample") else trimesh.sample.sample_surface(box, 500)[0]
    assert alignment_score(on, box) < 0.002
    assert alignment_score(on * 1.5, box) > 0.01


def test_watertight_from_broken_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    broken = trimesh.Trimesh(sphere.vertices, sphere.faces[:-1], process=False)  # a triangular hole
    out = make_watertight(broken, target_faces=500)
    assert out.is_volume and abs(out.volume - sphere.volume) / sphere.volume < 0.15


def test_watertight_closes_a_slit_instead_of_a_hollow_shell():
    # A marching-cubes mesh can come out with a long open slit (the wood block of the bundled
    # example did); it must become the solid, not a voxelised double skin of near-zero volume.
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    centres = sphere.triangles_center
    slit = (np.abs(centres[:, 0]) < 0.002) & (centres[:, 1] > 0)  # a meridian strip, pole to pole
    broken = trimesh.Trimesh(sphere.vertices, sphere.faces[~slit], process=False)
    assert not broken.is_watertight
    out = make_watertight(broken, target_faces=2000)
    assert out.is_volume and len(out.faces) <= 2000
    assert abs(out.volume - sphere.volume) / sphere.volume < 0.05


def test_watertight_survives_a_mesh_stitching_cannot_close():
    # Two boxes sharing one edge: non-manifold, no boundary loop (trimesh's stitch raises on it).
    a = trimesh.creation.box((0.05, 0.05, 0.05))
    b = trimesh.creation.box((0.05, 0.05, 0.05)).apply_translation([0.05, 0.05, 0.0])
    out = make_watertight(trimesh.util.concatenate([a, b]), target_faces=2000)
    assert out.is_volume


def test_watertight_goes_on_when_decimation_opens_the_mesh(monkeypatch):
    # open3d's decimation of robosuite's bottle came out open (132 faces); manifold3d ≥ 4 raises on
    # an open mesh instead of setting a status, and that must not end the search for a closed one.
    import real2sim.assets.watertight as watertight

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    opened = trimesh.Trimesh(sphere.vertices, sphere.faces[:-40], process=False)
    assert watertight.to_manifold(opened) is None
    monkeypatch.setattr(watertight, "decimate", lambda mesh, target: opened)
    out = make_watertight(sphere, target_faces=2000)
    assert out.is_volume and abs(out.volume - sphere.volume) / sphere.volume < 0.05


def test_a_coarse_cad_mesh_is_not_smoothed():
    can = trimesh.creation.cylinder(radius=0.033, height=0.1, sections=64)
    out = make_watertight(can, target_faces=6000)
    assert abs(out.volume - can.volume) / can.volume < 1e-3  # Taubin would shrink it by ~25%


def test_a_round_bottom_gets_the_flat_patch_it_rests_on_and_a_flat_one_is_kept():
    """A 3 cm ball's bottom 2 mm becomes the prism of its section there: a disc of area π(2rh − h²) on
    its lowest plane, the volume within 0.5%; a box keeps its shape."""
    ball = trimesh.creation.icosphere(4, radius=0.03)
    ball.apply_translation((0.1, 0.0, 0.05))
    flat = flat_base(ball)
    assert flat.is_watertight
    assert flat.bounds[0][2] == pytest.approx(ball.bounds[0][2], abs=1e-6)
    bottom = flat.vertices[:, 2] < ball.bounds[0][2] + 1e-6
    assert bottom.sum() >= 20
    radius = np.linalg.norm(flat.vertices[bottom, :2] - (0.1, 0.0), axis=1)
    assert radius.max() == pytest.approx(np.sqrt(2 * 0.03 * 0.002 - 0.002**2), rel=0.03)
    assert flat.volume == pytest.approx(ball.volume, rel=5e-3)  # the prism fills the cap: + π r h²
    box = trimesh.creation.box((0.05, 0.04, 0.03))
    kept = flat_base(box)
    assert kept.volume == pytest.approx(box.volume, rel=1e-6)
    np.testing.assert_allclose(kept.bounds, box.bounds, atol=1e-7)


def test_mass_properties_of_a_box():
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    props = mass_properties(box, density=1000.0, friction=0.5)
    assert np.isclose(props.mass, 6.0)
    np.testing.assert_allclose(np.diag(props.inertia), 6.0 / 12 * np.array([0.13, 0.10, 0.05]), rtol=1e-6)



def test_texture_has_about_one_texel_per_image_pixel():
    """A texture finer than the images adds baking time and no detail: its side follows the pixel
    density of the closest view (a power of two, 64 ≤ side ≤ --assets.texture-size)."""
    from real2sim.assets.texture import texture_size_for
    from real2sim.recon.base import Observation
    from real2sim.synth.render import look_at

    box = trimesh.creation.box((0.08, 0.08, 0.08))  # 0.0384 m² of surface

    def seen(focal: float, distance: float) -> Observation:
        K = np.array([[focal, 0, 80], [0, focal, 60], [0, 0, 1]])
        image = np.zeros((120, 160), bool)
        return Observation(0, np.zeros((120, 160, 3), np.uint8), np.zeros((120, 160)), K,
                           look_at(np.array([0.0, -distance, 0.0]), np.zeros(3)), image, image)

    near_sharp, near, far = seen(600.0, 0.5), seen(150.0, 0.5), seen(150.0, 2.0)
    assert texture_size_for(box, [near_sharp], 512) == 512  # 1200 px/m: a 332 px side, rounded up
    assert texture_size_for(box, [near_sharp], 256) == 256
    assert texture_size_for(box, [near], 512) == 128  # 300 px/m: 83 px
    assert texture_size_for(box, [far], 512) == 64  # 75 px/m: 21 px, the floor
    assert texture_size_for(box, [far, near], 512) == 128  # the closest view decides



def test_unseen_surface_takes_the_generated_appearance():
    """bake_texture: texels no view sees come from `unseen_colour` (RecGen stage 2), looked up
    through Reconstruction.appearance_at in the object's canonical frame."""
    from real2sim.assets.texture import bake_texture
    from real2sim.geometry.sim3 import Sim3
    from real2sim.recon.base import Observation, Reconstruction
    from real2sim.synth.render import PosedObject, look_at, render_view

    box = trimesh.creation.box((0.08, 0.08, 0.08))
    box.apply_translation((0, 0, 0.04))
    w, h = 160, 120
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    view = render_view([PosedObject(1, "box", box, np.eye(4), np.array([0.9, 0.9, 0.1]))], 1.0, K,
                       look_at(np.array([0.0, -0.4, 0.3]), np.array([0, 0, 0.04])), w, h)
    mask = view["instances"][0]["mask_visib"]
    obs = Observation(0, view["rgb"], view["depth"], K, view["T_world_cam"], mask, np.zeros_like(mask))
    grid = np.zeros((8, 8, 8, 3), np.uint8)
    grid[..., 2] = 255
    grid[:, 4:, ..., 0] = 255  # canonical y > 0 (the far side): magenta, else blue
    T_world_obj = Sim3(np.eye(3), np.array([0, 0, 0.04]), 0.08)
    recon = Reconstruction(box, T_world_obj, {}, [], "", np.zeros((1, 3)), appearance=grid)
    far, near = recon.appearance_at(np.array([[0, 0.039, 0.04], [0, -0.039, 0.04]]))
    assert np.allclose(far, [255, 0, 255]) and np.allclose(near, [0, 0, 255])

    generated = bake_texture(box, np.eye(4), [obs], 512, recon.appearance_at)
    copied = bake_texture(box, np.eye(4), [obs], 128)
    assert 0.1 < generated.seen_fraction < 0.9
    assert generated.texture.shape == (128, 128, 3)  # f = 150 px at 0.48 m: 87 texels a side
    magenta = lambda tex: np.mean(np.all(np.abs(tex.astype(int) - [255, 0, 255]) < 30, axis=-1))  # noqa: E731
    assert magenta(generated.texture) > 0.1 and magenta(copied.texture) == 0.0


def test_a_completion_floating_above_the_support_is_scored_where_it_will_rest():
    """The build lowers every object onto the support, so a completion that stops short of it (the
    visible upper half of a ball, nothing below) is scored as it will rest: it no longer fits what
    was seen, and loses to the whole ball although both fit the points where they were made."""
    radius = 0.04
    rng = np.random.default_rng(0)
    up = rng.normal(size=(3000, 3))
    up[:, 2] = np.abs(up[:, 2])
    seen = up / np.linalg.norm(up, axis=1, keepdims=True) * radius + [0.0, 0.0, radius]  # upper half
    ball = trimesh.creation.icosphere(subdivisions=4, radius=radius).vertices + [0.0, 0.0, radius]
    reconstructor = GeometricReconstructor(ReconConfig())
    scores = {}
    for name, cloud, rests in (("whole", ball, True), ("floating", seen, True), ("part", seen, False)):
        sdf, bounds = hull_sdf(cloud)
        [(hypothesis, mesh)] = reconstructor._score(name, sdf, bounds, seen, np.array([0.0, 1.0]), 2 * radius, None,
                                                    rests=rests, priors={})
        scores[name] = hypothesis
    assert scores["floating"].score > scores["whole"].score + 0.25 * radius
    assert scores["floating"].alignment > 0.25 * radius  # its fit after the drop of one radius
    assert scores["part"].alignment < 0.05 * radius  # a part hangs where it was seen: nothing lowers it


def _tiny_observations(capture_dir):
    cap = load_capture(capture_dir)
    support = estimate_support(cap, SupportConfig())
    return observations_for(cap, "1", support.T_world_capture)


def _record_score_argument(monkeypatch, name: str) -> list:
    """Every value of `GeometricReconstructor._score`'s keyword `name`, in call order, from now on."""
    seen: list = []
    score = GeometricReconstructor._score

    def recording(self, *args, **kwargs):
        seen.append(kwargs[name])
        return score(self, *args, **kwargs)

    monkeypatch.setattr(GeometricReconstructor, "_score", recording)
    return seen


def test_a_static_object_is_scored_where_it_was_seen(tiny_capture, monkeypatch):
    """The build never lowers a static object (a shelf on a wall), so none of its hypotheses is fitted
    as if it would rest on the support; its cached reconstruction is kept apart from a resting one's."""
    from real2sim.config import BuildConfig
    from real2sim.pipeline import object_cache_key

    obs = _tiny_observations(tiny_capture)
    scored_as_resting = _record_score_argument(monkeypatch, "rests")
    rest_flags = {}
    for static in (False, True):
        scored_as_resting.clear()
        GeometricReconstructor(ReconConfig()).reconstruct(obs, static=static)
        rest_flags[static] = set(scored_as_resting)
    assert rest_flags == {False: {True}, True: {False}}
    config = BuildConfig(capture=tiny_capture)
    assert object_cache_key(obs, config, static=True) != object_cache_key(obs, config)
    assert object_cache_key(obs, config, part=True, static=True) == object_cache_key(obs, config, part=True)


def test_parts_are_chosen_with_the_priors_they_were_developed_with(tiny_capture, monkeypatch):
    """Objects choose with PRIOR (re-chosen once cavities were carved to 2 mm), parts with PART_PRIOR."""
    from real2sim.recon.hypotheses import PART_PRIOR, PRIOR

    obs = _tiny_observations(tiny_capture)
    used = _record_score_argument(monkeypatch, "priors")
    for part in (False, True):
        used.clear()
        GeometricReconstructor(ReconConfig()).reconstruct(obs, part=part)
        assert used and all(p is (PART_PRIOR if part else PRIOR) for p in used)
