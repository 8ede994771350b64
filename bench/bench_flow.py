"""Benchmark the dense flow backends ``G`` and the cross-frame match modes (paper sections 3.3, Fig. 3).

Per ``G`` backend, on fountain-P11 wide-baseline pairs (0-2, 0-4, 3-7 at 768x512, ground-truth cameras): time per
field, fraction of valid pixels, and the ground-truth epipolar (Sampson) error of the field on a grid of valid
pixels. Per backend and match mode (``local``, ``combined`` at several tolerances ``t``, ``flow``): matches per
pair and the fraction (and number) of them within 2 px Sampson distance of the ground-truth epipolar geometry.
With ``--synthetic`` (and ``synthetic`` importable, or ``--synthetic-root`` naming a rendered data root)
the same table is made on cross-video frame pairs of synthetic videos, whose ground-truth cameras share one world
frame per car model.

Usage: ``python bench/bench_flow.py [--backends none homography xfeat_star pixelmap] [--features xfeat]
[--tolerances 2 4 8 12 16 32] [--photometric] [--synthetic] [--timing]``

Measured (December 2026, 2 shared CPU cores, XFeat 4096 keypoints; per pair means over fountain 0-2, 0-4, 3-7;
inliers: Sampson < 2 px to the GT epipolar geometry; gross: > 10 px; "relit": image B through
``photometric_change``):

| G | s/pair | valid | field <2px | combined t=8 (n, inl, gross) | flow (n, inl) | relit (valid, combined n) |
|---|---|---|---|---|---|---|
| none | 0 | - | - | 1678, 0.714, 0.115 (local MNN) | - | -, 1681 (local) |
| homography | 3.1 | 0.69 | 0.87 | 748, 0.904, 0.000 | 3600, 0.867 | 0.71, 746 |
| xfeat_star | 4.1 | 0.43 | 0.94 | 1101, 0.896, 0.000 | 2553, 0.955 | 0.41, 1111 |
| pixelmap | 1.8 | 0.44 | 0.93 | 1089, 0.909, 0.001 | 2436, 0.941 | 0.38, 924 |

(s/pair at 640x480, fountain 0 -> 4, ``--timing``; the rest at 768x512.)
Tolerance sweep (xfeat_star / pixelmap matches per pair): t = 2: 463 / 588, 4: 825 / 854, 8: 1101 / 1089,
16: 1205 / 1167, 32: 1254 / 1202 (gross 0.010 / 0.007). Times vary up to 5x with the machine's load.
Synthetic cross-video pairs (``tiny``: two videos with different lighting; only the establishing shots overlap):
local MNN 636 matches/pair, 0.11 inliers, 0.75 gross; combined t=8: xfeat_star 23 (0.82, no gross), pixelmap
12 (0.87, no gross); flow: xfeat_star 100 (0.99), pixelmap 82 (0.48, 0.22 gross).
Recommendation: G = ``xfeat_star`` (keeps its coverage under appearance change, GPU-capable), t = 8 px;
``pixelmap`` where speed on the CPU matters.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from pipeline.alignment.cross_matching import MATCH_MODES, CrossMatches, match_frames
from pipeline.alignment.dense_flow import DenseField, available_dense_flows, create_dense_flow
from pipeline.reconstruction.local_features import create_extractor
from pipeline.reconstruction.matching import fundamental_from_poses, sampson_distance

FOUNTAIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "fountain-P11"
PAIR_SIZE = (768, 512)
PAIRS = [(0, 2), (0, 4), (3, 7)]
INLIER_PX = 2.0
GROSS_PX = 10.0


def load_image(index: int, size: tuple[int, int] = PAIR_SIZE) -> np.ndarray:
    """fountain-P11 image ``index`` resized to ``size`` (width, height): ``(H, W, 3)`` uint8 RGB."""
    image = cv2.cvtColor(cv2.imread(str(FOUNTAIN / "images" / f"{index:04d}.jpg")), cv2.COLOR_BGR2RGB)
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def load_camera(index: int, size: tuple[int, int] = PAIR_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K for COLMAP-convention points of the image resized to ``size``, R and t world->camera.

    The camera files hold K of the 1536x1024 images in pixel-index convention (centres at integers), distortion,
    R camera->world and the centre C.
    """
    values = np.array((FOUNTAIN / "cameras" / f"{index:04d}.jpg.camera").read_text().split(), float)
    K = values[:9].reshape(3, 3).copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    K[0] *= size[0] / values[24]
    K[1] *= size[1] / values[25]
    R_c2w, C = values[12:21].reshape(3, 3), values[21:24]
    return K, R_c2w.T, -R_c2w.T @ C


