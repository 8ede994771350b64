"""Per-video reconstruction assets (paper section 3.1).

video file -> frames -> local_features -> feature_matches -> sfm_model, plus the
independent narration asset, all partitioned by video (``<car>/<video>``); and the per-car
``sfm_report`` (partition ``<car>``) that fans in over every video of that car. The assets are thin:
they resolve the partition to a video, call ``pipeline`` functions and attach metadata.
"""


import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pandas as pd
from dagster import (
    AllPartitionMapping,
    AssetCheckResult,
    AssetExecutionContext,
    AssetIn,
    AssetKey,
    AssetsDefinition,
    Failure,
    MetadataValue,
    Output,
    RetryRequested,
    asset,
)

from pipeline.alignment.global_descriptors import GlobalDescriptors
from pipeline.common.pictures import draw_keypoints, png_markdown
from pipeline.common.report import ReportTable
from pipeline.common.store import (
    FEATURE_MATCHES,
    FRAMES,
    GLOBAL_DESCRIPTORS,
    LOCAL_FEATURES,
    NARRATION,
    SFM_MODEL,
    SFM_REPORT,
)
from pipeline.evaluation.quality import model_gates
from pipeline.grounding.narration import Narration, NarrationError, load_narration
from pipeline.reconstruction.fallback import reconstruct_with_fallback
from pipeline.reconstruction.frames import FrameSet, VideoDecodeError, sample_frames
from pipeline.reconstruction.local_features import VideoFeatures, extract_frames
from pipeline.reconstruction.matching import VideoMatches
from pipeline.reconstruction.sfm import ReconstructionError, SfmModel
from resources.models import (
    DataRootResource,
    LocalFeaturesResource,
    MatcherResource,
    ReconstructionSettings,
    StampsResource,
    runs_in_progress,
)

from .checks import check_results, check_specs
from .partitions import CARS, RECONSTRUCTION_GROUP, VIDEOS, car_partitions
from .registration import FINGERPRINT, chain_stamps, model_fingerprint, narration_fingerprint
from .versions import VERSIONS

TRANSIENT_RETRIES = 2


def _fail_cleanly(label: str, fn: Callable[[], object]) -> object:
    """Run ``fn``; known bad-input errors become a Dagster Failure whose text names the video and which is not
    retried (the input stays bad); I/O errors (a flaky shared filesystem) retry the step twice."""
    try:
        return fn()
    except (VideoDecodeError, ReconstructionError, NarrationError) as exc:
        raise Failure(description=str(exc), metadata={"video": label, "reason": type(exc).__name__},
                      allow_retries=False) from exc
    except OSError as exc:
        if isinstance(exc, FileNotFoundError | PermissionError):
            raise Failure(description=f"{label}: {exc}", allow_retries=False) from exc
        raise RetryRequested(max_retries=TRANSIENT_RETRIES, seconds_to_wait=1.0) from exc


