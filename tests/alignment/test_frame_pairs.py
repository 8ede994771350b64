"""Cross-video frame-pair retrieval and its ground-truth overlap measure."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from pipeline.alignment.frame_pairs import centre_descriptors, similarity_matrix, temporal_smoothing, top_frame_pairs
from pipeline.alignment.similarity import Sim3
from pipeline.evaluation.groundtruth import GtFrame
from pipeline.evaluation.retrieval import (
    model_to_truth,
    observed_points,
    pair_overlap,
    plane_overlap,
    retrieval_precision,
)

# --------------------------------------------------------------------------------------------------------------
# top_frame_pairs


def _unit_rows(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def _random_desc(n: int, d: int = 16, seed: int = 0) -> np.ndarray:
    return _unit_rows(np.random.default_rng(seed).normal(size=(n, d)))


def test_top_pairs_ordering_and_count() -> None:
    a, b = _random_desc(12, seed=1), _random_desc(9, seed=2)
    pairs, scores = top_frame_pairs(a, b, num_pairs=10, max_per_frame=None, centre=False)
    assert pairs.shape == (10, 2) and pairs.dtype == np.int64 and scores.shape == (10,)
    assert np.all(np.diff(scores) <= 1e-7)
    sim = a @ b.T
    np.testing.assert_allclose(scores, sim[pairs[:, 0], pairs[:, 1]], atol=1e-6)
    # without a cap these are exactly the 10 largest entries of the similarity matrix
    np.testing.assert_allclose(np.sort(sim.ravel())[::-1][:10], scores, atol=1e-6)
    assert len({tuple(p) for p in pairs}) == 10


def test_centred_scores_are_cosines_of_centred_descriptors() -> None:
    a, b = _random_desc(7, seed=12) + 1.0, _random_desc(6, seed=13) + 1.0
    a, b = _unit_rows(a), _unit_rows(b)
    pairs, scores = top_frame_pairs(a, b, num_pairs=8, max_per_frame=2)  # centre=True is the default
    ca, cb = centre_descriptors(a, b)
    np.testing.assert_allclose(scores, np.sum(ca[pairs[:, 0]] * cb[pairs[:, 1]], axis=1), atol=1e-5)
    assert np.all(np.diff(scores) <= 1e-7) and len(pairs) == 8


def test_centring_removes_a_hub_frame() -> None:
    """Frames share a scene component whose strength varies; without centring, the frame of A with the strongest
    shared component is every frame of B's best match, with centring the truly matching frames are found."""
    rng = np.random.default_rng(14)
    common = rng.normal(size=32)
    own = rng.normal(size=(6, 32))
    a = _unit_rows(np.vstack([common + own[:5], common]))  # A_5 is a hub: only the shared component
    b = _unit_rows(common + 0.3 * own[:5] + 0.2 * rng.normal(size=(5, 32)))  # B_j is a weak view of A_j
    plain, _ = top_frame_pairs(a, b, num_pairs=5, max_per_frame=None, centre=False)
    centred, _ = top_frame_pairs(a, b, num_pairs=5, max_per_frame=None, centre=True)
    assert np.sum(plain[:, 0] == plain[:, 1]) < np.sum(centred[:, 0] == centred[:, 1])
    assert np.all(centred[:, 0] == centred[:, 1])


def test_top_pairs_never_exceed_num_pairs() -> None:
    a, b = _random_desc(3, seed=3), _random_desc(2, seed=4)
    pairs, scores = top_frame_pairs(a, b, num_pairs=50, max_per_frame=None)
    assert len(pairs) == 6 and len(scores) == 6
    pairs, _ = top_frame_pairs(a, b, num_pairs=50, max_per_frame=1)
    assert len(pairs) == 2  # each of B's two frames used once


def test_per_frame_cap_spreads_pairs() -> None:
    rng = np.random.default_rng(5)
    hub = np.ones(16)
    a = _unit_rows(np.vstack([hub, rng.normal(size=(7, 16))]))  # frame 0 of A resembles every frame of B
    b = _unit_rows(hub + 0.3 * rng.normal(size=(10, 16)))
    uncapped, _ = top_frame_pairs(a, b, num_pairs=10, max_per_frame=None, centre=False)
    assert np.all(uncapped[:, 0] == 0)
    capped, scores = top_frame_pairs(a, b, num_pairs=10, max_per_frame=3, centre=False)
    assert len(capped) == 10
    assert np.bincount(capped[:, 0]).max() <= 3 and np.bincount(capped[:, 1]).max() <= 3
    assert np.all(np.diff(scores) <= 1e-7)
    assert capped[0].tolist() == uncapped[0].tolist()  # the best pair always survives


