"""Cross-video matching with features of their own (pipeline.alignment.alignment_features, issue 10).

Two videos orbit one box of points; each video's model is built from its SfM keypoints. The cross-video
keypoints are another detector's: a different subset of the points (half shared with the SfM keypoints, with
their own pixel noise) plus points the SfM detector never saw. The edge found with them must agree with the one
the SfM features give, keypoints on a track must lift to exactly that track's 3D point, and only the frames
retrieval picks may be extracted."""

from __future__ import annotations

import dataclasses

import numpy as np
import pycolmap
import pytest
from conftest import ARC_FOCAL, ARC_SIZE

from pipeline.alignment.alignment_features import SNAP_PX, snap_to_tracks
from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.dense_flow import create_dense_flow
from pipeline.alignment.matches_3d import VideoView, match_pair_3d, select_frame_pairs
from pipeline.alignment.similarity import estimate_similarity
from pipeline.common.geometry import model_extent
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.sfm import SfmConfig, reconstruct_video
from synthetic.camera import look_at

POINTS = 2500
rng0 = np.random.default_rng(3)
WORLD = rng0.uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 0.5], (POINTS, 3))
DESCRIPTORS = rng0.normal(size=(POINTS, 32))
SFM_SEEN = rng0.random(POINTS) < 0.7  # points the SfM detector fires on
OWN_SEEN = np.where(SFM_SEEN, rng0.random(POINTS) < 0.5, rng0.random(POINTS) < 0.8)  # the other detector's


def _features(xy: np.ndarray, ids: np.ndarray, rng: np.random.Generator) -> Features:
    desc = DESCRIPTORS[ids] + rng.normal(0, 0.05, (len(ids), 32))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    kp = (xy[ids] + rng.normal(0, 0.3, (len(ids), 2))).astype(np.float32)
    return Features(kp, desc.astype(np.float32), np.ones(len(ids), np.float32), ARC_SIZE, "test")


def _video(key: str, angles: np.ndarray, seed: int) -> tuple[VideoView, list[Features], tuple[list, list]]:
    """The video (SfM features), its frames' cross-video features and the true point id of each cross-video and
    each SfM keypoint."""
    rng = np.random.default_rng(seed)
    names, sfm, own, own_ids, visible = [], [], [], [], []
    for k, deg in enumerate(angles):
        a = np.deg2rad(deg)
        pose = look_at(np.array([5 * np.sin(a), -0.5, -5 * np.cos(a)]), np.zeros(3), up=np.array([0, 1.0, 0]))
        cam = WORLD @ pose[:, :3].T + pose[:, 3]
        xy = ARC_FOCAL * cam[:, :2] / cam[:, 2:] + np.array(ARC_SIZE) / 2
        ok = (cam[:, 2] > 0) & (xy[:, 0] > 0) & (xy[:, 0] < ARC_SIZE[0]) & (xy[:, 1] > 0) & (xy[:, 1] < ARC_SIZE[1])
        ids = np.flatnonzero(ok & SFM_SEEN)
        names.append(f"{key}_{k:03d}")
        sfm.append(_features(xy, ids, rng))
        own_ids.append(np.flatnonzero(ok & OWN_SEEN))
        own.append(_features(xy, own_ids[-1], rng))
        visible.append(ids)
    matches = {}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            _, ia, ja = np.intersect1d(visible[i], visible[j], return_indices=True)
            matches[(i, j)] = np.stack([ia, ja], 1).astype(np.int64)
    rec = reconstruct_video(key, names, sfm, matches, config=SfmConfig(num_threads=1)).reconstruction
    descriptors = np.stack([np.cos(np.deg2rad(angles)), np.sin(np.deg2rad(angles))], axis=1).astype(np.float32)
    images = [np.full((ARC_SIZE[1], ARC_SIZE[0], 3), k, np.uint8) for k in range(len(names))]
    return VideoView(key, names, images, sfm, descriptors, rec), own, (own_ids, visible)


@pytest.fixture(scope="module")
def videos() -> tuple:
    a, own_a, ids_a = _video("a", np.linspace(-50, 10, 12), seed=1)
    b, own_b, _ = _video("b", np.linspace(-20, 40, 12), seed=2)
    return a, own_a, b, own_b, ids_a


def _own(view: VideoView, own: list[Features]) -> VideoView:
    """The view matched with the other backend's features (as the ``alignment_features`` asset stores them)."""
    return dataclasses.replace(view, features=own, own_features=True, _tracked={}, _snapped={},
                               _own_points={})


def test_snapping_takes_the_nearest_tracked_keypoint_within_the_radius() -> None:
    sfm = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]])
    tracked = np.array([True, False, True])
    keypoints = np.array([[10.5, 10.4], [20.1, 20.0], [30.0, 30.0 + SNAP_PX + 0.1], [29.0, 30.0], [100.0, 5.0]])
    assert snap_to_tracks(keypoints, sfm, tracked).tolist() == [0, -1, -1, 2, -1]
    assert snap_to_tracks(np.zeros((0, 2)), sfm, tracked).shape == (0,)
    assert snap_to_tracks(keypoints, sfm, np.zeros(3, bool)).tolist() == [-1] * 5