def build_video_assets() -> list[AssetsDefinition]:
    """The per-video assets (partitioned by ``<car>/<video>``)."""
    common = {"partitions_def": VIDEOS, "group_name": RECONSTRUCTION_GROUP}

    @asset(name=FRAMES, code_version=VERSIONS[FRAMES], kinds={"python"}, **common,
           description="N frames sampled from the video (PNG + frames.parquet with source names and times).")
    def frames(context: AssetExecutionContext, data_root: DataRootResource, settings: ReconstructionSettings,
               stamps: StampsResource) -> Output[FrameSet]:
        source = data_root.video_at(context.partition_key)
        t0 = time.perf_counter()
        result = _fail_cleanly(source.label, lambda: sample_frames(source, settings.sampling_config()))
        assert isinstance(result, FrameSet)
        context.log.info(f"{source.label}: sampled {len(result)} frames ({settings.sampling})")
        return Output(result, metadata={
            "video": source.label, "frames": len(result), "strategy": settings.sampling,
            "duration_s": float(max(result.times) if result.times else 0.0),
            "seconds": time.perf_counter() - t0, FINGERPRINT: chain_stamps(source, stamps.tags)[0],
            "preview": MetadataValue.md(png_markdown(result.images[len(result) // 2], "middle frame")),
        })

    @asset(name=NARRATION, code_version=VERSIONS[NARRATION], **common,
           description="Narration segments parsed from the .srt/.vtt beside the video (empty without one).")
    def narration(context: AssetExecutionContext, data_root: DataRootResource) -> Output[Narration]:
        source = data_root.video_at(context.partition_key)
        result = _fail_cleanly(source.label, lambda: load_narration(source.label, source.narration))
        assert isinstance(result, Narration)
        return Output(result, metadata={
            "video": source.label, "segments": len(result.segments), "file": source.narration.name
            if source.narration else "(none)", FINGERPRINT: narration_fingerprint(source),
            "first_segments": MetadataValue.md(result.table().head(8).to_markdown(index=False)
                                               if result.segments else "(no narration)"),
        })

    @asset(name=LOCAL_FEATURES, code_version=VERSIONS[LOCAL_FEATURES], **common,
           ins={"frames": AssetIn(key=AssetKey(FRAMES))},
           description="Local features L of every sampled frame (features.parquet).")
    def local_features(context: AssetExecutionContext, frames: FrameSet, features: LocalFeaturesResource,
                       data_root: DataRootResource, stamps: StampsResource) -> Output[VideoFeatures]:
        t0 = time.perf_counter()
        extractor = features.extractor()
        threads = features.frame_threads(runs_in_progress(context.instance, lanes=True))
        feats = extract_frames(extractor, frames.images, threads)
        counts = [len(f) for f in feats]
        context.log.info(f"{frames.video}: {features.backend} median {int(np.median(counts))} keypoints/frame")
        middle = len(frames) // 2
        return Output(VideoFeatures(frames.video, features.backend, frames.names, feats), metadata={
            "backend": features.backend, "median_keypoints": int(np.median(counts)),
            "min_keypoints": int(min(counts)), "seconds": time.perf_counter() - t0,
            FINGERPRINT: chain_stamps(data_root.video_at(context.partition_key), stamps.tags)[1],
            "seconds_per_frame": (time.perf_counter() - t0) / max(len(feats), 1),
            "keypoints_picture": MetadataValue.md(png_markdown(
                draw_keypoints(frames.images[middle], feats[middle].keypoints), "keypoints")),
        })

    @asset(name=FEATURE_MATCHES, code_version=VERSIONS[FEATURE_MATCHES], **common,
           ins={"local_features": AssetIn(key=AssetKey(LOCAL_FEATURES)),
                "global_descriptors": AssetIn(key=AssetKey(GLOBAL_DESCRIPTORS))},
           description="In-video matching (mutual nearest neighbours by default) of each frame with its temporal "
                       "neighbours and its retrieved loop closures, or of every pair (video_pairing exhaustive).")
    def feature_matches(context: AssetExecutionContext, local_features: VideoFeatures,
                        global_descriptors: GlobalDescriptors, matcher: MatcherResource,
                        settings: ReconstructionSettings, data_root: DataRootResource,
                        stamps: StampsResource) -> Output[VideoMatches]:
        t0 = time.perf_counter()
        _check_same_frames(local_features.video, "local features", local_features.names, global_descriptors.names)
        wanted = settings.frame_pairs(global_descriptors.descriptors)
        # every core while nothing else runs: a side lane still extracting takes one (its runs count here)
        pairs = matcher.match(local_features.features, wanted, runs_in_progress(context.instance, lanes=True))
        result = VideoMatches(local_features.video, matcher.name, pairs)
        sizes = [len(m) for m in pairs.values()] or [0]
        context.log.info(f"{local_features.video}: {len(pairs)} of {len(wanted)} {settings.video_pairing} pairs "
                         f"matched, {result.num_matches()} matches")
        return Output(result, metadata={
            "matcher": matcher.name, "pairing": settings.video_pairing, "pairs_tried": len(wanted),
            "pairs": len(pairs), "matches": result.num_matches(),
            "median_matches_per_pair": float(np.median(sizes)), "seconds": time.perf_counter() - t0,
            FINGERPRINT: chain_stamps(data_root.video_at(context.partition_key), stamps.tags)[2],
        })

    @asset(name=SFM_MODEL, check_specs=check_specs(SFM_MODEL),
           code_version=VERSIONS[SFM_MODEL], **common,
           ins={"frames": AssetIn(key=AssetKey(FRAMES)),
                "local_features": AssetIn(key=AssetKey(LOCAL_FEATURES)),
                "feature_matches": AssetIn(key=AssetKey(FEATURE_MATCHES)),
                "global_descriptors": AssetIn(key=AssetKey(GLOBAL_DESCRIPTORS))},
           description="Per-video COLMAP model (largest one kept; model/ binary, points.ply), rebuilt from the "
                       "fallback features where it keeps too few frames.")
    def sfm_model(context: AssetExecutionContext, data_root: DataRootResource, settings: ReconstructionSettings,
                  stamps: StampsResource, features: LocalFeaturesResource, frames: FrameSet,
                  local_features: VideoFeatures, feature_matches: VideoMatches,
                  global_descriptors: GlobalDescriptors) -> Iterator[Output[SfmModel] | AssetCheckResult]:
        source = data_root.video_at(context.partition_key)
        images = frames.by_name()
        _check_same_frames(source.label, "frames", frames.names, global_descriptors.names)
        fallback = features.fallback()
        pairs = settings.frame_pairs(global_descriptors.descriptors) if fallback else None  # as feature_matches
        sfm = settings.sfm_config(local_features.backend, runs_in_progress(context.instance))
        model = _fail_cleanly(source.label, lambda: reconstruct_with_fallback(
            source.label, frames.names, local_features.features, feature_matches.pairs, images,
            sfm, fallback, pairs, progress=context.log.info))
        assert isinstance(model, SfmModel)
        s = model.stats
        context.log.info(f"{source.label}: registered {s['registered']}/{s['frames']} frames, "
                         f"{s['points3D']} points, {s['mean_reprojection_error_px']:.2f} px")
        yield Output(model, metadata={
            "frames_registered": int(s["registered"]), "frames_sampled": int(s["frames"]),
            "points3D": int(s["points3D"]), "mean_reprojection_error_px": float(s["mean_reprojection_error_px"]),
            "mean_track_length": float(s["mean_track_length"]), "seconds": float(s["sfm_seconds"]),
            "discarded_models": len(model.discarded), FINGERPRINT: model_fingerprint(source, stamps.tags),
            "mapper_attempts": int(s.get("mapper_attempts", 1)),
            **_final_adjustment_metadata(model), **_fallback_metadata(model, local_features.backend),
            "sanity_removed_frames": len(model.removed),
            "sanity_agreeing_pairs": f"{int(s.get('sanity_agreeing_pairs', 0))}/"
                                     f"{int(s.get('sanity_checked_pairs', 0))}",
            "sanity_removed": MetadataValue.md("\n".join(f"- {n}: {why}" for n, why in sorted(model.removed.items()))
                                               or "(none: every registered camera agrees with its two-view "
                                                  "geometries)"),
            "top_view": MetadataValue.md(png_markdown(model.top_view(), "top view")),
        })
        yield from check_results(SFM_MODEL, model_gates(model))

    return [frames, narration, local_features, feature_matches, sfm_model]


def _check_same_frames(video: str, what: str, names: Sequence[str], descriptor_names: Sequence[str]) -> None:
    """Raise when a video's global descriptors and its ``what`` cover different frames."""
    if list(descriptor_names) != list(names):
        raise ValueError(f"{video}: global descriptors and {what} cover different frames "
                         "(a run stopped between them; re-run the video)")


def _fallback_metadata(model: SfmModel, backend: str) -> dict[str, object]:
    """Which features the model was built from and, where the fallback ran, both models' registered frames."""
    meta: dict[str, object] = {"keypoints": model.keypoints or backend}
    if model.stats.get("fallback_tried"):
        first, second = int(model.stats["first_registered"]), int(model.stats["fallback_registered"])
        meta["fallback"] = (f"{backend} kept {max(first, 0)}/{len(model.frame_names)} frames; "
                            f"the fallback {max(second, 0)}/{len(model.frame_names)}: "
                            f"{'fallback' if model.stats['fallback_kept'] else 'first'} model kept")
    return meta


def _final_adjustment_metadata(model: SfmModel) -> dict[str, object]:
    """What the final robust bundle adjustment did (pipeline.reconstruction.sfm.refine_model); nothing when it is off.
    The reprojection error before covers every observation, after only those the point filter kept; the camera model
    is the kept model's, with the reason where the adjustment's upgrade was not kept."""
    stats = model.stats
    if "final_ba_applied" not in stats:
        return {"final_ba_applied": False}
    cameras = ", ".join(sorted({camera.model.name for camera in model.reconstruction.cameras.values()}))
    if stats.get("final_ba_upgraded") == 0:
        cameras += " (the upgraded camera's adjustment ended implausible or failed)"
    elif stats.get("final_ba_upgraded") == -1:
        cameras += " (too few frames for the upgraded camera)"
    return {"final_ba_applied": bool(stats["final_ba_applied"]),
            "final_ba_reprojection_px": f"{float(stats['final_ba_reprojection_before_px']):.2f} -> "
                                        f"{float(stats['mean_reprojection_error_px']):.2f}",
            "final_ba_filtered_observations": int(stats["final_ba_filtered_observations"]),
            "camera_model": cameras}


def build_car_assets() -> list[AssetsDefinition]:
    """Per-car assets (partitioned by ``<car>``) that fan in over all of the car's videos."""

    @asset(name=SFM_REPORT, partitions_def=CARS, group_name=RECONSTRUCTION_GROUP,
           code_version=VERSIONS[SFM_REPORT],
           ins={"sfm_model": AssetIn(key=AssetKey(SFM_MODEL), partition_mapping=AllPartitionMapping())},
           description="One row per video of the car: registration and model statistics; lists failures.")
    def sfm_report(context: AssetExecutionContext, sfm_model: dict[str, SfmModel]) -> Output[ReportTable]:
        known = car_partitions(context.instance.get_dynamic_partitions(VIDEOS.name), context.partition_key)
        rows = [{"video": key, "status": "ok", **sfm_model[key].stats} if key in sfm_model
                else {"video": key, "status": "missing"} for key in known]
        table = pd.DataFrame(rows)
        missing = [r["video"] for r in rows if r["status"] != "ok"]
        return Output(ReportTable("sfm_report", table), metadata={
            "videos": len(rows), "reconstructed": len(rows) - len(missing),
            "missing": ", ".join(missing) or "(none)",
            "table": MetadataValue.md(table.to_markdown(index=False, floatfmt=".3g") if len(table) else "(empty)"),
        })

    return [sfm_report]
