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
from pipeline.alignment.similarity import Sim3, estimate_similarity, umeyama
from pipeline.alignment.verification import apply_verification, fit_edge, reprojection_test, verify_edge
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


def _depth_noise(matches: Matches3D, rec: pycolmap.Reconstruction, relative: float, seed: int = 0) -> Matches3D:
    """The B side's points moved along their viewing rays by up to ``relative`` of their depth (a short baseline's
    triangulation error: the images stay put, the points do not)."""
    rng = np.random.default_rng(seed)
    table = matches.table.copy()
    points = table[["Xb", "Yb", "Zb"]].to_numpy(float).copy()
    for name in table["frame_b"].unique():
        sel = (table["frame_b"] == name).to_numpy()
        centre = rec.find_image_with_name(name).projection_center()
        points[sel] = centre + (points[sel] - centre) * (1 + rng.uniform(-relative, relative, (sel.sum(), 1)))
    table[["Xb", "Yb", "Zb"]] = points
    return Matches3D(matches.pair, table, matches.per_frame_pair)


def test_reprojection_inliers_keep_a_correct_edge_whose_points_are_off_in_depth(videos: tuple) -> None:
    a, b, _ = videos
    clean = _matches(a, b, [(2, 1), (5, 4), (8, 7)])
    truth = umeyama(clean.src(), clean.dst())
    noisy = _depth_noise(_thin(clean), b[3], 0.15)
    extent = model_extent(b[3])
    plain = fit_edge(noisy, "a", "b", a[3], b[3], AlignmentConfig(inlier_metric="3d"))
    assert not plain.accepted, plain.reason  # the paper's 3D test: most correct matches lie > 2 % apart
    in_pixels = reprojection_test(noisy, a[3], b[3], 8.0)(truth)
    assert in_pixels.mean() > 0.9  # while the true Sim(3) reprojects them within 8 px
    edge = fit_edge(noisy, "a", "b", a[3], b[3], AlignmentConfig())  # the default: 3D, then reprojection
    assert edge.accepted and edge.stats["reprojection_retry"] == 1.0, edge.reason
    points = clean.src()
    gap = np.median(np.linalg.norm(edge.sim.apply(points) - truth.apply(points), axis=1)) / extent
    print(f"reprojection-retry edge: {edge.num_inliers}/{edge.num_matches} inliers, {gap:.4f} of the extent off")
    assert gap < 0.045  # measured 2026-12-23: 0.028 (Umeyama on points up to 15 % off in depth)
    wrong = Sim3(truth.scale * 1.5, truth.rotation, truth.translation)
    assert reprojection_test(noisy, a[3], b[3], 8.0)(wrong).mean() < 0.3


def _thin(matches: Matches3D) -> Matches3D:
    """Every 4th match: the count of a real video pair, and a quarter of the RANSAC work."""
    return Matches3D(matches.pair, matches.table.iloc[::4].reset_index(drop=True), matches.per_frame_pair)


def test_reprojection_retry_accepts_no_wrong_edge(videos: tuple) -> None:
    a, b, mirrored = videos
    shuffled = _thin(_matches(a, b, [(2, 1), (5, 4), (8, 7)], shuffle_after=0))
    mirror = _thin(_matches(a, mirrored, [(2, 2), (5, 5), (8, 8)]))
    for matches, target in ((shuffled, b), (mirror, mirrored)):
        for metric in ("reprojection", "3d-then-reprojection"):
            edge = fit_edge(matches, "a", "t", a[3], target[3], AlignmentConfig(inlier_metric=metric))
            assert not edge.accepted, (metric, edge.reason)
    # the mirrored model: about a quarter of its matches reproject within 8 px under some Sim(3); the ratio rejects it
    loose = AlignmentConfig(inlier_metric="reprojection", reprojection_min_inlier_ratio=0.0)
    assert fit_edge(mirror, "a", "m", a[3], mirrored[3], loose).accepted
    with pytest.raises(ValueError, match="unknown inlier metric"):
        fit_edge(shuffled, "a", "b", a[3], b[3], AlignmentConfig(inlier_metric="pixels"))
