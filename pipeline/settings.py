"""The settings of one howto3d store: every user-facing option, its default and its valid values.

One object used by the CLI (``howto3d run`` flags), the Dagster code location (``dagster dev``,
from ``HOWTO3D_*`` environment variables), the sensor and schedules (through the code location)
and the benchmarks. Algorithm defaults live in each stage's own config dataclass
(``FrameSamplingConfig``, ``AlignmentConfig``, ``TrainConfig``); the fields here take theirs from
there, so each default is written once.

Construction validates every field and raises one ``ValueError`` naming the bad value and the
valid ones.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from typing import Any

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.cross_matching import MATCH_MODES
from pipeline.alignment.dense_flow import available_dense_flows
from pipeline.alignment.global_descriptors import available_global_descriptors
from pipeline.grounding.config import TrainConfig
from pipeline.grounding.supervision import SUPERVISION_BACKENDS
from pipeline.reconstruction.frames import SAMPLING_STRATEGIES, FrameSamplingConfig
from pipeline.reconstruction.local_features import available_backends
from pipeline.reconstruction.matching import available_matchers

STAGES = ("videos", "pairs", "cars", "grounding")  # what `howto3d run --stages` can limit the work to


@dataclass(frozen=True)
class Settings:
    """Where the data and the store are, and how every stage runs (README "Commands" documents each)."""

    data_root: str  # DATA/<car_model>/<video>
    store_root: str  # the artifact store (any path all workers share)
    features: str = "xfeat"  # local features L: sift, xfeat, aliked, disk
    max_keypoints: int = 2048  # keypoints per frame
    matcher: str = "mnn"  # in-video matcher: mnn (the paper's) or lightglue
    num_frames: int = FrameSamplingConfig.num_frames  # frames sampled per video
    sampling: str = FrameSamplingConfig.strategy  # random (the paper's), uniform, sharpness
    max_long_side: int = FrameSamplingConfig.max_long_side  # stored frames are resized to this long side
    seed: int = 0  # frame sampling and SfM seed
    global_descriptor: str = "gem_xfeat"  # retrieval descriptor D
    dense_flow: str = "pixelmap"  # dense flow G: pixelmap, xfeat_star, homography, none
    match_mode: str = AlignmentConfig.match_mode  # cross-video 2D matches: combined, local, flow, verified
    num_frame_pairs: int = AlignmentConfig.num_frame_pairs  # N_M frame pairs per video pair
    grounding_backends: tuple[str, ...] = SUPERVISION_BACKENDS  # supervision backends trained, one model each
    grounding_epochs: int = TrainConfig.epochs
    freeze_encoder: bool = TrainConfig.freeze_encoder  # train only the per-car heads
    workers: int = 2  # concurrent steps of the code location's multiprocess executor

    def __post_init__(self) -> None:
        object.__setattr__(self, "grounding_backends", tuple(self.grounding_backends))
        _choice("features", self.features, available_backends())
        _choice("matcher", self.matcher, available_matchers())
        _choice("sampling", self.sampling, SAMPLING_STRATEGIES)
        _choice("global_descriptor", self.global_descriptor, available_global_descriptors())
        _choice("dense_flow", self.dense_flow, available_dense_flows())
        _choice("match_mode", self.match_mode, MATCH_MODES)
        for backend in self.grounding_backends:
            _choice("grounding_backends", backend, SUPERVISION_BACKENDS)
        _at_least("num_frames", self.num_frames, 2)
        for name in ("max_keypoints", "max_long_side", "num_frame_pairs", "grounding_epochs", "workers"):
            _at_least(name, getattr(self, name), 1)

    @staticmethod
    def from_env(environ: dict[str, str] | None = None) -> Settings:
        """Settings from ``HOWTO3D_<FIELD>`` variables (``HOWTO3D_DATA`` / ``HOWTO3D_STORE`` for the roots);
        unset ones keep their defaults. For ``dagster dev -w workspace.yaml``."""
        env = os.environ if environ is None else environ
        values: dict[str, Any] = {"data_root": env.get("HOWTO3D_DATA", "data"),
                                  "store_root": env.get("HOWTO3D_STORE", "store")}
        for f in fields(Settings):
            raw = env.get(f"HOWTO3D_{f.name.upper()}")
            if raw is not None and f.name not in values:
                values[f.name] = _parse(raw, Settings.__dataclass_fields__[f.name].default)
        return Settings(**values)


def _parse(raw: str, default: object) -> object:
    if isinstance(default, bool):
        return raw.strip().lower() in ("1", "true", "yes", "on")
    if isinstance(default, int):
        return int(raw)
    if isinstance(default, tuple):
        return tuple(p for p in raw.replace(",", " ").split() if p)
    return raw


def _choice(name: str, value: str, valid: tuple[str, ...] | list[str]) -> None:
    if value not in valid:
        raise ValueError(f"{name}: unknown value {value!r}; valid: {', '.join(valid)}")


def _at_least(name: str, value: int, low: int) -> None:
    if value < low:
        raise ValueError(f"{name}: {value} is too small; must be at least {low}")
