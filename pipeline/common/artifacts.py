"""Atomic, open-format persistence shared by every artifact type.

Every artifact is a folder written under a temporary name and renamed into place, so a
crash or a concurrent reader never sees half an artifact. Formats: Parquet for tables,
PNG for pictures, COLMAP binary models and PLY for reconstructions, JSON for small
manifests. Each artifact folder holds ``_artifact.json`` naming the Python type that can
load it, so any process on any machine can read it back.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
import pandas as pd

MANIFEST = "_artifact.json"


@runtime_checkable
class Artifact(Protocol):
    """A value that can write itself into an (empty) folder and be loaded back from it."""

    def save(self, folder: Path) -> None: ...

    @classmethod
    def load(cls, folder: Path) -> Artifact: ...


@contextlib.contextmanager
def atomic_folder(target: Path) -> Iterator[Path]:
    """Yield a fresh temporary folder; on success it replaces ``target`` in one rename."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_atomic_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json(path: Path, obj: Any) -> None:
    write_atomic_bytes(path, json.dumps(obj, indent=1, default=_json_default).encode())


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_parquet(path: Path, table: pd.DataFrame) -> None:
    path = Path(path)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    path.parent.mkdir(parents=True, exist_ok=True)
    table.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def write_png(path: Path, image_rgb: np.ndarray) -> None:
    """Write an (H, W, 3) RGB or (H, W) grey uint8 picture as PNG."""
    img = image_rgb if image_rgb.ndim == 2 else cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"cannot encode PNG for {path}")
    write_atomic_bytes(path, buf.tobytes())


def read_png(path: Path) -> np.ndarray:
    """Read a PNG back as (H, W, 3) RGB uint8."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise OSError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def type_path(obj: Any) -> str:
    cls = type(obj)
    return f"{cls.__module__}:{cls.__qualname__}"


def save_artifact(obj: Artifact, target: Path) -> None:
    """Write ``obj`` into ``target`` atomically, with the manifest naming its type."""
    with atomic_folder(target) as tmp:
        obj.save(tmp)
        (tmp / MANIFEST).write_text(json.dumps({"type": type_path(obj), "format": 1}))


# Artifact manifests written before the layout by paper stage name the old modules; they keep loading.
LEGACY_TYPES = {
    "pipeline.frames:FrameSet": "pipeline.reconstruction.frames:FrameSet",
    "pipeline.video_features:VideoFeatures": "pipeline.reconstruction.local_features:VideoFeatures",
    "pipeline.video_features:VideoMatches": "pipeline.reconstruction.matching:VideoMatches",
    "pipeline.sfm:SfmModel": "pipeline.reconstruction.sfm:SfmModel",
    "pipeline.report:ReportTable": "pipeline.common.report:ReportTable",
    "pipeline.narration:Narration": "pipeline.grounding.narration:Narration",
    "pipeline.video_alignment:GlobalDescriptors": "pipeline.alignment.global_descriptors:GlobalDescriptors",
    "pipeline.video_alignment:Matches3D": "pipeline.alignment.matches_3d:Matches3D",
    "pipeline.video_alignment:SimilarityEdge": "pipeline.alignment.similarity:SimilarityEdge",
    "pipeline.alignment_graph:AlignmentGraphArtifact": "pipeline.alignment.alignment_graph:AlignmentGraphArtifact",
    "pipeline.merged_model:MergedModel": "pipeline.alignment.merged_model:MergedModel",
    "pipeline.training_pairs:TrainingPoints": "pipeline.grounding.training_pairs:TrainingPoints",
    "pipeline.training_pairs:PhraseLocations": "pipeline.grounding.training_pairs:PhraseLocations",
    "pipeline.training_pairs:GroundingData": "pipeline.grounding.training_pairs:GroundingData",
    "pipeline.grounding_model:GroundingModels": "pipeline.grounding.model:GroundingModels",
    "pipeline.grounding_model:TrainedGrounding": "pipeline.grounding.model:TrainedGrounding",
}


def artifact_type(type_name: str) -> type:
    """The class a manifest's ``module:Class`` names (old names through :data:`LEGACY_TYPES`)."""
    module_name, _, qualname = LEGACY_TYPES.get(type_name, type_name).partition(":")
    cls: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    return cls


def load_artifact(folder: Path) -> Any:
    """Load whatever :func:`save_artifact` wrote into ``folder``."""
    folder = Path(folder)
    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise FileNotFoundError(f"no artifact at {folder} (missing {MANIFEST})")
    return artifact_type(json.loads(manifest.read_text())["type"]).load(folder)


def load_artifact_if_present(folder: Path) -> Any | None:
    """:func:`load_artifact`, or None when ``folder`` holds no complete artifact."""
    return load_artifact(folder) if (Path(folder) / MANIFEST).is_file() else None
