"""Synthetic realism levels side by side with the real sequences (issue 10, item 4).

    .venv/bin/python bench/bench_realism.py                                   # one bench car, clean and real
    .venv/bin/python bench/bench_realism.py --car ford_explorer_5g --levels real --no-align
    .venv/bin/python bench/bench_realism.py --real-json store/bench_real_default.json --json out.json

For every realism level it renders one car model of a preset (default ``bench``'s
``toyota_prius_xw20``: 5 videos, 417 frames) into ``data/bench_realism_<level>`` (another ``--car``:
``data/bench_realism_<level>_<car>``; an existing root is reused), runs ``howto3d run --stages videos pairs
cars`` into ``store/bench_realism_<level>[_<car>]`` (the default settings)
and scores it with the pipeline's own ``eval sfm`` / ``eval align``. Absolute errors in cm do not
compare across scenes of different size, so every level and every real sequence is also reported
scale-free: the median camera-centre error as % of the camera-path extent (largest distance
between two true centres of a video) and the median rotation error in degrees. The real rows are
read from a ``bench/bench_real.py --json`` result (``--real-json``), both ours and pycolmap's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from howto3d.evaluate import evaluate_alignment, evaluate_sfm
from howto3d.tables import format_table
from pipeline.common.data_root import scan_data_root
from pipeline.common.geometry import largest_distance
from pipeline.evaluation.groundtruth import load_ground_truth
from synthetic import REALISM, generate

ROOT = Path(__file__).resolve().parents[1]


def video_extents_m(data_root: Path) -> dict[str, float]:
    """Per video label: the largest distance between two of its true camera centres (metres)."""
    extents = {}
    for video in scan_data_root(data_root):
        gt = load_ground_truth(video.ground_truth)
        extents[video.label] = largest_distance(np.array([f.centre for f in gt.frames.values()]))
    return extents


DEFAULT_CAR = "toyota_prius_xw20"


def run_level(level: str, args: argparse.Namespace) -> dict[str, object]:
    # one data root and store per car (the default car's keep their plain names): an existing root is reused
    name = f"bench_realism_{level}" + ("" if args.car == DEFAULT_CAR else f"_{args.car}")
    data, store = ROOT / "data" / name, ROOT / "store" / name
    t0 = time.perf_counter()
    if not data.is_dir():
        generate(args.preset, args.seed, data, progress=print, cars=[args.car], realism=level)
    t_gen = time.perf_counter() - t0
    stages = ["videos"] if args.no_align else ["videos", "pairs", "cars"]
    cmd = [sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store),
           "--keep-going", "--stages", *stages]
    print("$", " ".join(cmd), flush=True)
    t1 = time.perf_counter()
    subprocess.run(cmd, check=False, cwd=ROOT)
    t_run = time.perf_counter() - t1
    rows, summary = evaluate_sfm(data, store)
    extents = video_extents_m(data)
    rel = [float(r["median_centre_error_cm"]) / 100 / extents[str(r["video"])] * 100 for r in rows
           if np.isfinite(float(r["median_centre_error_cm"]))]
    result: dict[str, object] = {
        "level": level, "generate_s": t_gen, "run_s": t_run, "sfm": summary, "per_video": rows,
        "median_centre_error_pct_extent": float(np.median(rel)) if rel else float("nan"),
        "worst_video_pct_extent": float(np.max(rel)) if rel else float("nan"),
    }
    if not args.no_align:
        result["align"] = evaluate_alignment(data, store)["summary"]
    return result


def real_rows(path: Path) -> list[dict[str, object]]:
    """Per real single sequence of a bench_real result: ours and colmap, % extent and rotation."""
    rows = []
    for seq in json.loads(path.read_text())["sequences"]:
        if seq["split"]:
            continue
        metres = seq["units"] == "cm"
        for side in ("ours", "colmap"):
            r = seq.get(side) or {}
            if "median_err" not in r:
                continue
            # bench_real gives cm for metre-scale ground truth and already % of the extent otherwise
            pct_extent = r["median_err"] / 100 / seq["extent"] * 100 if metres else r["median_err"]
            rows.append({"data": f"real {seq['name']} ({side})", "registered": f"{r['registered']}/{r['frames']}",
                         "median cm": round(r["median_err"], 3) if metres else None,
                         "median % extent": round(pct_extent, 4),
                         "median rot deg": round(r.get("median_rot_deg", float("nan")), 3)})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="bench")
    parser.add_argument("--car", default=DEFAULT_CAR)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--levels", nargs="+", default=list(REALISM), choices=list(REALISM))
    parser.add_argument("--no-align", action="store_true", help="per-video SfM only")
    parser.add_argument("--real-json", type=Path, default=ROOT / "store" / "bench_real_default.json")
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    results = [run_level(level, args) for level in args.levels]
    table = []
    for r in results:
        s = r["sfm"]
        row = {"data": f"synthetic {args.preset}/{args.car} ({r['level']})",
               "registered": f"{s['registered']}/{s['frames']}",
               "median cm": round(s["median_centre_error_cm"], 3),
               "median % extent": round(r["median_centre_error_pct_extent"], 4),
               "median rot deg": round(s["median_rotation_error_deg"], 3),
               "worst video % extent": round(r["worst_video_pct_extent"], 4), "rm": s["removed_by_sanity"]}
        if "align" in r:
            a = r["align"]
            row |= {"graph PCK@8cm": round(a["pck_graph_8cm"], 3), "direct PCK@10cm": round(a["pck_direct_10cm"], 3),
                    "connected": round(a["connected_fraction"], 3)}
        row["run s"] = round(float(r["run_s"]))
        table.append(row)
    if args.real_json.is_file():
        table += real_rows(args.real_json)
    print(format_table(pd.DataFrame(table)))
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "levels": results},
                                        indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
