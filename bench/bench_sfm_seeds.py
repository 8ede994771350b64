"""Per-video SfM across COLMAP seeds: local-feature variants rebuilt from a store's frames, scored against truth.

    .venv/bin/python bench/bench_sfm_seeds.py --data data/bench_real --store store/bench_real/ours \
        --variants xfeat:subpixel=0 xfeat --seeds 0 1 2 --json store/sfm_seeds.json

A per-video model of a few frames moves from one COLMAP seed to the next by as much as a feature change does
(fountain-P11: 0.47-0.72 cm with the same features), so one run per setting cannot tell two settings apart. For
every video with ground truth whose frames and global descriptors are in ``--store`` (any store a ``howto3d run``
made), each variant extracts its features from the stored frames, matches them with the default matcher on the
in-video pairs of the default settings, and each seed builds a model with the default SfM options
(``reconstruct_video``: verification, mapping, the sanity check, the final adjustment; the SIFT fallback only with
``fallback.features=sift``, so that by default each variant's own features are scored); ``eval sfm``'s scorer gives
the errors. The
defaults are used whatever settings built the store (only its frames and descriptors are read).
A variant is ``BACKEND[:KEY=VALUE,...]`` with keys of the backend's preset (``LOCAL_FEATURE_PRESETS``), and
``match.KEY=VALUE`` for keys of the mnn matcher's preset (``MATCHER_PRESETS``, e.g. ``sift:match.ratio=0.8``) and
``sfm.KEY=VALUE`` for fields of ``SfmConfig`` (e.g. ``xfeat:sfm.final_ba_loss_px=0``) and ``fallback.KEY=VALUE``
for fields of ``FallbackConfig`` (``xfeat:fallback.features=sift`` is the pipeline's default per-video SfM).

Prints one row per video and variant (registered / removed and the median centre error per seed, their median)
and a summary: per variant, the median over videos of its median error relative to the first variant's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import pandas as pd

from howto3d.tables import format_table
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import FRAMES, GLOBAL_DESCRIPTORS, Store
from pipeline.evaluation.groundtruth import GroundTruth, load_ground_truth
from pipeline.evaluation.sfm import score_model
from pipeline.reconstruction.fallback import Fallback, FallbackConfig, reconstruct_with_fallback
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.local_features import create_extractor
from pipeline.reconstruction.matching import create_matcher, match_pairs
from pipeline.reconstruction.sfm import ReconstructionError, SfmConfig
from pipeline.settings import Settings
from resources.models import ReconstructionSettings

_WORDS: dict[str, object] = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False,
                              "none": None, "null": None}


def _value(text: str) -> object:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return _WORDS.get(text.lower(), text)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One variant's backend and its options for the extractor, the mnn matcher and ``SfmConfig``."""

    backend: str
    extractor: dict[str, object]
    matcher: dict[str, object]
    sfm: dict[str, object]
    fallback: dict[str, object] = dataclasses.field(default_factory=dict)  # FallbackConfig fields ({}: none)


_SFM_FIELDS = {f.name for f in dataclasses.fields(SfmConfig)} - {"random_seed", "mapper_attempts"}
_FALLBACK_FIELDS = {f.name for f in dataclasses.fields(FallbackConfig)}
_PREFIXES = ("match.", "sfm.", "fallback.")


def parse_variant(text: str) -> Variant:
    """``"xfeat:subpixel=0,match.ratio=0.8,sfm.final_ba_loss_px=0"`` -> ``Variant("xfeat", {"subpixel": 0},
    {"ratio": 0.8}, {"final_ba_loss_px": 0})``.

    Raises:
        ValueError: an option without ``=VALUE``, or an ``sfm.`` key that is not an SfmConfig field (the seed and
            the attempts have flags of their own).
    """
    backend, _, options = text.partition(":")
    parsed: dict[str, dict[str, object]] = {"": {}, **{p: {} for p in _PREFIXES}}
    for item in filter(None, options.split(",")):
        key, equals, value = item.partition("=")
        if not equals or not key:
            raise ValueError(f"variant {text!r}: option {item!r} is not KEY=VALUE")
        prefix = next((p for p in _PREFIXES if key.startswith(p)), "")
        parsed[prefix][key.removeprefix(prefix)] = _value(value)
    for prefix, fields in (("sfm.", _SFM_FIELDS), ("fallback.", _FALLBACK_FIELDS)):
        unknown = sorted(set(parsed[prefix]) - fields)
        if unknown:
            raise ValueError(f"variant {text!r}: {prefix}{unknown[0]} is not one of "
                             f"{prefix}{(', ' + prefix).join(sorted(fields))}")
    return Variant(backend, parsed[""], parsed["match."], parsed["sfm."], parsed["fallback."])


