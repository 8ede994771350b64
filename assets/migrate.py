"""Stores made before the fixed asset graph: their records carried over to the new asset keys, once.

Until 2026-12 every car model had its own assets, ``[<car>, <asset>]``, partitioned by ``<video>`` (or
``<a>~<b>``, or unpartitioned per car). The artifacts never moved (the store layout is the same), but the
instance's materialisation records, which hold the stamps the planner compares, were under those keys. Without
this, the first run on such a store would re-materialise everything. Each old key's latest materialisation
per partition is re-reported under the new key and partition, and the shared assets' latest records under their
own keys, all in the original order (the fan-in planner compares storage ids); the new partitions are
registered, and the old keys are wiped so that the UI lists only assets that exist.
"""

from __future__ import annotations

from collections.abc import Callable

from dagster import AssetKey, AssetMaterialization, DagsterInstance

from pipeline.common.store import CAR_ASSETS, PAIR_ASSETS, SHARED, VIDEO_ASSETS

from .partitions import CARS, GROUNDING_KEY, PAIRS, PHRASE_KEY, VIDEOS, partition_key
from .registration import latest_records

MIGRATED_FROM = "howto3d/migrated_from"


def _latest(instance: DagsterInstance, key: AssetKey) -> list[tuple[int, str | None, AssetMaterialization]]:
    return [(r.storage_id, r.asset_materialization.partition, r.asset_materialization)
            for r in latest_records(instance, key) if r.asset_materialization is not None]


def old_keys(instance: DagsterInstance) -> list[AssetKey]:
    """Per-car asset keys of the layout before the fixed graph."""
    names = set(VIDEO_ASSETS + PAIR_ASSETS + CAR_ASSETS)
    return [k for k in instance.get_asset_keys() if len(k.path) == 2 and k.path[0] != SHARED and k.path[1] in names]


def migrate_per_car_keys(instance: DagsterInstance, out: Callable[[str], None]) -> int:
    """Carry the old layout's records over; returns how many materialisations moved (0: nothing to do)."""
    keys = old_keys(instance)
    if not keys:
        return 0
    moved, partitions = [], {VIDEOS.name: set(), PAIRS.name: set(), CARS.name: set()}
    for key in keys:
        car, name = key.path
        partitions[CARS.name].add(car)
        for storage_id, partition, materialization in _latest(instance, key):
            if name in CAR_ASSETS:
                new_partition = car
            else:
                new_partition = partition_key(car, partition or "")
                partitions[VIDEOS.name if name in VIDEO_ASSETS else PAIRS.name].add(new_partition)
            moved.append((storage_id, AssetMaterialization(
                asset_key=AssetKey(name), partition=new_partition, description=materialization.description,
                metadata={**materialization.metadata, MIGRATED_FROM: key.to_user_string()})))
    for key in (PHRASE_KEY, GROUNDING_KEY):  # re-reported too, so that every record keeps its place in the order
        for storage_id, _, materialization in _latest(instance, key):
            moved.append((storage_id, AssetMaterialization(asset_key=key, description=materialization.description,
                                                           metadata=dict(materialization.metadata))))
    for name, keys_of in partitions.items():
        known = set(instance.get_dynamic_partitions(name))
        instance.add_dynamic_partitions(name, sorted(keys_of - known))
    for _, materialization in sorted(moved, key=lambda item: item[0]):
        instance.report_runless_asset_event(materialization)
    instance.wipe_assets(keys)
    out(f"store layout updated: {len(moved)} materialisation record(s) of {len(keys)} per-car asset(s) carried "
        "over to the shared asset graph (nothing is recomputed for them)")
    return len(moved)
