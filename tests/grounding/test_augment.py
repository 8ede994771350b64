"""Text augmentation for spoken narration (pipeline.grounding.augment)."""

from __future__ import annotations

import numpy as np

from pipeline.grounding.augment import DROP, augment_batch, perturb

TEXT = "Okay, so now pull the dipstick all the way out and wipe it with a rag."


def test_perturbed_texts_are_lower_case_and_keep_most_words() -> None:
    rng = np.random.default_rng(0)
    words = set(TEXT.lower().replace(",", "").replace(".", "").split())
    outs = [perturb(TEXT, rng) for _ in range(400)]
    assert all(o == o.lower() and "," not in o and "." not in o for o in outs)
    assert all(set(o.split()) <= words and o for o in outs)  # no word of its own, never empty
    kept = np.mean([len(set(o.split())) / len(words) for o in outs])
    assert 1 - 2 * DROP < kept < 1, kept
    assert len({o for o in outs}) > 100  # varied
    assert perturb("dipstick", rng) == "dipstick"


def test_no_augmentation_leaves_the_texts_and_the_random_stream_alone() -> None:
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    assert augment_batch([TEXT, "b"], 0.0, rng) == [TEXT, "b"] and rng.bit_generator.state == before
    half = augment_batch([TEXT] * 200, 0.5, np.random.default_rng(1))
    assert 60 < sum(t != TEXT for t in half) < 140
