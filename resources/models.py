"""Resources: where data lives, the learned models (loaded once per worker process) and the
reconstruction settings. Each is plain configuration, so a step can run on any machine."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dagster import ConfigurableResource
from pydantic import PrivateAttr

from pipeline.data_root import VideoSource, find_video
from pipeline.dense_flow import DenseFlow, create_dense_flow
from pipeline.frames import FrameSamplingConfig
from pipeline.global_descriptors import GlobalDescriptor, create_global_descriptor
from pipeline.local_features import LocalFeatureExtractor, create_extractor
from pipeline.matching import Matcher, create_matcher
from pipeline.sfm import SfmConfig
from pipeline.video_alignment import AlignmentConfig


def limit_torch_threads(threads: int) -> None:
    """Cap torch's intra-op threads for this worker process.

    Measured on the 2-core machine with other work running: XFeat took 1.8 s per frame with
    torch's default 2 threads against 0.34 s with 1 (thread oversubscription). Scale-out
    comes from running partitions in parallel, so one thread per worker is the default.
    """
    if threads > 0:
        import torch

        torch.set_num_threads(threads)


class DataRootResource(ConfigurableResource):
    """The data root ``DATA/<car_model>/<video>``; partition keys are resolved against it."""

    path: str

    def video(self, car_key: str, video_key: str) -> VideoSource:
        return find_video(self.path, car_key, video_key)


class _ModelResource(ConfigurableResource):
    """A learned model built lazily once per resource instance, i.e. once per worker process/run."""

    device: str = "cpu"
    torch_threads: int = 1  # see limit_torch_threads; 0 keeps torch's default
    _model: Any = PrivateAttr(default=None)

    def _cached(self, build: Callable[[], Any]) -> Any:
        if self._model is None:
            limit_torch_threads(self.torch_threads)
            self._model = build()
        return self._model


class LocalFeaturesResource(_ModelResource):
    """The paper's L: a named local-feature backend (sift, xfeat, aliked, disk)."""

    backend: str = "xfeat"
    max_keypoints: int = 2048

    def extractor(self) -> LocalFeatureExtractor:
        return self._cached(lambda: create_extractor(self.backend, max_keypoints=self.max_keypoints,
                                                     device=self.device))


class MatcherResource(_ModelResource):
    """In-video matcher: ``mnn`` (mutual nearest neighbours, the paper's) or ``lightglue``."""

    name: str = "mnn"
    features: str = "xfeat"

    def matcher(self) -> Matcher:
        return self._cached(lambda: create_matcher(self.name, features=self.features, device=self.device))


class ReconstructionSettings(ConfigurableResource):
    """Frame sampling and SfM options (defaults documented in README)."""

    num_frames: int = 30
    sampling: str = "sharpness"
    max_long_side: int = 1024
    seed: int = 0
    min_model_size: int = 6
    num_threads: int = -1

    def sampling_config(self) -> FrameSamplingConfig:
        return FrameSamplingConfig(num_frames=self.num_frames, strategy=self.sampling,
                                   max_long_side=self.max_long_side, seed=self.seed)

    def sfm_config(self) -> SfmConfig:
        return SfmConfig(min_model_size=self.min_model_size, num_threads=self.num_threads,
                         random_seed=self.seed)


class GlobalDescriptorResource(_ModelResource):
    """The paper's D: an image-level descriptor backend for cross-video frame retrieval."""

    backend: str = "gem_xfeat"

    def descriptor(self) -> GlobalDescriptor:
        return self._cached(lambda: create_global_descriptor(self.backend, device=self.device))


class DenseFlowResource(_ModelResource):
    """The paper's G: a dense correspondence backend (pixelmap, xfeat_star, homography, none)."""

    backend: str = "pixelmap"

    def flow(self) -> DenseFlow:
        return self._cached(lambda: create_dense_flow(self.backend, device=self.device))


class AlignmentSettings(ConfigurableResource):
    """Cross-video alignment options (see pipeline.video_alignment.AlignmentConfig)."""

    num_frame_pairs: int = 20
    match_mode: str = "combined"
    tolerance_px: float = 8.0
    interpolate_depth: bool = False
    inlier_threshold: float = 0.02
    min_inliers: int = 15

    def config(self) -> AlignmentConfig:
        return AlignmentConfig(num_frame_pairs=self.num_frame_pairs, match_mode=self.match_mode,
                               tolerance_px=self.tolerance_px, interpolate_depth=self.interpolate_depth,
                               inlier_threshold=self.inlier_threshold, min_inliers=self.min_inliers)
