"""Resources: where data lives, the learned models (loaded once per worker process) and the
reconstruction settings. Each is plain configuration, so a step can run on any machine."""

from __future__ import annotations

from typing import Any

from dagster import ConfigurableResource
from pydantic import PrivateAttr

from pipeline.data_root import VideoSource, find_video
from pipeline.frames import FrameSamplingConfig
from pipeline.local_features import LocalFeatureExtractor, create_extractor
from pipeline.matching import Matcher, create_matcher
from pipeline.sfm import SfmConfig


class DataRootResource(ConfigurableResource):
    """The data root ``DATA/<car_model>/<video>``; partition keys are resolved against it."""

    path: str

    def video(self, car_key: str, video_key: str) -> VideoSource:
        return find_video(self.path, car_key, video_key)


class LocalFeaturesResource(ConfigurableResource):
    """The paper's L: a named local-feature backend (sift, xfeat, aliked, disk)."""

    backend: str = "xfeat"
    max_keypoints: int = 4096
    device: str = "cpu"
    _extractor: Any = PrivateAttr(default=None)

    def extractor(self) -> LocalFeatureExtractor:
        # Built lazily once per resource instance, i.e. once per worker process/run.
        if self._extractor is None:
            self._extractor = create_extractor(self.backend, max_keypoints=self.max_keypoints, device=self.device)
        return self._extractor


class MatcherResource(ConfigurableResource):
    """In-video matcher: ``mnn`` (mutual nearest neighbours, the paper's) or ``lightglue``."""

    name: str = "mnn"
    features: str = "xfeat"
    device: str = "cpu"
    _matcher: Any = PrivateAttr(default=None)

    def matcher(self) -> Matcher:
        if self._matcher is None:
            self._matcher = create_matcher(self.name, features=self.features, device=self.device)
        return self._matcher


class ReconstructionSettings(ConfigurableResource):
    """Frame sampling and SfM options (defaults documented in README)."""

    num_frames: int = 40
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
