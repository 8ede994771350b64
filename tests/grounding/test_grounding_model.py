"""The grounding model B + C on a small seeded task: narration-like sentences about four objects,
each object at its own voxel; held-out instruction-style queries must land on the right voxel."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.grounding.config import TrainConfig
from pipeline.grounding.model import (
    GroundingModel,
    GroundingModels,
    TextEncoder,
    TrainedGrounding,
    train_grounding,
    training_set,
)

TRAIN = {
    0: ["pull out the dipstick", "wipe the oil dipstick clean", "read the level on the dip stick",
        "push the dipstick back in"],
    1: ["unclip the air filter box", "pull the old air filter out", "the air cleaner lid comes off",
        "drop the new filter in the air box"],
    2: ["loosen the negative battery terminal", "take the negative cable off first",
        "the ground cable goes back on last", "wiggle the negative clamp off the post"],
    3: ["check the brake fluid reservoir", "twist the cap off the brake fluid tank",
        "top up the brake reservoir to max", "use fresh fluid in the brake fluid bottle"],
}
QUERIES = {0: "remove the dipstick and check the engine oil", 1: "replace the engine air filter element",
           2: "disconnect the negative battery cable", 3: "add brake fluid to the master cylinder reservoir"}


@pytest.fixture(scope="module")
def encoder() -> TextEncoder:
    return TextEncoder()


def _sets(centres: np.ndarray) -> list:
    texts = [t for k, ts in TRAIN.items() for t in ts]
    labels = [k for k, ts in TRAIN.items() for _ in ts]
    return [training_set("car_a", texts, labels, centres, 0.1, sigma_voxels=0.0),
            training_set("car_b", texts, [3 - k for k in labels], centres, 0.1, sigma_voxels=0.0)]


def test_frozen_encoder_heads_ground_unseen_instructions(encoder: TextEncoder, tmp_path: Path) -> None:
    centres = np.arange(12, dtype=float)[:, None] * np.array([[0.1, 0.0, 0.0]])
    sets = _sets(centres)
    model = GroundingModel(encoder, {"car_a": 12, "car_b": 12})
    lines: list[str] = []
    history = train_grounding(model, sets, TrainConfig(epochs=60, freeze_encoder=True, head_lr=1e-2), lines.append)
    assert history[-1] < 0.5 * history[0] and lines  # it learns, and says so
    for car, flip in (("car_a", False), ("car_b", True)):  # one head per car model over the shared encoder
        best = model.scores(car, list(QUERIES.values())).argmax(axis=1)
        expected = [3 - k if flip else k for k in QUERIES]
        assert (best == expected).sum() >= 3, (car, best)
    trained = GroundingModels({"centre": TrainedGrounding("centre", model, {
        "backend": "centre", "config": {"max_length": 48}, "num_classes": {"car_a": 12, "car_b": 12}})})
    trained.save(tmp_path)
    again = GroundingModels.load(tmp_path).models["centre"].model
    np.testing.assert_allclose(again.scores("car_a", ["remove the dipstick"]),
                               model.scores("car_a", ["remove the dipstick"]), atol=1e-5)
    with pytest.raises(KeyError, match="no grounding head"):
        model.scores("car_c", ["x"])


def test_fine_tuning_updates_the_shared_encoder(encoder: TextEncoder) -> None:
    centres = np.arange(4, dtype=float)[:, None] * np.ones((1, 3))
    model = GroundingModel(TextEncoder(), {"car_a": 4, "car_b": 4})
    before = model.encoder.bert.embeddings.word_embeddings.weight.detach().clone()
    history = train_grounding(model, _sets(centres), TrainConfig(epochs=3, batch_size=8))
    after = model.encoder.bert.embeddings.word_embeddings.weight.detach()
    assert len(history) == 3 and not np.allclose(before.numpy(), after.numpy())


def test_soft_targets_group_pairs_by_text() -> None:
    centres = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0]])
    s = training_set("c", ["a", "a", "b", "c"], [0, 2, 1, -1], centres, 0.1, sigma_voxels=0.0)
    assert s.texts == ["a", "b"]  # unlabelled pairs dropped
    np.testing.assert_allclose(s.targets, [[0.5, 0, 0.5], [0, 1, 0]])
    np.testing.assert_allclose(s.weights, [2, 1])
    spread = training_set("c", ["b"], [1], centres, 0.1, sigma_voxels=1.0)
    assert spread.targets[0, 1] > spread.targets[0, 0] > spread.targets[0, 2]


def test_held_out_texts_tell_a_model_that_learnt_from_one_that_did_not(encoder: TextEncoder) -> None:
    """The grounding model's ``held_out`` check: texts kept out of training land near their own voxel when the
    labels follow the words, and no better than chance when the labels are shuffled."""
    from pipeline.evaluation.quality import grounding_model_gates
    from pipeline.grounding.model import held_out_figures, split_holdout

    centres = np.arange(12, dtype=float)[:, None] * np.array([[0.1, 0.0, 0.0]])
    full = _sets(centres)[0]
    train, held = split_holdout(full, 0.25, seed=0)
    assert held is not None and len(held.texts) == 4 and not set(held.texts) & set(train.texts)
    assert split_holdout(full, 0.25, seed=0)[1].texts == held.texts  # stable: the same texts every time
    assert split_holdout(full, 0.0)[1] is None and split_holdout(training_set(
        "c", TRAIN[0], [0] * 4, centres, 0.1), 0.25)[1] is None  # too few texts to hold any out
    config = TrainConfig(epochs=60, freeze_encoder=True, head_lr=1e-2)
    noise = training_set("car_a", train.texts, list(np.random.default_rng(0).integers(0, 12, len(train.texts))),
                         centres, 0.1, sigma_voxels=0.0)  # labels that have nothing to do with the words
    figures = {}
    for name, training in (("words", train), ("shuffled", noise)):
        model = GroundingModel(encoder, {"car_a": 12})
        train_grounding(model, [training], config)
        figures[name] = held_out_figures(model, [held])
    good, bad = figures["words"], figures["shuffled"]
    assert good["held_out_texts"] == 4 and good["uniform_loss"] == pytest.approx(np.log(12))
    assert good["hit_rate"] >= 0.75 > good["chance"] and good["held_out_loss"] < good["uniform_loss"]
    assert bad["held_out_loss"] > bad["uniform_loss"]  # a model that memorised noise is worse than the prior
    assert bad["hit_rate"] < good["hit_rate"]
    (gate,) = grounding_model_gates({"centre": good})
    assert gate.passed and f"hits {good['hit_rate']:.0%} vs chance" in gate.description
    at_chance = {**good, "hit_rate": good["chance"]}  # no better than guessing on the texts it never saw
    (gate,) = grounding_model_gates({"centre": good, "phrase_mil": at_chance})
    assert not gate.passed and "phrase_mil" in gate.description.split(".")[0]
    (gate,) = grounding_model_gates({"centre": {}})
    assert gate.passed and "no held-out texts" in gate.description


def _grounding_data(car: str, offset: float, flip: bool) -> object:
    """A car model's GroundingData: the TRAIN texts as centre-backend pairs over a 12-voxel row at ``offset``."""
    import pandas as pd

    from pipeline.grounding.training_pairs import OK, GroundingData
    from pipeline.grounding.voxels import VoxelGrid

    grid = VoxelGrid(np.array([offset, 0.0, 0.0]), np.full(3, 0.1), 20, np.array([[i, 0, 0] for i in range(12)]),
                     np.ones(12))
    rows = [{"video": "v1", "backend": "centre", "segment": 0, "text": t, "frame": "f", "X": 0.0, "Y": 0.0,
             "Z": 0.0, "voxel": 3 - k if flip else k, "status": OK} for k, ts in TRAIN.items() for t in ts]
    return GroundingData(car, "v1", grid, pd.DataFrame(rows))