def log(msg: str) -> None:
    print(f"[bench_sfm_seeds {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def sweep(data: str, store_root: str, variants: dict[str, Variant], seeds: list[int],
          only: list[str] | None, json_path: str | None = None, attempts: int | None = None) -> list[dict]:
    """Rows of every (video, variant, seed); ``variants`` maps each name to :func:`parse_variant`'s result;
    ``attempts``: verifications and mappings per model (None: the SfM default, ``SfmConfig.mapper_attempts``)."""
    store, settings, rows = Store(store_root), ReconstructionSettings(), []
    extractors = {name: create_extractor(v.backend, **{"max_keypoints": Settings.max_keypoints, **v.extractor})
                  for name, v in variants.items()}
    matchers = {name: create_matcher("mnn", features=v.backend, **v.matcher) for name, v in variants.items()}
    fallbacks = {name: Fallback.create(FallbackConfig(**v.fallback)) if v.fallback else None  # type: ignore[arg-type]
                 for name, v in variants.items()}
    for video in scan_data_root(data):
        if video.ground_truth is None or (only and video.label not in only):
            continue
        if not (store.has(video.car_key, FRAMES, video.video_key)
                and store.has(video.car_key, GLOBAL_DESCRIPTORS, video.video_key)):
            log(f"{video.label}: no frames or global descriptors in {store_root}, skipped")
            continue
        frames = store.load(video.car_key, FRAMES, video.video_key)
        wanted = settings.frame_pairs(store.load(video.car_key, GLOBAL_DESCRIPTORS, video.video_key).descriptors)
        truth = load_ground_truth(video.ground_truth)
        matched: dict[tuple, tuple[list, dict]] = {}  # variants that differ only in sfm.* share features and pairs
        for variant, extractor in extractors.items():
            v = variants[variant]
            key = (v.backend, tuple(sorted(v.extractor.items())), tuple(sorted(v.matcher.items())))
            if key not in matched:
                features = [extractor.extract(image) for image in frames.images]
                matched[key] = (features, match_pairs(features, matchers[variant], wanted))
            features, pairs = matched[key]
            for seed in seeds:
                row = {"video": video.label, "variant": variant, "seed": seed, "frames": len(frames.names)}
                row.update(build_and_score(video.label, frames, features, pairs, settings.sfm_config(v.backend),
                                           seed, truth, attempts, v.sfm, fallbacks[variant], wanted))
                rows.append(row)
                log(f"{video.label} {variant} seed {seed}: {row['registered']}/{len(frames.names)}, "
                    f"{row['median_centre_error_cm']:.3g}")
                if json_path:
                    Path(json_path).write_text(json.dumps(rows, indent=1))  # a later failure keeps these
    return rows


