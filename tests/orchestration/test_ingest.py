"""A video named as video sites name downloads (250 characters, spaces, punctuation) is stored under a
short key with the store's real IO manager, and keeps its name wherever people read it."""

from __future__ import annotations

import shutil
from pathlib import Path

from dagster import AssetKey, DagsterInstance, materialize

from assets.definitions import build_definitions
from assets.partitions import VIDEOS, partition_key
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import FRAMES, NARRATION, Store
from tests.conftest import tiny_run_settings


def test_a_250_character_video_name_materialises_under_a_short_key(tiny_data: Path, tmp_path: Path) -> None:
    source = scan_data_root(tiny_data)[0]
    # 244 characters: with yt-dlp's ".en.srt" the subtitle's name is just within the 255-byte limit
    long_id = ("How to replace the engine air filter, step by step [2024 update] | " * 5)[:244].strip()
    car_dir = tmp_path / "data" / source.car_model
    car_dir.mkdir(parents=True)
    shutil.copy(source.path, car_dir / f"{long_id}{source.path.suffix}")
    shutil.copy(source.narration, car_dir / f"{long_id}.en.srt")  # yt-dlp's subtitle name
    (video,) = scan_data_root(tmp_path / "data")
    assert video.video_id == long_id and len(video.video_key) <= 64
    config = tiny_run_settings(tmp_path / "data", tmp_path / "store")
    defs = build_definitions(config)
    instance = DagsterInstance.ephemeral()
    partition = partition_key(video.car_key, video.video_key)
    instance.add_dynamic_partitions(VIDEOS.name, [partition])
    result = materialize(list(defs.assets), selection=[AssetKey(FRAMES), AssetKey(NARRATION)],
                         partition_key=partition, instance=instance, resources=defs.resources)
    assert result.success
    store = Store(config.store_root)
    frames = store.load(video.car_key, FRAMES, video.video_key)
    assert len(frames) == config.num_frames and frames.video == video.label  # the original name, for people
    assert len(store.load(video.car_key, NARRATION, video.video_key).segments) > 0
    longest = max(len(p.name) for p in Path(config.store_root).rglob("*"))
    assert longest < 120, longest
