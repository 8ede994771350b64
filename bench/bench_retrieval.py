"""Benchmark cross-video frame-pair retrieval (paper section 3.2) on a synthetic data root with ground truth.

For each global-descriptor backend and every pair of videos of a car, the ``N_M`` (default 20) best frame pairs
are retrieved with :func:`pipeline.alignment.frame_pairs.top_frame_pairs` and scored against the ground-truth overlap of
their frames. The table gives, per backend (and retrieval variant): milliseconds per image, the precision of the
returned pairs (overlap >= 0.3), their mean overlap, and two references: random pairs (the expectation over all
pairs of the two videos) and the oracle (the ``N_M`` truly most-overlapping pairs under the same per-frame cap).

Overlap of a pair (symmetric): the mean of the two directional overlaps ``A -> B`` and ``B -> A`` (the one that is
defined if only one is).

- With ``--store`` (``STORE/artifacts/<car>/sfm_model/<video>/`` and ``.../frames/<video>/`` as ``howto3d run``
  writes them): directional overlap = :func:`pipeline.alignment.frame_pairs.pair_overlap`, i.e. the 3D points that
  frame A
  observes in A's own SfM model, mapped to the world by a Sim(3) fitted on A's camera centres, that project into
  frame B's true camera. The frames are the store's sampled frames.
- Without a store (or for videos the store lacks): frames are sampled from the videos here (``--num-frames``,
  uniform in time) and the scene is approximated by a horizontal plane at the median height of the ground-truth
  keypoints (the synthetic world is z-up): :func:`pipeline.alignment.frame_pairs.plane_overlap`, each camera's pixel
  lattice
  cast onto that plane and projected into the other camera.

Usage::

    python bench/bench_retrieval.py --data /tmp/h3_tiny [--store /tmp/h3_store] [--backends gem_xfeat gem_aliked]
        [--num-pairs 20] [--max-per-frame 3] [--threshold 0.3] [--num-frames 30] [--threads 1]

Variants: ``plain`` (raw cosine), ``centred`` (the default of ``top_frame_pairs``: the mean descriptor of both
videos removed first), ``smoothed`` (:func:`pipeline.alignment.frame_pairs.temporal_smoothing`, radius 1) and both.
Precision and mean overlap are averaged over video pairs; pairs with undefined overlap are left out.
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.alignment.frame_pairs import temporal_smoothing, top_frame_pairs
from pipeline.alignment.global_descriptors import (
    available_global_descriptors,
    create_global_descriptor,
    describe_images,
)
from pipeline.common.data_root import VideoSource, scan_data_root
from pipeline.common.store import FRAMES, SFM_MODEL, Store
from pipeline.evaluation.groundtruth import GroundTruth, load_ground_truth
from pipeline.evaluation.retrieval import (
    model_to_truth,
    observed_points,
    plane_points,
    points_overlap,
    retrieval_precision,
)
from pipeline.reconstruction.frames import FrameSamplingConfig, FrameSet, sample_frames

VARIANTS = ("plain", "centred", "smoothed", "centred+smoothed")


@dataclass
class Video:
    """One video's frames, ground truth and (optionally) the world points each frame sees."""

    source: VideoSource
    frames: FrameSet
    gt: GroundTruth
    points: list[np.ndarray]  # per frame: (M, 3) world points used for the directional overlap
    from_store: bool


def _load_video(source: VideoSource, store: Path | None, num_frames: int) -> Video | None:
    """Frames + ground truth + per-frame world points (SfM points through a Sim(3), or plane points)."""
    if source.ground_truth is None:
        return None
    gt = load_ground_truth(source.ground_truth)
    frames = None
    points: list[np.ndarray] | None = None
    if store is not None:
        artifacts = Store(store)
        if artifacts.has(source.car_key, FRAMES, source.video_key) and artifacts.has(
                source.car_key, SFM_MODEL, source.video_key):
            frames = artifacts.load(source.car_key, FRAMES, source.video_key)
            model = artifacts.load(source.car_key, SFM_MODEL, source.video_key)
            sim = model_to_truth(model, gt)
            if sim is not None:
                points = [sim.apply(observed_points(model, n)) if n in gt.frames else np.zeros((0, 3))
                          for n in frames.names]
    from_store = points is not None
    if frames is None:
        frames = sample_frames(source, FrameSamplingConfig(num_frames=num_frames, strategy="uniform"))
    if points is None:
        height = float(np.median(np.array(list(gt.keypoints.values()))[:, 2])) if gt.keypoints else 0.0
        points = [plane_points(gt.frames[n], (0.0, 0.0, 1.0), height) if n in gt.frames else np.zeros((0, 3))
                  for n in frames.names]
    return Video(source, frames, gt, points, from_store)


def overlap_matrix(a: Video, b: Video) -> np.ndarray:
    """``(N_A, N_B)`` symmetric ground-truth overlaps (NaN where undefined both ways)."""
    out = np.full((len(a.frames), len(b.frames)), np.nan)
    for i, name_a in enumerate(a.frames.names):
        for j, name_b in enumerate(b.frames.names):
            fa, fb = a.gt.frames.get(name_a), b.gt.frames.get(name_b)
            if fa is None or fb is None:
                continue
            ab = points_overlap(a.points[i], fb) if len(a.points[i]) else np.nan
            ba = points_overlap(b.points[j], fa) if len(b.points[j]) else np.nan
            vals = [v for v in (ab, ba) if np.isfinite(v)]
            if vals:
                out[i, j] = float(np.mean(vals))
    return out


