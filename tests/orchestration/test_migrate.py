"""A store made with the per-car asset keys of before the shared asset graph keeps its records: the stamps the
planner reads, the fan-in order and the partitions move to the new keys once; the shared assets are untouched."""

from __future__ import annotations

from dagster import AssetKey, AssetMaterialization, DagsterInstance

from assets.migrate import MIGRATED_FROM, migrate_per_car_keys
from assets.partitions import CARS, PAIRS, VIDEOS
from assets.registration import FINGERPRINT, RecordedStamps, plan_fan_in

GROUNDING = AssetKey(["grounding", "grounding_model"])


def _old(instance: DagsterInstance, car: str, name: str, partition: str | None, stamp: str) -> None:
    instance.report_runless_asset_event(AssetMaterialization(asset_key=AssetKey([car, name]), partition=partition,
                                                             metadata={FINGERPRINT: stamp}))


def test_old_per_car_records_move_to_the_shared_graph_once() -> None:
    instance = DagsterInstance.ephemeral()
    _old(instance, "car1", "sfm_model", "v01", "r1-old")
    for video in ("v01", "v02"):
        for name in ("sfm_model", "training_points"):
            _old(instance, "car1", name, video, f"{name}-{video}")
    _old(instance, "car1", "similarity_edge", "v01~v02", "e1-pair")
    _old(instance, "car2", "sfm_model", "v01", "r1-car2")
    instance.report_runless_asset_event(AssetMaterialization(asset_key=AssetKey(["grounding", "phrase_locations"])))
    for name in ("alignment_graph", "grounding_data"):  # the per-car assets, newer than their inputs
        _old(instance, "car1", name, None, name)
    instance.report_runless_asset_event(AssetMaterialization(asset_key=GROUNDING))
    lines: list[str] = []
    assert migrate_per_car_keys(instance, lines.append) == 10 and "carried over" in lines[0]
    stamps = RecordedStamps(instance)
    assert stamps.get("sfm_model", "car1", "v01") == "sfm_model-v01"  # the latest, not the first
    assert stamps.get("training_points", "car1", "v02") == "training_points-v02"
    assert stamps.get("similarity_edge", "car1", "v01~v02") == "e1-pair"
    assert stamps.get("sfm_model", "car2", "v01") == "r1-car2"
    assert set(instance.get_dynamic_partitions(VIDEOS.name)) == {"car1/v01", "car1/v02", "car2/v01"}
    assert instance.get_dynamic_partitions(PAIRS.name) == ["car1/v01~v02"]
    assert set(instance.get_dynamic_partitions(CARS.name)) == {"car1", "car2"}
    graph = instance.get_latest_materialization_event(AssetKey("alignment_graph")).asset_materialization
    assert graph.partition == "car1" and graph.metadata[MIGRATED_FROM].value == "car1/alignment_graph"
    # the order survives: car1's graph and grounding data are still newer than its models and edge, so only car2
    # (never aligned) needs its fan-in; the shared model is where it was
    assert [(r.job, r.partition_key) for r in plan_fan_in(instance, ["car1", "car2"])] == [("car_reports", "car2")]
    assert not any(len(k.path) == 2 and k.path[0].startswith("car") for k in instance.get_asset_keys())
    assert instance.get_latest_materialization_event(GROUNDING) is not None
    assert migrate_per_car_keys(instance, lines.append) == 0 and len(lines) == 1  # once
