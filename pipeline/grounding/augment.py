"""Text augmentation for training the grounding model on spoken narration (issue 14, item 3).

Narrations are speech: auto-captions without case or punctuation, words dropped or misheard, restarts that repeat
a few words, loose word order. :func:`perturb` applies noise of those kinds to a training text, with no vocabulary
of its own (no filler or synonym lists: the model should not learn a generator's word lists), so that the text
encoder learns to ground the same instruction however it was spoken.
"""

from __future__ import annotations

import re

import numpy as np

DROP = 0.1  # each word dropped with this probability (at least one word is kept)
REPEAT = 0.2  # probability of a restart: the first 1-3 words said twice
SWAP = 0.1  # probability of one pair of neighbouring words swapped


def perturb(text: str, rng: np.random.Generator) -> str:
    """``text`` lower-cased without punctuation, with dropped words, a restart and a swap, each at its rate."""
    words = re.sub(r"[^\w\s']", " ", text.lower()).split()
    if len(words) < 2:
        return " ".join(words) or text
    kept = [w for w in words if rng.random() >= DROP] or [words[int(rng.integers(len(words)))]]
    if len(kept) > 2 and rng.random() < REPEAT:
        k = int(rng.integers(1, min(3, len(kept) - 1) + 1))
        kept = kept[:k] + kept
    if len(kept) > 2 and rng.random() < SWAP:
        i = int(rng.integers(len(kept) - 1))
        kept[i], kept[i + 1] = kept[i + 1], kept[i]
    return " ".join(kept)


def augment_batch(texts: list[str], p: float, rng: np.random.Generator) -> list[str]:
    """Each text perturbed with probability ``p`` (0: the texts unchanged, and no random numbers drawn)."""
    if p <= 0:
        return texts
    return [perturb(t, rng) if rng.random() < p else t for t in texts]
