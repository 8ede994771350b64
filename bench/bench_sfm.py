"""Per-video SfM benchmark: feature backends side by side on one data root.

    python bench/bench_sfm.py --data data/bench --backends xfeat sift aliked --num-frames 40

For each backend the per-video stage of the pipeline runs into its own store
(``--store-prefix``_<backend>), then ``eval sfm`` scores it against ground truth. Prints one
table row per backend (pooled over all videos) and, with ``--per-video``, every video.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import pandas as pd

from howto3d.evaluate import evaluate_sfm
from howto3d.runner import run_pipeline
from howto3d.tables import format_table
from pipeline.settings import Settings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--backends", nargs="+", default=["xfeat", "sift", "aliked"])
    ap.add_argument("--num-frames", type=int, default=40)
    ap.add_argument("--car", default=None)
    ap.add_argument("--store-prefix", default="/tmp/howto3d_bench_sfm")
    ap.add_argument("--per-video", action="store_true")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    rows, per_video = [], []
    for backend in args.backends:
        store = Path(f"{args.store_prefix}_{backend}")
        shutil.rmtree(store, ignore_errors=True)  # timings must include every step
        config = Settings(data_root=args.data, store_root=str(store), features=backend,
                               num_frames=args.num_frames)
        t0 = time.perf_counter()
        outcomes = run_pipeline(config, car=args.car, out=lambda _s: None, stages=("videos",))
        wall = time.perf_counter() - t0
        videos, summary = evaluate_sfm(args.data, store, car=args.car)
        rows.append({"backend": backend, **summary, "failed_runs": sum(not o.success for o in outcomes),
                     "wall_s": wall, "s_per_video": wall / max(len(outcomes), 1)})
        per_video += [{"backend": backend, **v} for v in videos]
        print(f"{backend}: done in {wall:.0f} s", flush=True)
    print(format_table(pd.DataFrame(rows)))
    if args.per_video:
        print(format_table(pd.DataFrame(per_video).drop(columns=["note"], errors="ignore")))
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "videos": per_video}, indent=1, default=float))


if __name__ == "__main__":
    main()
