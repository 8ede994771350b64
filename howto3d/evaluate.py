"""``howto3d eval sfm|align|ground``: load a store's artifacts and the data root's ground truth, then
score them with :mod:`pipeline.evaluation` (which never touches the store itself)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline.alignment.similarity import EDGE_SUMMARY_COLUMNS, Sim3, SimilarityEdge, edges_table
from pipeline.common.data_root import VideoSource, scan_data_root
from pipeline.common.store import (
    ALIGNMENT_GRAPH,
    FRAMES,
    GROUNDING_DATA,
    GROUNDING_MODEL,
    MERGED_MODEL,
    SFM_MODEL,
    SHARED,
    SIMILARITY_EDGE,
    Store,
    pair_key,
)
from pipeline.evaluation import align, ground, sfm
from pipeline.evaluation.groundtruth import load_ground_truth, shown_objects
from pipeline.evaluation.quality import graph_gates, model_gates
from pipeline.grounding.back_projection import model_points
from pipeline.grounding.coverage import coverage, taught_texts
from pipeline.grounding.model import GroundingModels, TextEncoder
from pipeline.reconstruction.frames import FrameSet


def sampled_frame_names(store: Store, car_key: str, video_key: str) -> list[str]:
    """Names of the frames the pipeline sampled for a video (empty if frames never materialised)."""
    return list(FrameSet.stored_scales(store.folder(car_key, FRAMES, video_key)))


def evaluate_sfm(data_root: Path | str, store_root: Path | str,
                 car: str | None = None) -> tuple[list[dict[str, object]], dict[str, float]]:
    """Score every video with ground truth in ``data_root`` against its model in the store.

    A video whose model is missing (failed or never run) counts as 0 registered frames.
    """
    store, rows = Store(store_root), []
    for video in scan_data_root(data_root, car=car):
        if video.ground_truth is None:
            continue
        gt = load_ground_truth(video.ground_truth)
        model = store.load_if_present(video.car_key, SFM_MODEL, video.video_key)
        if model is not None:
            row = sfm.score_model(video.label, model.reconstruction, model.frame_names, gt)
            row["removed_by_sanity"] = len(model.removed)
            row["checks_failed"] = ", ".join(g.name for g in model_gates(model) if not g.passed)  # = the UI's checks
            if model.removed:
                row["removed_frames"] = ", ".join(sorted(model.removed))
            if model.keypoints:  # rebuilt from the fallback features (pipeline.reconstruction.fallback)
                row["fallback_features"] = model.keypoints
            rows.append(row)
            continue
        rows.append({"video": video.label, "frames": len(sampled_frame_names(store, video.car_key, video.video_key)),
                     "registered": 0, "registered_fraction": 0.0, "median_centre_error_cm": float("nan"),
                     "median_rotation_error_deg": float("nan"), "mean_reprojection_error_px": float("nan"),
                     "note": "no model"})
    return rows, sfm.summarise(rows)


def stored_edges(store: Store, car_key: str, videos: list[str],
                 only: set[str] | None = None) -> dict[tuple[str, str], SimilarityEdge]:
    """Every stored pairwise edge between ``videos`` of the car, keyed by (a, b) with a < b; with ``only``, just
    those pair keys (the pairs the car's graph was built from: an older edge file of a pair left out since is
    not a current result)."""
    edges = {}
    for i, a in enumerate(sorted(videos)):
        for b in sorted(videos)[i + 1:]:
            if only is not None and pair_key(a, b) not in only:
                continue
            edge = store.load_if_present(car_key, SIMILARITY_EDGE, pair_key(a, b))
            if edge is not None:
                edges[(a, b)] = edge
    return edges


def _video_truths(store: Store, car_key: str, videos: list[VideoSource]) -> dict[str, align.VideoTruth]:
    truths = {}
    for v in videos:
        model = store.load_if_present(car_key, SFM_MODEL, v.video_key)
        if model is not None:  # the ground truth's keypoints are source pixels, the model's cameras stored ones
            scales = FrameSet.stored_scales(store.folder(car_key, FRAMES, v.video_key))
            truth = align.video_truth(v.video_key, model.reconstruction, load_ground_truth(v.ground_truth), scales)
            if truth is not None:
                truths[v.video_key] = truth
    return truths


def evaluate_alignment(data_root: Path | str, store_root: Path | str, car: str | None = None) -> dict[str, object]:
    """Keypoint-transfer PCK (direct vs graph) and Sim(3) errors of every car with ground truth."""
    store, per_car = Store(store_root), []
    for car_key in sorted({v.car_key for v in scan_data_root(data_root, car=car)}):
        videos = [v for v in scan_data_root(data_root, car=car_key) if v.ground_truth is not None]
        graph = store.load_if_present(car_key, ALIGNMENT_GRAPH)
        if graph is None or not videos:
            continue
        truths = _video_truths(store, car_key, videos)
        edges = stored_edges(store, car_key, [v.video_key for v in videos], graph.pairs_built_from())
        # direct matching (the paper's baseline) uses every accepted pairwise estimate, including edges the
        # graph's cycle check later dropped
        direct = {p: e.sim for p, e in edges.items() if e.accepted and e.sim is not None and set(p) <= set(truths)}
        result = align.evaluate_car(car_key, len(videos), truths, graph.graph, direct)
        result["edges"] = _edge_rows(edges_table({pair_key(*p): e for p, e in edges.items()}))
        result["checks"] = [{"check": g.name, "passed": g.passed, "severity": g.severity,
                             "description": g.description} for g in graph_gates(graph.graph)]
        merged = store.load_if_present(car_key, MERGED_MODEL)
        if merged is not None:
            result.update(align.merged_camera_errors(merged.reconstruction, {k: t.gt for k, t in truths.items()}))
        per_car.append(result)
    return align.summarise(per_car)


def _edge_rows(table: pd.DataFrame) -> list[dict[str, object]]:
    """The edge summary as JSON-ready rows: counts as ints, figures a rejected edge lacks as None."""
    rows = table[list(EDGE_SUMMARY_COLUMNS)].to_dict("records") if len(table) else []
    for row in rows:
        for key in ("inliers", "confirmed", "frame_pairs_confirmed"):
            row[key] = None if pd.isna(row[key]) else int(row[key])
    return rows


def reference_to_world(data_root: Path | str, store: Store, car: str, reference: str) -> tuple[Sim3, dict]:
    """Reference model -> metres similarity and the true object points, from the reference video's truth."""
    videos = {v.video_key: v for v in scan_data_root(data_root, car=car)}
    video = videos.get(reference)
    if video is None or video.ground_truth is None:
        raise ValueError(f"{car}: no ground truth for the reference video {reference}")
    gt = load_ground_truth(video.ground_truth)
    model = store.load_if_present(car, SFM_MODEL, reference)
    sim = sfm.pose_aware_fit(model.reconstruction, gt) if model is not None else None
    if sim is None:
        raise ValueError(f"{car}: cannot fit the reference model {reference} to its ground truth")
    return sim, gt.objects


