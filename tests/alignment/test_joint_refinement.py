"""Joint refinement of the merged model: cross-video tracks and one bundle adjustment pull a video whose
similarity is off back onto the truth, keep the reference where it was, and leave wrong matches out."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pycolmap
import pytest
from conftest import synthetic_arc_video
from scipy.spatial.transform import Rotation

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.joint_refinement import cross_video_tracks, refine_merged
from pipeline.alignment.lift_3d import lift_points
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.merged_model import merge_models
from pipeline.alignment.similarity import Sim3, estimate_similarity, umeyama
from pipeline.alignment.verification import apply_verification
from pipeline.common.geometry import model_extent
from pipeline.reconstruction.sfm import SfmConfig, reconstruct_video

COLUMNS = ["frame_a", "frame_b", "xa", "ya", "xb", "yb", "Xa", "Ya", "Za", "Xb", "Yb", "Zb"]
N = 10


def _true_centres(arc_start_deg: float) -> dict[str, np.ndarray]:
    """The camera centres synthetic_arc_video places (world frame)."""
    angles = np.deg2rad(arc_start_deg + 80 * np.arange(N) / (N - 1))
    return {f"{k:06d}": np.array([5 * np.sin(a), -0.5, -5 * np.cos(a)]) for k, a in enumerate(angles)}


def _video(noise_seed: int, arc_start_deg: float) -> dict[str, object]:
    names, feats, matches, visible = synthetic_arc_video(n=N, noise_seed=noise_seed, arc_start_deg=arc_start_deg)
    rec = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1)).reconstruction
    return {"names": names, "feats": feats, "visible": visible, "rec": rec, "truth": _true_centres(arc_start_deg)}


def _to_world(video: dict[str, object]) -> Sim3:
    rec = video["rec"]
    truth = video["truth"]
    names = [im.name for im in rec.images.values() if im.has_pose]  # type: ignore[attr-defined]
    centres = np.array([rec.find_image_with_name(n).projection_center() for n in names])  # type: ignore[attr-defined]
    return umeyama(centres, np.array([truth[n] for n in names]))  # type: ignore[index]


@pytest.fixture(scope="module")
def videos() -> tuple[dict[str, object], dict[str, object], dict[str, object]]:
    return _video(1, -40.0), _video(2, -30.0), _video(3, -20.0)  # three videos of one box from shifted arcs


def _matches(a: dict, b: dict, frame_pairs: list[tuple[int, int]], shuffle: tuple[int, ...] = ()) -> Matches3D:
    """3D-3D matches of the true correspondences of ``frame_pairs``; the pairs listed in ``shuffle`` get their
    B side permuted (wrong matches)."""
    rng = np.random.default_rng(0)
    chunks = []
    for k, (i, j) in enumerate(frame_pairs):
        _, ia, ja = np.intersect1d(a["visible"][i], b["visible"][j], return_indices=True)
        if k in shuffle:
            ja = rng.permutation(ja)
        xa, xb = a["feats"][i].keypoints[ia], b["feats"][j].keypoints[ja]
        pa, ok_a = lift_points(a["rec"], a["names"][i], xa, ia)
        pb, ok_b = lift_points(b["rec"], b["names"][j], xb, ja)
        keep = ok_a & ok_b
        chunk = pd.DataFrame(np.hstack([xa[keep], xb[keep], pa[keep], pb[keep]]), columns=COLUMNS[2:])
        chunks.append(chunk.assign(frame_a=a["names"][i], frame_b=b["names"][j]))
    table = pd.concat(chunks, ignore_index=True)[COLUMNS]
    return Matches3D("a~b", table, pd.DataFrame(columns=["frame_a", "frame_b", "matches_2d", "matches_3d"]))


def _edge(a: dict, b: dict, matches: Matches3D):  # type: ignore[no-untyped-def]
    edge = estimate_similarity(matches, "a", "b", model_extent(b["rec"]), AlignmentConfig(min_inlier_ratio=0.05))
    return apply_verification(edge, matches, a["rec"], b["rec"])


def _b_error(merged: pycolmap.Reconstruction, a: dict, b: dict, key: str = "b") -> float:
    """Median distance (world units) of video ``key``'s (B's) merged cameras from the truth, the merged model put
    in the world by the reference A's own fit to the truth."""
    to_world = _to_world(a)
    errors = [np.linalg.norm(to_world.apply(np.asarray(im.projection_center())) - b["truth"][im.name.split("/")[1]])
              for im in merged.images.values() if im.name.startswith(f"{key}/")]
    return float(np.median(errors))


