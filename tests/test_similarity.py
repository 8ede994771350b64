import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.similarity import Sim3, ransac_umeyama, rotation_angle_deg, umeyama


def _random_sim(rng: np.random.Generator) -> Sim3:
    return Sim3(float(rng.uniform(0.2, 5)), Rotation.random(random_state=int(rng.integers(1e6))).as_matrix(),
                rng.normal(size=3))


def test_umeyama_recovers_an_exact_similarity() -> None:
    rng = np.random.default_rng(0)
    sim = _random_sim(rng)
    src = rng.normal(size=(50, 3))
    est = umeyama(src, sim.apply(src))
    assert est.scale == pytest.approx(sim.scale, rel=1e-9)
    assert rotation_angle_deg(est.rotation.T @ sim.rotation) < 1e-6
    np.testing.assert_allclose(est.translation, sim.translation, atol=1e-9)


def test_compose_and_inverse() -> None:
    rng = np.random.default_rng(1)
    a, b = _random_sim(rng), _random_sim(rng)
    x = rng.normal(size=(10, 3))
    np.testing.assert_allclose(b.compose(a).apply(x), b.apply(a.apply(x)), atol=1e-9)
    np.testing.assert_allclose(a.inverse().apply(a.apply(x)), x, atol=1e-9)


def test_ransac_survives_half_outliers() -> None:
    rng = np.random.default_rng(2)
    sim = _random_sim(rng)
    src = rng.normal(size=(200, 3))
    dst = sim.apply(src) + rng.normal(scale=0.001, size=(200, 3))
    dst[:100] = rng.normal(scale=3, size=(100, 3))
    res = ransac_umeyama(src, dst, threshold=0.01 * sim.scale)
    assert res.sim is not None
    assert res.num_inliers >= 95 and not res.inliers[:100].any()
    assert res.sim.scale == pytest.approx(sim.scale, rel=1e-2)


def test_degenerate_and_tiny_inputs_are_rejected_with_a_reason() -> None:
    line = np.outer(np.linspace(0, 1, 30), [1.0, 2.0, 3.0])
    res = ransac_umeyama(line, line * 2, threshold=0.01)
    assert res.sim is None and ("collinear" in res.reason or "inliers" in res.reason)
    res = ransac_umeyama(np.zeros((2, 3)), np.zeros((2, 3)), threshold=0.1)
    assert res.sim is None and "only 2" in res.reason
