"""Shared fixtures: a tiny synthetic data root rendered once per test session, helpers to
write small videos, and the location of the real test sequences (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

PROJECT = Path(__file__).resolve().parent.parent
REAL_DATA = PROJECT.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not (REAL_DATA / "fountain-P11").is_dir():
        pytest.skip("real test sequences (../shared/data/real) are not available")
    return REAL_DATA


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `tiny` synthetic preset (1 car, 2 videos), rendered once."""
    from synthetic import generate

    out = tmp_path_factory.mktemp("tiny_data")
    generate("tiny", 0, out)
    return out


def textured_frames(n: int, size: tuple[int, int] = (320, 240), seed: int = 0) -> list[np.ndarray]:
    """``n`` BGR frames of a random texture panning to the right (for decoding tests)."""
    w, h = size
    rng = np.random.default_rng(seed)
    canvas = cv2.GaussianBlur((rng.random((h, w + 4 * n)) * 255).astype(np.uint8), (5, 5), 0)
    return [cv2.cvtColor(np.ascontiguousarray(canvas[:, 4 * i: 4 * i + w]), cv2.COLOR_GRAY2BGR) for i in range(n)]


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    """Write BGR frames with OpenCV (MJPG in .avi: frame-exact and always available)."""
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        writer.write(f)
    writer.release()
    return path


FOUNTAIN_TEST_SIZE = (768, 512)  # fountain-P11 frames (1536x1024) halved


def fountain_image(index: int, size: tuple[int, int] = FOUNTAIN_TEST_SIZE) -> np.ndarray:
    """fountain-P11 image ``index`` as (H, W, 3) uint8 RGB at ``size``; skips when the data set is absent."""
    path = REAL_DATA / "fountain-P11" / "images" / f"{index:04d}.jpg"
    if not path.is_file():
        pytest.skip(f"real data not available: {path}")
    image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)
