"""Grounding queries: ``howto3d ground`` (one instruction) and ``howto3d guide`` (a list of steps).

The answer is the centre of the best voxel in the car model's reference frame (and in metres when
the data root has ground truth for the reference video), the top voxels with their scores, a
confidence (probability mass within two voxel sizes of the answer) and optional overlays: a few
registered frames with the voxel scores drawn in red (opacity by score), the true point in green
when known and the predicted point in yellow, as in the paper's Fig. 5.
"""

from __future__ import annotations

import contextlib
import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pipeline.artifacts import MANIFEST, artifact_folder, load_artifact, write_json, write_png
from pipeline.back_projection import CameraView, camera_views, project
from pipeline.data_root import sanitise_key
from pipeline.grounding_model import GroundingModels, TrainedGrounding
from pipeline.similarity import Sim3
from pipeline.training_pairs import GroundingData


class GroundingQueryError(ValueError):
    """A query that cannot be answered (unknown car, no words the model knows, ...)."""


@dataclass
class Grounding:
    text: str
    point: np.ndarray  # (3,) reference frame
    scores: np.ndarray  # (K,) voxel probabilities
    confidence: float
    point_m: np.ndarray | None = None  # (3,) ground-truth world frame, metres

    def top(self, centres: np.ndarray, k: int = 5) -> list[dict[str, object]]:
        order = np.argsort(-self.scores)[:k]
        return [{"voxel": int(i), "score": float(self.scores[i]), "centre": centres[i].round(4).tolist()}
                for i in order]


@dataclass
class CarGrounder:
    """A car model's trained head, voxels and aligned model, ready to answer queries."""

    car: str
    trained: TrainedGrounding
    data: GroundingData
    store: Path
    to_world: Sim3 | None = None
    objects: dict | None = None
    _images: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    def ground(self, text: str) -> Grounding:
        text = text.strip()
        if not text or self.trained.model.encoder.known_words(text) == 0:
            raise GroundingQueryError(f"query {text!r} has no words the text model knows")
        scores = self.trained.model.scores(self.car, [text])[0]
        centres = self.data.grid.centres
        best = centres[int(np.argmax(scores))]
        near = np.linalg.norm(centres - best, axis=1) <= 2 * float(np.linalg.norm(self.data.grid.size))
        point_m = self.to_world.apply(best[None])[0] if self.to_world is not None else None
        return Grounding(text, best, scores, float(scores[near].sum()), point_m)

    @functools.cached_property
    def views(self) -> dict[str, CameraView]:
        """Registered frames (``video/frame``) of the merged model, loaded once per grounder."""
        return camera_views(load_artifact(artifact_folder(self.store, self.car, "merged_model")).reconstruction)

    def frame_image(self, name: str) -> np.ndarray | None:
        """Stored image of ``video/frame`` (each video's frames are read once per grounder)."""
        video, frame = name.split("/", 1)
        if video not in self._images:
            frames = load_artifact(artifact_folder(self.store, self.car, "frames", video))
            self._images[video] = dict(zip(frames.names, frames.images, strict=True))
        return self._images[video].get(frame)


def load_grounder(store: Path | str, car: str, backend: str | None = None, data_root: Path | str | None = None
                  ) -> CarGrounder:
    """Load the store's grounding model for ``car`` (``backend`` default: the first trained one)."""
    car_key = sanitise_key(car)
    folder = artifact_folder(store, "grounding", "grounding_model")
    if not (folder / MANIFEST).is_file():
        raise FileNotFoundError(f"no grounding model in {store} (run 'howto3d run' first)")
    models: GroundingModels = load_artifact(folder)
    backend = backend or ("centre" if "centre" in models.models else sorted(models.models)[0])
    if backend not in models.models:
        raise GroundingQueryError(f"no model for supervision backend {backend!r}; have {sorted(models.models)}")
    trained = models.models[backend]
    if car_key not in trained.model.heads:
        raise GroundingQueryError(f"car model {car!r} has no grounding head; trained on {sorted(trained.model.heads)}")
    data: GroundingData = load_artifact(artifact_folder(store, car_key, "grounding_data"))
    grounder = CarGrounder(car_key, trained, data, Path(store))
    if data_root is not None:
        from pipeline.evaluate_ground import reference_to_world

        with contextlib.suppress(ValueError):  # no ground truth: answers stay in the reference frame
            grounder.to_world, grounder.objects = reference_to_world(data_root, store, car_key, data.reference)
    return grounder


