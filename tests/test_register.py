"""Pose refinement of a generated shape (recon.register): recovers a pose that is a quarter turn off."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from real2sim.geometry.sim3 import Sim3
from real2sim.recon.base import Observation
from real2sim.recon.register import Scorer, cube_rotations, refine
from real2sim.recon.select import FreeSpace


def _observe(mesh_world: trimesh.Trimesh, eye) -> Observation:
    from real2sim.synth.render import PosedObject, look_at, render_view

    w, h = 160, 120
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    view = render_view([PosedObject(1, "obj", mesh_world, np.eye(4), np.array([0.7, 0.4, 0.2]))], 1.0, K,
                       look_at(np.asarray(eye, float), np.array([0, 0, 0.04])), w, h)
    mask = view["instances"][0]["mask_visib"]
    return Observation(0, view["rgb"], view["depth"], K, view["T_world_cam"], mask, np.zeros_like(mask))


def test_cube_rotations_are_the_24_proper_ones():
    R = cube_rotations()
    assert R.shape == (24, 3, 3)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert len({tuple(np.round(r).astype(int).ravel()) for r in R}) == 24


def _l_block_scene():
    """(canonical L-shaped block (no symmetry, inside [-0.5, 0.5]³), its true Sim(3), the posed mesh,
    two rendered views of it, their Scorer)."""
    from real2sim.geometry.pointmap import masked_points

    a = trimesh.creation.box((1.0, 0.4, 0.3))
    b = trimesh.creation.box((0.3, 0.6, 0.3))
    b.apply_translation((0.35, 0.4, 0.0))
    canonical = trimesh.boolean.union([a, b])
    canonical.apply_translation(-canonical.bounds.mean(axis=0))
    canonical.apply_scale(1.0 / canonical.extents.max())
    truth = Sim3(Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([0.0, 0.0, 0.3 * 0.15 / 2]), 0.15)
    world = canonical.copy().apply_transform(truth.as_matrix())
    observations = [_observe(world, (0.0, -0.45, 0.35)), _observe(world, (0.4, 0.25, 0.3))]
    points = np.vstack([masked_points(o.depth, o.K, o.mask)[0] @ o.T_world_cam[:3, :3].T + o.T_world_cam[:3, 3]
                        for o in observations])
    scorer = Scorer(points, FreeSpace(observations, 0.008), trim=0.1, free_space_weight=0.1)
    return canonical, truth, world, scorer


def test_refine_recovers_a_quarter_turn_and_scale():
    canonical, truth, _, scorer = _l_block_scene()
    quarter = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    start = Sim3(truth.R @ quarter, truth.t + np.array([0.01, -0.01, 0.0]), truth.s * 0.9)
    result = refine(canonical, start, scorer)
    surface = trimesh.sample.sample_surface_even(canonical, 2000, seed=1)[0]
    error = np.linalg.norm(result.T_world_obj.apply(surface) - truth.apply(surface), axis=1).mean()
    assert error < 0.05 * 0.15, error  # within 5% of the object's size (ADD: no symmetry here)
    assert abs(result.T_world_obj.s / truth.s - 1) < 0.05, result.T_world_obj.s
    assert result.score <= scorer(start.apply(surface))[0]


def test_rest_turns_a_registration_a_few_degrees_off_onto_the_face_it_stands_on():
    """The L-block lying flat, registered 8° tilted about its centre of mass, 1.5 cm off sideways and
    1 cm up: `rest` turns it back flat, slides it onto the observed points and sets it on the support
    (ADD within 1.5 mm of the truth). Resting already, it keeps its orientation; tilted 60°, it goes
    onto its side, the nearer face, with its lowest point on the support."""
    from real2sim.recon.register import Registration, rest, rest_rotation

    canonical, truth, world, scorer = _l_block_scene()
    surface = trimesh.sample.sample_surface_even(canonical, 2000, seed=1)[0]

    def tilted(deg: float, shift=(0.0, 0.0, 0.0)) -> Registration:
        Q = Rotation.from_euler("x", deg, degrees=True).as_matrix()
        c = world.center_mass
        T = Sim3(Q @ truth.R, Q @ (truth.t - c) + c + np.asarray(shift), truth.s)
        return Registration(T, *scorer(T.apply(surface)))

    def add(T: Sim3) -> float:
        return float(np.linalg.norm(T.apply(surface) - truth.apply(surface), axis=1).mean())

    start = tilted(8.0, (0.015, 0.0, 0.01))
    rested = rest(canonical, start, scorer).T_world_obj
    assert add(start.T_world_obj) > 0.015
    assert add(rested) < 0.0015, add(rested)
    assert np.degrees(np.arccos(np.clip(rested.R[2, 2] * truth.R[2, 2], -1, 1))) < 0.5
    at_rest = rest(canonical, tilted(0.0), scorer).T_world_obj
    np.testing.assert_allclose(at_rest.R, truth.R, atol=1e-9)
    on_side = rest(canonical, tilted(60.0), scorer).T_world_obj  # its long side is 30° away, its bottom 60°
    assert rest_rotation(canonical.copy().apply_transform(on_side.as_matrix()))[2] < 0.1  # resting now
    assert abs(on_side.R[:, 2] @ [0.0, 0.0, 1.0]) < 0.01  # on its side: the canonical z lies horizontal
    assert on_side.apply(canonical.vertices)[:, 2].min() == pytest.approx(0.0, abs=1e-9)