def test_warm_start_keeps_the_encoder_and_the_heads_of_unchanged_grids(encoder: TextEncoder) -> None:
    from pipeline.grounding.model import train_backend

    config = TrainConfig(epochs=40, freeze_encoder=True, head_lr=1e-2, holdout=0.0, warm_start_epochs=1)
    data = {"car_a": _grounding_data("car_a", 0.0, False), "car_b": _grounding_data("car_b", 0.0, True)}
    first = train_backend(data, "centre", replace(config, warm_start_epochs=0))
    assert first is not None and first.manifest["warm_start"] is None
    assert len(first.manifest["loss_history"]) == 40
    # car_b's grid moved far (its merged model changed): its head starts afresh and needs the full schedule
    moved = {**data, "car_b": _grounding_data("car_b", 5.0, True)}
    restarted = train_backend(moved, "centre", config, previous=first)
    assert restarted.manifest["warm_start"] == {"voxels_carried": {"car_a": 12, "car_b": 0}, "epochs": 40}
    # a grid shifted by one voxel keeps the rows of the 11 voxels it shares, at their new indices: short schedule
    shifted = train_backend({**data, "car_b": _grounding_data("car_b", 0.1, True)}, "centre", config, previous=first)
    assert shifted.manifest["warm_start"] == {"voxels_carried": {"car_a": 12, "car_b": 11}, "epochs": 1}
    assert len(shifted.manifest["loss_history"]) == 1
    np.testing.assert_allclose(first.model.heads["car_b"].weight[1:].detach().numpy(),
                               _rows_before_training(shifted, first), atol=0)
    # car_a's head alone carried over (car_b's data gone): the short schedule, from what car_a's head knew
    warm = train_backend({"car_a": data["car_a"]}, "centre", config, previous=first)
    assert warm.manifest["warm_start"] == {"voxels_carried": {"car_a": 12}, "epochs": 1}
    cold = train_backend({"car_a": data["car_a"]}, "centre", replace(config, epochs=1, warm_start_epochs=0))
    assert warm.manifest["loss_history"][0] < cold.manifest["loss_history"][0]
    texts, labels = [t for ts in TRAIN.values() for t in ts], [k for k, ts in TRAIN.items() for _ in ts]

    def car_a_loss(trained: object) -> float:
        probs = trained.model.scores("car_a", texts)[np.arange(len(texts)), labels]
        return float(-np.log(probs).mean())

    assert car_a_loss(warm) < 0.7 * car_a_loss(cold), (car_a_loss(warm), car_a_loss(cold))  # it kept what it knew
    # a previous model trained with other settings (here the seed) is not started from
    other = train_backend(data, "centre", replace(config, seed=1), previous=first)
    assert other.manifest["warm_start"] is None and len(other.manifest["loss_history"]) == 40