def test_mutual_only_pairs_are_mutual_nearest_neighbours() -> None:
    a, b = _random_desc(10, seed=6), _random_desc(8, seed=7)
    pairs, _ = top_frame_pairs(a, b, num_pairs=20, max_per_frame=None, mutual_only=True, centre=False)
    sim = a @ b.T
    assert 1 <= len(pairs) <= 8
    for i, j in pairs:
        assert sim[i].argmax() == j and sim[:, j].argmax() == i


def test_top_pairs_deterministic_ties() -> None:
    a = np.tile(np.eye(4, dtype=np.float32)[:1], (3, 1))  # three identical frames
    b = np.tile(np.eye(4, dtype=np.float32)[:1], (2, 1))
    pairs, _ = top_frame_pairs(a, b, num_pairs=4, max_per_frame=None, centre=False)
    assert pairs.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]


@pytest.mark.parametrize("shape_a, shape_b", [((0, 8), (5, 8)), ((4, 8), (0, 8)), ((0, 8), (0, 8))])
def test_top_pairs_empty(shape_a: tuple[int, int], shape_b: tuple[int, int]) -> None:
    pairs, scores = top_frame_pairs(np.zeros(shape_a, np.float32), np.zeros(shape_b, np.float32), 20)
    assert pairs.shape == (0, 2) and scores.shape == (0,)


def test_top_pairs_zero_pairs_and_errors() -> None:
    a, b = _random_desc(4), _random_desc(4, seed=9)
    assert top_frame_pairs(a, b, 0)[0].shape == (0, 2)
    with pytest.raises(ValueError):
        top_frame_pairs(a, _random_desc(4, d=8), 5)
    with pytest.raises(ValueError):
        top_frame_pairs(a, b, 5, max_per_frame=0)


def test_similarity_matrix_handles_zero_rows() -> None:
    a = np.vstack([np.zeros(4), np.eye(4)[0]]).astype(np.float32)
    sim = similarity_matrix(a, np.eye(4, dtype=np.float32))
    assert sim.shape == (2, 4) and np.all(sim[0] == 0) and sim[1, 0] == pytest.approx(1.0)


def test_centring_and_smoothing_keep_shapes_and_norms() -> None:
    a, b = _random_desc(6, seed=10) + 2.0, _random_desc(5, seed=11) + 2.0
    ca, cb = centre_descriptors(_unit_rows(a), _unit_rows(b))
    assert ca.shape == (6, 16) and cb.shape == (5, 16)
    np.testing.assert_allclose(np.linalg.norm(ca, axis=1), 1.0, atol=1e-5)
    # the shared offset is gone: centred similarities spread far more than raw ones
    assert np.ptp(ca @ cb.T) > 3 * np.ptp(_unit_rows(a) @ _unit_rows(b).T)
    s = temporal_smoothing(ca, radius=1, weight=0.5)
    assert s.shape == ca.shape
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(temporal_smoothing(ca, radius=0), ca)
    assert centre_descriptors(np.zeros((0, 4)))[0].shape == (0, 4)
    assert temporal_smoothing(np.zeros((0, 4))).shape == (0, 4)


# --------------------------------------------------------------------------------------------------------------
# overlap


WIDTH, HEIGHT, FOCAL = 640, 480, 500.0
K = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])


def _look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 4) cam_from_world of an OpenCV camera (x right, y down, z forward) at ``centre`` looking at ``target``."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    return np.hstack([rot, (-rot @ centre)[:, None]])


def _frame(name: str, cam_from_world: np.ndarray) -> GtFrame:
    return GtFrame(name=name, time=0.0, width=WIDTH, height=HEIGHT, K=K, cam_from_world=cam_from_world)


