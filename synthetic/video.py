"""Camera effects (white balance, vignetting, motion blur, rolling shutter, sensor noise) and H.264 encoding
with PyAV."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from .realism import REALISM, Realism

MAX_BLUR_PX = REALISM["clean"].max_blur_px
AUTO_EXPOSURE_TARGET = 0.38
NOISE_BANK, NOISE_MARGIN = 4, 64  # mean linear intensity the smoothed auto exposure aims at


@dataclass
class CameraFx:
    """Per-video sensor/ISP look: channel gains (3,), noise sigma (0..1 units), vignetting strength,
    exposure time as a fraction of the frame interval (motion blur), slow exposure drift amplitude, the
    blur cap in pixels, the rolling-shutter readout as a fraction of the frame interval and the
    white-balance drift amplitude."""

    gains: np.ndarray
    noise: float
    vignette: float
    shutter: float
    drift: float
    max_blur_px: float = MAX_BLUR_PX
    readout: float = 0.0
    white_balance_drift: float = 0.0


def random_fx(rng: np.random.Generator, realism: Realism = REALISM["clean"], fps: float = 10.0) -> CameraFx:
    """Plausible phone-camera settings at a realism level (the draws do not depend on the level, so the
    ``clean`` stream is what it always was)."""
    return CameraFx(
        gains=np.clip(1 + rng.normal(0, 0.05, 3), 0.88, 1.12),
        noise=float(rng.uniform(*realism.noise)),
        vignette=float(rng.uniform(0.1, 0.3)),
        shutter=float(rng.uniform(0.25, 0.5)),
        drift=float(rng.uniform(*realism.exposure_drift)),
        max_blur_px=realism.max_blur_px,
        readout=min(realism.readout_s * fps, 0.95),
        white_balance_drift=realism.white_balance_drift,
    )


def _vignette_map(width: int, height: int, strength: float) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((x - width / 2) ** 2 + (y - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
    return (1 - strength * r2**1.5)[:, :, None].astype(np.float32)


def blur_kernel(motion_px: np.ndarray, max_px: float = MAX_BLUR_PX) -> np.ndarray | None:
    """Normalised line kernel for an image motion (2,) in pixels during the exposure (capped at ``max_px``),
    None if shorter than 0.75 px."""
    length = float(np.linalg.norm(motion_px))
    if length < 0.75:
        return None
    if length > max_px:
        motion_px, length = motion_px * (max_px / length), max_px
    half = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    for f in np.linspace(-0.5, 0.5, 4 * int(np.ceil(length)) + 1):
        x, y = half + f * motion_px[0], half + f * motion_px[1]
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        ax, ay = x - x0, y - y0
        k[y0, x0] += (1 - ax) * (1 - ay)
        k[y0, x0 + 1] += ax * (1 - ay)
        k[y0 + 1, x0] += (1 - ax) * ay
        k[y0 + 1, x0 + 1] += ax * ay
    return k / k.sum()


_WB_PHASES = np.array([0.0, 2.1, 4.2])  # the three channels drift out of step


def rolling_shutter(img: np.ndarray, skew_px: np.ndarray) -> np.ndarray:
    """Row-wise shift of img (H,W,C) as a rolling shutter records it: the scene moves by ``skew_px`` (2,)
    between the top and the bottom row's readout; the middle row stays where it was (the pose is the
    middle row's). Shear for horizontal motion, stretch for vertical; no-op below 0.25 px."""
    if float(np.linalg.norm(skew_px)) < 0.25:
        return img
    h, w = img.shape[:2]
    rows = np.arange(h, dtype=np.float32)[:, None] / max(h - 1, 1) - 0.5
    grid_x, grid_y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    map_x = grid_x - rows * np.float32(skew_px[0])
    map_y = grid_y - rows * np.float32(skew_px[1])
    return cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


class Effects:
    """Applies :class:`CameraFx` to rendered frames; deterministic given the generator."""

    def __init__(self, fx: CameraFx, width: int, height: int, rng: np.random.Generator) -> None:
        self.fx = fx
        self.vig = _vignette_map(width, height, fx.vignette)
        self.rng = rng
        self.phase = float(rng.uniform(0, 2 * np.pi))
        self.exposure: float | None = None
        m = NOISE_MARGIN
        self.noise_bank = rng.standard_normal((NOISE_BANK, height + m, width + m, 3), dtype=np.float32)

    def apply(self, rgb: np.ndarray, t: float, motion_px: np.ndarray) -> np.ndarray:
        """rgb (H,W,3) float32 in [0,1] -> uint8 (H,W,3); motion_px (2,) image motion during the exposure.
        Call once per frame in order (the auto exposure is smoothed over frames)."""
        k = blur_kernel(motion_px * self.fx.shutter, self.fx.max_blur_px)
        img = cv2.filter2D(rgb, -1, k, borderType=cv2.BORDER_REFLECT) if k is not None else rgb
        img = rolling_shutter(img, motion_px * self.fx.readout)
        target = np.clip(AUTO_EXPOSURE_TARGET / max(float(img[::4, ::4].mean()), 1e-3), 0.8, 2.5)
        self.exposure = target if self.exposure is None else self.exposure + 0.25 * (target - self.exposure)
        expo = self.exposure * (1 + self.fx.drift * np.sin(0.6 * t + self.phase))
        gains = self.fx.gains * (1 + self.fx.white_balance_drift * np.sin(0.4 * t + self.phase + _WB_PHASES))
        img = img * self.vig * (gains * expo).astype(np.float32)
        h, w = img.shape[:2]
        k, dy, dx = self.rng.integers(NOISE_BANK), *self.rng.integers(0, NOISE_MARGIN, 2)
        noise = self.noise_bank[k, dy : dy + h, dx : dx + w]  # a random shift of a pre-drawn noise frame
        img = img + (self.fx.noise * np.sqrt(0.3 + img)) * noise
        return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)


class H264Writer:
    """Writes RGB uint8 frames to an .mp4 (libx264, yuv420p, constant frame rate)."""

    def __init__(self, path: Path, width: int, height: int, fps: float, crf: int = 21) -> None:
        self.container = av.open(str(path), mode="w")
        self.stream = self.container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        self.stream.width, self.stream.height = width, height
        self.stream.pix_fmt = "yuv420p"
        self.stream.options = {"crf": str(crf), "preset": "veryfast", "tune": "film"}
        self.count = 0

    def write(self, rgb: np.ndarray) -> None:
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.count
        self.count += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
