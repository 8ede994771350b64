import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import Sim3, ransac_umeyama, umeyama
from pipeline.common.geometry import rotation_angle_deg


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


def test_sampling_within_frame_pairs_finds_a_rare_clean_pair() -> None:
    # 30 true matches from one frame pair among 1200 outliers spread over 40 other pairs: 2.4 % pooled.
    rng = np.random.default_rng(5)
    sim = _random_sim(rng)
    good = rng.normal(size=(30, 3))
    src = np.vstack([good, rng.normal(size=(1200, 3))])
    dst = np.vstack([sim.apply(good), rng.normal(scale=3, size=(1200, 3))])
    groups = np.concatenate([np.zeros(30, int), rng.integers(1, 41, 1200)])
    pooled = ransac_umeyama(src, dst, threshold=0.01 * sim.scale, iterations=400, min_inliers=15)
    grouped = ransac_umeyama(src, dst, threshold=0.01 * sim.scale, iterations=400, min_inliers=15, groups=groups)
    assert pooled.sim is None  # 400 pooled draws: a clean triple is a 1-in-70000 event
    assert grouped.sim is not None and grouped.inliers[:30].all() and grouped.num_inliers < 40
    assert grouped.sim.scale == pytest.approx(sim.scale, rel=1e-6)
    with pytest.raises(ValueError, match="labels"):
        ransac_umeyama(src, dst, threshold=0.01, groups=groups[:10])


def _matches(src: np.ndarray, dst: np.ndarray, frames: np.ndarray | None = None) -> Matches3D:
    import pandas as pd

    from pipeline.alignment.matches_3d import Matches3D

    n = len(src)
    frames = np.zeros(n, int) if frames is None else frames
    table = pd.DataFrame({"frame_a": [f"{f:06d}" for f in frames], "frame_b": [f"{f:06d}" for f in frames],
                          "xa": 0.0, "ya": 0.0, "xb": 0.0, "yb": 0.0,
                          "Xa": src[:, 0], "Ya": src[:, 1], "Za": src[:, 2],
                          "Xb": dst[:, 0], "Yb": dst[:, 1], "Zb": dst[:, 2]})
    return Matches3D("a~b", table, pd.DataFrame())


def test_an_edge_resting_on_one_small_patch_is_rejected() -> None:
    from pipeline.alignment.config import AlignmentConfig
    from pipeline.alignment.similarity import estimate_similarity

    rng = np.random.default_rng(6)
    sim = Sim3(1.0, Rotation.from_euler("z", 20, degrees=True).as_matrix(), np.array([0.5, 0.0, 0.0]))
    spread = rng.normal(size=(60, 3)) * [1.0, 0.6, 0.2]  # the scene: extent ~1
    patch = spread[:1] + rng.normal(scale=0.03, size=(40, 3))  # one bolt's worth of matches
    config = AlignmentConfig(inlier_threshold=0.02)
    ok = estimate_similarity(_matches(spread, sim.apply(spread)), "a", "b", 1.0, config)
    assert ok.accepted and ok.stats["inlier_spread"] > 0.5
    bad = estimate_similarity(_matches(patch, sim.apply(patch)), "a", "b", 1.0, config)
    assert not bad.accepted and "too small a patch" in bad.reason and bad.stats["inlier_spread"] < 0.1
