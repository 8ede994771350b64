"""Small geometric helpers shared by several paper stages (no Dagster, no I/O).

``l2_normalise`` for descriptor rows, ``model_extent`` / ``model_centre`` for a COLMAP model's
size and scene position, and ``magsac_fundamental`` for an epipolar inlier mask.
"""

from __future__ import annotations

import numpy as np
import pycolmap


def model_extent(rec: pycolmap.Reconstruction) -> float:
    """Median distance of the model's points to their median: its size in model units."""
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    if len(pts) == 0:
        return 1.0
    return float(np.median(np.linalg.norm(pts - np.median(pts, axis=0), axis=1))) or 1.0


def model_centre(rec: pycolmap.Reconstruction) -> np.ndarray:
    """``(3,)`` median of the model's points: where its scene is (the origin is at a camera)."""
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    return np.median(pts, axis=0) if len(pts) else np.zeros(3)