def photometric_change(image: np.ndarray) -> np.ndarray:
    """A strong appearance change of an RGB uint8 image: gamma 1.8, a blue colour cast and a left-to-right
    illumination gradient (0.45 to 1.2), standing in for another video's lighting and camera."""
    x = (image.astype(np.float32) / 255.0) ** 1.8
    x *= np.array([0.8, 0.95, 1.25], np.float32)
    x *= (0.45 + 0.75 * np.linspace(0.0, 1.0, image.shape[1], dtype=np.float32))[None, :, None]
    return np.clip(x * 255.0, 0, 255).astype(np.uint8)


def grid_points(size: tuple[int, int], step: int = 8) -> np.ndarray:
    """``(N, 2)`` COLMAP-convention centres of every ``step``-th pixel of an image of ``size``."""
    ys, xs = np.mgrid[step // 2 : size[1] : step, step // 2 : size[0] : step]
    return np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1).astype(np.float64)


def field_error(field: DenseField | None, F: np.ndarray) -> tuple[float, float]:
    """Median Sampson distance (px) of the field on a pixel grid and the fraction below ``INLIER_PX``."""
    if field is None:
        return float("nan"), float("nan")
    pa = grid_points(field.size_a)
    pb, ok = field.lookup(pa)
    if not ok.any():
        return float("nan"), 0.0
    d = sampson_distance(F, pa[ok], pb[ok])
    return float(np.median(d)), float(np.mean(d < INLIER_PX))


def match_quality(matches: CrossMatches, F: np.ndarray) -> tuple[int, int, int]:
    """Number of matches, number within ``INLIER_PX`` and number beyond ``GROSS_PX`` of the epipolar geometry."""
    if len(matches) == 0:
        return 0, 0, 0
    d = sampson_distance(F, matches.xy_a, matches.xy_b)
    return len(matches), int(np.sum(d < INLIER_PX)), int(np.sum(d > GROSS_PX))


def synthetic_pairs(root: Path | None, max_pairs: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Cross-video frame pairs of a synthetic data root: ``(label, image_a, image_b, F)``.

    Frames of two videos of one car model are paired by overlapping ground-truth views (see ``_closest_frames``).
    Renders the
    ``tiny`` preset into a temporary folder when ``root`` is None.
    """
    import tempfile

    from pipeline.evaluation.groundtruth import load_ground_truth

    if root is None:
        from synthetic import generate

        root = Path(tempfile.mkdtemp(prefix="bench-flow-"))
        generate("tiny", 0, root)
    out = []
    for car in sorted(p for p in root.iterdir() if p.is_dir()):
        gts = sorted(car.glob("*.gt.json"))
        for ia in range(len(gts)):
            for ib in range(ia + 1, len(gts)):
                ga, gb = load_ground_truth(gts[ia]), load_ground_truth(gts[ib])
                va = Path(str(gts[ia]).removesuffix(".gt.json") + ".mp4")
                vb = Path(str(gts[ib]).removesuffix(".gt.json") + ".mp4")
                out += _closest_frames(car.name, va, ga, vb, gb, max_pairs)
    return out


def _read_frame(video: Path, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = cap.read()
    cap.release()
    if not ok:
        raise RuntimeError(f"cannot read frame {index} of {video}")
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


def _footprint(frame: object, plane_z: float, step: int = 40) -> np.ndarray:
    """``(P, 3)`` world points where a grid of the frame's pixel rays meets the plane ``z = plane_z``."""
    ys, xs = np.mgrid[step // 2 : frame.height : step, step // 2 : frame.width : step]
    pix = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=1)
    R, t = frame.cam_from_world[:, :3], frame.cam_from_world[:, 3]
    rays = (np.linalg.inv(frame.K) @ pix.T).T @ R  # world directions
    centre = -R.T @ t
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (plane_z - centre[2]) / rays[:, 2]
    ok = np.isfinite(depth) & (depth > 0)
    return centre + depth[ok, None] * rays[ok]


def _in_view_fraction(frame: object, points: np.ndarray) -> float:
    """Fraction of the ``(P, 3)`` world points that project inside the frame, in front of its camera."""
    if len(points) == 0:
        return 0.0
    cam = points @ frame.cam_from_world[:, :3].T + frame.cam_from_world[:, 3]
    front = cam[:, 2] > 0.05
    uv = cam[:, :2] / np.maximum(cam[:, 2:], 1e-9) @ frame.K[:2, :2].T + frame.K[:2, 2]
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < frame.width) & (uv[:, 1] >= 0) & (uv[:, 1] < frame.height)
    return float(inside.mean())


