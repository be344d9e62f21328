import numpy as np
from scipy.spatial.transform import Rotation

from real2sim.geometry.pointmap import backproject, normalise_pointmap, project, remove_outliers
from real2sim.geometry.sim3 import Sim3, matrix_to_quat_wxyz


def test_sim3_compose_inverse_apply():
    rng = np.random.default_rng(0)
    a = Sim3(Rotation.random(random_state=1).as_matrix(), rng.normal(size=3), 1.7)
    b = Sim3(Rotation.random(random_state=2).as_matrix(), rng.normal(size=3), 0.4)
    x = rng.normal(size=(10, 3))
    np.testing.assert_allclose(a.compose(b).apply(x), a.apply(b.apply(x)), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply(x)), x, atol=1e-12)
    np.testing.assert_allclose(Sim3.from_matrix(a.as_matrix()).as_matrix(), a.as_matrix(), atol=1e-12)


def test_quaternion_is_wxyz():
    R = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(matrix_to_quat_wxyz(R), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_backproject_project_round_trip():
    K = np.array([[500.0, 0, 32], [0, 480.0, 24], [0, 0, 1]])
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    pts = backproject(depth, K).reshape(-1, 3)
    uv, z = project(pts, K)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    np.testing.assert_allclose(uv[:, 0], u.ravel(), atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], v.ravel(), atol=1e-3)
    np.testing.assert_allclose(z, 0.8, atol=1e-6)


def test_outlier_removal_drops_background_cluster():
    rng = np.random.default_rng(0)
    obj = rng.normal([0, 0, 0.8], 0.01, size=(500, 3))
    background = rng.normal([0, 0, 1.6], 0.01, size=(40, 3))
    keep = remove_outliers(np.concatenate([obj, background]))
    assert keep[:500].mean() > 0.95 and not keep[500:].any()


def test_normalisation_is_median_and_percentile_range():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3)) * 0.1 + 1.0
    norm, centre, scale = normalise_pointmap(pts)
    np.testing.assert_allclose(centre, np.median(pts, axis=0))
    d = np.linalg.norm(pts - centre, axis=1)
    assert np.isclose(scale, np.percentile(d, 95) - np.percentile(d, 5))
    np.testing.assert_allclose(norm * scale + centre, pts)