def _scene() -> tuple[dict[str, GtFrame], pycolmap.Reconstruction, Sim3]:
    """Four true cameras looking at a wall at y = 5; a model in a frame ``model = world_to_model(world)``."""
    rng = np.random.default_rng(0)
    target = np.array([0.0, 5.0, 1.0])
    centres = [np.array([-1.0, 0.0, 1.0]), np.array([1.0, 0.0, 1.0]), np.array([0.0, 0.5, 2.0]),
               np.array([0.0, -0.5, 0.5])]
    gt = {f"a{k}": _frame(f"a{k}", _look_at(c, target)) for k, c in enumerate(centres)}
    world_to_model = Sim3(0.5, _look_at(np.zeros(3), np.array([1.0, 2.0, 3.0]))[:, :3], np.array([3.0, -1.0, 2.0]))
    rec = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_name(1, "PINHOLE", FOCAL, WIDTH, HEIGHT)
    rec.add_camera(camera)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(camera.sensor_id)
    rec.add_rig(rig)
    # points on the wall that camera a0 sees: a lattice of its pixels at depth where the ray meets y = 5
    frame0 = gt["a0"]
    uv = np.stack(np.meshgrid(np.linspace(10, WIDTH - 10, 12), np.linspace(10, HEIGHT - 10, 9)), -1).reshape(-1, 2)
    rays = np.linalg.solve(K, np.hstack([uv, np.ones((len(uv), 1))]).T).T @ frame0.cam_from_world[:, :3]
    lam = (5.0 - frame0.centre[1]) / rays[:, 1]
    world_points = frame0.centre + lam[:, None] * rays
    for image_id, (name, frame) in enumerate(gt.items(), start=1):
        model_from_cam_r = world_to_model.rotation @ frame.cam_from_world[:, :3].T
        centre_model = world_to_model.apply(frame.centre)
        rot = model_from_cam_r.T
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(rot), -rot @ centre_model)
        kps = uv + 0.5 if name == "a0" else rng.random((3, 2)) * 100
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, keypoints=kps, camera_id=1, image_id=image_id),
                                         pose)
    for k, xyz in enumerate(world_points):
        track = pycolmap.Track()
        track.add_element(1, k)
        rec.add_point3D(world_to_model.apply(xyz), track)
    return gt, rec, world_to_model


def test_model_to_truth_recovers_the_similarity() -> None:
    gt, rec, world_to_model = _scene()
    sim = model_to_truth(rec, gt)
    assert sim is not None
    expected = world_to_model.inverse()
    assert sim.scale == pytest.approx(expected.scale, rel=1e-6)
    np.testing.assert_allclose(sim.rotation, expected.rotation, atol=1e-6)
    np.testing.assert_allclose(sim.translation, expected.translation, atol=1e-6)
    assert len(observed_points(rec, "a0")) == 108 and len(observed_points(rec, "missing")) == 0


def test_pair_overlap_identical_opposite_and_shifted_cameras() -> None:
    gt_a, rec, _ = _scene()
    a0 = gt_a["a0"]
    target = np.array([0.0, 5.0, 1.0])
    same = _frame("b_same", a0.cam_from_world)
    opposite = _frame("b_opp", _look_at(a0.centre, a0.centre - (target - a0.centre)))
    behind_wall = _frame("b_far", _look_at(np.array([-1.0, 20.0, 1.0]), np.array([-1.0, 30.0, 1.0])))
    # the same camera turned about its vertical axis by half its field of view: B's left image edge is A's
    # optical axis, so the right half of A's view (6 of the 12 lattice columns) stays in B's image, less a few
    # corner points that the turn pushes above and below B's image
    turn = np.arctan((WIDTH / 2) / FOCAL)
    c, s = np.cos(turn), np.sin(turn)
    rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]) @ a0.cam_from_world[:, :3]
    shifted = _frame("b_half", np.hstack([rot, (-rot @ a0.centre)[:, None]]))
    gt_b = {f.name: f for f in (same, opposite, behind_wall, shifted)}
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_same") == pytest.approx(1.0)
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_opp") == 0.0
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_far") == 0.0
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_half") == pytest.approx(0.5, abs=0.05)
    # a precomputed Sim(3) gives the same; undefined cases are NaN
    sim = model_to_truth(rec, gt_a)
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_half", sim_a=sim) == pair_overlap(rec, gt_a, "a0", gt_b, "b_half")
    assert np.isnan(pair_overlap(rec, gt_a, "a1", gt_b, "b_same"))  # a1 observes no 3D point
    assert np.isnan(pair_overlap(rec, gt_a, "nope", gt_b, "b_same"))
    assert np.isnan(pair_overlap(rec, gt_a, "a0", gt_b, "nope"))
    # viewing-angle limit: the same camera sees every point at 0 degrees
    assert pair_overlap(rec, gt_a, "a0", gt_b, "b_same", max_angle_deg=5.0) == pytest.approx(1.0)


