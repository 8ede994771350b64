"""Two kernels of a lone video's chain before and after session 34, side by side: the matching and XFeat's peaks.

    .venv/bin/python bench/bench_kernels.py --reps 3

On the demo video ``honda_civic_8g/v01_battery`` (30 frames, the data root of ``bench_spans.py``) at the default
settings:

- **matching**: the mutual nearest neighbours of the video's sequential and retrieved pairs, as session 33 ran them
  (one pair at a time on torch's two threads, score blocks of 1024 rows) and as they run now (a pair on each core
  with one torch thread, blocks of 256 rows), and one pair at a time on one torch thread (a worker's share in a run
  of several videos) with either block;
- **XFeat**: the local features of every frame on one torch thread with XFeat's own non-maximum suppression (a
  5 x 5 max pooling) and with ``local_maxima`` (the same window maximum along x, then y).

Each variant's output is compared with the first's (``identical``). Seconds are medians over ``--reps``
interleaved repetitions.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from howto3d.tables import format_table

ROOT = Path(__file__).resolve().parents[1]


def matching_variants(features: list[Any], pairs: list[tuple[int, int]]) -> dict[str, Callable[[], Any]]:
    from pipeline.reconstruction.matching import MNNMatcher, match_pairs
    from resources.models import torch_threads

    def run(torch_count: int, pair_threads: int, chunk: int) -> Callable[[], Any]:
        def go() -> Any:
            with torch_threads(torch_count):
                return match_pairs(features, MNNMatcher(chunk_size=chunk), pairs, threads=pair_threads)
        return go

    return {"session 33: a pair at a time, 2 torch threads, 1024 rows": run(2, 1, 1024),
            "now: a pair on each core, 1 torch thread each, 256 rows": run(1, 2, 256),
            "a worker's share: a pair at a time, 1 torch thread, 1024 rows": run(1, 1, 1024),
            "a worker's share: a pair at a time, 1 torch thread, 256 rows": run(1, 1, 256)}


def xfeat_variants(images: list[np.ndarray]) -> dict[str, Callable[[], Any]]:
    import pipeline.reconstruction.local_features as lf
    from resources.models import torch_threads

    extractor = lf.create_extractor("xfeat")
    ours = lf.local_maxima

    def xfeats_nms(heatmap: Any, threshold: float, kernel_size: int = 5) -> Any:
        return extractor._model.NMS(heatmap[None, None], threshold=threshold, kernel_size=kernel_size)[0]  # type: ignore[attr-defined]

    def run(peaks: Callable[..., Any]) -> Callable[[], Any]:
        def go() -> Any:
            lf.local_maxima = peaks  # the extractor looks it up at each call
            try:
                with torch_threads(1):
                    return [extractor.extract(image) for image in images]
            finally:
                lf.local_maxima = ours
        return go

    return {"XFeat's NMS (5 x 5 max pooling)": run(xfeats_nms), "local_maxima (along x, then y)": run(ours)}


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a)
    return all(np.array_equal(x.keypoints, y.keypoints) and np.array_equal(x.descriptors, y.descriptors)
               and np.array_equal(x.scores, y.scores) for x, y in zip(a, b, strict=True))


def measure(variants: dict[str, Callable[[], Any]], reps: int, per: int, unit: str) -> pd.DataFrame:
    for run in variants.values():  # warm: lazy imports, the network's first call
        run()
    seconds: dict[str, list[float]] = {name: [] for name in variants}
    outputs: dict[str, Any] = {}
    for _ in range(reps):
        for name, run in variants.items():
            t0 = time.perf_counter()
            outputs[name] = run()
            seconds[name].append(time.perf_counter() - t0)
    first = next(iter(variants))
    base = statistics.median(seconds[first])
    return pd.DataFrame([{"variant": name, "s": round(statistics.median(s), 3),
                          f"ms per {unit}": round(1000 * statistics.median(s) / per, 2),
                          "ratio": round(statistics.median(s) / base, 2),
                          "identical": same(outputs[first], outputs[name])} for name, s in seconds.items()])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--demo", type=Path, default=ROOT / "data" / "demo", help="demo data root (built if missing)")
    args = ap.parse_args()
    import bench_floor as floor  # this folder: the script's own
    import bench_video as video
    with tempfile.TemporaryDirectory() as tmp:
        data = video.one_video_root(video.demo_root(args.demo.resolve()), Path(tmp) / "data")
        frames, features, pairs = floor.video_inputs(data)
    print(f"{len(frames.images)} frames, {len(pairs)} pairs\n")
    print(format_table(measure(matching_variants(features, pairs), args.reps, len(pairs), "pair")))
    print()
    print(format_table(measure(xfeat_variants(frames.images), args.reps, len(frames.images), "frame")))


if __name__ == "__main__":
    main()
