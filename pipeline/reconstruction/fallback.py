"""A second per-video model from other local features, where the first keeps too few frames (issue 10).

XFeat, the default SfM features, builds a wrong model of templeSparseRing (16 photos around a small, weakly
textured plaster temple, 22.5 degrees apart): the model sanity check de-registers 9-12 of its cameras, and at some
COLMAP seeds a wrong block of 7 survives it. SIFT with a Lowe ratio test gets that sequence right at every seed
(16/16) but is worse than XFeat on the short fox-phone arcs, so it is not the default features: it is the fallback.
A video whose first model keeps fewer than :attr:`FallbackConfig.below_fraction` of its frames (after the sanity
check), or gives no model at all, is reconstructed once more from the fallback backend's features, extracted from
the same frames and matched on the same frame pairs; the model that keeps more frames is the video's model
(docs/benchmarks.md, "A per-video fallback to SIFT").

The kept model's keypoints are its own: every registered image's ``points2D`` holds all of the keypoints its
features had, so what reads keypoints through the model (the cross-video lift, the merged model) works with either
model. What matches the SfM features themselves across videos (``alignment_features`` '' or equal to the SfM
backend) cannot, so the fallback is off there (resources.models.sfm_fallback).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.reconstruction.local_features import Features, LocalFeatureExtractor, create_extractor
from pipeline.reconstruction.matching import Matcher, create_matcher, match_pairs
from pipeline.reconstruction.sfm import (
    ReconstructionError,
    SfmConfig,
    SfmModel,
    reconstruct_video,
    verification_trials,
)

#: Extractor and mnn-matcher options of each fallback backend (over LOCAL_FEATURE_PRESETS / MATCHER_PRESETS). SIFT
#: with 4096 keypoints and a Lowe ratio of 0.8: templeSparseRing 16/16 at every seed (docs/benchmarks.md). No stamp
#: carries these: a change here must bump SFM_MODEL's version (assets/versions.py).
FALLBACK_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "sift": {"extractor": {"max_keypoints": 4096}, "matcher": {"ratio": 0.8}},
}


@dataclass(frozen=True)
class FallbackConfig:
    features: str = "sift"  # the fallback's local-feature backend ('' none)
    below_fraction: float = 0.75  # tried when the first model keeps fewer than this fraction of the frames


@dataclass
class Fallback:
    """The fallback backend's extractor and matcher, built once (per worker process)."""

    extractor: LocalFeatureExtractor
    matcher: Matcher
    config: FallbackConfig

    @property
    def features(self) -> str:
        """The fallback's local-feature backend."""
        return self.config.features

    @classmethod
    def create(cls, config: FallbackConfig, device: str = "cpu") -> Fallback | None:
        """The fallback of ``config`` (None when ``config.features`` is '')."""
        if not config.features:
            return None
        preset = FALLBACK_PRESETS.get(config.features, {})
        return cls(create_extractor(config.features, device=device, **preset.get("extractor", {})),
                   create_matcher("mnn", features=config.features, device=device, **preset.get("matcher", {})),
                   config)


def fallback_reason(model: SfmModel | None, error: ReconstructionError | None, num_frames: int,
                    config: FallbackConfig) -> str | None:
    """Why the first model calls for the fallback, or None when it keeps enough frames."""
    if model is None:
        return f"no model ({error})"
    kept = model.reconstruction.num_reg_images()
    if kept < config.below_fraction * num_frames:
        return f"{kept}/{num_frames} frames kept (below {config.below_fraction:.0%})"
    return None


def reconstruct_with_fallback(video: str, names: Sequence[str], features: Sequence[Features],
                              matches: Mapping[tuple[int, int], np.ndarray], images: Mapping[str, np.ndarray],
                              config: SfmConfig, fallback: Fallback | None,
                              pairs: Sequence[tuple[int, int]] | None = None,
                              progress: Callable[[str], None] | None = None) -> SfmModel:
    """:func:`reconstruct_video` of ``features``; where that model keeps too few frames (:func:`fallback_reason`),
    again from ``fallback``'s features of ``images`` (name -> ``(H, W, 3)`` uint8) on the frame ``pairs`` the first
    features were matched on (None: those of ``matches``), keeping the model that registers more frames (ties: the
    first).

    The kept model's ``stats`` say what happened: ``fallback_tried`` (0/1), ``fallback_kept`` (0/1),
    ``first_registered`` (the first model's frames, -1 for none), ``fallback_registered``, ``fallback_seconds``
    (extraction, matching and the second model) and ``sfm_seconds`` (both models);
    ``SfmModel.keypoints`` names the fallback backend when its model is kept.
    Raises :class:`ReconstructionError` when neither gives a model (the first one's reason and the fallback's).
    """
    say = progress or (lambda _msg: None)
    t_start = time.perf_counter()
    first, first_error = _attempt(lambda: reconstruct_video(video, names, features, matches, images, config, say))
    reason = fallback_reason(first, first_error, len(names), fallback.config) if fallback else None
    if reason is None or fallback is None:
        if first is None:
            assert first_error is not None
            raise first_error
        first.stats["fallback_tried"] = 0
        return first
    say(f"{video}: {reason}; reconstructing again from {fallback.features} features")
    t0 = time.perf_counter()
    try:
        own = [fallback.extractor.extract(images[name]) for name in names]
        own_matches = match_pairs(own, fallback.matcher, sorted(matches) if pairs is None else list(pairs))
        own_config = replace(config, ransac_max_trials=verification_trials(fallback.features))
        second, second_error = _attempt(lambda: reconstruct_video(video, names, own, own_matches, images, own_config,
                                                                  say))
    except Exception as error:  # noqa: BLE001 - the fallback is an extra: its crash must not lose the first model
        if first is None:
            raise
        say(f"{video}: the {fallback.features} fallback failed ({type(error).__name__}: {error}); "
            "keeping the first model")
        second, second_error = None, ReconstructionError(f"{video}: {error}")
    kept = _better(first, second)
    if kept is None:
        raise ReconstructionError(f"{first_error}; with {fallback.features} features: "
                                  f"{str(second_error).removeprefix(f'{video}: ')}")
    if kept is second:
        kept.keypoints = fallback.features
    kept.stats.update(fallback_tried=1, fallback_kept=int(kept is second),
                      first_registered=_registered(first), fallback_registered=_registered(second),
                      fallback_seconds=time.perf_counter() - t0, sfm_seconds=time.perf_counter() - t_start)
    say(f"{video}: {fallback.features} model {_registered(second)}/{len(names)} against "
        f"{_registered(first)}/{len(names)}: kept the {'fallback' if kept is second else 'first'} model")
    return kept


def _attempt(build: Callable[[], SfmModel]) -> tuple[SfmModel | None, ReconstructionError | None]:
    try:
        return build(), None
    except ReconstructionError as error:
        return None, error


def _registered(model: SfmModel | None) -> int:
    return -1 if model is None else int(model.reconstruction.num_reg_images())


def _better(first: SfmModel | None, second: SfmModel | None) -> SfmModel | None:
    """The model that registers more frames (the first on a tie), None when neither exists."""
    if second is None or (first is not None and _registered(first) >= _registered(second)):
        return first
    return second
