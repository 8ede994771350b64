"""Text grounding assets (paper section 4).

training_points [video] -> grounding/phrase_locations [all cars] -> grounding_data [car] ->
grounding/grounding_model [all cars].

``training_points`` needs only its own video (narration, frames, model), so a new video adds its
rows without touching the others. ``phrase_locations`` runs the cross-video ``phrase_mil`` backend
over every narrated frame of every car model. ``grounding_data`` maps every video's points (and its
car's phrase locations) into the car's reference frame through the alignment graph, builds the voxel
grid and labels the pairs. ``grounding_model`` trains one shared text encoder with a head per car
model, for each supervision backend (see docs/orchestration.md for why it is not partitioned).
"""

import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from dagster import (
    AllPartitionMapping,
    AssetCheckResult,
    AssetExecutionContext,
    AssetIn,
    AssetKey,
    AssetsDefinition,
    DagsterLogManager,
    Failure,
    MetadataValue,
    Output,
    asset,
)

from pipeline.alignment.alignment_graph import AlignmentGraphArtifact
from pipeline.alignment.merged_model import MergedModel
from pipeline.common.native_logs import quiet_native_logs
from pipeline.common.store import (
    ALIGNMENT_GRAPH,
    FRAMES,
    GROUNDING_DATA,
    GROUNDING_MODEL,
    LOCAL_FEATURES,
    MERGED_MODEL,
    NARRATION,
    PHRASE_LOCATIONS,
    SFM_MODEL,
    TRAINING_POINTS,
)
from pipeline.evaluation.quality import grounding_data_gates, grounding_model_gates
from pipeline.grounding.back_projection import model_points
from pipeline.grounding.narration import Narration
from pipeline.grounding.training_pairs import (
    GroundingData,
    PhraseLocations,
    TrainingPoints,
    back_project_located,
    car_training_pairs,
    locate_phrases,
    to_reference,
    video_training_points,
)
from pipeline.grounding.voxels import build_voxel_grid
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.local_features import VideoFeatures
from pipeline.reconstruction.sfm import SfmModel
from resources.io_managers import OPTIONAL_INPUT
from resources.models import (
    DataRootResource,
    GroundingSettings,
    StampsResource,
    SupervisionResource,
    TextEncoderResource,
    limit_torch_threads,
    runs_in_progress,
)

from .checks import check_results, check_specs
from .partitions import CARS, GROUNDING_GROUP, GROUNDING_KEY, PHRASE_KEY, VIDEOS, split_partition
from .registration import FINGERPRINT, training_fingerprint
from .versions import VERSIONS

if TYPE_CHECKING:  # torch is imported when the model is trained, not with the asset graph
    from pipeline.grounding.model import GroundingModels


def _status_md(table: pd.DataFrame) -> str:
    if not len(table):
        return "(no rows)"
    counts = table.groupby(["backend", "status"]).size().rename("rows").reset_index()
    return counts.to_markdown(index=False)


def build_video_grounding_assets() -> list[AssetsDefinition]:
    @asset(name=TRAINING_POINTS, group_name=GROUNDING_GROUP, code_version=VERSIONS[TRAINING_POINTS],
           partitions_def=VIDEOS,
           ins={"narration": AssetIn(key=AssetKey(NARRATION)), "frames": AssetIn(key=AssetKey(FRAMES)),
                "local_features": AssetIn(key=AssetKey(LOCAL_FEATURES)), "sfm_model": AssetIn(key=AssetKey(SFM_MODEL))},
           description="Per narration segment: registered frames, 2D supervision points, back-projected 3D points.")
    def training_points(context: AssetExecutionContext, narration: Narration, frames: FrameSet,
                        local_features: VideoFeatures, sfm_model: SfmModel, supervision: SupervisionResource,
                        data_root: DataRootResource, stamps: StampsResource) -> Output[TrainingPoints]:
        t0 = time.perf_counter()
        source = data_root.video_at(context.partition_key)
        with quiet_native_logs():  # the hand detector's own INFO lines, a dozen per video
            locators, missing = supervision.locators()
            try:
                windows = supervision.hand_windows_of(source.path, narration, frames, sfm_model, locators,
                                                      runs_in_progress(context.instance, lanes=True))
                result = video_training_points(narration, frames, sfm_model.reconstruction, locators,
                                               supervision.frames_per_segment,
                                               features=dict(zip(local_features.names, local_features.features,
                                                                 strict=True)), hand_windows=windows)
            finally:
                for locator in locators:
                    locator.close()
        for name, why in missing.items():
            context.log.warning(f"supervision backend {name} unavailable: {why}")
        counts = result.counts()
        context.log.info(f"{narration.video}: {len(narration.segments)} segments, rows by status {counts}")
        return Output(result, metadata={
            "segments": len(narration.segments), "rows": len(result.table),
            **{f"rows_{k}": v for k, v in counts.items()}, "seconds": time.perf_counter() - t0,
            "backends": ", ".join(loc.name for loc in locators), "unavailable_backends": ", ".join(missing) or "(none)",
            "status": MetadataValue.md(_status_md(result.table)),
            "hand_windows": windows is not None,
            FINGERPRINT: training_fingerprint(source, stamps.tags)})

    return [training_points]