def test_own_features_give_the_edge_the_sfm_features_give(videos: tuple) -> None:
    a, own_a, b, own_b, _ = videos
    config = AlignmentConfig(num_frame_pairs=6, match_mode="local")
    flow = create_dense_flow("none")
    extent = model_extent(b.rec)
    pairs = select_frame_pairs(a, b, config)
    reference = estimate_similarity(match_pair_3d(a, b, pairs, flow, config), a.key, b.key, extent, config)
    assert reference.accepted, reference.reason

    oa, ob = _own(a, own_a), _own(b, own_b)
    result = match_pair_3d(oa, ob, pairs, flow, config)
    edge = estimate_similarity(result, a.key, b.key, extent, config)
    assert edge.accepted, edge.reason
    points = np.asarray([p.xyz for p in a.rec.points3D.values()])
    gap = np.linalg.norm(edge.sim.apply(points) - reference.sim.apply(points), axis=1)
    assert np.median(gap) < 0.005 * extent, (np.median(gap), extent)


def test_a_keypoint_lifts_to_its_track_else_to_its_own_triangulated_track(videos: tuple) -> None:
    a, own_a, _, _, (ids_a, sfm_ids_a) = videos
    oa = _own(a, own_a)
    i = int(a.registered()[3])
    snapped = oa.sfm_index(i, np.arange(len(own_a[i])))
    assert 0.2 < (snapped >= 0).mean() < 0.8  # both kinds occur: on an SfM track, and not
    hit = np.flatnonzero(snapped >= 0)
    dist = np.linalg.norm(own_a[i].keypoints[hit] - a.features[i].keypoints[snapped[hit]], axis=1)
    assert dist.max() <= SNAP_PX and a.sfm_tracked(i)[snapped[hit]].all()
    assert oa.sfm_index(i, np.array([-1, len(own_a[i]) + 5])).tolist() == [-1, -1]
    assert a.sfm_index(i, np.array([4, -1])).tolist() == [4, -1]  # the SfM features need no translation

    # the model's frame against the truth, from the SfM tracks (point ids known through the SfM keypoints)
    image = a.rec.find_image_with_name(a.names[i])
    pairs = [(a.rec.points3D[p.point3D_id].xyz, WORLD[sfm_ids_a[i][k]]) for k, p in enumerate(image.points2D)
             if p.has_point3D()]
    model_from_world = pycolmap.estimate_sim3d(np.array([w for _, w in pairs]), np.array([m for m, _ in pairs]))
    unsnapped = np.flatnonzero(snapped < 0)
    own = oa.own_points(i)[unsnapped]
    triangulated = np.isfinite(own).all(axis=1)
    assert triangulated.mean() > 0.5  # most keypoints without an SfM track get a track of their own
    truth = WORLD[ids_a[i][unsnapped[triangulated]]] @ (model_from_world.scale * np.asarray(
        model_from_world.rotation.matrix())).T + np.asarray(model_from_world.translation)
    error = np.linalg.norm(own[triangulated] - truth, axis=1)
    # within 1 % of the model (the SfM tracks, seen in all 12 frames: 0.2 %; own tracks see at most 5)
    assert np.median(error) < 0.01 * model_extent(a.rec), (np.median(error), model_extent(a.rec))
    assert np.array_equal(oa.tracked(i), (snapped >= 0) | np.isfinite(oa.own_points(i)).all(axis=1))
    # lifting: SfM track points exactly, own tracks next, the rest by interpolated depth
    lifted, ok = oa.lift(i, own_a[i].keypoints, np.arange(len(own_a[i])), interpolate=False)
    assert ok.all()
    ids = np.array([image.points2D[k].point3D_id for k in snapped[hit]])
    assert np.allclose(lifted[hit], [a.rec.points3D[int(p)].xyz for p in ids])
    assert np.allclose(lifted[unsnapped[triangulated]], own[triangulated])


def test_untracked_sfm_keypoints_are_triangulated_on_request(videos: tuple) -> None:
    """With the SfM features themselves (``triangulate_untracked``): a keypoint whose track is gone from the
    model lifts to nothing by default and, triangulated in its neighbouring frames, to where the track was."""
    a = videos[0]
    rec = pycolmap.Reconstruction(a.rec)
    removed = {pid: p.xyz.copy() for pid, p in list(rec.points3D.items())[::3]}
    for pid in removed:
        rec.delete_point3D(pid)
    i = int(a.registered()[5])
    image, before = rec.find_image_with_name(a.names[i]), a.rec.find_image_with_name(a.names[i])
    lost = np.array([k for k, p in enumerate(before.points2D) if p.has_point3D() and p.point3D_id in removed])
    assert len(lost) > 100 and not any(image.points2D[int(k)].has_point3D() for k in lost)
    view = dataclasses.replace(a, rec=rec, _tracked={}, _snapped={}, _own_points={})
    xy = a.features[i].keypoints[lost]
    _, ok = view.lift(i, xy, lost, interpolate=False)
    assert not ok.any()  # the paper's lift: only keypoints on a track
    points, ok = view.lift(i, xy, lost, interpolate=False, triangulate=True)
    assert ok.mean() > 0.8, ok.mean()
    truth = np.array([removed[before.points2D[int(k)].point3D_id] for k in lost])
    error = np.linalg.norm(points[ok] - truth[ok], axis=1)
    assert np.median(error) < 0.01 * model_extent(a.rec), np.median(error)
    kept = np.array([k for k, p in enumerate(image.points2D) if p.has_point3D()][:50])
    points, ok = view.lift(i, a.features[i].keypoints[kept], kept, interpolate=False, triangulate=True)
    assert ok.all() and np.allclose(points, [rec.points3D[image.points2D[int(k)].point3D_id].xyz for k in kept])