def _closest_frames(car: str, va: Path, ga: object, vb: Path, gb: object, max_pairs: int) -> list:
    """Up to ``max_pairs`` frame pairs of two videos with overlapping views, at least 6 frames apart.

    Overlap: the scene is approximated by the plane at the median height of the ground-truth objects; the score
    of a pair is the product of the fractions of each frame's footprint on that plane seen by the other.
    """
    fa, fb = list(ga.frames.values()), list(gb.frames.values())
    objects = np.array(list(ga.objects.values()), float).reshape(-1, 3)
    plane_z = float(np.median(objects[:, 2])) if len(objects) else 0.0
    feet_a = [_footprint(f, plane_z) for f in fa]
    feet_b = [_footprint(f, plane_z) for f in fb]
    cos = np.array([[_in_view_fraction(b, pa) * _in_view_fraction(a, pb) for b, pb in zip(fb, feet_b, strict=True)]
                    for a, pa in zip(fa, feet_a, strict=True)])
    chosen: list[tuple[int, int]] = []
    for flat in np.argsort(-cos, axis=None):
        i, j = np.unravel_index(flat, cos.shape)
        if all(abs(i - ci) > 5 and abs(j - cj) > 5 for ci, cj in chosen):
            chosen.append((i, j))
        if len(chosen) >= max_pairs:
            break
    pairs = []
    for i, j in chosen:
        a, b = fa[i], fb[j]
        Ka, Kb = a.K.copy(), b.K.copy()
        Ka[:2, 2] += 0.5  # GT K is OpenCV convention; points are COLMAP convention
        Kb[:2, 2] += 0.5
        F = fundamental_from_poses(Ka, a.cam_from_world[:, :3], a.cam_from_world[:, 3],
                                   Kb, b.cam_from_world[:, :3], b.cam_from_world[:, 3])
        frame_a = _read_frame(va, _frame_index(ga, a.name))
        frame_b = _read_frame(vb, _frame_index(gb, b.name))
        pairs.append((f"{car}:{va.stem}[{a.name}]-{vb.stem}[{b.name}]", frame_a, frame_b, F))
    return pairs


def _frame_index(gt: object, name: str) -> int:
    """Index in the video of the ground-truth frame ``name`` (names are zero-padded frame numbers)."""
    return int(name) if name.isdigit() else list(gt.frames).index(name)


def _parse_backend(spec: str) -> tuple[str, dict[str, object]]:
    """``"name:key=value,key=value"`` -> name and preset overrides (values parsed as int, float or str)."""
    name, _, options = spec.partition(":")
    overrides: dict[str, object] = {}
    for item in filter(None, options.split(",")):
        key, _, value = item.partition("=")
        for cast in (int, float):
            try:
                overrides[key] = cast(value)
                break
            except ValueError:
                continue
        else:
            overrides[key] = value
    return name, overrides


def run(
    pairs: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
    backends: list[str],
    features: str,
    tolerances: list[float],
) -> None:
    """Print the field table and the match table over ``pairs`` of ``(label, image_a, image_b, F)``."""
    extractor = create_extractor(features)
    flows = {spec: create_dense_flow(*_parse_backend(spec)[:1], **_parse_backend(spec)[1]) for spec in backends}
    field_rows: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    match_rows: dict[tuple[str, str], list[tuple[int, int, int]]] = defaultdict(list)
    for label, image_a, image_b, F in pairs:
        feat_a, feat_b = extractor.extract(image_a), extractor.extract(image_b)
        for name, flow in flows.items():
            start = time.perf_counter()
            field = flow.field(image_a, image_b)
            seconds = time.perf_counter() - start
            valid = field.valid_fraction if field is not None else float("nan")
            med, frac = field_error(field, F)
            field_rows[name].append((seconds, valid, med, frac))
            print(f"  {label} {name}: {seconds:.1f} s, valid {valid:.3f}, field Sampson median {med:.2f} px, "
                  f"<{INLIER_PX:g}px {frac:.3f}", flush=True)
            for mode in MATCH_MODES:
                if field is None and mode != "local":
                    continue
                tols = tolerances if mode == "combined" else [float("nan")]
                for tol in tols:
                    m = match_frames(feat_a, feat_b, field, mode=mode, tolerance_px=tol if tol == tol else 8.0)
                    key = (name, mode if mode != "combined" else f"combined t={tol:g}")
                    match_rows[key].append(match_quality(m, F))
    n = len(pairs)
    print(f"\nDense fields over {n} pairs (mean; Sampson on a grid of valid pixels)")
    print(f"| G | s/pair | valid fraction | field Sampson median px | field <{INLIER_PX:g}px |")
    print("|---|---|---|---|---|")
    for name, rows in field_rows.items():
        r = np.array(rows, float)
        print(f"| {name} | {np.mean(r[:, 0]):.2f} | {np.nanmean(r[:, 1]) if name != 'none' else float('nan'):.3f} "
              f"| {np.nanmean(r[:, 2]) if name != 'none' else float('nan'):.2f} "
              f"| {np.nanmean(r[:, 3]) if name != 'none' else float('nan'):.3f} |")
    print(f"\nMatches over {n} pairs with {features} features (inliers: Sampson < {INLIER_PX:g} px to GT; "
          f"gross: > {GROSS_PX:g} px)")
    print("| G | mode | matches/pair | inliers/pair | inlier fraction | worst-pair inlier fraction | gross fraction |")
    print("|---|---|---|---|---|---|---|")
    for (name, mode), rows in match_rows.items():
        r = np.array(rows, float)
        fracs = np.where(r[:, 0] > 0, r[:, 1] / np.maximum(r[:, 0], 1), 0.0)
        total = r[:, 1].sum() / max(r[:, 0].sum(), 1)
        gross = r[:, 2].sum() / max(r[:, 0].sum(), 1)
        print(f"| {name} | {mode} | {r[:, 0].mean():.0f} | {r[:, 1].mean():.0f} | {total:.3f} | {fracs.min():.3f} "
              f"| {gross:.3f} |")


