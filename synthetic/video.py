"""Camera effects (white balance, vignetting, motion blur, sensor noise) and H.264 encoding with PyAV."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

MAX_BLUR_PX = 2.5
AUTO_EXPOSURE_TARGET = 0.38
NOISE_BANK, NOISE_MARGIN = 4, 64  # mean linear intensity the smoothed auto exposure aims at


@dataclass
class CameraFx:
    """Per-video sensor/ISP look: channel gains (3,), noise sigma (0..1 units), vignetting strength,
    exposure time as a fraction of the frame interval (motion blur), slow exposure drift amplitude."""

    gains: np.ndarray
    noise: float
    vignette: float
    shutter: float
    drift: float


def random_fx(rng: np.random.Generator) -> CameraFx:
    """Plausible phone-camera settings."""
    return CameraFx(
        gains=np.clip(1 + rng.normal(0, 0.05, 3), 0.88, 1.12),
        noise=float(rng.uniform(0.006, 0.014)),
        vignette=float(rng.uniform(0.1, 0.3)),
        shutter=float(rng.uniform(0.25, 0.5)),
        drift=float(rng.uniform(0.0, 0.04)),
    )


def _vignette_map(width: int, height: int, strength: float) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((x - width / 2) ** 2 + (y - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
    return (1 - strength * r2**1.5)[:, :, None].astype(np.float32)


def blur_kernel(motion_px: np.ndarray) -> np.ndarray | None:
    """Normalised line kernel for an image motion (2,) in pixels during the exposure (capped at MAX_BLUR_PX),
    None if shorter than 0.75 px."""
    length = float(np.linalg.norm(motion_px))
    if length < 0.75:
        return None
    if length > MAX_BLUR_PX:
        motion_px, length = motion_px * (MAX_BLUR_PX / length), MAX_BLUR_PX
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
        k = blur_kernel(motion_px * self.fx.shutter)
        img = cv2.filter2D(rgb, -1, k, borderType=cv2.BORDER_REFLECT) if k is not None else rgb
        target = np.clip(AUTO_EXPOSURE_TARGET / max(float(img[::4, ::4].mean()), 1e-3), 0.8, 2.5)
        self.exposure = target if self.exposure is None else self.exposure + 0.25 * (target - self.exposure)
        expo = self.exposure * (1 + self.fx.drift * np.sin(0.6 * t + self.phase))
        img = img * self.vig * (self.fx.gains * expo).astype(np.float32)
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
