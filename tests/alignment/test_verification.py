"""Edge verification: a correct edge is confirmed in pixels across frame pairs; an edge resting on one
frame pair (a repeated part) or between mirrored models is rejected."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pycolmap
import pytest
from conftest import synthetic_arc_video

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.lift_3d import lift_points
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import estimate_similarity, umeyama
from pipeline.alignment.verification import apply_verification, verify_edge
from pipeline.common.geometry import model_extent
from pipeline.evaluation.quality import edge_gates
from pipeline.reconstruction.sfm import SfmConfig, reconstruct_video

COLUMNS = ["frame_a", "frame_b", "xa", "ya", "xb", "yb", "Xa", "Ya", "Za", "Xb", "Yb", "Zb"]


def _video(**kwargs: object) -> tuple[list, list, list, pycolmap.Reconstruction]:
    names, feats, matches, visible = synthetic_arc_video(**kwargs)
    rec = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1)).reconstruction
    return names, feats, visible, rec


@pytest.fixture(scope="module")
def videos() -> tuple[tuple, tuple, tuple]:
    a = _video(noise_seed=1)
    b = _video(noise_seed=2, arc_start_deg=-30.0)  # another video of the same box, from a shifted arc
    mirrored = _video(noise_seed=3, mirror=True)
    return a, b, mirrored


def _matches(a: tuple, b: tuple, frame_pairs: list[tuple[int, int]], shuffle_after: int | None = None,
             seed: int = 0) -> Matches3D:
    """3D-3D matches of the true correspondences of ``frame_pairs``; pairs from index ``shuffle_after`` on get
    their B side shuffled (wrong matches)."""
    rng = np.random.default_rng(seed)
    chunks = []
    for k, (i, j) in enumerate(frame_pairs):
        _, ia, ja = np.intersect1d(a[2][i], b[2][j], return_indices=True)
        if shuffle_after is not None and k >= shuffle_after:
            ja = rng.permutation(ja)
        xa, xb = a[1][i].keypoints[ia], b[1][j].keypoints[ja]
        pa, ok_a = lift_points(a[3], a[0][i], xa, ia)
        pb, ok_b = lift_points(b[3], b[0][j], xb, ja)
        keep = ok_a & ok_b
        chunk = pd.DataFrame(np.hstack([xa[keep], xb[keep], pa[keep], pb[keep]]), columns=COLUMNS[2:])
        chunks.append(chunk.assign(frame_a=a[0][i], frame_b=b[0][j]))
    table = pd.concat(chunks, ignore_index=True)[COLUMNS]
    return Matches3D("a~b", table, pd.DataFrame(columns=["frame_a", "frame_b", "matches_2d", "matches_3d"]))


def test_correct_edge_is_confirmed_across_frame_pairs(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7)])
    sim = umeyama(matches.src(), matches.dst())
    figures, failure = verify_edge(matches, sim, a[3], b[3])
    assert failure == "", failure
    assert figures["frame_pairs_confirmed"] == 3 and figures["confirmed_fraction"] > 0.95


def test_edge_resting_on_one_frame_pair_is_rejected(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7)], shuffle_after=1)  # only the first frame pair is right
    edge = estimate_similarity(matches, "a", "b", model_extent(b[3]), AlignmentConfig(min_inlier_ratio=0.05))
    assert edge.accepted, edge.reason  # 3D RANSAC alone accepts the one consistent patch
    assert edge_gates(edge)[0].passed
    edge = apply_verification(edge, matches, a[3], b[3])
    assert not edge.accepted and "not confirmed across frame pairs" in edge.reason
    assert edge.stats["verify_frame_pairs_confirmed"] < 2


def test_edge_between_mirrored_models_is_rejected(videos: tuple) -> None:
    a, _, mirrored = videos
    matches = _matches(a, mirrored, [(2, 2), (5, 5), (8, 8)])
    edge = estimate_similarity(matches, "a", "m", model_extent(mirrored[3]), AlignmentConfig())
    edge = apply_verification(edge, matches, a[3], mirrored[3])
    assert not edge.accepted, edge.reason
    (gate,) = edge_gates(edge)  # the pair's asset check fails with the rejection reason
    assert not gate.passed and gate.description == edge.reason and gate.severity == "WARN"
