""""Not covered" (issue 14, item 5): a query about a part no video of the car talks about is flagged, with the
closest taught instruction; a query about a taught part is not."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.grounding.coverage import (
    COVERED_MIN_SIMILARITY,
    coverage,
    covered_probability,
    taught_texts,
)
from pipeline.grounding.model import TextEncoder
from pipeline.grounding.training_pairs import OK, GroundingData
from pipeline.grounding.voxels import VoxelGrid

TAUGHT = ["pull the oil dipstick out and wipe it clean", "check the oil level on the dipstick",
          "twist the cap off the brake fluid reservoir", "top up the brake fluid to the max line"]


def test_verdicts_follow_the_similarity_and_name_the_closest_text() -> None:
    taught = np.eye(3, dtype=np.float32)
    queries = np.array([[1.0, 0, 0], [0.6, 0.8, 0], [0.2, 0.1, 0.97]], np.float32)
    queries /= np.linalg.norm(queries, axis=1, keepdims=True)
    verdicts = coverage(queries, taught, ["a", "b", "c"])
    assert [v.closest for v in verdicts] == ["a", "b", "c"]
    assert [v.covered for v in verdicts] == [True, True, True]
    low = coverage(np.array([[0.3, 0.3, 0.3]], np.float32) / np.sqrt(0.27), taught * 0 + np.array([1.0, 0, 0]),
                   ["x"] * 3)[0]
    assert low.similarity == pytest.approx(1 / np.sqrt(3), abs=1e-5) and low.covered  # 0.577 > 0.347
    assert coverage(np.ones((2, 3), np.float32), np.zeros((0, 3), np.float32), []) == [
        coverage(np.ones((1, 3), np.float32), np.zeros((0, 3), np.float32), [])[0]] * 2
    assert covered_probability(COVERED_MIN_SIMILARITY) == pytest.approx(0.5)
    assert covered_probability(0.1) < 0.1 < 0.9 < covered_probability(0.6)
    with pytest.raises(ValueError, match="2 taught embeddings for 1 texts"):
        coverage(queries, taught[:2], ["a"])


def test_sentence_encoder_tells_taught_parts_from_absent_ones() -> None:
    """Clear cases with the real encoder; how often it is right over the seed sweep's queries (not always:
    "unscrew the old spark plugs" is close to "twist the cap off" in this space) is measured in
    docs/benchmarks.md, not here."""
    encoder = TextEncoder()
    taught = encoder.embed(TAUGHT)
    covered = ["remove the dipstick and read the engine oil", "add brake fluid to the master cylinder reservoir"]
    absent = ["disconnect the negative battery cable", "replace the engine air filter element"]
    verdicts = coverage(encoder.embed(covered + absent), taught, TAUGHT)
    assert [v.covered for v in verdicts] == [True, True, False, False], [v.similarity for v in verdicts]
    assert "dipstick" in verdicts[0].closest and "brake" in verdicts[1].closest


def test_taught_texts_are_those_with_a_usable_pair() -> None:
    grid = VoxelGrid(np.zeros(3), np.ones(3), 20, np.zeros((1, 3), int), np.ones(1))
    pairs = pd.DataFrame({"video": "v", "backend": ["centre", "hands", "centre"], "segment": [0, 0, 1],
                          "text": ["check the dipstick", "check the dipstick", "like and subscribe"], "frame": "f",
                          "X": 0.0, "Y": 0.0, "Z": 0.0, "voxel": 0, "status": [OK, OK, "not registered"]})
    assert taught_texts(GroundingData("car", "v", grid, pairs)) == ["check the dipstick"]