def _overlay_frames(grounder: CarGrounder, point: np.ndarray, count: int) -> list[tuple[str, CameraView]]:
    """Registered frames (``video/frame``) of the merged model where ``point`` is in view, closest first,
    at most one per video before repeating."""
    scored = []
    for name, view in grounder.views.items():
        xy, depth = project(view, point[None])
        if depth[0] > 0 and 0 <= xy[0, 0] < view.width and 0 <= xy[0, 1] < view.height:
            scored.append((float(depth[0]), name, view))
    scored.sort()
    picked, videos = [], set()
    for _, name, view in scored:
        video = name.split("/")[0]
        if video not in videos:
            picked.append((name, view))
            videos.add(video)
    return picked[:count]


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


def write_overlays(grounder: CarGrounder, result: Grounding, out_dir: Path, prefix: str, count: int = 4,
                   truth_object: str | None = None) -> list[Path]:
    """PNG overlays of ``result`` on up to ``count`` frames; returns the written paths."""
    truth = None
    if truth_object and grounder.objects and truth_object in grounder.objects and grounder.to_world is not None:
        truth = grounder.to_world.inverse().apply(np.asarray(grounder.objects[truth_object])[None])[0]
    voxel = float(np.mean(grounder.data.grid.size))
    paths = []
    for name, view in _overlay_frames(grounder, result.point, count):
        image = grounder.frame_image(name)
        if image is None:
            continue
        path = out_dir / f"{prefix}_{name.replace('/', '_')}.png"
        write_png(path, draw_grounding(image, view, grounder.data.grid.centres, result.scores, voxel,
                                       result.point, truth))
        paths.append(path)
    return paths


def grounding_json(grounder: CarGrounder, result: Grounding, top: int = 5) -> dict[str, object]:
    return {"car": grounder.car, "backend": grounder.trained.backend, "text": result.text,
            "point": result.point.round(4).tolist(), "frame": f"reference ({grounder.data.reference})",
            "point_m": None if result.point_m is None else result.point_m.round(4).tolist(),
            "confidence": result.confidence, "top_voxels": result.top(grounder.data.grid.centres, top)}


def run_guide(grounder: CarGrounder, steps_file: Path, out_dir: Path, overlays: int = 2) -> dict[str, object]:
    """Ground every step of a text file (one instruction per line, or a JSON list of strings) into
    ``out_dir/guide.json`` (step, text, 3D point, confidence) plus overlay PNGs."""
    raw = steps_file.read_text()
    try:
        steps = [str(s) for s in json.loads(raw)]
    except json.JSONDecodeError:
        steps = [line.strip() for line in raw.splitlines() if line.strip() and not line.startswith("#")]
    if not steps:
        raise GroundingQueryError(f"{steps_file}: no instruction steps")
    entries = []
    for i, text in enumerate(steps, 1):
        try:
            result = grounder.ground(text)
        except GroundingQueryError as exc:
            entries.append({"step": i, "text": text, "point": None, "confidence": 0.0, "error": str(exc)})
            continue
        pictures = write_overlays(grounder, result, out_dir, f"step{i:02d}", overlays)
        entries.append({"step": i, "text": text, "point": result.point.round(4).tolist(),
                        "point_m": None if result.point_m is None else result.point_m.round(4).tolist(),
                        "confidence": round(result.confidence, 4), "overlays": [p.name for p in pictures]})
    guide = {"car": grounder.car, "backend": grounder.trained.backend,
             "frame": f"reference ({grounder.data.reference})",
             "units": "model units (metres in point_m when ground truth is known)", "steps": entries}
    write_json(out_dir / "guide.json", guide)
    return guide
