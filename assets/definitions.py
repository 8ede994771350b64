"""The Dagster ``Definitions`` of howto3d.

Car models are found by scanning the data root when the code location loads; each car gets
its own asset group, video partitions, jobs and re-scan schedule (a new *video* needs no
reload: the sensor adds its partition; a new *car model* needs a code-location reload).

``dagster dev -w workspace.yaml`` (what ``howto3d ui`` runs) loads :mod:`assets.location`, which
configures it from the store's recorded settings and ``HOWTO3D_*`` environment variables, one per
field of :class:`pipeline.settings.Settings` (``HOWTO3D_DATA``, ``HOWTO3D_STORE``, ``HOWTO3D_FEATURES``, ...).
This module has no import-time side effects: Dask workers import it to rebuild a run's job.
"""

from __future__ import annotations

from dagster import AssetSelection, Definitions, ExecutorDefinition, IOManager, define_asset_job, multiprocess_executor

from pipeline.common.data_root import DEFAULT_LANGUAGE, car_models, scan_data_root
from pipeline.settings import Settings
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
from .partitions import (
    GROUNDING_JOB,
    PHRASE_JOB,
    car_job_name,
    pair_job_name,
    pair_partitions,
    video_job_name,
    video_partitions,
)
from .reconstruction import build_car_assets, build_video_assets
from .sensors import build_new_video_sensor, build_rescan_schedule


def discover_cars(data_root: str, language: str = DEFAULT_LANGUAGE) -> list[str]:
    """Car keys present in the data root (empty when the root does not exist yet)."""
    try:
        return list(car_models(scan_data_root(data_root, language=language)))
    except FileNotFoundError:
        return []


def build_definitions(config: Settings, cars: list[str] | None = None,
                      io_manager: IOManager | None = None) -> Definitions:
    """Definitions for ``cars`` (default: every car model found in the data root)."""
    cars = discover_cars(config.data_root, config.subtitle_language) if cars is None else cars
    tags = stamp_tags(config)
    assets, jobs, schedules = [], [], []
    for car in cars:
        descriptors, *pair_assets = build_alignment_assets(car)
        video_assets = [*build_video_assets(car), descriptors, *build_video_grounding_assets(car)]
        car_assets = build_car_assets(car) + build_car_alignment_assets(car) + build_car_grounding_assets(car)
        assets += video_assets + pair_assets + car_assets
        video_job = define_asset_job(video_job_name(car), selection=AssetSelection.assets(*video_assets),
                                     partitions_def=video_partitions(car))
        pair_job = define_asset_job(pair_job_name(car), selection=AssetSelection.assets(*pair_assets),
                                    partitions_def=pair_partitions(car))
        car_job = define_asset_job(car_job_name(car), selection=AssetSelection.assets(*car_assets))
        jobs += [video_job, pair_job, car_job]
        schedules.append(build_rescan_schedule(config.data_root, car, video_job, tags,
                                               language=config.subtitle_language))
    if cars:
        assets += [build_phrase_locations_asset(cars), build_grounding_model_asset(cars)]
        jobs.append(define_asset_job(PHRASE_JOB, selection=AssetSelection.assets(PHRASE_KEY)))
        jobs.append(define_asset_job(GROUNDING_JOB, selection=AssetSelection.assets(GROUNDING_KEY)))
    sensors = [build_new_video_sensor(config.data_root, cars, jobs, tags, language=config.subtitle_language)]
    return Definitions(
        assets=assets,
        jobs=jobs,
        schedules=schedules,
        sensors=sensors if cars else [],
        resources=build_resources(config, io_manager),
        executor=build_executor(config),
    )


def build_executor(config: Settings) -> ExecutorDefinition:
    """How a run's steps execute: ``workers`` processes on this machine, or tasks on a Dask cluster (the
    configured scheduler, else a local cluster of ``workers`` single-threaded worker processes per run)."""
    if config.executor == "dask":
        from resources.dask_executor import dask_step_executor

        address = {"address": config.dask_scheduler} if config.dask_scheduler else {}
        return dask_step_executor.configured({**address, "local_workers": config.workers})
    return multiprocess_executor.configured({"max_concurrent": config.workers})


def load_definitions() -> Definitions:
    """Entry point for ``workspace.yaml`` / ``dagster dev``, configured from the environment."""
    return build_definitions(Settings.from_env())
