"""Answering one instruction with a trained grounding model (paper section 4, Fig. 5).

The answer is the centre of the best voxel in the car model's reference frame (and in metres when a
reference -> world similarity is known), the voxel scores and a confidence: the probability mass within
two voxel sizes of the answer; the caller adds whether the car's narrations cover the query
(:mod:`pipeline.grounding.coverage`). :func:`draw_grounding` draws the scores over a registered frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.alignment.similarity import Sim3
from pipeline.grounding.back_projection import CameraView, project
from pipeline.grounding.coverage import Coverage
from pipeline.grounding.model import GroundingModel
from pipeline.grounding.voxels import VoxelGrid


class GroundingQueryError(ValueError):
    """A query that cannot be answered (unknown car, no words the model knows, ...)."""


@dataclass
class Grounding:
    text: str
    point: np.ndarray  # (3,) reference frame
    scores: np.ndarray  # (K,) voxel probabilities
    confidence: float
    point_m: np.ndarray | None = None  # (3,) ground-truth world frame, metres
    coverage: Coverage | None = None  # does the car's narration cover the query (pipeline.grounding.coverage)

    def top(self, centres: np.ndarray, k: int = 5) -> list[dict[str, object]]:
        order = np.argsort(-self.scores)[:k]
        return [{"voxel": int(i), "score": float(self.scores[i]), "centre": centres[i].round(4).tolist()}
                for i in order]


def ground_query(model: GroundingModel, car: str, grid: VoxelGrid, text: str, to_world: Sim3 | None = None
                 ) -> Grounding:
    """The best voxel of ``car``'s head for ``text``; ``GroundingQueryError`` for an empty or unknown query."""
    text = text.strip()
    if not text or model.encoder.known_words(text) == 0:
        raise GroundingQueryError(f"query {text!r} has no words the text model knows")
    scores = model.scores(car, [text])[0]
    centres = grid.centres
    best = centres[int(np.argmax(scores))]
    near = np.linalg.norm(centres - best, axis=1) <= 2 * float(np.linalg.norm(grid.size))
    point_m = to_world.apply(best[None])[0] if to_world is not None else None
    return Grounding(text, best, scores, float(scores[near].sum()), point_m)


def draw_grounding(image: np.ndarray, view: CameraView, centres: np.ndarray, scores: np.ndarray, voxel: float,
                   predicted: np.ndarray, truth: np.ndarray | None = None, max_voxels: int = 60) -> np.ndarray:
    """Voxel scores as red discs (opacity by score), truth green, prediction yellow; RGB in, RGB out."""
    out = image.astype(np.float32).copy()
    order = np.argsort(-scores)[:max_voxels]
    top = float(scores[order[0]]) if len(order) else 1.0
    xy, depth = project(view, centres[order])
    for i, (p, d) in zip(order[::-1], list(zip(xy, depth, strict=True))[::-1], strict=True):
        if d <= 0 or not np.all(np.isfinite(p)):
            continue
        layer = np.zeros_like(out)
        radius = max(2, int(0.5 * voxel * view.focal / d))
        cv2.circle(layer, (int(p[0]), int(p[1])), radius, (255, 0, 0), -1)
        alpha = 0.75 * float(scores[i]) / top
        mask = layer[..., 0] > 0
        out[mask] = (1 - alpha) * out[mask] + alpha * layer[mask]
    for point, colour in ((truth, (0, 220, 0)), (predicted, (255, 230, 0))):
        if point is None:
            continue
        (q,), (d,) = project(view, point[None])
        if d > 0:
            cv2.circle(out, (int(q[0]), int(q[1])), 7, colour, -1)
            cv2.circle(out, (int(q[0]), int(q[1])), 7, (0, 0, 0), 1)
    return np.clip(out, 0, 255).astype(np.uint8)
