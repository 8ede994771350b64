"""Resources: where data lives, the learned models (loaded once per worker process) and the
stage settings. Each is plain configuration, so a step can run on any machine.

:func:`build_resources` turns one :class:`pipeline.settings.Settings` into the resources of the
code location; the resources' own defaults are the settings' defaults.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from dagster import ConfigurableResource, DagsterInstance, DagsterRunStatus, IOManager, RunsFilter
from pydantic import PrivateAttr

from pipeline.alignment.config import ALIGNMENT_FEATURE_OPTIONS, AlignmentConfig
from pipeline.alignment.dense_flow import DenseFlow, create_dense_flow
from pipeline.alignment.global_descriptors import GlobalDescriptor, create_global_descriptor
from pipeline.common import store as names
from pipeline.common.data_root import DEFAULT_LANGUAGE, VideoSource, find_video
from pipeline.common.parallel import resolve_threads
from pipeline.common.store import Store, split_partition
from pipeline.grounding.config import TrainConfig
from pipeline.grounding.hand_windows import HandDetection, HandWindowConfig, hand_window_detections
from pipeline.grounding.narration import Narration
from pipeline.grounding.supervision import FINGERTIPS, PER_VIDEO_BACKENDS, FrameLocator, HandLocator, create_locator
from pipeline.reconstruction.fallback import Fallback, FallbackConfig
from pipeline.reconstruction.frames import FrameSamplingConfig, FrameSet
from pipeline.reconstruction.local_features import Features, LocalFeatureExtractor, create_extractor
from pipeline.reconstruction.matching import Matcher, create_matcher, match_pairs, video_pairs
from pipeline.reconstruction.sfm import SfmConfig, SfmModel, verification_trials
from pipeline.settings import DEFAULTS, Settings, settings_tag
from resources.io_managers import StoreIOManager

if TYPE_CHECKING:  # torch is imported where a model is used, not with the asset graph
    from pipeline.grounding.model import GroundingModels, TextEncoder


def limit_torch_threads(threads: int) -> None:
    """Cap torch's intra-op threads for this worker process.

    Measured on the 2-core machine with other work running: XFeat took 1.8 s per frame with
    torch's default 2 threads against 0.34 s with 1 (thread oversubscription). Scale-out
    comes from running partitions in parallel, so one thread per worker is the default.
    """
    if threads > 0:
        import torch

        torch.set_num_threads(threads)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch's intra-op threads at ``threads`` for the block (-1: every core; 0: as they are), then as they were."""
    if threads == 0:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads((os.cpu_count() or 1) if threads < 0 else threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class DataRootResource(ConfigurableResource):
    """The data root ``DATA/<car_model>/<video>``; partition keys are resolved against it."""

    path: str
    subtitle_language: str = DEFAULT_LANGUAGE  # preferred among yt-dlp's <video>.<lang>.srt files

    def video(self, car_key: str, video_key: str) -> VideoSource:
        return find_video(self.path, car_key, video_key, self.subtitle_language)

    def video_at(self, partition_key: str) -> VideoSource:
        """The video of a ``<car>/<video>`` partition key."""
        return self.video(*split_partition(partition_key))


def threads_when_alone(alone_threads: int, runs_in_progress: int, otherwise: int = 1, device: str = "cpu") -> int:
    """``alone_threads`` (-1: every core) while this run is the only one in progress on a CPU, else ``otherwise``
    (also where ``alone_threads`` is 0; ``runs_in_progress`` 0: unknown)."""
    alone = runs_in_progress == 1 and device == "cpu"
    return alone_threads if alone and alone_threads else otherwise


class _ModelResource(ConfigurableResource):
    """A learned model built lazily once per resource instance, i.e. once per worker process/run."""

    device: str = "cpu"
    torch_threads: int = 1  # see limit_torch_threads; 0 keeps torch's default
    # threads over a video's frames while its run is the only one in progress (0: one; -1: every core). Each
    # frame runs on one of them as it would alone, so the output is the same (pipeline.common.parallel)
    alone_frame_threads: int = 0
    _model: Any = PrivateAttr(default=None)

    def frame_threads(self, runs_in_progress: int) -> int:
        """Threads for per-frame extraction now, from the runs in progress (0: unknown) and the device."""
        return threads_when_alone(self.alone_frame_threads, runs_in_progress, device=self.device)

    def _cached(self, build: Callable[[], Any]) -> Any:
        if self._model is None:
            limit_torch_threads(self.torch_threads)
            self._model = build()
        return self._model


class LocalFeaturesResource(_ModelResource):
    """The paper's L: a named local-feature backend (sift, xfeat, aliked, disk)."""

    backend: str = Settings.features
    max_keypoints: int = Settings.max_keypoints

    # the per-video SfM fallback's backend as it applies ('' none; sfm_fallback), with its extractor and matcher
    fallback_features: str = ""
    _fallback: Any = PrivateAttr(default=None)

    def extractor(self) -> LocalFeatureExtractor:
        return self._cached(lambda: create_extractor(self.backend, max_keypoints=self.max_keypoints,
                                                     device=self.device))

    def fallback(self) -> Fallback | None:
        """The SfM fallback's extractor and matcher (pipeline.reconstruction.fallback), built once; None when off."""
        if not self.fallback_features:
            return None
        if self._fallback is None:
            limit_torch_threads(self.torch_threads)
            self._fallback = Fallback.create(FallbackConfig(features=self.fallback_features), device=self.device)
        return self._fallback


class MatcherResource(_ModelResource):
    """In-video matcher: ``mnn`` (mutual nearest neighbours, the paper's) or ``lightglue``."""

    name: str = Settings.matcher
    features: str = Settings.features
    # pairs matched at once, each on one torch thread, while its run is the only one in progress (0: one at a time;
    # -1: every core). Mutual nearest neighbours come out the same on any number of threads
    # (tests/reconstruction/test_matching.py), unlike a network's output (XFeat's differs in the sixth digit), so only
    # they take the idle cores
    alone_threads: int = 0

    def pair_threads(self, runs_in_progress: int) -> int:
        """Pairs matched at once now (match_pairs' ``threads``), from the runs in progress (0: unknown)."""
        if self.name != "mnn":
            return 1
        return threads_when_alone(self.alone_threads, runs_in_progress, device=self.device)

    def matcher(self) -> Matcher:
        return self._cached(lambda: create_matcher(self.name, features=self.features, device=self.device))

    def match(self, features: Sequence[Features], pairs: Sequence[tuple[int, int]],
              runs_in_progress: int) -> dict[tuple[int, int], np.ndarray]:
        """:func:`match_pairs` of ``pairs`` with this matcher, on the :meth:`pair_threads` the runs in progress give,
        each pair on one torch thread where several run at once: a pair's score blocks stay in its core's cache,
        0.67x the time of one pair at a time on torch's two threads (bench/bench_kernels.py)."""
        backend = self.matcher()  # built first: building it sets torch's threads, this call's own come after
        threads = self.pair_threads(runs_in_progress)
        with torch_threads(1 if threads != 1 else 0):
            return match_pairs(features, backend, pairs, threads=threads)


class ReconstructionSettings(ConfigurableResource):
    """Frame sampling and SfM options (defaults documented in README)."""

    num_frames: int = Settings.num_frames
    sampling: str = Settings.sampling
    max_long_side: int = Settings.max_long_side
    seed: int = Settings.seed
    min_model_size: int = SfmConfig.min_model_size
    num_threads: int = SfmConfig.num_threads
    # COLMAP's threads while this run is the only one in progress (0: num_threads regardless): a lone run (one
    # video added with the default --workers, the last of a batch) gets every core instead of its worker's share
    alone_threads: int = 0
    scratch_root: str = ""  # STORE/tmp in the code location ('' = the system temp folder)
    video_pairing: str = Settings.video_pairing
    pair_window: int = Settings.pair_window
    pair_retrieval: int = Settings.pair_retrieval
    mapper: str = Settings.mapper
    ba_schedule: str = Settings.ba_schedule

    def sampling_config(self) -> FrameSamplingConfig:
        return FrameSamplingConfig(num_frames=self.num_frames, strategy=self.sampling,
                                   max_long_side=self.max_long_side, seed=self.seed)

    def sfm_config(self, features: str, runs_in_progress: int = 0) -> SfmConfig:
        """The SfM options for matches of the ``features`` backend (it picks two-view verification's RANSAC trials:
        taken from the caller's features, not a setting of its own that could disagree with them);
        ``runs_in_progress`` (0: unknown) picks the threads (``alone_threads`` when 1)."""
        threads = threads_when_alone(self.alone_threads, runs_in_progress, otherwise=self.num_threads)
        return SfmConfig(min_model_size=self.min_model_size, num_threads=threads,
                         random_seed=self.seed, scratch_root=self.scratch_root or None, mapper=self.mapper,
                         ba_schedule=self.ba_schedule, ransac_max_trials=verification_trials(features))

    def frame_pairs(self, descriptors: np.ndarray) -> list[tuple[int, int]]:
        """The in-video frame pairs to match, from the frames' global descriptors ``(N, D)``."""
        return video_pairs(len(descriptors), self.video_pairing, self.pair_window, self.pair_retrieval,
                           descriptors)


class GlobalDescriptorResource(_ModelResource):
    """The paper's D: an image-level descriptor backend for cross-video frame retrieval."""

    backend: str = Settings.global_descriptor

    def descriptor(self) -> GlobalDescriptor:
        return self._cached(lambda: create_global_descriptor(self.backend, device=self.device))


class DenseFlowResource(_ModelResource):
    """The paper's G: a dense correspondence backend (pixelmap, xfeat_star, homography, none)."""

    backend: str = Settings.dense_flow

    def flow(self) -> DenseFlow:
        return self._cached(lambda: create_dense_flow(self.backend, device=self.device))


class AlignmentSettings(ConfigurableResource):
    """Cross-video alignment options (see pipeline.alignment.config.AlignmentConfig)."""

    num_frame_pairs: int = AlignmentConfig.num_frame_pairs
    match_mode: str = AlignmentConfig.match_mode
    tolerance_px: float = AlignmentConfig.tolerance_px
    interpolate_depth: bool = AlignmentConfig.interpolate_depth
    inlier_metric: str = AlignmentConfig.inlier_metric
    inlier_threshold: float = AlignmentConfig.inlier_threshold
    min_inliers: int = AlignmentConfig.min_inliers
    second_chance: bool = AlignmentConfig.second_chance
    triangulate_untracked: bool = AlignmentConfig.triangulate_untracked
    refine_merged: bool = Settings.refine_merged  # the merged model's joint bundle adjustment (per car)
    # cross-video features of their own ('' = the SfM features): one setting names both the extractor
    # (:meth:`extractor`) and the pairs' fingerprints (:meth:`match_tag`), so the two cannot disagree
    features: str = Settings.alignment_features
    matcher: str = Settings.alignment_matcher  # the cross-video local matches: mnn (the paper's) or lightglue
    _extractor: Any = PrivateAttr(default=None)
    _matchers: dict[str, Matcher] = PrivateAttr(default_factory=dict)

    def config(self) -> AlignmentConfig:
        return AlignmentConfig(num_frame_pairs=self.num_frame_pairs, match_mode=self.match_mode,
                               tolerance_px=self.tolerance_px, interpolate_depth=self.interpolate_depth,
                               inlier_metric=self.inlier_metric, inlier_threshold=self.inlier_threshold,
                               min_inliers=self.min_inliers,
                               second_chance=self.second_chance, triangulate_untracked=self.triangulate_untracked)

    def extractor(self, sfm: LocalFeaturesResource) -> LocalFeatureExtractor | None:
        """The cross-video features' extractor, with the SfM features' keypoint budget and device, built once per
        process; None where the pairs match with the SfM features themselves (``features`` '' or the same)."""
        if not self.features or self.features == sfm.backend:
            return None
        if self._extractor is None:
            limit_torch_threads(sfm.torch_threads)
            self._extractor = create_extractor(self.features, max_keypoints=sfm.max_keypoints, device=sfm.device,
                                               **ALIGNMENT_FEATURE_OPTIONS.get(self.features, {}))
        return self._extractor

    def cross_matcher(self, backend: str, device: str = "cpu", torch_threads: int = 1) -> Matcher | None:
        """The cross-video matcher for features of ``backend``, built once per process; None for mutual nearest
        neighbours. ValueError where ``backend`` has no LightGlue weights (SIFT)."""
        if self.matcher == "mnn":
            return None
        if backend not in self._matchers:
            limit_torch_threads(torch_threads)
            self._matchers[backend] = create_matcher(self.matcher, features=backend, device=device)
        return self._matchers[backend]

    _MATCH_FIELDS = ("num_frame_pairs", "match_mode", "tolerance_px", "interpolate_depth", "second_chance",
                     "features", "triangulate_untracked", "matcher")
    _EDGE_FIELDS = ("inlier_threshold", "min_inliers", "inlier_metric")

    def match_tag(self, flow_backend: str) -> str:
        """What the 3D-3D matches depend on besides the two videos: '' at the defaults, else a short hash.
        Part of the pairs' fingerprints, so ``howto3d run --match-mode verified`` re-matches every pair."""
        values = {**self._values(self._MATCH_FIELDS), "flow": flow_backend}
        defaults = {**AlignmentSettings()._values(self._MATCH_FIELDS), "flow": DenseFlowResource().backend}
        return settings_tag(values, defaults)

    def edge_tag(self) -> str:
        """What the similarity fit depends on besides the matches (see :meth:`match_tag`)."""
        return settings_tag(self._values(self._EDGE_FIELDS), AlignmentSettings()._values(self._EDGE_FIELDS))

    def _values(self, names: tuple[str, ...]) -> dict[str, object]:
        return {n: getattr(self, n) for n in names}


class SupervisionResource(ConfigurableResource):
    """The 2D supervision backends of text grounding run per video (``centre``, ``hands``).

    :meth:`locators` builds fresh locators, which the caller closes (see HandLocator). A backend whose
    optional dependency is missing (mediapipe for ``hands``) is left out with the reason, instead of
    failing every video.
    """

    backends: list[str] = list(PER_VIDEO_BACKENDS)
    frames_per_segment: int = 3
    hand_windows: bool = True  # hands: detect inside each segment's window (pipeline.grounding.hand_windows)
    # detectors (one thread each) over the windows' frames while the run is alone (0: one; -1: one per core); the
    # same detections at any count
    alone_frame_threads: int = 0

    def hand_windows_of(self, path: Path, narration: Narration, frames: FrameSet, model: SfmModel,
                        locators: list[FrameLocator],
                        runs_in_progress: int = 0) -> dict[int, list[HandDetection]] | None:
        """The ``hands`` detections inside each narration segment's window, or None (no ``hands`` locator, the
        option off, or a folder of images rather than a video file); ``runs_in_progress`` (0: unknown) picks the
        detectors' threads (:func:`threads_when_alone`)."""
        hands = next((loc for loc in locators if isinstance(loc, HandLocator)), None)
        if hands is None or not self.hand_windows or not path.is_file():
            return None
        registered = set(model.registered_names)
        threads = resolve_threads(threads_when_alone(self.alone_frame_threads, runs_in_progress))
        more = [HandLocator() for _ in range(threads - 1)]  # 0.02 s each once mediapipe is imported
        try:
            return hand_window_detections(path, narration.segments, frames, registered,
                                          [loc.detect for loc in (hands, *more)], FINGERTIPS,
                                          HandWindowConfig(per_segment=self.frames_per_segment))
        finally:
            for locator in more:
                locator.close()

    def locators(self) -> tuple[list[FrameLocator], dict[str, str]]:
        found, missing = [], {}
        for name in self.backends:
            try:
                found.append(create_locator(name))
            except ImportError as exc:
                missing[name] = str(exc)
        return found, missing


class TextEncoderResource(_ModelResource):
    """The frozen text encoder B used to compare narrations (``phrase_mil``)."""

    def encoder(self) -> TextEncoder:
        from pipeline.grounding.model import TextEncoder

        return self._cached(TextEncoder)


class GroundingSettings(ConfigurableResource):
    """Voxels and training of the grounding model (paper section 5: 20^3 voxels, top 500)."""

    backends: list[str] = list(Settings.grounding_backends)
    divisions: int = 20
    num_voxels: int = 500
    epochs: int = TrainConfig.epochs
    batch_size: int = TrainConfig.batch_size
    freeze_encoder: bool = TrainConfig.freeze_encoder
    label_sigma_voxels: float = TrainConfig.label_sigma_voxels
    seed: int = TrainConfig.seed
    holdout: float = TrainConfig.holdout
    # 0: every core while this is the only run in progress (the last, fan-in run of `howto3d run`), else one;
    # measured on the scale car's 25 texts: 17.4 s on two threads against 29.1 s on one
    torch_threads: int = 0
    warm_start_epochs: int = TrainConfig.warm_start_epochs  # > 0: start from the store's previous model
    augment: float = TrainConfig.augment  # probability a training text is perturbed (pipeline.grounding.augment)
    pooling: str = TrainConfig.pooling  # the text encoder's pooling (cls or mean)
    store_root: str = ""  # where the previous model is read for a warm start

    def previous_models(self) -> GroundingModels | None:
        """The store's current grounding model, for a warm start; None without one (or without a store)."""
        if self.warm_start_epochs <= 0 or not self.store_root:
            return None
        return Store(self.store_root).load_if_present(names.SHARED, names.GROUNDING_MODEL)

    def threads(self, runs_in_progress: int) -> int:
        if self.torch_threads > 0:
            return self.torch_threads
        return (os.cpu_count() or 1) if runs_in_progress <= 1 else 1

    def train_config(self) -> TrainConfig:
        return TrainConfig(epochs=self.epochs, batch_size=self.batch_size, freeze_encoder=self.freeze_encoder,
                           label_sigma_voxels=self.label_sigma_voxels, seed=self.seed, holdout=self.holdout,
                           warm_start_epochs=self.warm_start_epochs, augment=self.augment, pooling=self.pooling)


def own_alignment_features(settings: Settings) -> str:
    """The cross-video features' backend where it differs from the SfM features', else '' (the SfM features)."""
    return settings.alignment_features if settings.alignment_features != settings.features else ""


def sfm_fallback(settings: Settings) -> str:
    """The per-video SfM fallback's backend as it applies: '' where cross-video matching uses the SfM features
    themselves (a model built from other keypoints could not be matched by them) or it is the SfM backend."""
    fallback = settings.fallback_features
    return fallback if own_alignment_features(settings) and fallback != settings.features else ""


def alignment_features_tag(settings: Settings) -> str:
    """The ``alignment_features`` asset's settings tag: its own backend ('' for none) and the keypoint budget."""
    def values(s: Settings) -> dict[str, object]:
        return {"features": own_alignment_features(s), "max_keypoints": s.max_keypoints}
    return settings_tag(values(settings), values(DEFAULTS))


def alignment_settings(settings: Settings) -> AlignmentSettings:
    own = own_alignment_features(settings)
    return AlignmentSettings(num_frame_pairs=settings.num_frame_pairs, match_mode=settings.match_mode,
                             second_chance=settings.second_chance, features=own,
                             triangulate_untracked=settings.triangulate_untracked,
                             refine_merged=settings.refine_merged, matcher=settings.alignment_matcher,
                             inlier_metric=settings.edge_inliers)


def alignment_tags(settings: Settings) -> tuple[str, str]:
    """(match tag, edge tag) of the pairs' fingerprints under these settings."""
    alignment = alignment_settings(settings)
    return alignment.match_tag(settings.dense_flow), alignment.edge_tag()


def sfm_threads(workers: int) -> int:
    """COLMAP threads per partition so that ``workers`` partitions at once do not oversubscribe the cores
    (-1, all cores, for one at a time)."""
    return -1 if workers <= 1 else max(1, (os.cpu_count() or 1) // workers)


# run tag, and its value, of a part of a video's run that runs beside the rest of it (assets.registration.side_lanes,
# howto3d.runner)
LANE_TAG, SIDE_LANE = "howto3d/lane", "side"


def runs_in_progress(instance: DagsterInstance, lanes: bool = False) -> int:
    """How many runs of the store's Dagster instance are executing now (this one included); the side lanes of a
    video's run (``LANE_TAG``: one core for a short while beside its own chain) only with ``lanes``."""
    started = instance.get_runs_count(RunsFilter(statuses=[DagsterRunStatus.STARTED]))
    if lanes:
        return started
    return started - instance.get_runs_count(RunsFilter(statuses=[DagsterRunStatus.STARTED],
                                                        tags={LANE_TAG: SIDE_LANE}))


class StampsResource(ConfigurableResource):
    """The settings tag of every asset whose stamp depends on settings (:func:`stamp_tags`): the assets record
    their stamps with it and the planners compare against it, so both always use the same settings."""

    tags: dict[str, str] = {}


def stamp_tags(settings: Settings) -> dict[str, str]:
    """Asset name -> tag of the settings it depends on ('' at the defaults): per-video steps from
    ``Settings.tag``, the pairs' from the alignment resources (which also cover their internal constants)."""
    tags = {name: settings.tag(name) for name in (names.FRAMES, names.LOCAL_FEATURES, names.FEATURE_MATCHES,
                                                  names.GLOBAL_DESCRIPTORS)}
    # by the fallback as it applies: switching cross-video matching to the SfM features turns it off
    tags[names.SFM_MODEL] = replace(settings, fallback_features=sfm_fallback(settings)).tag(names.SFM_MODEL)
    tags[names.MATCHES_3D], tags[names.SIMILARITY_EDGE] = alignment_tags(settings)
    tags[names.ALIGNMENT_FEATURES] = alignment_features_tag(settings)
    tags[names.MERGED_MODEL] = settings.tag(names.MERGED_MODEL)  # refine_merged
    return tags


def build_resources(settings: Settings, io_manager: IOManager | None = None) -> dict[str, Any]:
    """The code location's resources under ``settings`` (artifacts in ``settings.store_root``)."""
    # a lone run of the local executor takes every core of its machine; a Dask worker's machine may hold others
    alone = -1 if settings.executor == "local" else 0
    return {
        "io_manager": io_manager or StoreIOManager(store_root=str(Path(settings.store_root).absolute())),
        "data_root": DataRootResource(path=str(Path(settings.data_root).absolute()),
                                      subtitle_language=settings.subtitle_language),
        "features": LocalFeaturesResource(backend=settings.features, max_keypoints=settings.max_keypoints,
                                          fallback_features=sfm_fallback(settings), alone_frame_threads=alone),
        "matcher": MatcherResource(name=settings.matcher, features=settings.features,
                                   alone_threads=alone),
        "settings": ReconstructionSettings(num_frames=settings.num_frames, sampling=settings.sampling,
                                           max_long_side=settings.max_long_side, seed=settings.seed,
                                           scratch_root=str(Store(settings.store_root).scratch),
                                           num_threads=sfm_threads(settings.workers),
                                           alone_threads=alone,
                                           video_pairing=settings.video_pairing, pair_window=settings.pair_window,
                                           pair_retrieval=settings.pair_retrieval, mapper=settings.mapper,
                                           ba_schedule=settings.ba_schedule),
        "descriptor": GlobalDescriptorResource(backend=settings.global_descriptor, alone_frame_threads=alone),
        "flow": DenseFlowResource(backend=settings.dense_flow),
        "alignment": alignment_settings(settings),
        "stamps": StampsResource(tags=stamp_tags(settings)),
        # every per-video backend is cheap (about 1 s per video): always computed, so choosing which
        # models to train (grounding_backends) never invalidates the per-video training points
        "supervision": SupervisionResource(backends=list(PER_VIDEO_BACKENDS), alone_frame_threads=alone),
        "text_encoder": TextEncoderResource(),
        "grounding_settings": GroundingSettings(backends=list(settings.grounding_backends),
                                                epochs=settings.grounding_epochs,
                                                freeze_encoder=settings.freeze_encoder,
                                                holdout=settings.grounding_holdout,
                                                warm_start_epochs=settings.grounding_warm_start,
                                                augment=settings.grounding_augment,
                                                pooling=settings.grounding_pooling,
                                                store_root=str(Path(settings.store_root).absolute())),
    }
