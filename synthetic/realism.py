"""How close to real handheld footage the renders are: named levels of camera and scene degradations.

``clean`` is the renderer as it always was (its random streams are untouched, so old data roots are
reproduced byte for byte). ``real`` adds what real maintenance videos have and plain renders lack, at
levels measured on phone footage:

- motion blur of up to 12 px (a 1/30-1/50 s indoor exposure during a quick pan), where ``clean`` caps
  it at 2.5 px;
- rolling-shutter skew: rows are read out top to bottom over ``readout_s`` (phones: 20-33 ms), so a
  pan shears the image; the ground-truth pose stays that of the middle row;
- stronger auto-exposure drift and a slow white-balance drift per channel;
- stronger sensor noise and a YouTube-like bitrate (libx264 crf 31: about 0.5-1 Mbit/s at 640x360-
  960x540, what a 720p upload is re-encoded to);
- specular highlights three times as strong (wet metal, glossy plastic) that move with the camera;
- a hand in the picture for most of every dwell (the work area is occluded for long stretches);
- low-texture surfaces: the paint, the engine cover and the plastics keep a third of their contrast;
- repeated parts: shared materials repeat every 15 cm, so identical-looking covers, bolts and ribbed
  plastics appear all over the bay (what fooled the courtyard model of repeated facades).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Realism:
    """One level of degradations (see the module docstring); every field's ``clean`` value is a no-op."""

    name: str
    max_blur_px: float  # cap on the motion-blur length
    readout_s: float  # rolling-shutter readout time, top row to bottom row; 0 = global shutter
    noise: tuple[float, float]  # sensor noise sigma range (0..1 intensity units)
    exposure_drift: tuple[float, float]  # amplitude range of the slow exposure oscillation
    white_balance_drift: float  # amplitude of the slow per-channel gain oscillation
    crf: int  # libx264 constant rate factor (higher = lower bitrate)
    specular_gain: float  # multiplier of every material's specular strength
    hand_every_dwell: bool  # a hand action in every dwell, not in about 70 % of them
    hand_span: tuple[float, float]  # fractions of a dwell cut at its start and at its end
    texture_contrast: float  # kept contrast of the low-texture materials (1 = unchanged)
    repeat_texels: int  # shared materials repeat with this period in texels (0 = no repetition)


REALISM: dict[str, Realism] = {
    "clean": Realism("clean", 2.5, 0.0, (0.006, 0.014), (0.0, 0.04), 0.0, 21, 1.0, False, (0.0, 0.0), 1.0, 0),
    "real": Realism("real", 12.0, 0.028, (0.012, 0.03), (0.05, 0.12), 0.05, 31, 3.0, True, (0.05, 0.05), 0.33, 100),
}


def realism_level(name: str) -> Realism:
    """The named level; a clear error listing the valid names otherwise."""
    if name not in REALISM:
        raise ValueError(f"realism: unknown level {name!r}; valid: {', '.join(REALISM)}")
    return REALISM[name]