def test_refinement_pulls_a_biased_video_back_onto_the_truth(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7)])
    edge = _edge(a, b, matches)
    assert edge.accepted, edge.reason
    tracks = cross_video_tracks(matches, edge, a["rec"], b["rec"])
    assert len(tracks) > 0.9 * len(matches.table)  # every match is a true correspondence
    true_b = _to_world(a).inverse().compose(_to_world(b))  # B's model -> A's model, from the truth
    # a similarity 1 degree and 2 % off, as a Sim(3) between two slightly deformed real models can be
    bias = Sim3(1.02, Rotation.from_euler("y", 1.0, degrees=True).as_matrix(), np.array([0.02, 0.0, 0.0]))
    to_reference = {"a": Sim3.identity(), "b": bias.compose(true_b)}
    models = {"a": a["rec"], "b": b["rec"]}
    unrefined = _b_error(merge_models(models, to_reference), a, b)
    merged, report = refine_merged(models, to_reference, "a", {("a", "b"): tracks})
    refined = _b_error(merged, a, b)
    assert unrefined > 0.04  # 5 cm on a 5 m arc
    assert refined < 0.25 * unrefined, (unrefined, refined)  # measured: 0.050 -> 0.011
    assert report.cross_tracks == len(tracks) and report.edges == 1 and report.reason == ""
    assert report.reprojection_after_px < report.reprojection_before_px
    before = {im.name: np.asarray(im.projection_center()) for im in merge_models(models, to_reference).images.values()}
    moved = [np.linalg.norm(np.asarray(im.projection_center()) - before[im.name])
             for im in merged.images.values() if im.name.startswith("a/")]
    assert np.median(moved) < 0.01  # re-anchored: the reference video stays where it was (arc radius 5)
    assert merged.num_reg_images() == a["rec"].num_reg_images() + b["rec"].num_reg_images()


def test_wrong_matches_do_not_become_tracks(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7), (3, 3)], shuffle=(3,))
    edge = _edge(a, b, matches)
    assert edge.accepted, edge.reason
    tracks = cross_video_tracks(matches, edge, a["rec"], b["rec"])
    shuffled = (matches.table["frame_a"] == a["names"][3]).sum()
    wrong = ((tracks["frame_a"] == a["names"][3]) & (tracks["frame_b"] == b["names"][3])).sum()
    assert shuffled > 50 and wrong < 0.05 * shuffled  # chance coincidences only
    edge.accepted = False
    assert cross_video_tracks(matches, edge, a["rec"], b["rec"]).empty  # a rejected edge gives no tracks


def test_a_video_outside_the_graph_is_left_out(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7)])
    tracks = {("a", "b"): cross_video_tracks(matches, _edge(a, b, matches), a["rec"], b["rec"])}
    assert len(tracks[("a", "b")])
    merged, report = refine_merged({"a": a["rec"], "b": b["rec"]}, {"a": Sim3.identity()}, "a", tracks)
    assert report.cross_tracks == 0 and report.reason == "fewer than two connected videos"  # b is not connected
    assert merged.num_reg_images() == a["rec"].num_reg_images()
    merged, report = refine_merged({"a": a["rec"], "b": b["rec"]}, {"a": Sim3.identity(), "b": Sim3.identity()},
                                   "a", {("a", "b"): tracks[("a", "b")].iloc[:0]})
    assert report.reason == "no accepted edge between connected videos" and report.cross_tracks == 0
    assert merged.num_reg_images() == a["rec"].num_reg_images() + b["rec"].num_reg_images()


def test_three_videos_chained_through_the_middle_one(videos: tuple) -> None:
    """B's frames take keypoints from two pairs (a~b and b~c): each track must point at its own."""
    a, b, c = videos
    ab, bc = _matches(a, b, [(2, 1), (5, 4), (8, 7)]), _matches(b, c, [(2, 1), (5, 4), (8, 7)])
    tracks = {("a", "b"): cross_video_tracks(ab, _edge(a, b, ab), a["rec"], b["rec"]),
              ("b", "c"): cross_video_tracks(bc, _edge(b, c, bc), b["rec"], c["rec"])}
    fit = {key: _to_world(a).inverse().compose(_to_world(v)) for key, v in zip("abc", videos, strict=True)}
    bias = Sim3(0.98, Rotation.from_euler("x", 1.0, degrees=True).as_matrix(), np.array([0.0, 0.02, 0.0]))
    to_reference = {"a": Sim3.identity(), "b": bias.compose(fit["b"]), "c": bias.compose(bias.compose(fit["c"]))}
    models = {"a": a["rec"], "b": b["rec"], "c": c["rec"]}
    unrefined = merge_models(models, to_reference)
    merged, report = refine_merged(models, to_reference, "a", tracks)
    assert report.reason == "" and report.edges == 2 and report.cross_tracks == sum(len(t) for t in tracks.values())
    for key, video in (("b", b), ("c", c)):
        before, after = _b_error(unrefined, a, video, key), _b_error(merged, a, video, key)
        assert after < 0.3 * before, (key, before, after)
    assert report.reprojection_after_px < 1.0  # 0.3 px keypoint noise: every appended keypoint is in its track


def test_a_reference_without_three_cameras_is_not_refined(videos: tuple) -> None:
    a, b, _ = videos
    matches = _matches(a, b, [(2, 1), (5, 4), (8, 7)])
    tracks = {("a", "b"): cross_video_tracks(matches, _edge(a, b, matches), a["rec"], b["rec"])}
    few = pycolmap.Reconstruction(a["rec"])
    for image in list(few.images.values())[2:]:
        few.deregister_frame(image.frame_id)
    merged, report = refine_merged({"a": few, "b": b["rec"]}, {"a": Sim3.identity(), "b": Sim3.identity()}, "a",
                                   tracks)
    assert report.reason == "the reference video has fewer than 3 registered cameras" and report.cross_tracks == 0
