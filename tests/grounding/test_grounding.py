"""Text grounding building blocks on seeded synthetic data with known answers: back-projection,
voxels, segment frames, the language check, phrase MIL, the grounding model and its metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest

from pipeline.evaluation.ground import DEFAULT_QUERIES, chance_pck, load_queries, pck
from pipeline.grounding.back_projection import back_project, camera_views, project
from pipeline.grounding.supervision import CentreLocator, MilFrame, locate_phrases_mil, segment_frames
from pipeline.grounding.training_pairs import looks_english
from pipeline.grounding.voxels import build_voxel_grid
from pipeline.reconstruction.local_features import Features


def _plane_model(seed: int = 0) -> pycolmap.Reconstruction:
    """Points on the plane z = 2 and one camera at the origin looking down +z (640x480, f = 500)."""
    rng = np.random.default_rng(seed)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=640, height=480,
                                                    params=[500, 500, 320, 240], camera_id=1))
    image = pycolmap.Image(name="000000", keypoints=np.zeros((0, 2)), camera_id=1, image_id=1)
    rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d())
    xy = rng.uniform(-1.5, 1.5, size=(3000, 2))
    for p in np.column_stack([xy, np.full(len(xy), 2.0)]):
        rec.add_point3D(p, pycolmap.Track(), np.zeros(3, np.uint8))
    # a few points far behind the plane near the image centre must not pull the depth
    for p in rng.uniform(-0.05, 0.05, size=(5, 2)):
        rec.add_point3D(np.array([p[0], p[1], 6.0]), pycolmap.Track(), np.zeros(3, np.uint8))
    return rec


def test_back_projection_lands_on_the_surface_under_the_pixel() -> None:
    rec = _plane_model()
    view = camera_views(rec)["000000"]
    points = np.array([p.xyz for p in rec.points3D.values()])
    for pixel in ([319.5, 239.5], [100.0, 400.0], [600.0, 30.0]):
        xyz = back_project(view, points, np.array(pixel))
        assert xyz is not None
        assert abs(xyz[2] - 2.0) < 0.02  # on the plane (not the far points)
        (reproj,), _ = project(view, xyz[None])
        np.testing.assert_allclose(reproj, pixel, atol=1e-6)  # and exactly under the pixel
    assert back_project(view, np.zeros((0, 3)), np.array([320.0, 240.0])) is None
    assert back_project(view, points[:3], np.array([320.0, 240.0])) is None  # too few points anywhere


def test_voxel_grid_keeps_the_fullest_voxels_and_labels_points() -> None:
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(0, 2, 20000), rng.uniform(0, 1, 20000), rng.normal(0, 0.01, 20000)])
    grid = build_voxel_grid(floor, divisions=20, keep=50)
    assert grid.num_classes == 50
    assert np.all(np.diff(grid.counts) <= 0)
    labels = grid.label(grid.centres[[3, 7]])
    np.testing.assert_array_equal(labels, [3, 7])
    assert grid.label(np.array([[50.0, 50.0, 50.0]]))[0] == -1  # far from everything: no label
    assert len(grid.label(np.zeros((0, 3)))) == 0
    roundtrip = type(grid).from_json(grid.to_json())
    np.testing.assert_allclose(roundtrip.centres, grid.centres)
    with pytest.raises(ValueError, match="at least 4 points"):
        build_voxel_grid(floor[:3])


def test_segment_frames_prefers_registered_frames_inside_the_segment() -> None:
    names = [f"{i:06d}" for i in range(10)]
    times = [i * 0.5 for i in range(10)]
    registered = {n for n in names if n != "000004"}
    assert segment_frames(1.0, 2.6, names, times, registered, per_segment=3) == ["000002", "000003", "000005"]
    assert segment_frames(20.0, 21.0, names, times, registered) == ["000009"]  # nearest when none inside
    assert segment_frames(1.0, 2.0, names, times, set()) == []


def test_language_check() -> None:
    assert looks_english("now pull out the dipstick and wipe it")
    assert looks_english("okay")
    assert not looks_english("ahora sacamos la varilla del aceite para revisar el nivel")
    assert not looks_english("現在拔出機油尺")
    assert not looks_english("♪ ♪")


def _features(keypoints: np.ndarray, descriptors: np.ndarray) -> Features:
    return Features(keypoints.astype(np.float32) + 0.5, descriptors.astype(np.float32),
                    np.ones(len(keypoints), np.float32), (640, 480), "test")


def test_phrase_mil_finds_the_content_that_recurs_with_the_phrase() -> None:
    """Each frame: random clutter plus, for 'dipstick' frames, a fixed object pattern at a known place."""
    rng = np.random.default_rng(2)
    pattern = rng.normal(size=(12, 32))
    frames, truth = [], []
    for v in range(4):
        for phrase in ("dipstick", "battery"):
            clutter = rng.normal(size=(150, 32))
            kp = rng.uniform([0, 0], [640, 480], size=(150, 2))
            centre = rng.uniform([100, 100], [540, 380]) if phrase == "dipstick" else None
            if centre is not None:
                kp = np.vstack([kp, centre + rng.normal(0, 4, size=(12, 2))])
                clutter = np.vstack([clutter, pattern + 0.1 * rng.normal(size=pattern.shape)])
            desc = clutter / np.linalg.norm(clutter, axis=1, keepdims=True)
            emb = np.eye(4)[0 if phrase == "dipstick" else 1]
            frames.append(MilFrame(f"v{v}", emb, _features(kp, desc)))
            truth.append(centre)
    located = locate_phrases_mil(frames)
    for xy, centre in zip(located, truth, strict=True):
        if centre is not None:
            assert xy is not None and np.linalg.norm(xy - centre) < 15.0
    lonely = locate_phrases_mil([MilFrame("v0", np.eye(4)[2], frames[0].features)])
    assert lonely == [None]  # no other video says the same: no answer


def test_centre_locator() -> None:
    np.testing.assert_allclose(CentreLocator().locate(np.zeros((360, 640, 3), np.uint8)), [319.5, 179.5])


def test_pck_and_chance() -> None:
    t = np.array([1.0, 10.0, 100.0])
    np.testing.assert_allclose(pck([0.5, 5.0, 50.0, 500.0], t), [0.25, 0.5, 0.75])
    assert np.isnan(pck([], t)).all()
    points = np.array([[0.0, 0, 0], [0.05, 0, 0], [1.0, 0, 0]])
    np.testing.assert_allclose(chance_pck(points, np.zeros(3), t), [1 / 3, 2 / 3, 1.0])


def test_queries_are_not_the_generators_wording(tmp_path: Path) -> None:
    from synthetic import narration as vocab

    templates = [t for ts in vocab.ACTIONS.values() for t in ts] + vocab.GENERIC
    sentences = {t.format(n=n, where="").strip() for t in templates for ns in vocab.NAMES.values() for n in ns}
    queries = [q for qs in DEFAULT_QUERIES.values() for q in qs]
    assert not sentences & set(queries)
    assert set(DEFAULT_QUERIES) == {"air_filter", "brake_fluid_reservoir", "negative_battery_cable",
                                    "positive_battery_cable", "dipstick", "spark_plugs"}
    csv = tmp_path / "q.csv"
    csv.write_text("object,query\ndipstick,check the oil\n")
    assert load_queries(csv) == {"dipstick": ["check the oil"]}
    csv.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="object,query"):
        load_queries(csv)


def test_training_points_count_every_skipped_segment() -> None:
    """Non-English, unregistered and located segments; an unconnected video is kept but not labelled."""
    from pipeline.alignment.similarity import Sim3
    from pipeline.grounding.narration import Cue, Narration
    from pipeline.grounding.training_pairs import car_training_pairs, to_reference, video_training_points
    from pipeline.reconstruction.frames import FrameSet

    rec = _plane_model()
    image = np.zeros((480, 640, 3), np.uint8)
    frames = FrameSet("car/v", ["000000", "000010"], [0.0, 5.0], [image, image], [1.0, 1.0])
    narration = Narration("car/v", [Cue(0.0, 1.0, "now pull out the dipstick"),
                                    Cue(4.0, 6.0, "ahora sacamos la varilla del aceite"),
                                    Cue(4.5, 5.5, "this is the air filter")], "v.srt")
    points = video_training_points(narration, frames, rec, [CentreLocator()])
    status = list(points.table["status"])
    assert status == ["ok", "not_english", "ok"]  # the third segment falls back to the nearest registered frame
    ok = points.table[points.table["status"] == "ok"]
    np.testing.assert_allclose(ok[["X", "Y"]].to_numpy(), 0.0, atol=0.01)  # the centre ray hits (0, 0, 2)
    empty = video_training_points(Narration("car/w", [], None), frames, rec, [CentreLocator()])
    assert len(empty.table) == 0  # a video without narration simply has no rows
    aligned = to_reference({"v": points.table, "w": points.table}, {"v": Sim3.identity()})
    assert set(aligned.loc[aligned["video"] == "w", "status"]) == {"video_not_connected", "not_english"}
    grid = build_voxel_grid(np.array([p.xyz for p in rec.points3D.values()]), divisions=20, keep=100)
    pairs = car_training_pairs(aligned, grid)
    labelled = pairs[pairs["status"] == "ok"]
    assert len(labelled) == 2 and (labelled["voxel"] >= 0).all() and (labelled["video"] == "v").all()


def test_hand_window_frames_cover_the_windows_and_respect_the_cap(tiny_data: Path) -> None:
    """Window frames (issue 14): every frame inside a segment, capped and evenly spread for long narration;
    a few frames of a long video are reached by seeking, with the same frames as one decoding pass."""
    from pipeline.common.data_root import scan_data_root
    from pipeline.grounding.hand_windows import _decoded, window_frame_indices
    from pipeline.grounding.narration import Cue
    from pipeline.reconstruction.video_decode import decode_all, probe

    segments = [Cue(1.0, 2.0, "a"), Cue(1.5, 3.0, "b"), Cue(10.0, 10.5, "c")]
    assert window_frame_indices(segments, 10.0, 200) == list(range(10, 31)) + list(range(100, 106))
    assert window_frame_indices(segments, 10.0, 102) == list(range(10, 31)) + [100, 101]  # clipped to the video
    capped = window_frame_indices(segments, 10.0, 200, max_frames=5)
    assert len(capped) == 5 and capped[0] == 10 and capped[-1] == 105
    assert window_frame_indices([], 10.0, 200) == []
    video = scan_data_root(tiny_data)[0]
    info = probe(video.path)
    seeked = list(_decoded(video.path, info, [5, 40]))  # 2 of 60 frames: one seek each
    passed = [f for f in decode_all(video.path, info, {5, 40})]
    assert [round(f.time, 3) for f in seeked] == [round(f.time, 3) for f in passed] == [0.5, 4.0]
    assert all(np.array_equal(s.image, p.image) for s, p in zip(seeked, passed, strict=True))
