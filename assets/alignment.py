"""Cross-video alignment assets (paper sections 3.2-3.5).

global_descriptors [video] -> frame_pairs [video pair] -> matches_3d [pair] ->
similarity_edge [pair] -> alignment_graph [car] -> merged_model [car] (which also reads every pair's matches_3d:
the cross-video tracks of its one bundle adjustment, pipeline.alignment.joint_refinement).

Pair partitions (``<car>/<a>~<b>``, a < b) read the two videos' artifacts through pair inputs (see
resources.io_managers.PAIR_INPUT), and per-car partitions their car's videos and pairs: the declared
mapping is all partitions, so the lineage is visible in the UI, while each step loads only its own.
Adding a video adds only its pairs; the per-car graph is then re-derived from all its car's edges.
"""

import time
from collections.abc import Iterator

import numpy as np
from dagster import (
    AllPartitionMapping,
    AssetCheckResult,
    AssetExecutionContext,
    AssetIn,
    AssetKey,
    AssetsDefinition,
    MetadataValue,
    Output,
    asset,
)

from pipeline.alignment.alignment_graph import AlignmentEdge, AlignmentGraphArtifact, build_alignment_graph
from pipeline.alignment.global_descriptors import GlobalDescriptors, describe_images
from pipeline.alignment.joint_refinement import RefinementReport, graph_tracks, refine_merged
from pipeline.alignment.matches_3d import Matches3D, VideoView
from pipeline.alignment.merged_model import MergedModel, merge_models, sim3_table
from pipeline.alignment.second_chance import pair_matches_3d
from pipeline.alignment.similarity import EDGE_SUMMARY_COLUMNS, SimilarityEdge, edges_table
from pipeline.alignment.verification import fit_edge
from pipeline.common.geometry import model_centre, model_extent
from pipeline.common.pictures import png_markdown
from pipeline.common.store import (
    ALIGNMENT_FEATURES,
    ALIGNMENT_GRAPH,
    FRAMES,
    GLOBAL_DESCRIPTORS,
    LOCAL_FEATURES,
    MATCHES_3D,
    MERGED_MODEL,
    SFM_MODEL,
    SIMILARITY_EDGE,
)
from pipeline.evaluation.quality import edge_gates, graph_gates
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.local_features import VideoFeatures, extract_frames
from pipeline.reconstruction.sfm import SfmModel
from resources.io_managers import PAIR_INPUT
from resources.models import (
    AlignmentSettings,
    DataRootResource,
    DenseFlowResource,
    GlobalDescriptorResource,
    LocalFeaturesResource,
    StampsResource,
    runs_in_progress,
)

from .checks import check_results, check_specs
from .partitions import ALIGNMENT_GROUP, CARS, PAIRS, VIDEOS, split_partition
from .registration import (
    FINGERPRINT,
    alignment_features_stamp,
    descriptors_stamp,
    edge_fingerprint,
    match_fingerprint,
    merged_fingerprint,
)
from .versions import VERSIONS


def _pair_in(name: str) -> AssetIn:
    return AssetIn(key=AssetKey(name), partition_mapping=AllPartitionMapping(), metadata={PAIR_INPUT: True})


def _car_in(name: str) -> AssetIn:
    """A per-car step's input from a video or pair asset: the IO manager passes exactly the car's own."""
    return AssetIn(key=AssetKey(name), partition_mapping=AllPartitionMapping())


def _has_own(cross: VideoFeatures, sfm: VideoFeatures) -> bool:
    """Whether a video's cross-video features are of their own backend (else the SfM features serve)."""
    return len(cross) == len(sfm) and cross.backend != sfm.backend


def _backends(cross: dict[str, VideoFeatures], sfm: dict[str, VideoFeatures]) -> list[str]:
    """The sorted backend(s) a pair's videos are matched with: their own cross-video features', else the SfM ones'."""
    return sorted({(cross[k] if _has_own(cross[k], f) else f).backend for k, f in sfm.items()})


def _matched_backends(cross: dict[str, VideoFeatures], sfm: dict[str, VideoFeatures]) -> str:
    """The backend(s) a pair's 2D matches were made with, for the asset's metadata."""
    return ", ".join(_backends(cross, sfm))


def _pair_backend(cross: dict[str, VideoFeatures], sfm: dict[str, VideoFeatures]) -> str:
    """The one backend both videos of a pair are matched with (a learned matcher is for one backend)."""
    backends = _backends(cross, sfm)
    if len(backends) != 1:
        raise ValueError(f"the two videos' cross-video features differ ({', '.join(backends)}); rebuild them with the "
                         "current settings")
    return backends[0]