def grounding_per_car(data_root: Path | str, store: Store, models: GroundingModels,
                      queries: dict[str, list[str]], car: str | None = None) -> list[dict[str, object]]:
    """:func:`pipeline.evaluation.ground.evaluate_car` of every car with grounding data and a merged model."""
    per_car, encoder = [], TextEncoder()  # the sentence encoder as shipped, for the coverage verdicts
    videos = scan_data_root(data_root, car=car)
    for car_key in sorted({v.car_key for v in videos}):
        data, merged = store.load_if_present(car_key, GROUNDING_DATA), store.load_if_present(car_key, MERGED_MODEL)
        if data is None or merged is None:
            continue
        to_world, objects = reference_to_world(data_root, store, car_key, data.reference)
        cloud_m = to_world.apply(model_points(merged.reconstruction))
        shown_by_video = [shown_objects(load_ground_truth(v.ground_truth)) for v in videos
                          if v.car_key == car_key and v.ground_truth is not None]
        # coverage is scored only where every video's truth says what it shows
        shown = None if any(s is None for s in shown_by_video) else set().union(*shown_by_video)
        texts = taught_texts(data)
        taught = encoder.embed(texts)
        per_car.append(ground.evaluate_car(car_key, data, cloud_m, to_world, objects, models, queries, shown,
                                           lambda qs, t=taught, x=texts: coverage(encoder.embed(qs), t, x)))
    return per_car


def evaluate_grounding(data_root: Path | str, store_root: Path | str, queries_csv: Path | str | None = None,
                       car: str | None = None) -> dict[str, object]:
    """Evaluate the store's grounding models on every car model with ground truth."""
    store = Store(store_root)
    models = store.load_if_present(SHARED, GROUNDING_MODEL)
    if not isinstance(models, GroundingModels):
        raise FileNotFoundError(f"{store_root}: no grounding_model artifact (run 'howto3d run' first)")
    queries = ground.load_queries(queries_csv)
    result = ground.summarise(grounding_per_car(data_root, store, models, queries, car), queries)
    result["training"] = ground.training_summary(models)
    return result
