"""Per-video SfM: a video whose mapping yields no model is verified and mapped again at the next COLMAP seeds, and
a video that fails at every seed fails with one error naming it.

COLMAP's own failure on a knife-edge video is intermittent (multi-threaded registration), so the first
attempts' failure is planted by wrapping the mapper; every model kept is COLMAP's, checked against the truth."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthetic_arc_video

from pipeline.alignment.similarity import umeyama
from pipeline.reconstruction import sfm
from pipeline.reconstruction.sfm import ReconstructionError, SfmConfig, reconstruct_video


def _arc_centres(n: int) -> np.ndarray:
    """The true camera centres of :func:`synthetic_arc_video` (radius 5, 80 degrees from -40)."""
    angles = np.deg2rad(-40.0 + 80 * np.arange(n) / (n - 1))
    return np.stack([5 * np.sin(angles), np.full(n, -0.5), -5 * np.cos(angles)], 1)


def _failing_first(monkeypatch: pytest.MonkeyPatch, failures: int) -> list[int]:
    """Make the first ``failures`` mappings build no model; returns the seeds the mapper was called with."""
    seeds: list[int] = []
    real = sfm.run_mapper

    def mapper(db_path, image_dir, out_dir, config, num_frames):  # type: ignore[no-untyped-def]
        seeds.append(config.random_seed)
        return {} if len(seeds) <= failures else real(db_path, image_dir, out_dir, config, num_frames)

    monkeypatch.setattr(sfm, "run_mapper", mapper)
    return seeds


def test_failed_mapping_is_retried_at_the_next_seed(monkeypatch: pytest.MonkeyPatch) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    seeds = _failing_first(monkeypatch, failures=1)
    said: list[str] = []
    model = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1, random_seed=5),
                              progress=said.append)
    assert seeds == [5, 6]
    assert model.stats["mapper_attempts"] == 2
    assert model.reconstruction.num_reg_images() == len(names)
    assert any("could not initialise" in m and "verifying and mapping again at seed 6" in m for m in said), said
    # the retried model is a real one: its camera centres fit the true arc by a similarity within 1 % of its radius
    by_name = {im.name: im.projection_center() for im in model.reconstruction.images.values()}
    centres = np.array([by_name[n] for n in names])
    sim = umeyama(centres, _arc_centres(len(names)))
    assert np.linalg.norm(sim.apply(centres) - _arc_centres(len(names)), axis=1).max() < 0.05


def test_a_video_failing_at_every_seed_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    seeds = _failing_first(monkeypatch, failures=99)
    with pytest.raises(ReconstructionError, match=r"^test/arc: COLMAP could not initialise.*\(tried at 3 seeds\)$"):
        reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1))
    assert seeds == [0, 1, 2]


def test_one_attempt_is_not_retried(monkeypatch: pytest.MonkeyPatch) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    seeds = _failing_first(monkeypatch, failures=1)
    with pytest.raises(ReconstructionError, match=r"could not initialise a model from 10 frames \(too little"):
        reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1, mapper_attempts=1))
    assert seeds == [0]
