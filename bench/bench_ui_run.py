"""One video's chain launched as the UI launches it: ``dagster asset materialize`` on the code location, whose
multiprocess executor runs every step in a process of its own (issue 12: what a UI user waits for).

    .venv/bin/python bench/bench_ui_run.py                                   # data/demo's first video, 30 frames
    git worktree add /tmp/base HEAD~1
    .venv/bin/python bench/bench_ui_run.py --against /tmp/base --repeat 3     # interleaved with other code

The video is first run with ``howto3d run --stages videos`` into a reference store (which registers its partition
and records the settings, ``--workers 2`` so that the code location's executor has two processes); each measured
run copies that store and materialises every per-video asset of the partition again with the Dagster CLI, as a
UI launch of that partition does. Reported per run: its wall time, Dagster's step durations and the median
camera-centre error of ``eval sfm`` on the copy. ``--against CHECKOUT`` runs each repeat with that checkout's code
first (its folder first on PYTHONPATH and the working directory, as ``bench_video.py --against`` does).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
from bench_throughput import step_seconds  # this folder: the script's own
from bench_video import checkout_env

from howto3d.evaluate import evaluate_sfm
from howto3d.runner import store_instance
from howto3d.tables import format_table
from pipeline.common.data_root import link_video, scan_data_root
from pipeline.common.store import VIDEO_ASSETS, Store

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def reference_store(source: Path, work: Path, num_frames: int) -> tuple[Path, Path, str]:
    """A data root of the one video, and a store of its finished chain: (data, store, partition key)."""
    video = scan_data_root(source)[0]
    data, store = work / "data", work / "reference"
    shutil.rmtree(work, ignore_errors=True)
    link_video(video.path, data / video.car_model)
    subprocess.run([str(BIN / "howto3d"), "run", "--data", str(data), "--store", str(store), "--stages", "videos",
                    "--workers", "2", "--num-frames", str(num_frames)], check=True, stdout=subprocess.DEVNULL)
    return data, store, f"{video.car_key}/{video.video_key}"


def ui_run(data: Path, reference: Path, store: Path, partition: str, code: Path | None) -> dict[str, object]:
    shutil.rmtree(store, ignore_errors=True)
    shutil.copytree(reference, store)
    env = {**(checkout_env(code) if code else os.environ), "DAGSTER_HOME": str(Store(store).dagster_home),
           "HOWTO3D_STORE": str(store), "HOWTO3D_DATA": str(data)}
    cmd = [str(BIN / "dagster"), "asset", "materialize", "-m", "assets.location", "--select", ",".join(VIDEO_ASSETS),
           "--partition", partition]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=code or ROOT, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    _, summary = evaluate_sfm(data, store)
    [newest] = store_instance(store).get_runs(limit=1)
    steps = {step: round(sum(s), 2) for step, s in step_seconds(store, [newest.run_id]).items()}
    return {"code": str(code or "this"), "wall_s": round(wall, 1), **steps,
            "median_centre_error_cm": round(summary["median_centre_error_cm"], 4)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT / "data" / "demo", help="its first video is run")
    parser.add_argument("--num-frames", type=int, default=30)
    parser.add_argument("--against", type=Path, metavar="CHECKOUT")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--work", type=Path, default=ROOT / "store" / "bench_ui_run", help="wiped first")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    data, reference, partition = reference_store(args.data, args.work, args.num_frames)
    rows = []
    for _ in range(args.repeat):
        for code in ([args.against.resolve()] if args.against else []) + [None]:
            rows.append(ui_run(data, reference, args.work / "run", partition, code))
            print(rows[-1], flush=True)
    print(format_table(pd.DataFrame(rows)))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