def build_and_score(label: str, frames: FrameSet, features: list, pairs: dict, sfm: SfmConfig,
                    seed: int, truth: GroundTruth, attempts: int | None = None,
                    sfm_options: dict[str, object] | None = None, fallback: Fallback | None = None,
                    wanted: list[tuple[int, int]] | None = None) -> dict[str, object]:
    """One model built with ``sfm`` (the settings' SfM options for the features' backend), COLMAP seed ``seed``
    (and ``sfm_options``, fields of SfmConfig; with ``fallback``, rebuilt from its features on the ``wanted`` pairs
    where it keeps too few frames, as ``sfm_model`` does), scored; a video COLMAP cannot reconstruct scores 0
    registered."""
    t0 = time.perf_counter()
    config = dataclasses.replace(sfm, random_seed=seed, **(sfm_options or {}))
    if attempts is not None:
        config = dataclasses.replace(config, mapper_attempts=attempts)
    try:
        model = reconstruct_with_fallback(label, frames.names, features, pairs, frames.by_name(), config, fallback,
                                          wanted)
    except ReconstructionError as err:
        log(f"{label} seed {seed}: {err}")
        return {"registered": 0, "removed": 0, "median_centre_error_cm": float("nan"),
                "max_centre_error_cm": float("nan"), "attempts": config.mapper_attempts,
                "seconds": time.perf_counter() - t0}
    score = score_model(label, model.reconstruction, model.frame_names, truth)
    return {"registered": score["registered"], "removed": len(model.removed),
            "median_centre_error_cm": score["median_centre_error_cm"],
            "max_centre_error_cm": score.get("max_centre_error_cm", float("nan")),
            "attempts": int(model.stats.get("mapper_attempts", 1)), "keypoints": model.keypoints or "",
            "final_ba_seconds": float(model.stats.get("final_ba_seconds", 0.0)), "seconds": time.perf_counter() - t0}


def tables(rows: list[dict], variants: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    df = pd.DataFrame(rows)
    df["cell"] = [f"{r.registered}/{r.frames} rm {r.removed}, {r.median_centre_error_cm:.3g}"
                  + (f" ({r.attempts} tries)" if r.attempts > 1 else "") for r in df.itertuples()]
    per_video = df.pivot_table(index=["video", "variant"], columns="seed", values="cell", aggfunc="first")
    per_video.columns = [f"seed {s}" for s in per_video.columns]
    medians = df.groupby(["video", "variant"]).median_centre_error_cm.median()
    per_video["median"] = medians
    per_video = per_video.reset_index()
    per_video["variant"] = pd.Categorical(per_video["variant"], variants)
    per_video = per_video.sort_values(["video", "variant"])
    wide = medians.unstack()[variants]
    ratios = wide.div(wide[variants[0]], axis=0)
    summary = pd.DataFrame({"variant": variants,
                            "median ratio to first": [float(ratios[v].median()) for v in variants],
                            "videos better": [int((ratios[v] < 1).sum()) for v in variants],
                            "videos worse": [int((ratios[v] > 1).sum()) for v in variants],
                            "registered": [int(df[df.variant == v].registered.sum()) for v in variants],
                            "seconds per model": [float(df[df.variant == v].seconds.mean()) for v in variants]})
    return per_video, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="the data root the store was built from (ground truth)")
    ap.add_argument("--store", required=True, help="a store with the videos' frames and global descriptors")
    ap.add_argument("--variants", nargs="+", default=["xfeat:subpixel=0", "xfeat"],
                    help="BACKEND[:KEY=VALUE,...]; the first is the baseline of the summary's ratios (default: "
                         "XFeat's integer keypoints, then the default sub-pixel ones)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--only", nargs="+", help="video labels (car/video) to include")
    ap.add_argument("--json", help="also write the rows to this file")
    ap.add_argument("--attempts", type=int, metavar="N",
                    help="verifications and mappings per model before it counts as failed (default: the SfM "
                         f"default, {SfmConfig.mapper_attempts}; 1 shows how often a single one fails)")
    args = ap.parse_args()
    if not Path(args.store).is_dir():
        sys.exit(f"bench_sfm_seeds: no store at {args.store} (run howto3d run on the data root first)")
    if args.attempts is not None and args.attempts < 1:
        sys.exit("bench_sfm_seeds: --attempts must be at least 1")
    if len(set(args.variants)) != len(args.variants):
        sys.exit("bench_sfm_seeds: a variant is named twice")
    try:
        variants = {variant: parse_variant(variant) for variant in args.variants}
    except ValueError as err:
        sys.exit(f"bench_sfm_seeds: {err}")
    rows = sweep(args.data, args.store, variants, args.seeds, args.only, args.json, args.attempts)
    if not rows:
        sys.exit("bench_sfm_seeds: no video with ground truth, frames and global descriptors in the store")
    per_video, summary = tables(rows, args.variants)
    print(format_table(per_video))
    print()
    print(format_table(summary))


if __name__ == "__main__":
    main()
