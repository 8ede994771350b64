"""Shared fixtures: a tiny synthetic data root rendered once per test session, helpers to
write small videos, and the location of the real test sequences (skipped when absent)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.reconstruction.local_features import Features
from pipeline.settings import Settings
from synthetic.camera import look_at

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


def tiny_run_settings(data: Path, store: Path, **changes: object) -> Settings:
    """Small settings for end-to-end runs of the tiny preset (8 frames, one grounding backend)."""
    base = Settings(data_root=str(data), store_root=str(store), max_keypoints=1024, num_frames=8, num_frame_pairs=4,
                    grounding_epochs=1, grounding_backends=("centre",), freeze_encoder=True, workers=1)
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="session")
def tiny_run(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    """A finished in-process run of the tiny preset (what other engines must reproduce, and the UI shows)."""
    from howto3d.runner import run_pipeline

    config = tiny_run_settings(tiny_data, tmp_path_factory.mktemp("tiny_run_store"))
    outcomes = run_pipeline(config, out=lambda _s: None)
    assert outcomes and all(o.success for o in outcomes), [o.failures for o in outcomes]
    return config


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


def random_texture(seed: int, size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """(H, W, 3) uint8 RGB blurred random colour texture with a few shapes (``size`` = (width, height))."""
    w, h = size
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 2.0)
    for _ in range(12):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.circle(image, centre, int(rng.integers(8, 40)), colour, -1)
    return image


ARC_SIZE = (640, 480)
ARC_FOCAL = 520.0


def synthetic_arc_video(n: int = 10, points: int = 1500, seed: int = 0, mirror: bool = False, noise_seed: int = 1,
                        arc_start_deg: float = -40.0) -> tuple[list[str], list[Features], dict, list[np.ndarray]]:
    """Keypoints of ``n`` frames on an arc around random points in a box (x mirrored with ``mirror``), their
    descriptors zero; matches are the true correspondences plus 20 % outliers. Point ``k`` of the box is
    keypoint ``i`` of frame ``f`` where ``visible[f][i] == k`` (the fourth value), so two such videos
    share their points' identities."""
    world = np.random.default_rng(seed).uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 0.5], (points, 3))
    rng = np.random.default_rng(noise_seed)
    if mirror:
        world[:, 0] *= -1
    names, feats, visible = [], [], []
    for k in range(n):
        angle = np.deg2rad(arc_start_deg + 80 * k / (n - 1))
        pose = look_at(np.array([5 * np.sin(angle), -0.5, -5 * np.cos(angle)]), np.zeros(3), up=np.array([0, 1.0, 0]))
        cam = world @ pose[:, :3].T + pose[:, 3]
        xy = ARC_FOCAL * cam[:, :2] / cam[:, 2:] + np.array(ARC_SIZE) / 2
        ok = (cam[:, 2] > 0) & (xy[:, 0] > 0) & (xy[:, 0] < ARC_SIZE[0]) & (xy[:, 1] > 0) & (xy[:, 1] < ARC_SIZE[1])
        ids = np.flatnonzero(ok)
        kp = (xy[ids] + rng.normal(0, 0.3, (len(ids), 2))).astype(np.float32)
        names.append(f"{k:06d}")
        feats.append(Features(kp, np.zeros((len(ids), 8), np.float32), np.ones(len(ids), np.float32), ARC_SIZE, "test"))
        visible.append(ids)
    matches = {}
    for i in range(n):
        for j in range(i + 1, n):
            common, ia, ja = np.intersect1d(visible[i], visible[j], return_indices=True)
            m = np.stack([ia, ja], 1)
            bad = rng.choice(len(m), len(m) // 5, replace=False)
            m[bad, 1] = rng.integers(0, len(visible[j]), len(bad))
            matches[(i, j)] = m.astype(np.int64)
    return names, feats, matches, visible
