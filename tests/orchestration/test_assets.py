"""Asset-level tests on the tiny synthetic preset: in-memory IO manager, incremental
materialisation when a video is added, the sensor's requests, and per-partition failure."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from dagster import (
    AssetKey,
    DagsterInstance,
    Definitions,
    SensorResult,
    build_schedule_context,
    build_sensor_context,
    materialize,
)

from assets.definitions import build_definitions
from assets.partitions import CAR_JOB, CARS, GROUNDING_JOB, PAIRS, STAGE_TAG, VIDEOS, partition_key
from assets.registration import plan_fan_in, plan_pairs, plan_registration
from assets.versions import VERSIONS
from howto3d.runner import run_pipeline, store_instance
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import SIMILARITY_EDGE
from pipeline.evaluation.align import sim_error_to_reference, video_truth
from pipeline.evaluation.groundtruth import load_ground_truth
from pipeline.evaluation.sfm import score_model
from pipeline.reconstruction.matching import video_pairs
from pipeline.settings import Settings, stored_settings
from resources.io_managers import InMemoryIOManager
from resources.models import stamp_tags
from tests.conftest import textured_frames, write_video

NUM_FRAMES = 16


def _config(data: Path, store: Path) -> Settings:
    return Settings(data_root=str(data), store_root=str(store), features="xfeat", max_keypoints=2048,
                         num_frames=NUM_FRAMES, num_frame_pairs=6, grounding_epochs=3, freeze_encoder=True)


def _copy_video(src_root: Path, dst_root: Path, stem: str, new_stem: str | None = None) -> None:
    (src,) = [v for v in scan_data_root(src_root) if v.video_id == stem]
    car_dir = dst_root / src.car_model
    car_dir.mkdir(parents=True, exist_ok=True)
    new_stem = new_stem or stem
    for f in src.path.parent.glob(f"{stem}.*"):
        shutil.copy(f, car_dir / (new_stem + f.name[len(stem):]))


def _materialisations(instance: DagsterInstance, car: str, asset: str, partition: str) -> int:
    from dagster import AssetRecordsFilter

    records = instance.fetch_materializations(
        AssetRecordsFilter(asset_key=AssetKey(asset), asset_partitions=[partition_key(car, partition)]), limit=100)
    return len(records.records)


@pytest.fixture(scope="module")
def tiny_videos(tiny_data: Path) -> list:
    videos = scan_data_root(tiny_data)
    assert len(videos) >= 2
    return videos


VIDEO_ASSETS = ("frames", "narration", "local_features", "feature_matches", "sfm_model", "global_descriptors",
                "alignment_features", "training_points")


def test_every_asset_with_the_in_memory_io_manager(tiny_data: Path, tiny_videos: list, tmp_path: Path) -> None:
    first, second = tiny_videos[0], tiny_videos[1]
    car = first.car_key
    memory = InMemoryIOManager()
    defs = build_definitions(_config(tiny_data, tmp_path), io_manager=memory)
    instance = DagsterInstance.ephemeral()
    # another car's video in the same partitions definition: the fan-ins below must leave it out
    instance.add_dynamic_partitions(VIDEOS.name, [partition_key(car, first.video_key), "other_car/v01"])
    instance.add_dynamic_partitions(CARS.name, [car, "other_car"])
    all_assets = list(defs.assets)
    video_keys = [AssetKey(n) for n in VIDEO_ASSETS]
    result = materialize(all_assets, selection=video_keys, partition_key=partition_key(car, first.video_key),
                         instance=instance, resources=defs.resources)
    assert result.success
    frames = memory.values[(car, "frames", first.video_key)]
    feats = memory.values[(car, "local_features", first.video_key)]
    matches = memory.values[(car, "feature_matches", first.video_key)]
    model = memory.values[(car, "sfm_model", first.video_key)]
    narration = memory.values[(car, "narration", first.video_key)]
    descriptors = memory.values[(car, "global_descriptors", first.video_key)]
    assert len(frames) == NUM_FRAMES and feats.names == frames.names
    assert min(feats.keypoint_counts()) > 300
    # the default sequential pairing: neighbours, 2**k offsets and loop closures retrieved with D
    assert sorted(matches.pairs) == video_pairs(NUM_FRAMES, "sequential", 5, 3, descriptors.descriptors)
    assert len(matches.pairs) < NUM_FRAMES * (NUM_FRAMES - 1) // 2
    assert len(narration.segments) > 0
    assert descriptors.descriptors.shape[0] == NUM_FRAMES
    # the cross-video features (default SIFT beside the XFeat models): every frame, once, inside the image
    cross = memory.values[(car, "alignment_features", first.video_key)]
    assert cross.backend == "sift" and cross.names == frames.names and min(cross.keypoint_counts()) > 100
    assert all((f.keypoints >= -0.5).all() and (f.keypoints <= np.array(f.image_size) + 0.5).all()
               for f in cross.features)
    np.testing.assert_allclose(np.linalg.norm(descriptors.descriptors, axis=1), 1.0, atol=1e-4)
    row = score_model(first.label, model.reconstruction, model.frame_names, load_ground_truth(first.ground_truth))
    assert row["registered_fraction"] >= 0.95
    assert row["median_centre_error_cm"] < 1.0
    assert row["median_rotation_error_deg"] < 0.5
    mat = result.asset_materializations_for_node("sfm_model")[0]
    assert mat.metadata["frames_registered"].value == row["registered"]
    assert "data:image/png;base64" in mat.metadata["top_view"].value
    checks = {(e.asset_key.path[-1], e.check_name): e.passed for e in result.get_asset_check_evaluations()}
    assert checks == {("sfm_model", "registered"): True, ("sfm_model", "sanity"): True}  # good data passes

    # The per-car fan-in sees exactly this car's partitions and reports the one not yet built.
    instance.add_dynamic_partitions(VIDEOS.name, [partition_key(car, second.video_key)])
    result = materialize(all_assets, selection=[AssetKey("sfm_report")], partition_key=car, instance=instance,
                         resources=defs.resources)
    assert result.success
    table = memory.values[(car, "sfm_report", "_")].table
    assert dict(zip(table["video"], table["status"], strict=True)) == {
        first.video_key: "ok", second.video_key: "missing"}

    # Second video, then its pair with the first, then the per-car graph and merged model.
    assert materialize(all_assets, selection=video_keys, partition_key=partition_key(car, second.video_key),
                       instance=instance, resources=defs.resources).success
    pair = "~".join(sorted([first.video_key, second.video_key]))
    instance.add_dynamic_partitions(PAIRS.name, [partition_key(car, pair), "other_car/v01~v02"])
    result = materialize(all_assets, selection=[AssetKey("matches_3d"), AssetKey("similarity_edge")],
                         partition_key=partition_key(car, pair), instance=instance, resources=defs.resources)
    assert result.success
    edge = memory.values[(car, "similarity_edge", pair)]
    assert edge.reason and (edge.accepted == (edge.sim is not None))
    assert result.asset_materializations_for_node("matches_3d")[0].metadata["features"].value == "sift"
    (check,) = result.get_asset_check_evaluations()
    assert check.check_name == "edge_accepted" and check.passed == edge.accepted
    assert materialize(all_assets, selection=[AssetKey("alignment_graph"), AssetKey("merged_model")],
                       partition_key=car, instance=instance, resources=defs.resources).success
    graph = memory.values[(car, "alignment_graph", "_")].graph
    merged = memory.values[(car, "merged_model", "_")]
    assert graph.reference in (first.video_key, second.video_key)
    connected = sorted(graph.to_reference)
    assert sorted(graph.disconnected + connected) == sorted([first.video_key, second.video_key])
    assert (len(connected) == 2) == edge.accepted  # a rejected edge is reported, not hidden
    registered = sum(memory.values[(car, "sfm_model", k)].reconstruction.num_reg_images() for k in connected)
    assert merged.reconstruction.num_reg_images() == registered
    if edge.accepted:  # then it must be right: compare with the similarity implied by ground truth
        truths = {v.video_key: video_truth(v.video_key, memory.values[(car, "sfm_model", v.video_key)].reconstruction,
                                           load_ground_truth(v.ground_truth)) for v in (first, second)}
        err = sim_error_to_reference(truths[edge.source], truths[edge.target], edge.sim)
        assert err["rotation_deg"] < 2.0 and err["scale_error_pct"] < 5.0, err
    _check_grounding_assets(all_assets, defs, instance, memory, car, [first, second])


def _check_grounding_assets(all_assets: list, defs: Definitions, instance: DagsterInstance,
                            memory: InMemoryIOManager,
                            car: str, videos: list) -> None:
    """training_points per video -> grounding_data per car -> the shared grounding model."""
    errors = []
    for video in videos:
        assert materialize(all_assets, selection=[AssetKey("training_points")],
                           partition_key=partition_key(car, video.video_key), instance=instance,
                           resources=defs.resources).success
        table = memory.values[(car, "training_points", video.video_key)].table
        assert len(table) and set(table["backend"]) >= {"centre"}
        gt = load_ground_truth(video.ground_truth)
        truth = video_truth(video.video_key, memory.values[(car, "sfm_model", video.video_key)].reconstruction, gt)
        for row in table[(table["backend"] == "centre") & (table["status"] == "ok")].itertuples():
            mentioned = [c["object"] for c in gt.extra["narration"]
                         if c["object"] and c["start"] < row.end and c["end"] > row.start]
            if mentioned:  # the frame centre back-projects near the narrated object (photographer bias)
                p = truth.model_to_world.apply(np.array([[row.X, row.Y, row.Z]]))[0]
                errors.append(min(np.linalg.norm(p - gt.objects[o]) for o in mentioned) * 100)
    assert errors and np.median(errors) < 30.0, errors
    assert materialize(all_assets, selection=[AssetKey(["grounding", "phrase_locations"])], instance=instance,
                       resources=defs.resources).success
    assert materialize(all_assets, selection=[AssetKey("grounding_data")], partition_key=car, instance=instance,
                       resources=defs.resources).success
    result = materialize(all_assets, selection=[AssetKey(["grounding", "grounding_model"])], instance=instance,
                         resources=defs.resources)
    (check,) = result.get_asset_check_evaluations()  # the held-out check, in the UI's Checks tab
    assert result.success and check.check_name == "held_out" and check.description
    located = memory.values[("grounding", "phrase_locations", "_")].table
    assert len(located) and set(located["status"]) <= {"ok", "not_located"}
    data = memory.values[(car, "grounding_data", "_")]
    assert 0 < data.grid.num_classes <= 500
    usable = data.usable("centre")
    assert len(usable) and usable["voxel"].between(0, data.grid.num_classes - 1).all()
    models = memory.values[("grounding", "grounding_model", "_")].models
    assert "centre" in models and models["centre"].manifest["videos"][car]
    scores = models["centre"].model.scores(car, ["remove the air filter"])
    assert scores.shape == (1, data.grid.num_classes) and abs(scores.sum() - 1) < 1e-4


def test_adding_a_video_materialises_that_video_and_what_its_pair_reads(
        tiny_data: Path, tiny_videos: list, tmp_path: Path, capsys: pytest.CaptureFixture,
        monkeypatch: pytest.MonkeyPatch) -> None:
    data, store = tmp_path / "data", tmp_path / "store"
    first, second = tiny_videos[0], tiny_videos[1]
    _copy_video(tiny_data, data, first.video_id)
    config = _config(data, store)
    outcomes = run_pipeline(config, out=lambda _s: None)
    assert all(o.success for o in outcomes)
    car = first.car_key

    _copy_video(tiny_data, data, second.video_id)
    # The sensor sees the new video: one partition to add, its run to request; and of the first video only its
    # cross-video features, which their pair reads (a car's only video is reconstructed without them).
    defs = build_definitions(config)
    instance = store_instance(store)
    sensor = defs.get_sensor_def("new_video_sensor")
    tick = sensor(build_sensor_context(instance=instance))
    assert isinstance(tick, SensorResult)
    assert [r.partition_key for r in tick.run_requests] == [partition_key(car, first.video_key),
                                                            partition_key(car, second.video_key)]
    assert [k.to_user_string() for k in tick.run_requests[0].asset_selection] == ["alignment_features"]
    assert all(r.tags[STAGE_TAG] == "video" for r in tick.run_requests)  # what the run queue's tag limits key on
    assert [(req.partitions_def_name, req.partition_keys) for req in tick.dynamic_partitions_requests] == [
        (VIDEOS.name, [partition_key(car, second.video_key)])]  # the car's own partition exists already
    # the nightly re-scan plans the very same runs (and registers the partition itself: schedules cannot ask)
    nightly = list(defs.get_schedule_def("rescan")(build_schedule_context(instance=instance)))
    assert [(n.run_key, n.partition_key, n.asset_selection) for n in nightly] == [
        (r.run_key, r.partition_key, r.asset_selection) for r in tick.run_requests]
    assert partition_key(car, second.video_key) in instance.get_dynamic_partitions(VIDEOS.name)

    outcomes = run_pipeline(config, out=lambda _s: None)
    pair = "~".join(sorted([first.video_key, second.video_key]))
    assert [o.label for o in outcomes] == [first.label, second.label, f"{first.car_model}/{pair}", "phrase_mil", car,
                                           "grounding"]
    assert all(o.success for o in outcomes)
    for asset in VIDEO_ASSETS:
        assert _materialisations(instance, car, asset, first.video_key) == 1
        assert _materialisations(instance, car, asset, second.video_key) == 1
    # Nothing changed: a third run does no work at all (no re-training either).
    outcomes = run_pipeline(config, out=lambda _s: None)
    assert outcomes == []
    _check_merged_refinement_setting(config, instance, car)
    # A new similarity-fit rule (its version bumped) re-fits the edge from the stored 3D matches, nothing upstream.
    monkeypatch.setitem(VERSIONS, SIMILARITY_EDGE, "test")
    outcomes = run_pipeline(config, out=lambda _s: None, stages=("pairs",))
    assert [o.label for o in outcomes] == [f"{first.car_model}/{pair}"] and outcomes[0].success
    assert _materialisations(instance, car, "similarity_edge", pair) == 2
    assert _materialisations(instance, car, "matches_3d", pair) == 1
    assert run_pipeline(config, out=lambda _s: None, stages=("pairs",)) == []
    # The sensor then re-derives what fans in over the new edge: the car's graph, then the grounding model.
    defs = build_definitions(config)
    sensor = defs.get_sensor_def("new_video_sensor")
    for expected, partition in ((CAR_JOB, car), (GROUNDING_JOB, None)):
        tick = sensor(build_sensor_context(instance=instance))
        assert isinstance(tick, SensorResult)
        assert [(r.job_name, r.partition_key) for r in tick.run_requests] == [(expected, partition)]
        assert defs.resolve_job_def(expected).execute_in_process(instance=instance, partition_key=partition).success
    assert not isinstance(sensor(build_sensor_context(instance=instance)), SensorResult)  # all current
    # Other matching settings re-match the pair (and re-fit its edge); the videos are left alone.
    local = dataclasses.replace(config, match_mode="local")
    outcomes = run_pipeline(local, out=lambda _s: None, stages=("videos", "pairs"))
    assert [o.label for o in outcomes] == [f"{first.car_model}/{pair}"] and outcomes[0].success
    assert _materialisations(instance, car, "matches_3d", pair) == 2
    assert _materialisations(instance, car, "sfm_model", first.video_key) == 1
    assert run_pipeline(local, out=lambda _s: None, stages=("videos", "pairs")) == []
    _check_grounding_cli(data, store, first.car_model, capsys)
    _check_setting_changes(local, instance, scan_data_root(data), pair)


# what a changed setting must re-plan: per video (every video) and per pair
_CHAIN_FROM_FEATURES = {"local_features", "feature_matches", "sfm_model", "training_points", "alignment_features"}
_WHOLE_CHAIN = _CHAIN_FROM_FEATURES | {"frames", "global_descriptors"}
SETTING_CHANGES = [
    ("features", "sift", _CHAIN_FROM_FEATURES, False),  # the pairs wait for their new models
    ("max_keypoints", 1024, _CHAIN_FROM_FEATURES, False),
    ("matcher", "lightglue", {"feature_matches", "sfm_model", "training_points"}, False),
    ("num_frames", 12, _WHOLE_CHAIN, False), ("sampling", "uniform", _WHOLE_CHAIN, False),
    ("max_long_side", 512, _WHOLE_CHAIN, False), ("seed", 5, _WHOLE_CHAIN, False),
    ("dense_flow", "none", set(), True), ("match_mode", "flow", set(), True), ("num_frame_pairs", 4, set(), True),
    ("alignment_features", "aliked", {"alignment_features"}, False),  # the pairs wait for the new features
    # matching across videos with the SfM features turns the SIFT fallback off, which the models are stamped with
    ("alignment_features", "", {"alignment_features", "sfm_model", "training_points"}, False),
    ("fallback_features", "", {"sfm_model", "training_points"}, False),
    ("triangulate_untracked", True, set(), True),
    # the in-video loop closures are retrieved with D: a new descriptor re-matches and re-maps the videos
    ("global_descriptor", "gem_aliked", {"global_descriptors", "feature_matches", "sfm_model", "training_points"},
     False),
    ("video_pairing", "exhaustive", {"feature_matches", "sfm_model", "training_points"}, False),
    ("pair_window", 3, {"feature_matches", "sfm_model", "training_points"}, False),
    ("mapper", "global", {"sfm_model", "training_points"}, False),
    ("ba_schedule", "colmap", {"sfm_model", "training_points"}, False),
    ("workers", 1, set(), False), ("grounding_epochs", 1, set(), False),
]


def _merged_metadata(instance: DagsterInstance, car: str) -> dict[str, object]:
    from dagster import AssetRecordsFilter

    (record,) = instance.fetch_materializations(
        AssetRecordsFilter(asset_key=AssetKey("merged_model"), asset_partitions=[car]), limit=1).records
    return {k: v.value for k, v in record.asset_materialization.metadata.items()}


def _check_merged_refinement_setting(config: Settings, instance: DagsterInstance, car: str) -> None:
    """The merged model is refined by default; turning that off re-derives the car's assets though no input
    changed (the storage ids alone would call them current), once, and the sensor agrees; turning it on again
    does the same. Phrase localisation does not re-run: it reads no car asset."""
    refined = _merged_metadata(instance, car)
    assert refined["refine_merged"] is True, refined
    if refined["videos"] > 1:  # connected: the edge's matches became tracks
        assert refined["refinement_reason"] == "" and refined["refinement_cross_tracks"] > 0, refined
    else:  # tiny's 8-frame pair is not always aligned (tests/alignment/test_joint_refinement.py covers the rest)
        assert refined["refinement_reason"] == "fewer than two connected videos", refined
    plain = dataclasses.replace(config, refine_merged=False)
    for settings, expected in ((plain, False), (config, True)):
        outcomes = run_pipeline(settings, out=lambda _s: None, stages=("cars",))
        assert [o.label for o in outcomes] == [car] and all(o.success for o in outcomes)
        assert _merged_metadata(instance, car)["refine_merged"] is expected
        assert run_pipeline(settings, out=lambda _s: None, stages=("cars",)) == []
        assert [r.job for r in plan_fan_in(instance, [car], stamp_tags(settings))] == [GROUNDING_JOB]  # cars current
        other = plain if expected else config
        (run,) = plan_fan_in(instance, [car], stamp_tags(other))  # the sensor under the other setting
        assert (run.job, run.partition_key, run.reason) == (CAR_JOB, car,
                                                            "merged model of another version or refinement setting")
    assert _merged_metadata(instance, car)["refinement_cross_tracks"] == refined["refinement_cross_tracks"]


def _check_setting_changes(config: Settings, instance: DagsterInstance, videos: list, pair: str) -> None:
    """Every setting change re-plans exactly the assets that depend on it (the plan the CLI, the sensor and the
    schedule share), and a real run after a change re-materialises only those."""
    car = videos[0].car_key
    for name, value, video_assets, pair_changes in SETTING_CHANGES:
        tags = stamp_tags(dataclasses.replace(config, **{name: value}))
        plan = plan_registration(instance, videos, tags=tags)
        assert sorted(r.video_key for r in plan.runs) == ([] if not video_assets else
                                                          sorted(v.video_key for v in videos)), name
        assert all(set(r.asset_names) == video_assets for r in plan.runs), (name, plan.runs)
        pairs = plan_pairs(instance, videos, tags=tags)
        assert [r.video_key for r in pairs.runs] == ([pair] if pair_changes else []), name
    other = dataclasses.replace(config, global_descriptor="gem_aliked", workers=2)  # two worker processes
    lines: list[str] = []
    outcomes = run_pipeline(other, out=lines.append, stages=("videos",))
    assert all(o.success for o in outcomes) and [o.label for o in outcomes] == [v.label for v in videos]
    for video in videos:  # the workers' progress reaches the caller's printer
        assert any(ln.strip() == f"[{video.label}] global_descriptors ..." for ln in lines), lines
    assert any("settings changed since the last run on this store: global_descriptor: gem_xfeat -> gem_aliked"
               in ln for ln in lines)
    for video in videos:
        counts = {a: _materialisations(instance, car, a, video.video_key) for a in VIDEO_ASSETS}
        assert counts == {"frames": 1, "narration": 1, "local_features": 1, "feature_matches": 2, "sfm_model": 2,
                          "global_descriptors": 2, "alignment_features": 1, "training_points": 2}, counts
    assert stored_settings(config.store_root).global_descriptor == "gem_aliked"
    assert run_pipeline(other, out=lambda _s: None, stages=("videos",)) == []
    assert [r.video_key for r in plan_pairs(instance, videos, tags=stamp_tags(other)).runs] == [pair]
    # A copied data root (cp -r: new paths, new modification times) keeps every fingerprint: nothing re-runs.
    copy = Path(config.data_root).parent / "copied_data"
    shutil.copytree(config.data_root, copy, copy_function=shutil.copyfile)
    moved = dataclasses.replace(other, data_root=str(copy))
    assert run_pipeline(moved, out=lambda _s: None, stages=("videos",)) == []


def _check_grounding_cli(data: Path, store: Path, car: str, capsys: pytest.CaptureFixture) -> None:
    """`howto3d ground`, `guide` and `eval ground --json` on the store the runs above made."""
    import json

    from howto3d.cli import main

    capsys.readouterr()
    assert main(["ground", "--store", str(store), "--car", car, "--data", str(data), "--json",
                 "remove the air filter", "--overlay", str(store / "ov")]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert len(answer["point"]) == 3 and len(answer["point_m"]) == 3 and 0 < answer["confidence"] <= 1
    assert answer["overlays"] and all(Path(p).is_file() for p in answer["overlays"])
    steps = store / "steps.txt"
    steps.write_text("remove the dipstick\n???\n")
    assert main(["guide", "--store", str(store), "--car", car, "--steps", str(steps), "--out", str(store / "g")]) == 0
    guide = json.loads((store / "g" / "guide.json").read_text())
    assert guide["steps"][0]["point"] and "no words" in guide["steps"][1]["error"]
    # tiny's videos are about the air filter and the battery: the dipstick is not covered, the air filter is
    assert guide["steps"][0]["covered"] is False and guide["steps"][0]["closest_instruction"]
    assert answer["covered"] is True and 0.5 <= answer["covered_probability"] <= 1
    import pycolmap  # the PLY of the grounded steps opens in point-cloud tools: one vertex per located step

    cloud = pycolmap.Reconstruction()
    cloud.import_PLY(str(store / "g" / "guide.ply"))
    assert cloud.num_points3D() == 1
    np.testing.assert_allclose(next(iter(cloud.points3D.values())).xyz, guide["steps"][0]["point"], atol=1e-3)
    assert "comment step 1: remove the dipstick" in (store / "g" / "guide.ply").read_text()
    capsys.readouterr()
    assert main(["eval", "ground", "--data", str(data), "--store", str(store), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)["summary"]
    assert {"best_backend", "pck_30cm", "chance_pck_30cm", "majority_pck_30cm", "per_object_pck_30cm"} <= set(summary)
    assert 0 <= summary["chance_pck_30cm"] <= 1 and summary["queries"] > 0


def _write_bad_inputs(car_dir: Path) -> None:
    car_dir.mkdir(parents=True, exist_ok=True)
    (car_dir / "empty.mp4").write_bytes(b"")
    (car_dir / "corrupt.mp4").write_bytes(np.random.default_rng(0).bytes(40_000))
    single = car_dir / "single_image"
    single.mkdir()
    import cv2

    cv2.imwrite(str(single / "0001.png"), textured_frames(1)[0])
    blank = [np.full((240, 320, 3), 128, np.uint8) for _ in range(30)]
    write_video(car_dir / "blank.avi", blank)


def test_bad_inputs_fail_only_their_partition_and_recover(tiny_data: Path, tiny_videos: list,
                                                          tmp_path: Path) -> None:
    data, store = tmp_path / "data", tmp_path / "store"
    good = tiny_videos[0]
    _copy_video(tiny_data, data, good.video_id)
    _copy_video(tiny_data, data, good.video_id, "bad_subtitles")
    car_dir = data / good.car_model
    (car_dir / "bad_subtitles.srt").write_bytes(b"\x00\xff\x00 not subtitles" * 20)
    _write_bad_inputs(car_dir)
    lines: list[str] = []
    # failure isolation needs neither many frames nor every grounding backend, nor the shared model's training
    config = dataclasses.replace(_config(data, store), num_frames=10, grounding_backends=("centre",))
    stages = ("videos", "pairs", "cars")
    outcomes = {o.label: o for o in run_pipeline(config, out=lines.append, stages=stages)}
    car = good.car_model
    assert outcomes[good.label].success
    expected = {"empty": ("frames", "empty"), "corrupt": ("frames", "corrupt"),
                "single_image": ("frames", "1 image"), "blank": ("sfm_model", "featureless")}
    for stem, (step, words) in expected.items():
        outcome = outcomes[f"{car}/{stem}"]
        assert not outcome.success
        (failed_step, reason), = outcome.failures.items()
        assert failed_step == step and f"{car}/{stem}" in reason and words in reason, reason
    subs = outcomes[f"{car}/bad_subtitles"]
    assert list(subs.failures) == ["narration"] and "bad_subtitles" in subs.failures["narration"]
    model_dir = store / "artifacts" / good.car_key / "sfm_model"
    assert (model_dir / "bad_subtitles" / "_artifact.json").is_file()  # reconstruction went on
    assert outcomes[good.car_key].success  # the per-car report still materialises
    assert any("FAILED" in line and "empty" in line for line in lines)
    # downstream work that cannot run is reported as skipped with its cause, once per blocked video
    skipped = [line for line in lines if line.startswith("[pairs] skipped")]
    assert len(skipped) == 4 and all("pair(s) of" in line and "failed (" in line for line in skipped), skipped
    assert not any("bad_subtitles" in line for line in skipped)  # a failed narration blocks no pair

    # Fix the inputs: replace the empty video by a good one, the subtitles by valid ones.
    (car_dir / "empty.mp4").unlink()
    _copy_video(tiny_data, data, good.video_id, "empty")
    (car_dir / "bad_subtitles.srt").write_text("1\n00:00:01,000 --> 00:00:02,000\ncheck the dipstick\n")
    outcomes = {o.label: o for o in run_pipeline(config, out=lambda _s: None, stages=stages)}
    assert outcomes[f"{car}/empty"].success and outcomes[f"{car}/bad_subtitles"].success
    assert list(outcomes[f"{car}/bad_subtitles"].failures) == []
    assert good.label not in outcomes  # untouched
