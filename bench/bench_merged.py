"""The merged model's joint refinement at several Ceres iteration counts: its time and its cameras against the truth.

    .venv/bin/python bench/bench_merged.py --case data/demo store/demo --iterations 20 10
    .venv/bin/python bench/bench_merged.py --case data/bench_real STORE/ours --splits --iterations 20 10

Each ``--case DATA STORE`` is a data root with ground truth and a store that holds its per-video models, 3D-3D
matches, edges and alignment graph (any ``howto3d run`` of it). For every car model of the case, the merged model is
refined from those stored artifacts (``pipeline.alignment.joint_refinement.refine_merged``) once per iteration count,
in this process, one after the other, and scored as ``howto3d eval align`` scores the merged model
(``merged_camera_errors``: one robust Sim(3) of all its cameras onto the truth; median and 90th percentile, cm, or
the truth's own unit x 100). ``--splits``: the case is ``bench_real.py``'s data root, and its two-part splits are
also scored as that benchmark does: the second part's cameras after a fit on the reference part, and after one fit
on both parts (cm for fountain, % of the camera path for fox).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from types import ModuleType

import pandas as pd
from bench_video import load_bench_real  # this folder: the script's own

from howto3d.tables import format_table
from pipeline.alignment.joint_refinement import RefinementConfig, graph_tracks, refine_merged
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import ALIGNMENT_GRAPH, MATCHES_3D, SFM_MODEL, SIMILARITY_EDGE, Store, pair_key
from pipeline.evaluation.align import merged_camera_errors
from pipeline.evaluation.groundtruth import load_ground_truth


def stored_inputs(store: Store, car: str, videos: list[str]) -> tuple[object, dict, dict]:
    """(alignment graph, models, cross-video tracks) of one car, read from the store."""
    graph = store.load(car, ALIGNMENT_GRAPH).graph
    models = {v: m.reconstruction for v in videos if (m := store.load_if_present(car, SFM_MODEL, v)) is not None}
    matches, edges = {}, {}
    for edge in graph.edges:  # an edge's source and target are its pair partition's, in order
        key = pair_key(edge.source, edge.target)
        if (found := store.load_if_present(car, MATCHES_3D, key)) is not None:
            matches[key], edges[key] = found, store.load(car, SIMILARITY_EDGE, key)
    return graph, models, graph_tracks([(e.source, e.target) for e in graph.edges], matches, edges, models)


def bench_car(data: Path, store: Store, car: str, iterations: list[int], splits: ModuleType | None) -> list[dict]:
    sources = [v for v in scan_data_root(data, car=car) if v.ground_truth is not None]
    graph, models, tracks = stored_inputs(store, car, [v.video_key for v in sources])
    truths = {v.video_key: load_ground_truth(v.ground_truth) for v in sources}
    split_videos = splits.car_videos(data / car) if splits else []
    rows = []
    for n in iterations:
        t0 = time.perf_counter()
        rec, report = refine_merged(models, graph.to_reference, graph.reference or "", tracks,
                                    RefinementConfig(max_iterations=n))
        seconds = time.perf_counter() - t0
        errors = merged_camera_errors(rec, truths)
        row = {"car": car, "iterations": n, "seconds": round(seconds, 2), "refinement": report.reason or "done",
               "cross_tracks": report.cross_tracks, "median_cm": errors["merged_camera_error_cm"],
               "p90_cm": errors["merged_camera_error_p90_cm"]}
        if split_videos:
            units = splits.Units(split_videos[0].units, splits.path_extent(split_videos))
            poses = splits.reconstruction_poses(rec, lambda name: tuple(name.split("/", 1)))
            row["B_on_reference"] = splits.score_split(poses, split_videos, graph.reference, units)["median_err"]
            row["B_one_fit"] = splits.score_split_joint(poses, split_videos, graph.reference, units)["median_err"]
        rows.append(row)
        print(f"  {car}: {n} iterations, {seconds:.1f} s, median {row['median_cm']:.4g}", file=sys.stderr)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", nargs=2, action="append", metavar=("DATA", "STORE"), required=True)
    ap.add_argument("--iterations", nargs="+", type=int, default=[20, 10])
    ap.add_argument("--splits", action="store_true", help="score bench_real.py's splits as that benchmark does")
    args = ap.parse_args()
    splits = load_bench_real() if args.splits else None
    rows = []
    for data, store_root in args.case:
        store = Store(store_root)
        cars = sorted({v.car_key for v in scan_data_root(data)})
        for car in cars:
            if splits and car not in splits.SPLITS:
                continue
            if store.load_if_present(car, ALIGNMENT_GRAPH) is None:
                print(f"  {car}: no alignment graph in {store_root}, skipped", file=sys.stderr)
                continue
            rows += bench_car(Path(data), store, car, args.iterations, splits)
    print(format_table(pd.DataFrame(rows)))


if __name__ == "__main__":
    main()
