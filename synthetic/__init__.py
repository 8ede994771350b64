"""Deterministic synthetic narrated car-maintenance videos with ground truth (see docs/synthetic.md)."""

from .dataroot import generate
from .layout import CAR_MODELS, TARGET_OBJECTS
from .presets import PRESETS, Preset
from .realism import REALISM, Realism

__all__ = ["CAR_MODELS", "PRESETS", "TARGET_OBJECTS", "REALISM", "Preset", "Realism", "generate"]
