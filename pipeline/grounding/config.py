"""Training options of the grounding model (paper section 4: the text encoder B and per-car heads C)."""

from __future__ import annotations

from dataclasses import dataclass

POOLINGS = ("mean", "cls")  # the text encoder's pooling (pipeline.grounding.model.TextEncoder)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 32
    encoder_lr: float = 3e-5
    head_lr: float = 3e-3
    weight_decay: float = 0.01
    freeze_encoder: bool = False
    label_sigma_voxels: float = 1.0
    max_length: int = 48
    seed: int = 0
    # fraction of each car model's distinct texts held out of training to check the model on (0: none)
    holdout: float = 0.15
    # > 0: start from the previous model (its encoder, and each head row of a voxel at the same place) and train
    # this many epochs instead of ``epochs`` (when every head carried most of its voxels); 0: always from scratch
    # (the result depends only on the data)
    warm_start_epochs: int = 0
    # probability that a training text is perturbed in a batch (pipeline.grounding.augment: lower case without
    # punctuation, dropped, repeated and swapped words, the noise of spoken narration); 0: the texts as they are.
    # Only with a fine-tuned encoder: a frozen one encodes every text once
    augment: float = 0.0
    # the text encoder's pooling for grounding: the CLS token's, or the mean over the tokens (the sentence encoder's
    # own); CLS measured 0.86 against 0.77 PCK@30cm on spoken narrations and equal on written ones (docs/benchmarks.md)
    pooling: str = "cls"


# What every model trained before an option existed was trained with, where that differs from today's default: read
# for a manifest or a materialisation that does not record the option (loading, warm starts, "is it current").
TRAINED_BEFORE_OPTION: dict[str, object] = {"pooling": "mean", "augment": 0.0}
