"""``howto3d ground`` (one instruction) and ``howto3d guide`` (a list of steps): load a car model's
grounding head, voxels and aligned model from the store, answer with :mod:`pipeline.grounding.query`
(in metres when the data root has ground truth for the reference video), and write JSON and overlay
PNGs: a few registered frames with the voxel scores drawn in red (opacity by score), the true point in
green when known and the predicted point in yellow, as in the paper's Fig. 5.
"""

from __future__ import annotations

import contextlib
import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.alignment.similarity import Sim3
from pipeline.common.artifacts import write_atomic_bytes, write_json, write_png
from pipeline.common.data_root import sanitise_key
from pipeline.common.store import FRAMES, GROUNDING_DATA, GROUNDING_MODEL, MERGED_MODEL, SHARED, Store
from pipeline.grounding.back_projection import CameraView, camera_views, project
from pipeline.grounding.coverage import coverage, taught_texts
from pipeline.grounding.model import GroundingModels, TextEncoder, TrainedGrounding
from pipeline.grounding.query import Grounding, GroundingQueryError, draw_grounding, ground_query
from pipeline.grounding.training_pairs import GroundingData


@dataclass
class CarGrounder:
    """A car model's trained head, voxels and aligned model, ready to answer queries."""

    car: str
    trained: TrainedGrounding
    data: GroundingData
    store: Store
    to_world: Sim3 | None = None
    objects: dict | None = None
    _images: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    def ground(self, text: str) -> Grounding:
        result = ground_query(self.trained.model, self.car, self.data.grid, text, self.to_world)
        texts, taught = self.taught
        result.coverage = coverage(self.sentence_encoder.embed([result.text]), taught, texts)[0]
        return result

    @functools.cached_property
    def sentence_encoder(self) -> TextEncoder:
        """The sentence encoder as shipped (not the grounding model's fine-tuned copy), for coverage."""
        return TextEncoder()

    @functools.cached_property
    def taught(self) -> tuple[list[str], np.ndarray]:
        """The car's taught texts and their sentence embeddings (T, D)."""
        texts = taught_texts(self.data)
        return texts, self.sentence_encoder.embed(texts)

    @functools.cached_property
    def views(self) -> dict[str, CameraView]:
        """Registered frames (``video/frame``) of the merged model, loaded once per grounder."""
        return camera_views(self.store.load(self.car, MERGED_MODEL).reconstruction)

    def frame_image(self, name: str) -> np.ndarray | None:
        """Stored image of ``video/frame`` (each video's frames are read once per grounder)."""
        video, frame = name.split("/", 1)
        if video not in self._images:
            self._images[video] = self.store.load(self.car, FRAMES, video).by_name()
        return self._images[video].get(frame)


def load_grounder(store: Path | str, car: str, backend: str | None = None, data_root: Path | str | None = None
                  ) -> CarGrounder:
    """Load the store's grounding model for ``car`` (``backend`` default: the first trained one)."""
    car_key, artifacts = sanitise_key(car), Store(store)
    if not artifacts.has(SHARED, GROUNDING_MODEL):
        raise FileNotFoundError(f"no grounding model in {store} (run 'howto3d run' first)")
    models: GroundingModels = artifacts.load(SHARED, GROUNDING_MODEL)
    backend = backend or ("centre" if "centre" in models.models else sorted(models.models)[0])
    available = models.with_combined()
    if backend not in available:
        raise GroundingQueryError(f"no model for supervision backend {backend!r}; have {sorted(available)}")
    trained = available[backend]
    if car_key not in trained.model.heads:
        raise GroundingQueryError(f"car model {car!r} has no grounding head; trained on {sorted(trained.model.heads)}")
    data: GroundingData = artifacts.load(car_key, GROUNDING_DATA)
    grounder = CarGrounder(car_key, trained, data, artifacts)
    if data_root is not None:
        from howto3d.evaluate import reference_to_world

        with contextlib.suppress(ValueError):  # no ground truth: answers stay in the reference frame
            grounder.to_world, grounder.objects = reference_to_world(data_root, artifacts, car_key, data.reference)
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
            "confidence": result.confidence, **coverage_json(result),
            "top_voxels": result.top(grounder.data.grid.centres, top)}


def coverage_json(result: Grounding) -> dict[str, object]:
    """``covered`` (False: no video of this car model talks about it), the similarity to the closest taught
    narration text and that text."""
    cov = result.coverage
    if cov is None:
        return {}
    return {"covered": cov.covered, "covered_probability": round(cov.probability, 4),
            "coverage_similarity": round(cov.similarity, 4), "closest_instruction": cov.closest}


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
                        "confidence": round(result.confidence, 4), **coverage_json(result),
                        "overlays": [p.name for p in pictures]})
    guide = {"car": grounder.car, "backend": grounder.trained.backend,
             "frame": f"reference ({grounder.data.reference})",
             "units": "model units (metres in point_m when ground truth is known)", "steps": entries}
    write_json(out_dir / "guide.json", guide)
    write_steps_ply(out_dir / "guide.ply", entries)
    return guide


def write_steps_ply(path: Path, entries: list[dict[str, object]]) -> None:
    """The grounded steps as an ASCII PLY point cloud (MeshLab, CloudCompare, Blender): one vertex per step
    with a point, its ``step`` number and confidence as properties, and its text in a ``comment`` line."""
    located = [e for e in entries if e.get("point") is not None]
    header = ["ply", "format ascii 1.0"]
    header += [f"comment step {e['step']}: {' '.join(str(e['text']).split())}" for e in located]
    header += [f"element vertex {len(located)}", "property float x", "property float y", "property float z",
               "property float step", "property float confidence", "property uchar red", "property uchar green",
               "property uchar blue", "end_header"]
    rows = [f"{x} {y} {z} {e['step']} {e['confidence']} 255 200 0" for e in located for x, y, z in [e["point"]]]
    write_atomic_bytes(path, ("\n".join(header + rows) + "\n").encode())