def _all(name: str) -> AssetIn:
    """Every partition of a video or car asset (a per-car step receives only its own car's)."""
    return AssetIn(key=AssetKey(name), partition_mapping=AllPartitionMapping())


def build_car_grounding_assets() -> list[AssetsDefinition]:
    @asset(name=GROUNDING_DATA, check_specs=check_specs(GROUNDING_DATA), partitions_def=CARS,
           group_name=GROUNDING_GROUP, code_version=VERSIONS[GROUNDING_DATA],
           ins={"training_points": _all(TRAINING_POINTS), "sfm_model": _all(SFM_MODEL),
                "phrase_locations": AssetIn(key=PHRASE_KEY, metadata={OPTIONAL_INPUT: True}),
                "alignment_graph": AssetIn(key=AssetKey(ALIGNMENT_GRAPH)),
                "merged_model": AssetIn(key=AssetKey(MERGED_MODEL))},
           description="Voxel grid (20^3, top 500) around the aligned model and (text, voxel) training pairs.")
    def grounding_data(context: AssetExecutionContext, training_points: dict[str, TrainingPoints],
                       sfm_model: dict[str, SfmModel], phrase_locations: PhraseLocations | None,
                       alignment_graph: AlignmentGraphArtifact, merged_model: MergedModel,
                       grounding_settings: GroundingSettings) -> Iterator[Output[GroundingData] | AssetCheckResult]:
        car_key = context.partition_key
        graph = alignment_graph.graph
        points = {v: t.table for v, t in training_points.items() if v in sfm_model}
        if phrase_locations is not None and "phrase_mil" in grounding_settings.backends:
            located = phrase_locations.table[phrase_locations.table["car"] == car_key]
            mil = back_project_located(located, {v: m.reconstruction for v, m in sfm_model.items()})
            points = {v: pd.concat([t, mil[v]], ignore_index=True) if v in mil else t for v, t in points.items()}
        cloud = model_points(merged_model.reconstruction)
        if len(cloud) < 4:
            raise Failure(description=f"{car_key}: the aligned model has {len(cloud)} points; no voxel grid",
                          metadata={"car": car_key, "reason": "empty merged model"})
        grid = build_voxel_grid(cloud, grounding_settings.divisions, grounding_settings.num_voxels)
        pairs = car_training_pairs(to_reference(points, graph.to_reference), grid)
        usable = pairs[pairs["status"] == "ok"]
        context.log.info(f"{car_key}: {grid.num_classes} voxels, usable pairs by backend "
                         f"{usable['backend'].value_counts().to_dict()}")
        gates = grounding_data_gates(pairs, grounding_settings.backends)
        yield Output(GroundingData(car_key, graph.reference or "", grid, pairs), metadata={
            "reference": graph.reference or "(none)", "voxels": grid.num_classes,
            "voxel_size": float(np.linalg.norm(grid.size)), "videos": len(points),
            "missing_videos": ", ".join(sorted(set(sfm_model) - set(points))) or "(none)",
            **gates[0].figures,  # pairs_<backend>: usable pairs per trained backend
            "status": MetadataValue.md(_status_md(pairs))})
        yield from check_results(GROUNDING_DATA, gates)

    return [grounding_data]