def _views(frames: dict[str, FrameSet], features: dict[str, VideoFeatures], descriptors: dict[str, GlobalDescriptors],
           models: dict[str, SfmModel], cross: dict[str, VideoFeatures]) -> list[VideoView]:
    """Both videos of a pair; a video whose ``alignment_features`` hold features of another backend than its SfM
    features is matched with those (pipeline.alignment.alignment_features), else with its SfM features."""
    views = []
    for k in sorted(frames):
        own = _has_own(cross[k], features[k])
        if not own and models[k].keypoints:
            raise ValueError(f"{k}: its model was built from {models[k].keypoints} keypoints (the SfM fallback), "
                             f"which the SfM features cannot match across videos; rebuild it with the current "
                             "settings or set --alignment-features")
        views.append(VideoView(k, frames[k].names, frames[k].images, cross[k].features if own else features[k].features,
                               descriptors[k].descriptors, models[k].reconstruction, own_features=own))
    return views


def build_alignment_assets() -> list[AssetsDefinition]:
    per_video = {"group_name": ALIGNMENT_GROUP, "partitions_def": VIDEOS}
    per_pair = {"group_name": ALIGNMENT_GROUP, "partitions_def": PAIRS}

    @asset(name=GLOBAL_DESCRIPTORS, code_version=VERSIONS[GLOBAL_DESCRIPTORS], **per_video,
           ins={"frames": AssetIn(key=AssetKey(FRAMES))},
           description="Image-level descriptor D of every sampled frame (for cross-video retrieval).")
    def global_descriptors(context: AssetExecutionContext, frames: FrameSet, descriptor: GlobalDescriptorResource,
                           data_root: DataRootResource, stamps: StampsResource) -> Output[GlobalDescriptors]:
        t0 = time.perf_counter()
        stamp = descriptors_stamp(data_root.video_at(context.partition_key), stamps.tags)
        desc = describe_images(frames.images, descriptor.descriptor(),
                               descriptor.frame_threads(runs_in_progress(context.instance, lanes=True)))
        return Output(GlobalDescriptors(frames.video, descriptor.backend, frames.names, desc), metadata={
            "backend": descriptor.backend, "dim": int(desc.shape[1]) if desc.ndim == 2 else 0,
            "seconds_per_frame": (time.perf_counter() - t0) / max(len(frames), 1), FINGERPRINT: stamp})

    @asset(name=ALIGNMENT_FEATURES, code_version=VERSIONS[ALIGNMENT_FEATURES], **per_video,
           ins={"frames": AssetIn(key=AssetKey(FRAMES))},
           description="Local features of every sampled frame for the cross-video matches, of their own backend "
                       "(alignment_features); empty where the pairs match with the SfM features.")
    def alignment_features(context: AssetExecutionContext, frames: FrameSet, features: LocalFeaturesResource,
                           alignment: AlignmentSettings, data_root: DataRootResource,
                           stamps: StampsResource) -> Output[VideoFeatures]:
        t0 = time.perf_counter()
        stamp = alignment_features_stamp(data_root.video_at(context.partition_key), stamps.tags)
        extractor = alignment.extractor(features)
        if extractor is None:  # the pairs use the SfM features themselves: nothing to extract or store
            return Output(VideoFeatures(frames.video, features.backend, [], []), metadata={
                "backend": f"{features.backend} (the SfM features)", FINGERPRINT: stamp})
        feats = extract_frames(extractor, frames.images,
                               features.frame_threads(runs_in_progress(context.instance, lanes=True)))
        counts = [len(f) for f in feats]
        context.log.info(f"{frames.video}: {extractor.name} median {int(np.median(counts))} keypoints/frame "
                         "for the cross-video matches")
        seconds = time.perf_counter() - t0
        return Output(VideoFeatures(frames.video, extractor.name, frames.names, feats), metadata={
            "backend": extractor.name, "median_keypoints": int(np.median(counts)), FINGERPRINT: stamp,
            "seconds": seconds, "seconds_per_frame": seconds / max(len(feats), 1)})

    @asset(name=MATCHES_3D, code_version=VERSIONS[MATCHES_3D], **per_pair,
           ins={"frames": _pair_in(FRAMES), "local_features": _pair_in(LOCAL_FEATURES),
                "global_descriptors": _pair_in(GLOBAL_DESCRIPTORS), "sfm_model": _pair_in(SFM_MODEL),
                "alignment_features": _pair_in(ALIGNMENT_FEATURES)},
           description="Top-N_M frame pairs, flow-filtered 2D matches and their 3D-3D lifts for a video pair.")
    def matches_3d(context: AssetExecutionContext, frames: dict, local_features: dict, global_descriptors: dict,
                   sfm_model: dict, alignment_features: dict, flow: DenseFlowResource, alignment: AlignmentSettings,
                   data_root: DataRootResource,
                   stamps: StampsResource) -> Output[Matches3D]:
        t0 = time.perf_counter()
        car_key, pair = split_partition(context.partition_key)
        source, target = pair.split("~")
        stamp = match_fingerprint(data_root.video(car_key, source), data_root.video(car_key, target), stamps.tags)
        a, b = _views(frames, local_features, global_descriptors, sfm_model, alignment_features)
        config = alignment.config()
        matcher = None if alignment.matcher == "mnn" else alignment.cross_matcher(
            _pair_backend(alignment_features, local_features), flow.device, flow.torch_threads)
        pairs_table, result, second = pair_matches_3d(a, b, flow.flow(), config, matcher)
        context.log.info(f"{context.partition_key}: {len(pairs_table)} frame pairs, {len(result.table)} 3D matches"
                         + (" (with a second retrieval pass)" if second else ""))
        return Output(result, metadata={
            "frame_pairs": len(pairs_table), "matches_3d": len(result.table), "second_chance": second,
            "flow": flow.backend, "features": _matched_backends(alignment_features, local_features),
            "mode": config.match_mode, "matcher": alignment.matcher, "seconds": time.perf_counter() - t0,
            FINGERPRINT: stamp,
            "pairs": MetadataValue.md(result.per_frame_pair.head(20).to_markdown(index=False))})

    @asset(name=SIMILARITY_EDGE, check_specs=check_specs(SIMILARITY_EDGE),
           code_version=VERSIONS[SIMILARITY_EDGE], **per_pair,
           ins={"matches_3d": AssetIn(key=AssetKey(MATCHES_3D)), "sfm_model": _pair_in(SFM_MODEL)},
           description="Sim(3) between the two models by RANSAC + Umeyama, or the reason it was rejected.")
    def similarity_edge(context: AssetExecutionContext, matches_3d: Matches3D, sfm_model: dict,
                        alignment: AlignmentSettings, data_root: DataRootResource,
                        stamps: StampsResource) -> Iterator[Output[SimilarityEdge] | AssetCheckResult]:
        car_key, pair = split_partition(context.partition_key)
        source, target = pair.split("~")
        stamp = edge_fingerprint(data_root.video(car_key, source), data_root.video(car_key, target), stamps.tags)
        config = alignment.config()
        edge = fit_edge(matches_3d, source, target, sfm_model[source].reconstruction,
                        sfm_model[target].reconstruction, config)
        context.log.info(f"{context.partition_key}: {edge.reason} ({edge.num_inliers}/{edge.num_matches} inliers)")
        yield Output(edge, metadata={"accepted": edge.accepted, "reason": edge.reason,
                                      "inliers": edge.num_inliers, "matches": edge.num_matches,
                                      "inlier_ratio": edge.inlier_ratio, "inlier_metric": config.inlier_metric,
                                      "reprojection_retry": bool(edge.stats.get("reprojection_retry", 0.0)),
                                      FINGERPRINT: stamp,
                                      **{k: v for k, v in edge.stats.items() if k.startswith("verify_")}})
        yield from check_results(SIMILARITY_EDGE, edge_gates(edge))

    return [global_descriptors, alignment_features, matches_3d, similarity_edge]


