"""The Dagster ``Definitions`` of howto3d.

Car models are found by scanning the data root when the code location loads; each car gets
its own asset group, video partitions, jobs and re-scan schedule (a new *video* needs no
reload: the sensor adds its partition; a new *car model* needs a code-location reload).

Environment (for ``dagster dev -w workspace.yaml``): ``HOWTO3D_DATA`` (data root, default
``./data``), ``HOWTO3D_STORE`` (artifact root, default ``./store``; any shared filesystem
path), ``HOWTO3D_FEATURES`` (local-feature backend, default ``xfeat``), ``HOWTO3D_MATCHER``
(``mnn`` or ``lightglue``), ``HOWTO3D_NUM_FRAMES`` (frames sampled per video, default 30).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dagster import AssetSelection, Definitions, IOManager, define_asset_job, multiprocess_executor

from pipeline.artifacts import store_artifact_root
from pipeline.data_root import car_models, scan_data_root
from pipeline.grounding_supervision import PER_VIDEO_BACKENDS
from resources.io_managers import StoreIOManager
from resources.models import (
    AlignmentSettings,
    DataRootResource,
    DenseFlowResource,
    GlobalDescriptorResource,
    GroundingSettings,
    LocalFeaturesResource,
    MatcherResource,
    ReconstructionSettings,
    SupervisionResource,
    TextEncoderResource,
)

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


@dataclass(frozen=True)
class Howto3dConfig:
    data_root: str
    store_root: str
    features: str = "xfeat"
    max_keypoints: int = 2048
    matcher: str = "mnn"
    global_descriptor: str = "gem_xfeat"
    dense_flow: str = "pixelmap"
    match_mode: str = "combined"
    num_frame_pairs: int = 20
    num_frames: int = 30
    sampling: str = "sharpness"
    grounding_backends: tuple[str, ...] = ("centre", "hands", "phrase_mil")
    grounding_epochs: int = 30
    freeze_encoder: bool = False
    max_long_side: int = 1024
    seed: int = 0

    @staticmethod
    def from_env() -> Howto3dConfig:
        return Howto3dConfig(
            data_root=os.environ.get("HOWTO3D_DATA", "data"),
            store_root=os.environ.get("HOWTO3D_STORE", "store"),
            features=os.environ.get("HOWTO3D_FEATURES", "xfeat"),
            matcher=os.environ.get("HOWTO3D_MATCHER", "mnn"),
            global_descriptor=os.environ.get("HOWTO3D_GLOBAL_DESCRIPTOR", "gem_xfeat"),
            dense_flow=os.environ.get("HOWTO3D_DENSE_FLOW", "pixelmap"),
            num_frames=int(os.environ.get("HOWTO3D_NUM_FRAMES", "30")),
            grounding_epochs=int(os.environ.get("HOWTO3D_GROUNDING_EPOCHS", "30")),
        )

    def alignment_settings(self) -> AlignmentSettings:
        return AlignmentSettings(num_frame_pairs=self.num_frame_pairs, match_mode=self.match_mode)

    def alignment_tags(self) -> tuple[str, str]:
        """(match tag, edge tag) of the pairs' fingerprints under these settings."""
        settings = self.alignment_settings()
        return settings.match_tag(self.dense_flow), settings.edge_tag()

    def resources(self, io_manager: IOManager | None = None) -> dict[str, Any]:
        return {
            "io_manager": io_manager or StoreIOManager(root=str(store_artifact_root(self.store_root))),
            "data_root": DataRootResource(path=str(Path(self.data_root).absolute())),
            "features": LocalFeaturesResource(backend=self.features, max_keypoints=self.max_keypoints),
            "matcher": MatcherResource(name=self.matcher, features=self.features),
            "settings": ReconstructionSettings(num_frames=self.num_frames, sampling=self.sampling,
                                               max_long_side=self.max_long_side, seed=self.seed),
            "descriptor": GlobalDescriptorResource(backend=self.global_descriptor),
            "flow": DenseFlowResource(backend=self.dense_flow),
            "alignment": self.alignment_settings(),
            # every per-video backend is cheap (about 1 s per video): always computed, so choosing which
            # models to train (grounding_backends) never invalidates the per-video training points
            "supervision": SupervisionResource(backends=list(PER_VIDEO_BACKENDS)),
            "text_encoder": TextEncoderResource(),
            "grounding_settings": GroundingSettings(backends=list(self.grounding_backends),
                                                    epochs=self.grounding_epochs, freeze_encoder=self.freeze_encoder),
        }


def discover_cars(data_root: str) -> list[str]:
    """Car keys present in the data root (empty when the root does not exist yet)."""
    try:
        return list(car_models(scan_data_root(data_root)))
    except FileNotFoundError:
        return []


def build_definitions(config: Howto3dConfig, cars: list[str] | None = None,
                      io_manager: IOManager | None = None) -> Definitions:
    """Definitions for ``cars`` (default: every car model found in the data root)."""
    cars = discover_cars(config.data_root) if cars is None else cars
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
        schedules.append(build_rescan_schedule(config.data_root, car, video_job))
    if cars:
        assets += [build_phrase_locations_asset(cars), build_grounding_model_asset(cars)]
        jobs.append(define_asset_job(PHRASE_JOB, selection=AssetSelection.assets(PHRASE_KEY)))
        jobs.append(define_asset_job(GROUNDING_JOB, selection=AssetSelection.assets(GROUNDING_KEY)))
    sensors = [build_new_video_sensor(config.data_root, cars, jobs, config.alignment_tags())]
    return Definitions(
        assets=assets,
        jobs=jobs,
        schedules=schedules,
        sensors=sensors if cars else [],
        resources=config.resources(io_manager),
        executor=multiprocess_executor.configured({"max_concurrent": int(os.environ.get("HOWTO3D_WORKERS", "2"))}),
    )


def load_definitions() -> Definitions:
    """Entry point for ``workspace.yaml`` / ``dagster dev``, configured from the environment."""
    return build_definitions(Howto3dConfig.from_env())


defs = load_definitions()