def test_plane_overlap() -> None:
    down = _frame("down", _look_at(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.01, 0.0])))
    up = _frame("up", _look_at(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.01, 4.0])))
    far = _frame("far", _look_at(np.array([50.0, 0.0, 2.0]), np.array([50.0, 0.01, 0.0])))
    assert plane_overlap(down, down) == pytest.approx(1.0)
    assert plane_overlap(down, up) == 0.0
    assert plane_overlap(down, far) == 0.0
    assert np.isnan(plane_overlap(up, down))  # rays of an upward camera never meet the floor


def test_retrieval_precision() -> None:
    assert retrieval_precision([0.5, 0.1, 0.3, np.nan], threshold=0.3) == pytest.approx(2 / 3)
    assert np.isnan(retrieval_precision([]))
    assert np.isnan(retrieval_precision([np.nan]))
    assert retrieval_precision(np.array([0.0, 0.29]), 0.3) == 0.0


# --------------------------------------------------------------------------------------------------------------
# end to end on the synthetic `tiny` preset (two videos of one car, one world frame)


def test_retrieval_beats_random_on_synthetic_videos(request: pytest.FixtureRequest) -> None:
    pytest.importorskip("synthetic")
    import torch

    from pipeline.alignment.global_descriptors import create_global_descriptor, describe_images
    from pipeline.common.data_root import scan_data_root
    from pipeline.evaluation.groundtruth import load_ground_truth
    from pipeline.reconstruction.frames import FrameSamplingConfig, sample_frames

    torch.set_num_threads(1)
    videos = [v for v in scan_data_root(request.getfixturevalue("tiny_data")) if v.ground_truth is not None]
    assert len(videos) >= 2
    descriptor = create_global_descriptor("gem_xfeat", resize_max=320)
    config = FrameSamplingConfig(num_frames=16, strategy="uniform")
    views = []
    for video in videos[:2]:
        frames = sample_frames(video, config)
        gt = load_ground_truth(video.ground_truth)
        views.append(([gt.frames[n] for n in frames.names], describe_images(frames.images, descriptor), gt))
    (frames_a, desc_a, gt_a), (frames_b, desc_b, _) = views
    height = float(np.median(np.array(list(gt_a.keypoints.values()))[:, 2]))  # z-up world: the engine's top
    overlap = np.array([[np.nanmean([plane_overlap(fa, fb, offset=height), plane_overlap(fb, fa, offset=height)])
                         for fb in frames_b] for fa in frames_a])
    pairs, scores = top_frame_pairs(desc_a, desc_b, num_pairs=8)
    assert len(pairs) == 8 and np.all(np.diff(scores) <= 1e-7)
    retrieved = overlap[pairs[:, 0], pairs[:, 1]]
    assert np.nanmean(retrieved) > 1.5 * np.nanmean(overlap)


def test_rerank_puts_verified_pairs_first_and_keeps_the_cap() -> None:
    from pipeline.alignment.frame_pairs import rerank_frame_pairs

    shortlist = np.array([[0, 0], [0, 1], [1, 1], [2, 2], [0, 2], [3, 3]])
    verified = np.array([0, 5, 40, 40, 90, 0])
    pairs, scores = rerank_frame_pairs(shortlist, verified, num_pairs=4, max_per_frame=1)
    # (0, 2) first; (2, 2) shares B's frame 2 and (0, 1) A's frame 0, so (1, 1) follows, then the unverified
    # pairs in their retrieval order.
    assert pairs.tolist() == [[0, 2], [1, 1], [3, 3]] and scores.tolist() == [90, 40, 0]
    pairs, _ = rerank_frame_pairs(shortlist, np.zeros(6), num_pairs=3, max_per_frame=None)
    assert pairs.tolist() == shortlist[:3].tolist()  # nothing verified: the retrieval order
    empty, _ = rerank_frame_pairs(np.zeros((0, 2)), np.zeros(0), num_pairs=3)
    assert empty.shape == (0, 2)
    with pytest.raises(ValueError, match="scores"):
        rerank_frame_pairs(shortlist, verified[:2], num_pairs=3)
