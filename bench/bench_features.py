"""Benchmark the local feature backends (and matchers) on fountain-P11.

Per backend: extraction time per image at 640x480 and 960x540, keypoint count, and on fountain pairs (0-1, 4-5
and the wider 0-2, at 768x512) the number of MNN matches and the fraction of them within 2 px (Sampson distance)
of the ground-truth epipolar geometry. ``--lightglue`` adds LightGlue rows for the backends that have offline
weights.

Usage: ``python bench/bench_features.py [--backends sift xfeat aliked disk] [--threads 2] [--lightglue]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.reconstruction.local_features import Features, available_backends, create_extractor
from pipeline.reconstruction.matching import create_matcher, fundamental_from_poses, sampson_distance

FOUNTAIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "fountain-P11"
PAIR_SIZE = (768, 512)
PAIRS = [(0, 1), (4, 5), (0, 2)]
TIMING_SIZES = [(640, 480), (960, 540)]


def load_image(index: int, size: tuple[int, int]) -> np.ndarray:
    """fountain-P11 image ``index`` resized to ``size`` (width, height), (H, W, 3) uint8 RGB."""
    image = cv2.cvtColor(cv2.imread(str(FOUNTAIN / "images" / f"{index:04d}.jpg")), cv2.COLOR_BGR2RGB)
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def load_camera(index: int, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K scaled by ``scale`` (COLMAP convention), R and t world->camera, from the camera file."""
    values = np.array((FOUNTAIN / "cameras" / f"{index:04d}.jpg.camera").read_text().split(), float)
    K = values[:9].reshape(3, 3).copy()
    K[:2] *= scale
    R_c2w, C = values[12:21].reshape(3, 3), values[21:24]
    return K, R_c2w.T, -R_c2w.T @ C


def inlier_fraction(a: Features, b: Features, i: int, j: int, matches: np.ndarray, scale: float) -> float:
    """Fraction of ``matches`` whose Sampson distance to the GT epipolar geometry is below 2 px."""
    if len(matches) == 0:
        return 0.0
    F = fundamental_from_poses(*load_camera(i, scale), *load_camera(j, scale))
    dist = sampson_distance(F, a.keypoints[matches[:, 0]], b.keypoints[matches[:, 1]])
    return float(np.mean(dist < 2.0))


def time_extraction(extractor: object, image: np.ndarray, repeats: int) -> tuple[float, int]:
    """Median seconds per ``extract`` call (after one warm-up) and the keypoint count."""
    features = extractor.extract(image)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        features = extractor.extract(image)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), len(features)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=available_backends())
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--max-keypoints", type=int, default=None)
    parser.add_argument("--lightglue", action="store_true", help="also run LightGlue where weights ship")
    args = parser.parse_args()
    if not FOUNTAIN.is_dir():
        raise SystemExit(f"fountain-P11 not found at {FOUNTAIN}")

    import torch

    torch.set_num_threads(args.threads)
    scale = PAIR_SIZE[0] / 1536.0
    timing_image = 4
    needed = sorted({k for pair in PAIRS for k in pair})
    pair_images = {k: load_image(k, PAIR_SIZE) for k in needed}

    header = ["backend", "load s"] + [f"s/img {w}x{h}" for w, h in TIMING_SIZES] + ["kpts 640x480"]
    header += [f"{i}-{j} MNN (inl)" for i, j in PAIRS]
    rows: list[list[str]] = []
    lg_rows: list[list[str]] = []
    for name in args.backends:
        start = time.perf_counter()
        extractor = create_extractor(name, max_keypoints=args.max_keypoints)
        load_s = time.perf_counter() - start
        row = [name, f"{load_s:.2f}"]
        counts = []
        for size in TIMING_SIZES:
            seconds, count = time_extraction(extractor, load_image(timing_image, size), args.repeats)
            row.append(f"{seconds:.3f}")
            counts.append(count)
        row.append(str(counts[0]))
        feats = {k: extractor.extract(im) for k, im in pair_images.items()}
        mnn = create_matcher("mnn", name)
        for i, j in PAIRS:
            start = time.perf_counter()
            matches = mnn.match(feats[i], feats[j])
            match_s = time.perf_counter() - start
            frac = inlier_fraction(feats[i], feats[j], i, j, matches, scale)
            row.append(f"{len(matches)} ({frac:.3f}) {match_s * 1000:.0f}ms")
        rows.append(row)
        print(" | ".join(row), flush=True)
        if args.lightglue:
            try:
                lightglue = create_matcher("lightglue", name)
            except ValueError as err:
                print(f"  lightglue: {err}", flush=True)
                continue
            lg_row = [f"{name}+lightglue", f"{len(feats[0])}/{len(feats[1])}"]
            for i, j in PAIRS:
                start = time.perf_counter()
                matches = lightglue.match(feats[i], feats[j])
                match_s = time.perf_counter() - start
                frac = inlier_fraction(feats[i], feats[j], i, j, matches, scale)
                lg_row.append(f"{len(matches)} ({frac:.3f}) {match_s:.1f}s")
            lg_rows.append(lg_row)
            print(" | ".join(lg_row), flush=True)

    print()
    print(f"torch threads {args.threads}; pairs at {PAIR_SIZE[0]}x{PAIR_SIZE[1]}; cell: matches (GT inlier frac) time")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    if lg_rows:
        print()
        print("| matcher | kpts img0/img1 | " + " | ".join(f"{i}-{j} (inl) time" for i, j in PAIRS) + " |")
        print("|" + "---|" * (2 + len(PAIRS)))
        for row in lg_rows:
            print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