def build_phrase_locations_asset() -> AssetsDefinition:
    """The ``phrase_mil`` backend compares narrated frames across every video of every car model."""

    @asset(key=PHRASE_KEY, group_name=GROUNDING_GROUP, code_version=VERSIONS[PHRASE_LOCATIONS],
           ins={"training_points": _all(TRAINING_POINTS)},
           description="phrase_mil supervision: per narrated frame, the content that recurs with the same "
                       "phrase in other videos (multiple-instance learning over local features).")
    def phrase_locations(context: AssetExecutionContext, text_encoder: TextEncoderResource,
                         training_points: dict[str, TrainingPoints]) -> Output[PhraseLocations]:
        t0 = time.perf_counter()
        videos = {split_partition(key): tp for key, tp in sorted(training_points.items())}
        located = locate_phrases(videos, text_encoder.encoder().embed)
        counts = located["status"].value_counts().to_dict()
        context.log.info(f"phrase_mil over {len(videos)} videos: {counts}")
        return Output(PhraseLocations(located), metadata={
            "videos": len(videos), "frames": len(located), **{f"frames_{k}": int(v) for k, v in counts.items()},
            "seconds": time.perf_counter() - t0})

    return phrase_locations


def build_grounding_model_asset() -> AssetsDefinition:
    """One asset over every car model: the shared encoder must see all of their narrations."""

    @asset(key=GROUNDING_KEY, group_name=GROUNDING_GROUP, code_version=VERSIONS[GROUNDING_MODEL],
           ins={"grounding_data": _all(GROUNDING_DATA)}, check_specs=check_specs(GROUNDING_MODEL),
           description="Shared text encoder B + one linear head C per car model, one model per supervision backend.")
    def grounding_model(context: AssetExecutionContext, grounding_settings: GroundingSettings,
                        grounding_data: dict[str, GroundingData],
                        ) -> Iterator[Output | AssetCheckResult]:  # Output[GroundingModels]: torch on use
        limit_torch_threads(grounding_settings.threads(runs_in_progress(context.instance)))
        available = {d.car: d for d in grounding_data.values()}
        cars = context.instance.get_dynamic_partitions(CARS.name)
        missing = sorted(c for c in cars if c not in available)
        if not available:
            raise Failure(description="no car model has grounding data yet", metadata={"missing": ", ".join(missing)})
        from pipeline.grounding.model import GroundingModels, train_backend

        config = grounding_settings.train_config()
        previous = _previous_models(grounding_settings, context.log)
        trained, meta = {}, {}
        for backend in grounding_settings.backends:
            start = None if previous is None else previous.models.get(backend)
            result = train_backend(available, backend, config, progress=context.log.info, previous=start)
            if result is None:
                context.log.warning(f"{backend}: no usable training pairs; no model")
                continue
            trained[backend] = result
            meta[f"{backend}_train_seconds"] = result.manifest["train_seconds"]
            meta[f"{backend}_final_loss"] = result.manifest["loss_history"][-1]
            warm = result.manifest["warm_start"]
            meta[f"{backend}_warm_start"] = "no" if warm is None else f"{warm['epochs']} epochs, voxels carried: " + (
                ", ".join(f"{car} {n}" for car, n in warm["voxels_carried"].items()) or "none")
        gates = grounding_model_gates({b: r.manifest["held_out"] for b, r in trained.items()})
        yield Output(GroundingModels(trained), metadata={
            "cars": ", ".join(sorted(available)), "missing_cars": ", ".join(missing) or "(none)",
            "backends": ", ".join(trained), "requested_backends": ", ".join(grounding_settings.backends),
            "epochs": config.epochs, "freeze_encoder": config.freeze_encoder, "holdout": config.holdout,
            "warm_start_epochs": config.warm_start_epochs, "augment": config.augment, "pooling": config.pooling,
            **meta, **gates[0].figures})
        yield from check_results(GROUNDING_MODEL, gates)

    return grounding_model


def _previous_models(settings: GroundingSettings, log: DagsterLogManager) -> "GroundingModels | None":
    """The store's previous grounding model for a warm start; an unreadable one is a warning, not a failure
    (training from scratch is always possible)."""
    try:
        previous = settings.previous_models()
    except Exception as exc:  # noqa: BLE001 (any damage to the old artifact: train from scratch)
        log.warning(f"warm start: the previous grounding model cannot be read ({exc}); training from scratch")
        return None
    if previous is None and settings.warm_start_epochs > 0:
        log.info(f"warm start: no previous grounding model in {settings.store_root}; training from scratch")
    return previous