def _rows_before_training(shifted: object, first: object) -> np.ndarray:
    """The shifted car_b head's first 11 rows as the warm start set them (re-done here without training)."""
    import torch

    from pipeline.grounding.model import GroundingModel, warm_start

    model = GroundingModel(first.model.encoder, {"car_a": 12, "car_b": 12})
    with torch.no_grad():
        model.heads["car_b"].weight.zero_()
    config = TrainConfig(freeze_encoder=True, head_lr=1e-2, holdout=0.0, warm_start_epochs=1)
    warm_start(model, first, shifted.manifest["grids"], config)
    return model.heads["car_b"].weight[:11].detach().numpy()


def test_combined_backend_averages_the_members_probabilities(encoder: TextEncoder) -> None:
    from pipeline.grounding.model import COMBINED, CombinedModel

    centres = np.arange(12, dtype=float)[:, None] * np.array([[0.1, 0.0, 0.0]])
    sets = _sets(centres)
    members = {}
    for backend, seed in (("centre", 0), ("hands", 1)):
        model = GroundingModel(encoder, {"car_a": 12, "car_b": 12} if backend == "centre" else {"car_a": 12})
        train_grounding(model, sets[:1] if backend == "hands" else sets,
                        TrainConfig(epochs=20, freeze_encoder=True, head_lr=1e-2, seed=seed))
        pairs = {"car_a": 30, "car_b": 30} if backend == "centre" else {"car_a": 10}
        members[backend] = TrainedGrounding(backend, model, {"backend": backend, "pairs": pairs})
    assert set(GroundingModels({"centre": members["centre"]}).with_combined()) == {"centre"}  # one: no votes
    every = GroundingModels(members).with_combined()
    combined = every[COMBINED].model
    assert set(every) == {"centre", "hands", COMBINED} and list(combined.heads) == ["car_a"]  # heads all share
    texts = list(QUERIES.values())
    # weighted by the members' training pairs for the car: 30 against 10
    np.testing.assert_allclose(combined.scores("car_a", texts), 0.75 * members["centre"].model.scores(
        "car_a", texts) + 0.25 * members["hands"].model.scores("car_a", texts), atol=1e-6)
    equal = CombinedModel([members["centre"].model, members["hands"].model])  # no weights: the plain mean
    np.testing.assert_allclose(equal.scores("car_a", texts), 0.5 * (members["centre"].model.scores(
        "car_a", texts) + members["hands"].model.scores("car_a", texts)), atol=1e-6)
    assert combined.scores("car_a", []).shape == (0, 12)
    with pytest.raises(KeyError, match="car_b"):
        combined.scores("car_b", texts)


def test_cls_pooling_takes_the_first_token_and_mean_pooling_the_average() -> None:
    cls = TextEncoder(pooling="cls")
    texts = ["pull out the dipstick", "undo the negative battery cable"]
    batch = cls.tokenizer(texts, padding=True, return_tensors="pt")
    with torch.no_grad():
        tokens = cls.bert(**batch).last_hidden_state
        np.testing.assert_allclose(cls(texts).numpy(), tokens[:, 0].numpy(), atol=1e-5)
        cls.pooling = "mean"
        mask = batch["attention_mask"].unsqueeze(-1).float()
        np.testing.assert_allclose(cls(texts).numpy(), ((tokens * mask).sum(1) / mask.sum(1)).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="pooling: unknown value 'max'; valid: mean, cls"):
        TextEncoder(pooling="max")
