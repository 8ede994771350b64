"""Cross-video alignment benchmark: the paper's Fig. 3 ablation on a store of per-video models.

    python bench/bench_align.py --data data/demo --store store/demo --modes local flow combined

A variant may set AlignmentConfig fields after the mode (``verified:rerank_candidates=80``), so
alternatives to the defaults are measured side by side in one run.

Uses the per-video artifacts already in the store (frames, local features, global
descriptors, SfM models; run ``howto3d run --stages videos`` first). For every match mode
(local features only / dense flow only / combined) and every car model, all video pairs
are aligned in-process with the same code the assets use, the alignment graph is built,
and keypoint transfer is scored against ground truth: mean PCK of direct matching and of
the graph at 1-30 cm, connected fraction and time. ``--plot`` writes the curves as PNG.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from howto3d.tables import format_table
from pipeline.alignment.alignment_graph import AlignmentEdge, build_alignment_graph
from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.dense_flow import create_dense_flow
from pipeline.alignment.global_descriptors import create_global_descriptor, describe_images
from pipeline.alignment.matches_3d import VideoView
from pipeline.alignment.second_chance import pair_matches_3d
from pipeline.alignment.similarity import estimate_similarity
from pipeline.common.data_root import scan_data_root
from pipeline.common.geometry import model_centre, model_extent
from pipeline.common.plots import plot_curves
from pipeline.common.store import FRAMES, GLOBAL_DESCRIPTORS, LOCAL_FEATURES, SFM_MODEL, Store
from pipeline.evaluation.align import THRESHOLDS_CM, direct_lookup, evaluate_pairs, pck_curve, video_truth
from pipeline.evaluation.groundtruth import load_ground_truth


def load_views(data: str, store: str, car: str, descriptor: str) -> tuple[dict, dict]:
    views, truths = {}, {}
    describer = None
    artifacts = Store(store)
    for v in scan_data_root(data, car=car):
        model = artifacts.load_if_present(v.car_key, SFM_MODEL, v.video_key)
        if model is None:
            continue
        if model.keypoints:  # this script matches with the SfM features, which cannot match fallback keypoints
            print(f"{v.label}: model built from {model.keypoints} keypoints (the SfM fallback), left out")
            continue
        frames = artifacts.load(v.car_key, FRAMES, v.video_key)
        feats = artifacts.load(v.car_key, LOCAL_FEATURES, v.video_key)
        stored = artifacts.load_if_present(v.car_key, GLOBAL_DESCRIPTORS, v.video_key)
        if stored is not None:
            desc = stored.descriptors
        else:
            describer = describer or create_global_descriptor(descriptor)
            desc = describe_images(frames.images, describer)
        views[v.video_key] = VideoView(v.video_key, frames.names, frames.images, feats.features, desc,
                                       model.reconstruction)
        if v.ground_truth is not None:
            truth = video_truth(v.video_key, model.reconstruction, load_ground_truth(v.ground_truth),
                                dict(zip(frames.names, frames.scales, strict=True)))
            if truth is not None:
                truths[v.video_key] = truth
    return views, truths


def variant_config(variant: str, num_pairs: int) -> AlignmentConfig:
    """``mode`` or ``mode:key=value,key=value`` (AlignmentConfig fields) -> the config of that variant."""
    mode, _, options = variant.partition(":")
    config = AlignmentConfig(match_mode=mode, num_frame_pairs=num_pairs, interpolate_depth=mode == "flow")
    fields = {f.name for f in dataclasses.fields(AlignmentConfig)}
    for item in filter(None, options.split(",")):
        key, _, value = item.partition("=")
        if key not in fields:
            raise SystemExit(f"unknown AlignmentConfig field {key!r} in variant {variant!r}")
        kind = type(getattr(config, key))
        config = dataclasses.replace(config, **{key: value.lower() == "true" if kind is bool else kind(value)})
    return config


def run_mode(views: dict, truths: dict, variant: str, flow_name: str, num_pairs: int) -> dict:
    config = variant_config(variant, num_pairs)
    mode = config.match_mode
    flow = create_dense_flow("none" if mode == "local" else flow_name)
    t0 = time.perf_counter()
    edges, rejected = [], 0
    for a, b in itertools.combinations(sorted(views), 2):
        _, m3d, _ = pair_matches_3d(views[a], views[b], flow, config)
        edge = estimate_similarity(m3d, a, b, model_extent(views[b].rec), config)
        if edge.accepted and edge.sim is not None:
            edges.append(AlignmentEdge(a, b, edge.sim, edge.num_inliers, edge.inlier_ratio))
        else:
            rejected += 1
    seconds = time.perf_counter() - t0
    graph = build_alignment_graph(sorted(views), edges, {k: model_extent(v.rec) for k, v in views.items()},
                                  centres={k: model_centre(v.rec) for k, v in views.items()})
    direct = direct_lookup({(e.source, e.target): e.sim for e in edges})  # all pairwise edges, before cycle checks
    return {"pck_direct": pck_curve(evaluate_pairs(truths, direct)),
            "pck_graph": pck_curve(evaluate_pairs(truths, graph.sim_between)),
            "pairs": len(truths) * (len(truths) - 1), "edges": len(edges), "rejected": rejected,
            "connected": len(graph.to_reference), "videos": len(views), "seconds": seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--store", required=True)
    ap.add_argument("--car", nargs="*", default=None)
    ap.add_argument("--modes", nargs="+", default=["local", "flow", "combined"],
                    help="variants: a match mode, optionally with AlignmentConfig fields, e.g. "
                         "verified:rerank_candidates=80,inlier_threshold=0.05")
    ap.add_argument("--flow", default="pixelmap")
    ap.add_argument("--descriptor", default="gem_xfeat")
    ap.add_argument("--num-pairs", type=int, default=20)
    ap.add_argument("--plot", help="PNG of the PCK curves")
    ap.add_argument("--json")
    args = ap.parse_args()
    cars = args.car or sorted({v.car_key for v in scan_data_root(args.data)})
    results: dict[str, list[dict]] = {m: [] for m in args.modes}
    for car in cars:
        views, truths = load_views(args.data, args.store, car, args.descriptor)
        for mode in args.modes:
            r = run_mode(views, truths, mode, args.flow, args.num_pairs)
            results[mode].append(r)
            print(f"{car} {mode}: {r['edges']} edges, {r['connected']}/{r['videos']} connected, "
                  f"graph PCK@8cm {r['pck_graph'][7]:.2f}, direct PCK@10cm {r['pck_direct'][9]:.2f}, "
                  f"{r['seconds']:.0f} s", flush=True)
    rows, curves = [], {}
    for mode, per_car in results.items():
        w = np.array([max(r["pairs"], 1) for r in per_car], float)
        direct = np.average([r["pck_direct"] for r in per_car], axis=0, weights=w)
        graph = np.average([r["pck_graph"] for r in per_car], axis=0, weights=w)
        curves[f"{mode} direct"], curves[f"{mode} graph"] = direct, graph
        rows.append({"mode": mode, "flow": "-" if mode.startswith("local") else args.flow,
                     "direct@5cm": direct[4], "direct@10cm": direct[9], "graph@5cm": graph[4], "graph@8cm": graph[7],
                     "graph@10cm": graph[9], "edges": sum(r["edges"] for r in per_car),
                     "connected": f"{sum(r['connected'] for r in per_car)}/{sum(r['videos'] for r in per_car)}",
                     "seconds": sum(r["seconds"] for r in per_car)})
    print(format_table(pd.DataFrame(rows), ".2f"))
    if args.plot:
        plot_curves(Path(args.plot), THRESHOLDS_CM, {k: list(v) for k, v in curves.items()},
                    "keypoint transfer: mean PCK", "threshold (cm)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "curves": {k: list(v) for k, v in curves.items()}},
                                              indent=1, default=float))


if __name__ == "__main__":
    main()