def time_backends(backends: list[str], size: tuple[int, int], repeats: int) -> None:
    """Seconds per field (median of ``repeats`` cold calls after a warm-up) at ``size``, fountain 0 -> 4."""
    image_a, image_b = load_image(0, size), load_image(4, size)
    print(f"\nTime per pair at {size[0]}x{size[1]} (fountain 0 -> 4, median of {repeats}, caches cleared)")
    print("| G | s/pair |")
    print("|---|---|")
    for spec in backends:
        name, overrides = _parse_backend(spec)
        flow = create_dense_flow(name, **overrides)
        flow.field(image_a, image_b)  # warm-up
        times = []
        for _ in range(repeats):
            if hasattr(flow, "clear_cache"):
                flow.clear_cache()
            start = time.perf_counter()
            flow.field(image_a, image_b)
            times.append(time.perf_counter() - start)
        print(f"| {spec} | {np.median(times):.2f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=["none", "homography", "xfeat_star", "pixelmap"],
                        help=f"names from {available_dense_flows()}, optionally with preset overrides: "
                        "pixelmap:quality=medium,max_round_trip_error=3")
    parser.add_argument("--features", default="xfeat")
    parser.add_argument("--tolerances", nargs="+", type=float, default=[2, 4, 8, 12, 16, 32])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--synthetic", action="store_true", help="also run cross-video synthetic pairs")
    parser.add_argument("--synthetic-root", type=Path, default=None, help="a rendered data root (else: tiny)")
    parser.add_argument("--synthetic-pairs", type=int, default=3, help="frame pairs per video pair")
    parser.add_argument("--no-fountain", action="store_true")
    parser.add_argument("--photometric", action="store_true",
                        help="also run the fountain pairs with a strong appearance change of image B")
    parser.add_argument("--timing", action="store_true", help="only time each backend at --timing-size")
    parser.add_argument("--timing-size", type=int, nargs=2, default=[640, 480])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    if args.timing:
        time_backends(args.backends, tuple(args.timing_size), args.repeats)
        return
    if not args.no_fountain:
        if not FOUNTAIN.is_dir():
            raise SystemExit(f"fountain-P11 not found at {FOUNTAIN}")
        pairs = []
        for i, j in PAIRS:
            F = fundamental_from_poses(*load_camera(i), *load_camera(j))
            pairs.append((f"fountain {i}-{j}", load_image(i), load_image(j), F))
        print(f"== fountain-P11 wide pairs {PAIRS} at {PAIR_SIZE[0]}x{PAIR_SIZE[1]}")
        run(pairs, args.backends, args.features, args.tolerances)
        if args.photometric:
            print("\n== the same pairs, image B with a strong appearance change (photometric_change)")
            run([(f"{label} (B relit)", a, photometric_change(b), F) for label, a, b, F in pairs],
                args.backends, args.features, args.tolerances)
    if args.synthetic or args.synthetic_root is not None:
        pairs = synthetic_pairs(args.synthetic_root, args.synthetic_pairs)
        print(f"\n== synthetic cross-video pairs ({len(pairs)})")
        run(pairs, args.backends, args.features, args.tolerances)


if __name__ == "__main__":
    main()
