"""Second-chance retrieval (issue 14): a video pair whose global descriptors point at frame pairs that share
nothing gets no acceptable Sim(3) from its top N_M; the second pass, re-ranked by verified local matches over a
wide shortlist, finds the overlapping frames and recovers the edge that truthful descriptors give.

The pair is constructed: two camera arcs around one box of points, each point visible only from within 30
degrees of its own direction (a surface facing one way), so that only the ends of the arcs share points; a
point's descriptor is its own (with noise), so local matching works as on real features."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import ARC_FOCAL, ARC_SIZE
from scipy.optimize import linear_sum_assignment

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.dense_flow import create_dense_flow
from pipeline.alignment.matches_3d import VideoView, verified_track_matches
from pipeline.alignment.second_chance import pair_matches_3d
from pipeline.alignment.similarity import estimate_similarity
from pipeline.common.geometry import model_extent
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.sfm import SfmConfig, reconstruct_video
from synthetic.camera import look_at

POINTS = 3000
rng0 = np.random.default_rng(0)
WORLD = rng0.uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 0.5], (POINTS, 3))
FACING = rng0.uniform(-100, 100, POINTS)  # degrees: the arc angle a point faces
DESCRIPTORS = rng0.normal(size=(POINTS, 32))


def _arc_video(key: str, angles: np.ndarray, seed: int) -> VideoView:
    rng = np.random.default_rng(seed)
    names, feats, visible = [], [], []
    for k, deg in enumerate(angles):
        a = np.deg2rad(deg)
        pose = look_at(np.array([5 * np.sin(a), -0.5, -5 * np.cos(a)]), np.zeros(3), up=np.array([0, 1.0, 0]))
        cam = WORLD @ pose[:, :3].T + pose[:, 3]
        xy = ARC_FOCAL * cam[:, :2] / cam[:, 2:] + np.array(ARC_SIZE) / 2
        ok = (cam[:, 2] > 0) & (np.abs(FACING - deg) < 30) & (xy[:, 0] > 0) & (xy[:, 0] < ARC_SIZE[0]) \
            & (xy[:, 1] > 0) & (xy[:, 1] < ARC_SIZE[1])
        ids = np.flatnonzero(ok)
        desc = DESCRIPTORS[ids] + rng.normal(0, 0.05, (len(ids), 32))
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        kp = (xy[ids] + rng.normal(0, 0.3, (len(ids), 2))).astype(np.float32)
        names.append(f"{key}_{k:03d}")
        feats.append(Features(kp, desc.astype(np.float32), np.ones(len(ids), np.float32), ARC_SIZE, "test"))
        visible.append(ids)
    matches = {}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            _, ia, ja = np.intersect1d(visible[i], visible[j], return_indices=True)
            if len(ia) >= 15:
                matches[(i, j)] = np.stack([ia, ja], 1).astype(np.int64)
    rec = reconstruct_video(key, names, feats, matches, config=SfmConfig(num_threads=1)).reconstruction
    # truthful global descriptors: frames looking from nearby angles are similar
    truthful = np.stack([np.cos(np.deg2rad(angles)), np.sin(np.deg2rad(angles))], axis=1)
    images = [np.zeros((ARC_SIZE[1], ARC_SIZE[0], 3), np.uint8)] * len(names)  # unused by local matching
    return VideoView(key, names, images, feats, truthful.astype(np.float32), rec)


def _misleading(a: VideoView, b: VideoView) -> tuple[VideoView, VideoView]:
    """The two views with descriptors that make each frame of B most similar to its own frame of A, chosen to
    share the fewest verified matches in all: a retrieval that plain top-N_M trusts and that finds nothing."""
    ia, ib = a.registered(), b.registered()
    counts = np.array([[verified_track_matches(a, int(i), b, int(j)) for j in ib] for i in ia])
    rows, cols = linear_sum_assignment(counts)  # one A frame per B frame, fewest shared matches overall
    dim = len(a.names) + len(b.names)
    desc_a = np.eye(dim, dtype=np.float32)[: len(a.names)]
    desc_b = np.eye(dim, dtype=np.float32)[len(a.names):].copy()
    for r, c in zip(rows, cols, strict=True):
        desc_b[ib[c]] = desc_a[ia[r]]
    return dataclasses.replace(a, descriptors=desc_a), dataclasses.replace(b, descriptors=desc_b)


@pytest.fixture(scope="module")
def pair() -> tuple[VideoView, VideoView, VideoView, VideoView, AlignmentConfig]:
    a = _arc_video("a", np.linspace(-90, -10, 12), seed=1)
    b = _arc_video("b", np.linspace(-30, 50, 12), seed=2)  # only the arcs' ends (-30..-10 degrees) overlap
    config = AlignmentConfig(num_frame_pairs=6, match_mode="local", second_chance=True)
    return a, b, *_misleading(a, b), config


def test_the_second_pass_recovers_an_edge_that_misleading_descriptors_lose(pair: tuple) -> None:
    a, b, bad_a, bad_b, config = pair
    flow = create_dense_flow("none")
    extent = model_extent(b.rec)
    _, truth_matches, truth_second = pair_matches_3d(a, b, flow, config)
    reference = estimate_similarity(truth_matches, a.key, b.key, extent, config)
    assert not truth_second and reference.accepted, reference.reason  # truthful descriptors connect the pair

    off = dataclasses.replace(config, second_chance=False)
    _, plain, plain_second = pair_matches_3d(bad_a, bad_b, flow, off)
    plain_edge = estimate_similarity(plain, a.key, b.key, extent, off)
    assert not plain_second and not plain_edge.accepted, plain_edge.reason  # plain top-N_M misses the overlap

    pairs, rescued, second = pair_matches_3d(bad_a, bad_b, flow, config)
    edge = estimate_similarity(rescued, a.key, b.key, extent, config)
    assert second and len(pairs) > config.num_frame_pairs and edge.accepted, edge.reason
    # the recovered Sim(3) agrees with the truthful descriptors' one within 1 % of the model's extent
    points = np.asarray([p.xyz for p in a.rec.points3D.values()])
    gap = np.linalg.norm(edge.sim.apply(points) - reference.sim.apply(points), axis=1)
    assert np.median(gap) < 0.01 * extent, (np.median(gap), extent)


def test_the_second_pass_is_skipped_when_off_or_when_the_first_pass_connects(pair: tuple) -> None:
    a, b, bad_a, bad_b, config = pair
    flow = create_dense_flow("none")
    pairs, _, second = pair_matches_3d(a, b, flow, config)
    assert not second and len(pairs) <= config.num_frame_pairs
    pairs, _, second = pair_matches_3d(bad_a, bad_b, flow, dataclasses.replace(config, second_chance=False))
    assert not second and len(pairs) <= config.num_frame_pairs
