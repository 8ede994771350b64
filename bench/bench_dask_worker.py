"""torch's passes over one video's frames on a Dask worker as Dask's nanny starts it, and after the step's fix.

    .venv/bin/python bench/bench_dask_worker.py                      # 30 frames of 960x540, 3 rounds
    .venv/bin/python bench/bench_dask_worker.py --frames 60 --repeat 5 --json store/bench_dask_worker.json

Dask's nanny starts every worker with ``MALLOC_TRIM_THRESHOLD_=65536``, which turns glibc's large allocations into a
fresh mapping each (``resources.dask_executor.undo_dask_malloc_trim``, which every step on Dask calls first). This
runs the two torch passes of a video's chain, the global descriptor network and XFeat's local features (one torch
thread, as the steps run them), on seeded random frames in three places, round by round in one invocation: this
process; worker A of a local two-worker cluster, left as the nanny started it; and worker B, after the fix.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def torch_passes(frames: int, fix: bool = False) -> dict[str, float | bool]:
    """Seconds of the descriptor and XFeat passes over ``frames`` seeded random 960x540 frames, here."""
    import numpy as np
    import torch

    from pipeline.alignment.global_descriptors import create_global_descriptor, describe_images
    from pipeline.reconstruction.local_features import create_extractor
    from resources.dask_executor import undo_dask_malloc_trim

    undone = undo_dask_malloc_trim() if fix else False
    torch.set_num_threads(1)
    images = list(np.random.default_rng(0).integers(0, 256, (frames, 540, 960, 3), dtype=np.uint8))
    descriptor, extractor = create_global_descriptor("gem_xfeat"), create_extractor("xfeat", max_keypoints=2048)
    t0 = time.perf_counter()
    describe_images(images, descriptor)
    t1 = time.perf_counter()
    for image in images:
        extractor.extract(image)
    t2 = time.perf_counter()
    # the environment the process started with, which glibc read (a LocalCluster's nannies set the variable here too)
    started_with = Path("/proc/self/environ").read_bytes().split(b"\0")
    return {"descriptors_s": t1 - t0, "xfeat_s": t2 - t1,
            "trim_variable": any(v.startswith(b"MALLOC_TRIM_THRESHOLD_=") for v in started_with), "undone": undone}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from dask.distributed import Client

    from resources.dask_executor import local_cluster

    rows: dict[str, list[dict]] = {"this process": [], "Dask worker as started": [], "Dask worker after the fix": []}
    # without the preload (howto3d.dask_worker), which would undo the nanny's variable before worker A's passes
    with local_cluster(2, preload=False) as cluster, Client(cluster) as client:
        worker_a, worker_b = sorted(client.scheduler_info()["workers"])
        for _ in range(args.repeat):
            rows["this process"].append(torch_passes(args.frames))
            for name, worker, fix in (("Dask worker as started", worker_a, False),
                                      ("Dask worker after the fix", worker_b, True)):
                rows[name].append(client.submit(torch_passes, args.frames, fix, workers=[worker], pure=False).result())
    print(f"{args.frames} frames of 960x540, one torch thread, {args.repeat} rounds (median s)")
    print(f"{'where':28s} {'MALLOC_TRIM_THRESHOLD_ at start':>31s} {'descriptors s':>14s} {'xfeat s':>8s} "
          f"{'vs here':>8s}")
    here = statistics.median(r["descriptors_s"] + r["xfeat_s"] for r in rows["this process"])
    summary = {}
    for name, runs in rows.items():
        desc, xfeat = (statistics.median(r[k] for r in runs) for k in ("descriptors_s", "xfeat_s"))
        summary[name] = {"descriptors_s": desc, "xfeat_s": xfeat, "ratio": (desc + xfeat) / here, "runs": runs}
        print(f"{name:28s} {'set' if runs[0]['trim_variable'] else 'unset':>31s} {desc:14.2f} {xfeat:8.2f} "
              f"{(desc + xfeat) / here:8.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"frames": args.frames, "sides": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
