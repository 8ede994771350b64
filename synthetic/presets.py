"""Benchmark size presets."""

from __future__ import annotations

from dataclasses import dataclass

from .layout import CAR_MODELS


@dataclass(frozen=True)
class Preset:
    """What :func:`~synthetic.generate.generate` writes: default cars, videos per car (inclusive
    range), frames per video (inclusive range), frame rate, output resolutions (W, H) to draw from,
    supersampling factor, optionally a fixed task list (one video per task), and the realism level
    (:data:`synthetic.realism.REALISM`: camera and scene degradations)."""

    name: str
    cars: tuple[str, ...]
    videos_per_car: tuple[int, int]
    frames: tuple[int, int]
    fps: float
    resolutions: tuple[tuple[int, int], ...]
    supersample: int = 2
    tasks: tuple[str, ...] | None = None
    realism: str = "clean"


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        "tiny", CAR_MODELS[:1], (2, 2), (60, 60), 10.0, ((640, 360),), tasks=("air_filter", "battery")
    ),
    "demo": Preset(
        "demo", (CAR_MODELS[0], CAR_MODELS[2]), (3, 4), (100, 120), 12.0, ((640, 360), (800, 450), (960, 540))
    ),
    "bench": Preset(
        "bench", CAR_MODELS, (4, 8), (80, 100), 10.0, ((640, 360), (800, 450), (960, 540)), realism="real"
    ),
    # One car model filmed ten times, long enough to sample 60 distinct frames per video: the scaling
    # curve of divide and conquer against one joint reconstruction (bench/bench_joint.py --scaling).
    "scale": Preset(
        "scale", CAR_MODELS[:1], (10, 10), (130, 150), 12.0, ((640, 360), (800, 450), (960, 540))
    ),
}