def oracle_pairs(overlap: np.ndarray, num_pairs: int, max_per_frame: int | None) -> np.ndarray:
    """The truly best pairs under the same selection rule (greedy, per-frame cap): ``(K, 2)``."""
    scores = np.nan_to_num(overlap, nan=-1.0)
    order = np.lexsort((np.arange(scores.size), -scores.ravel()))
    used_a = np.zeros(scores.shape[0], int)
    used_b = np.zeros(scores.shape[1], int)
    picked = []
    for i, j in zip(*np.unravel_index(order, scores.shape), strict=True):
        if max_per_frame is None or (used_a[i] < max_per_frame and used_b[j] < max_per_frame):
            used_a[i] += 1
            used_b[j] += 1
            picked.append((i, j))
            if len(picked) == num_pairs:
                break
    return np.array(picked, int).reshape(-1, 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="synthetic data root (OUT/<car>/<video>.*)")
    parser.add_argument("--store", type=Path, default=None, help="store with per-video frames and SfM models")
    parser.add_argument("--backends", nargs="+", default=["gem_xfeat", "gem_aliked", "tiny_image"],
                        choices=available_global_descriptors())
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--num-pairs", type=int, default=20, help="N_M")
    parser.add_argument("--max-per-frame", type=int, default=3, help="per-frame cap (0: none)")
    parser.add_argument("--threshold", type=float, default=0.3, help="overlap from which a pair is correct")
    parser.add_argument("--num-frames", type=int, default=30, help="frames per video when there is no store")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on a shared 2-core CPU)")
    parser.add_argument("--car", default=None, help="only this car model")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    cap = args.max_per_frame or None
    cars: dict[str, list[Video]] = defaultdict(list)
    for source in scan_data_root(args.data, car=args.car):
        video = _load_video(source, args.store, args.num_frames)
        if video is not None:
            cars[source.car_key].append(video)
    video_pairs = [(car, a, b) for car, vids in sorted(cars.items()) for a, b in itertools.combinations(vids, 2)]
    if not video_pairs:
        raise SystemExit(f"no car in {args.data} has two videos with ground truth")
    n_store = sum(v.from_store for vids in cars.values() for v in vids)
    n_videos = sum(len(v) for v in cars.values())
    print(f"{len(cars)} car(s), {n_videos} videos ({n_store} with SfM-point overlap, {n_videos - n_store} with "
          f"plane-proxy overlap), {len(video_pairs)} video pairs; N_M={args.num_pairs}, cap={cap}, "
          f"overlap threshold {args.threshold}")
    overlaps = {(a.source.label, b.source.label): overlap_matrix(a, b) for _, a, b in video_pairs}

    rows = []
    rand_prec = [retrieval_precision(m.ravel(), args.threshold) for m in overlaps.values()]
    rand_mean = [float(np.nanmean(m)) if np.isfinite(m).any() else np.nan for m in overlaps.values()]
    orc = [m[p[:, 0], p[:, 1]] for m in overlaps.values() for p in [oracle_pairs(m, args.num_pairs, cap)]]
    rows.append(("random (expected)", "-", "-", np.nanmean(rand_prec), np.nanmean(rand_mean)))
    rows.append(("oracle (true top N_M)", "-", "-", np.nanmean([retrieval_precision(o, args.threshold) for o in orc]),
                 np.nanmean([np.nanmean(o) for o in orc])))
    for backend in args.backends:
        descriptor = create_global_descriptor(backend)
        descriptor.describe(cars[video_pairs[0][0]][0].frames.images[0])  # warm-up
        desc: dict[str, np.ndarray] = {}
        total_images, start = 0, time.perf_counter()
        for vids in cars.values():
            for v in vids:
                desc[v.source.label] = describe_images(v.frames.images, descriptor)
                total_images += len(v.frames)
        ms = 1000.0 * (time.perf_counter() - start) / max(total_images, 1)
        for variant in args.variants:
            precisions, means = [], []
            for _, a, b in video_pairs:
                da, db = desc[a.source.label], desc[b.source.label]
                if "smoothed" in variant:
                    da, db = temporal_smoothing(da), temporal_smoothing(db)
                pairs, _ = top_frame_pairs(da, db, args.num_pairs, cap, centre="centred" in variant)
                values = overlaps[(a.source.label, b.source.label)][pairs[:, 0], pairs[:, 1]]
                precisions.append(retrieval_precision(values, args.threshold))
                means.append(float(np.nanmean(values)) if np.isfinite(values).any() else np.nan)
            rows.append((backend, variant, f"{ms:.0f}", np.nanmean(precisions), np.nanmean(means)))

    print(f"\n| backend | variant | ms/image | precision (overlap>={args.threshold}) | mean overlap |")
    print("|---|---|---|---|---|")
    for name, variant, ms, prec, mean in rows:
        print(f"| {name} | {variant} | {ms} | {prec:.3f} | {mean:.3f} |")
    print("\nground truth per video pair:")
    for (la, lb), m in overlaps.items():
        print(f"  {la} x {lb}: {m.shape[0]}x{m.shape[1]} frames, {np.mean(np.nan_to_num(m) >= args.threshold):.2f} "
              f"of all pairs overlap >= {args.threshold}")


if __name__ == "__main__":
    main()