def build_car_alignment_assets() -> list[AssetsDefinition]:
    common = {"group_name": ALIGNMENT_GROUP, "partitions_def": CARS}

    @asset(name=ALIGNMENT_GRAPH, check_specs=check_specs(ALIGNMENT_GRAPH),
           code_version=VERSIONS[ALIGNMENT_GRAPH], **common,
           ins={"similarity_edge": _car_in(SIMILARITY_EDGE), "sfm_model": _car_in(SFM_MODEL)},
           description="3D alignment graph: reference video, Sim(3) of every connected video, rejected edges.")
    def alignment_graph(context: AssetExecutionContext, similarity_edge: dict[str, SimilarityEdge],
                        sfm_model: dict[str, SfmModel],
                        ) -> Iterator[Output[AlignmentGraphArtifact] | AssetCheckResult]:
        car_key = context.partition_key
        edges = [AlignmentEdge(e.source, e.target, e.sim, e.num_inliers, e.inlier_ratio, e.median_residual_rel)
                 for e in similarity_edge.values() if e.accepted and e.sim is not None]
        extents = {k: model_extent(m.reconstruction) for k, m in sfm_model.items()}
        centres = {k: model_centre(m.reconstruction) for k, m in sfm_model.items()}
        graph = build_alignment_graph(sorted(sfm_model), edges, extents, centres=centres)
        rejected = edges_table({k: e for k, e in similarity_edge.items() if not e.accepted})
        dropped = [f"{d.source}~{d.target} ({d.rotation_deg:.1f} deg, {d.translation_rel:.1%})" for d in graph.dropped]
        context.log.info(f"{car_key}: reference {graph.reference}, {len(graph.to_reference)}/{len(graph.nodes)} "
                         f"connected, {len(edges)} edges, disconnected {graph.disconnected}")
        yield Output(AlignmentGraphArtifact(car_key, graph, rejected), metadata={
            "reference": graph.reference or "(none)", "connected_fraction": graph.connected_fraction(),
            "edges": len(edges), "disconnected": ", ".join(graph.disconnected) or "(none)",
            "rejected_edges": MetadataValue.md("\n".join(f"- {p}: {r}" for p, r in zip(
                rejected.get("pair", []), rejected.get("reason", []), strict=True)) or "(none)"),
            "dropped_by_cycle_check": ", ".join(dropped) or "(none)",
            "edge_verification": MetadataValue.md(_edges_markdown(similarity_edge))})
        yield from check_results(ALIGNMENT_GRAPH, graph_gates(graph))

    @asset(name=MERGED_MODEL, code_version=VERSIONS[MERGED_MODEL], **common,
           ins={"alignment_graph": AssetIn(key=AssetKey(ALIGNMENT_GRAPH)), "sfm_model": _car_in(SFM_MODEL),
                "matches_3d": _car_in(MATCHES_3D), "similarity_edge": _car_in(SIMILARITY_EDGE)},
           description="All connected videos' cameras and points in the reference frame (COLMAP + PLY), "
                       "bundle-adjusted once with the edges' confirmed matches as cross-video tracks.")
    def merged_model(context: AssetExecutionContext, alignment_graph: AlignmentGraphArtifact,
                     sfm_model: dict[str, SfmModel], matches_3d: dict[str, Matches3D],
                     similarity_edge: dict[str, SimilarityEdge], alignment: AlignmentSettings,
                     stamps: StampsResource) -> Output[MergedModel]:
        car_key = context.partition_key
        graph = alignment_graph.graph
        models = {k: m.reconstruction for k, m in sfm_model.items()}
        t0 = time.perf_counter()
        if alignment.refine_merged:
            tracks = graph_tracks([(e.source, e.target) for e in graph.edges], matches_3d, similarity_edge, models)
            rec, report = refine_merged(models, graph.to_reference, graph.reference or "", tracks)
        else:
            rec, report = merge_models(models, graph.to_reference), RefinementReport(reason="off (--no-refine-merged)")
        context.log.info(f"{car_key}: merged model refinement: {report.reason or 'done'}, {report.cross_tracks} "
                         f"cross-video tracks, reprojection {report.reprojection_before_px:.2f} -> "
                         f"{report.reprojection_after_px:.2f} px")
        merged = MergedModel(car_key, rec, sim3_table(graph.reference or "", graph.to_reference, graph.paths))
        return Output(merged, metadata={
            "reference": graph.reference or "(none)", "videos": len(graph.to_reference),
            "images": rec.num_images(), "points3D": rec.num_points3D(), "refine_merged": alignment.refine_merged,
            **report.to_metadata(), "seconds": time.perf_counter() - t0, FINGERPRINT: merged_fingerprint(stamps.tags),
            "top_view": MetadataValue.md(png_markdown(merged.top_view, "merged top view"))})

    return [alignment_graph, merged_model]


def _edges_markdown(edges: dict[str, SimilarityEdge]) -> str:
    table = edges_table(edges)
    if table.empty:
        return "(no pairs)"
    return table[list(EDGE_SUMMARY_COLUMNS)].to_markdown(index=False, floatfmt=".3g")
