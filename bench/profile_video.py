"""Where one video's reconstruction spends its time (issue 12, item 1): ``howto3d run --stages videos`` of a
single video under cProfile, one worker, reported per pipeline step and per hot spot inside the steps.

    .venv/bin/python bench/profile_video.py                                  # data/demo's first video
    .venv/bin/python bench/profile_video.py --data data/demo --video ford_focus_mk3/v02_oil_level --json out.json

The video is linked into a data root of its own and reconstructed into a fresh store with the default settings
(``--num-frames`` to change the frame count), in this process, so cProfile sees every step. The table gives each
function's cumulative seconds and its share of the whole command; ``other`` is what none of the listed
functions covers (Dagster's run and event bookkeeping, imports, the store's writes). cProfile adds overhead to
Python-heavy code, so the Python rows are upper bounds; the native ones (COLMAP, torch) are not inflated.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import tempfile
import time
from pathlib import Path

from howto3d.runner import run_pipeline
from howto3d.tables import print_rows
from pipeline.common.data_root import link_video, scan_data_root
from pipeline.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
# (step, hot spot, module file, function): cumulative time of the first function of that name in that file
SPOTS = [
    ("frames", "decode + sharpness sampling", "reconstruction/frames.py", "sample_frames"),
    ("local_features", "XFeat / SIFT / ... per frame", "reconstruction/local_features.py", "extract"),
    ("feature_matches", "matching the selected pairs", "reconstruction/matching.py", "match_pairs"),
    ("sfm_model", "whole step", "reconstruction/sfm.py", "reconstruct_video"),
    ("sfm_model", "database of keypoints and matches", "reconstruction/sfm.py", "build_database"),
    ("sfm_model", "two-view verification (COLMAP)", "", "verify_matches"),
    ("sfm_model", "incremental mapping (COLMAP)", "", "incremental_mapping"),
    ("sfm_model", "model sanity check", "reconstruction/sfm.py", "_sane"),
    ("global_descriptors", "GeM over the frames", "alignment/global_descriptors.py", "describe_images"),
    ("training_points", "supervision + back-projection", "grounding/training_pairs.py", "video_training_points"),
    ("(all)", "pictures for the asset metadata", "common/pictures.py", "png_markdown"),
    ("(all)", "store writes", "common/artifacts.py", "save_artifact"),
]


def _cumulative(stats: pstats.Stats, path_part: str, function: str) -> float:
    """The function's cumulative seconds; native functions (``path_part`` empty) are matched inside cProfile's
    ``<built-in method pycolmap._core.verify_matches>`` names."""
    times = [v[3] for (file, _line, name), v in stats.stats.items()  # type: ignore[attr-defined]
             if (name == function and path_part and path_part in file)
             or (not path_part and name.endswith(f".{function}>"))]
    return max(times, default=0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT / "data" / "demo")
    parser.add_argument("--video", help="car/video (default: the data root's first video)")
    parser.add_argument("--num-frames", type=int)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    videos = scan_data_root(args.data)
    video = next(v for v in videos if args.video in (None, v.label))
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data" / video.car_model
        link_video(video.path, data)
        settings = Settings(str(data.parent), str(Path(tmp) / "store"), workers=1)
        if args.num_frames:
            settings = dataclasses.replace(settings, num_frames=args.num_frames)
        profile = cProfile.Profile()
        t0 = time.perf_counter()
        profile.enable()
        outcomes = run_pipeline(settings, out=lambda _s: None, stages=("videos",))
        profile.disable()
        wall = time.perf_counter() - t0
    assert outcomes and all(o.success for o in outcomes), [o.failures for o in outcomes]
    stats = pstats.Stats(profile)
    rows = [{"step": step, "hot spot": spot, "s": round(_cumulative(stats, part, fn), 2)}
            for step, spot, part, fn in SPOTS]
    steps = sum(r["s"] for r in rows if r["hot spot"] == "whole step" or r["step"] not in ("sfm_model", "(all)"))
    rows.append({"step": "(other)", "hot spot": "run bookkeeping, imports, planning", "s": round(wall - steps, 2)})
    rows.append({"step": "(total)", "hot spot": f"{video.label}, {settings.num_frames} frames", "s": round(wall, 2)})
    for row in rows:
        row["share"] = f"{row['s'] / wall:.0%}"
    print_rows(rows, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
