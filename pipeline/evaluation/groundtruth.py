"""Reading ``<video_id>.gt.json`` ground truth (schema in docs/synthetic.md).

Only evaluation code reads ground truth; the pipeline itself never does.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class GtFrame:
    name: str
    time: float
    width: int
    height: int
    K: np.ndarray  # (3, 3), OpenCV convention (pixel centres at integers)
    cam_from_world: np.ndarray  # (3, 4)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates, (3,)."""
        r, t = self.cam_from_world[:, :3], self.cam_from_world[:, 3]
        return -r.T @ t


@dataclass(frozen=True)
class GroundTruth:
    units: str
    frames: dict[str, GtFrame]
    objects: dict[str, np.ndarray]
    keypoints: dict[str, np.ndarray]
    extra: dict[str, object]


def load_ground_truth(path: Path | str) -> GroundTruth:
    """Parse a ``.gt.json`` file; raises ``ValueError`` naming the file on schema errors."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
        frames = {
            str(f["name"]): GtFrame(
                name=str(f["name"]),
                time=float(f.get("time", 0.0)),
                width=int(f["width"]),
                height=int(f["height"]),
                K=np.asarray(f["K"], float).reshape(3, 3),
                cam_from_world=np.asarray(f["cam_from_world"], float).reshape(3, 4),
            )
            for f in raw["frames"]
        }
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a valid ground-truth file ({exc})") from exc
    known = {"units", "frames", "objects", "keypoints"}
    return GroundTruth(
        units=str(raw.get("units", "m")),
        frames=frames,
        objects={k: np.asarray(v, float) for k, v in raw.get("objects", {}).items()},
        keypoints={k: np.asarray(v, float) for k, v in raw.get("keypoints", {}).items()},
        extra={k: v for k, v in raw.items() if k not in known},
    )


def shown_objects(gt: GroundTruth) -> set[str] | None:
    """The objects a video dwells on (its phases' ``focus``): what its narration is about; None when the ground
    truth does not say (no ``phases``: real captures)."""
    phases = gt.extra.get("phases")
    if not phases:
        return None
    return {str(p["focus"]) for p in phases if isinstance(p, dict) and p.get("focus")}
