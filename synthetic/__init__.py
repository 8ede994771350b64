"""Deterministic synthetic narrated car-maintenance videos with ground truth (see docs/synthetic.md)."""

from .dataroot import generate
from .layout import CAR_MODELS, TARGET_OBJECTS
from .presets import PRESETS, Preset

__all__ = ["CAR_MODELS", "PRESETS", "TARGET_OBJECTS", "Preset", "generate"]
