"""The Dagster ``Definitions`` of howto3d.

One fixed asset graph serves the whole catalogue (``assets.partitions``): per-video assets partitioned
by ``<car>/<video>``, pair assets by ``<car>/<a>~<b>``, per-car fan-ins by ``<car>``, and the shared
grounding assets unpartitioned; five jobs, one sensor and one re-scan schedule. Nothing here depends on
which car models the data root holds, so the code location loads in constant time however large the
catalogue, and a new car model, like a new video, needs no reload: the sensor adds its partitions.

``dagster dev -w workspace.yaml`` (what ``howto3d ui`` runs) loads :mod:`assets.location`, which
configures it from the store's recorded settings and ``HOWTO3D_*`` environment variables, one per
field of :class:`pipeline.settings.Settings` (``HOWTO3D_DATA``, ``HOWTO3D_STORE``, ``HOWTO3D_FEATURES``, ...).
This module has no import-time side effects: Dask workers import it to rebuild a run's job.
"""

from __future__ import annotations

from dagster import (
    AssetSelection,
    Definitions,
    ExecutorDefinition,
    IOManager,
    define_asset_job,
    in_process_executor,
    multiprocess_executor,
)

from pipeline.settings import PRELOADED_MODULES, Settings
from resources.models import build_resources, stamp_tags

from .alignment import build_alignment_assets, build_car_alignment_assets
from .grounding import (
    GROUNDING_KEY,
    PHRASE_KEY,
    build_car_grounding_assets,
    build_grounding_model_asset,
    build_phrase_locations_asset,
    build_video_grounding_assets,
)
from .partitions import CAR_JOB, GROUNDING_JOB, PAIR_JOB, PHRASE_JOB, VIDEO_JOB
from .reconstruction import build_car_assets, build_video_assets
from .registration import stored_descriptors
from .sensors import build_new_video_sensor, build_rescan_schedule


def build_definitions(config: Settings, io_manager: IOManager | None = None) -> Definitions:
    """The asset graph, jobs, sensor and schedule for ``config`` (the same for any catalogue)."""
    tags = stamp_tags(config)
    descriptors, cross_features, *pair_assets = build_alignment_assets()
    video_assets = [*build_video_assets(), descriptors, cross_features, *build_video_grounding_assets()]
    car_assets = build_car_assets() + build_car_alignment_assets() + build_car_grounding_assets()
    jobs = [
        define_asset_job(VIDEO_JOB, selection=AssetSelection.assets(*video_assets)),  # partitioned by videos
        define_asset_job(PAIR_JOB, selection=AssetSelection.assets(*pair_assets)),  # by video pairs
        define_asset_job(CAR_JOB, selection=AssetSelection.assets(*car_assets)),  # by cars
        define_asset_job(PHRASE_JOB, selection=AssetSelection.assets(PHRASE_KEY)),
        define_asset_job(GROUNDING_JOB, selection=AssetSelection.assets(GROUNDING_KEY)),
    ]
    shared = [build_phrase_locations_asset(), build_grounding_model_asset()]
    return Definitions(
        assets=video_assets + pair_assets + car_assets + shared,
        jobs=jobs,
        schedules=[build_rescan_schedule(config.data_root, jobs[0], tags, language=config.subtitle_language)],
        sensors=[build_new_video_sensor(config.data_root, jobs, tags, language=config.subtitle_language,
                                        pair_budget=config.pair_budget,
                                        descriptors=stored_descriptors(config.store_root))],
        resources=build_resources(config, io_manager),
        executor=build_executor(config),
    )


def build_executor(config: Settings) -> ExecutorDefinition:
    """How a run's steps execute: ``workers`` processes on this machine, each forked from a fork server that has
    imported :data:`PRELOADED_MODULES` once per run (Dagster's default spawns every step's process, which imports
    them again: about 3 s of a 30-frame video's steps of 3-15 s); with one worker, in the run's own process; or
    tasks on a Dask cluster (the configured scheduler, else a local cluster of ``workers`` single-threaded worker
    processes)."""
    if config.executor == "dask":
        from resources.dask_executor import dask_step_executor

        address = {"address": config.dask_scheduler} if config.dask_scheduler else {}
        return dask_step_executor.configured({**address, "local_workers": config.workers})
    if config.workers <= 1:
        return in_process_executor
    return multiprocess_executor.configured({"max_concurrent": config.workers, "start_method": {
        "forkserver": {"preload_modules": list(PRELOADED_MODULES)}}})


def load_definitions() -> Definitions:
    """Entry point for ``workspace.yaml`` / ``dagster dev``, configured from the environment."""
    return build_definitions(Settings.from_env())
