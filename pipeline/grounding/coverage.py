"""Is a query covered by what a car model's narrations taught the grounding model? (issue 14, item 5)

The grounding model always answers with a voxel, also for a part no video of the car shows (a battery query
on a car whose videos are about the air filter and the brake fluid). Coverage is the cosine similarity of the
query to the closest *taught* text of that car (a narration text with a usable training pair), both embedded
by the sentence encoder as shipped (all-MiniLM-L6-v2, not the fine-tuned copy inside the grounding model, whose
space is trained for voxels rather than for meaning). The similarity becomes a calibrated probability that
the query is covered through a logistic fit (:data:`COVERAGE_LOGIT`); below 0.5 (a similarity below
:data:`COVERED_MIN_SIMILARITY`) the query is "not covered", and the closest taught text is returned with it,
so that a user sees what the car's videos do talk about.

The fit used the seed sweep's seeds 11 and 12 (240 built-in and manual-wording queries over four car models,
100 of them about objects no video of the car shows; similarity alone separates them with a ROC AUC of 0.95,
and the grounding model's own entropy adds nothing); seeds 13-15 check it (docs/benchmarks.md "Not covered").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.grounding.training_pairs import OK, GroundingData

__all__ = ["COVERAGE_LOGIT", "COVERED_MIN_SIMILARITY", "Coverage", "coverage", "covered_probability",
           "taught_texts"]

COVERAGE_LOGIT = (14.84, -5.155)  # P(covered) = sigmoid(a * similarity + b), fitted on seeds 11-12
COVERED_MIN_SIMILARITY = -COVERAGE_LOGIT[1] / COVERAGE_LOGIT[0]  # P = 0.5: similarity 0.347


@dataclass(frozen=True)
class Coverage:
    similarity: float  # cosine similarity to the closest taught text, in [-1, 1]
    closest: str | None  # that text (None when the car was taught nothing)
    covered: bool
    probability: float  # calibrated probability that the query is covered


def covered_probability(similarity: float) -> float:
    """P(covered) of a query at ``similarity`` to its closest taught text (:data:`COVERAGE_LOGIT`)."""
    a, b = COVERAGE_LOGIT
    return float(1.0 / (1.0 + np.exp(-(a * similarity + b))))


def taught_texts(data: GroundingData) -> list[str]:
    """The distinct narration texts of a car model with at least one usable training pair (any backend)."""
    pairs = data.pairs
    return sorted(set(pairs.loc[pairs["status"] == OK, "text"].astype(str)))


def coverage(queries: np.ndarray, taught: np.ndarray, texts: Sequence[str],
             threshold: float = COVERED_MIN_SIMILARITY) -> list[Coverage]:
    """Coverage of each query.

    Args:
        queries: ``(Q, D)`` L2-normalised sentence embeddings of the queries.
        taught: ``(T, D)`` L2-normalised embeddings of the car's taught texts.
        texts: the ``T`` taught texts.
        threshold: least similarity of a covered query.

    Returns:
        One :class:`Coverage` per query; with no taught text every query is not covered (similarity -1).
    """
    if len(taught) != len(texts):
        raise ValueError(f"{len(taught)} taught embeddings for {len(texts)} texts")
    if len(taught) == 0:
        return [Coverage(-1.0, None, False, 0.0) for _ in range(len(queries))]
    sims = np.asarray(queries, np.float32) @ np.asarray(taught, np.float32).T
    best = sims.argmax(axis=1)
    return [Coverage(float(sims[i, j]), texts[j], bool(sims[i, j] >= threshold), covered_probability(sims[i, j]))
            for i, j in enumerate(best)]
