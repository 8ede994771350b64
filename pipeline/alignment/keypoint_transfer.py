"""Keypoint transfer between videos (paper section 3.5).

2D keypoint annotations on several frames of a source video are triangulated in the source
model, mapped into a target model by the alignment graph's similarity, and projected into
the target's frames. Annotation file (JSON): ``[{"frame": "000123", "keypoint": "name",
"x": px, "y": px}, ...]`` with pixel coordinates in the stored frame, pixel centres at
integers (OpenCV convention, like most annotation tools).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.similarity import Sim3


def load_annotations(path: Path | str) -> pd.DataFrame:
    """Columns frame, keypoint, x, y; raises ValueError naming the file when malformed."""
    try:
        table = pd.DataFrame(json.loads(Path(path).read_text()))
        table = table[["frame", "keypoint", "x", "y"]].astype({"frame": str, "keypoint": str, "x": float, "y": float})
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: expected a JSON list of {{frame, keypoint, x, y}} ({exc})") from exc
    return table


def projection_matrix(rec: pycolmap.Reconstruction, image: pycolmap.Image) -> np.ndarray:
    """(3, 4) P = K [R | t] with K in OpenCV convention (COLMAP's principal point minus 0.5)."""
    k = rec.cameras[image.camera_id].calibration_matrix().copy()
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return k @ image.cam_from_world().matrix()


def triangulate(projections: Sequence[np.ndarray], points: Sequence[np.ndarray]) -> np.ndarray | None:
    """Linear (DLT) triangulation of one point seen in >= 2 views: P (3, 4) each, x (2,) each."""
    if len(projections) < 2:
        return None
    rows = []
    for p, (x, y) in zip(projections, points, strict=True):
        rows += [x * p[2] - p[0], y * p[2] - p[1]]
    _, _, vt = np.linalg.svd(np.asarray(rows))
    h = vt[-1]
    return None if abs(h[3]) < 1e-12 else h[:3] / h[3]


def triangulate_keypoints(rec: pycolmap.Reconstruction, annotations: pd.DataFrame) -> dict[str, np.ndarray]:
    """Keypoint name -> (3,) point in the model frame, for keypoints annotated in >= 2 registered frames."""
    images = {im.name: im for im in rec.images.values() if im.has_pose}
    result = {}
    for name, group in annotations.groupby("keypoint"):
        rows = [(projection_matrix(rec, images[f]), np.array([x, y]))
                for f, x, y in zip(group["frame"], group["x"], group["y"], strict=True) if f in images]
        point = triangulate([p for p, _ in rows], [x for _, x in rows])
        if point is not None:
            result[str(name)] = point
    return result


def transfer(points: Mapping[str, np.ndarray], sim: Sim3) -> dict[str, np.ndarray]:
    return {k: sim.apply(v) for k, v in points.items()}


def project_keypoints(rec: pycolmap.Reconstruction, points: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """frame, keypoint, x, y (OpenCV pixels), in_front, inside for every registered frame."""
    rows = []
    for image in sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name):
        cam = rec.cameras[image.camera_id]
        p = projection_matrix(rec, image)
        for name, xyz in points.items():
            h = p @ np.append(xyz, 1.0)
            in_front = h[2] > 0
            x, y = (h[:2] / h[2]) if in_front else (np.nan, np.nan)
            inside = bool(in_front and 0 <= x < cam.width and 0 <= y < cam.height)
            rows.append({"frame": image.name, "keypoint": name, "x": x, "y": y, "in_front": in_front,
                         "inside": inside})
    return pd.DataFrame(rows, columns=["frame", "keypoint", "x", "y", "in_front", "inside"])


def draw_overlay(image_rgb: np.ndarray, projections: pd.DataFrame,
                 truth: pd.DataFrame | None = None) -> np.ndarray:
    """Frame with transferred keypoints (yellow, labelled) and optional true ones (green)."""
    out = image_rgb.copy()
    if truth is not None:
        for _, r in truth[truth["inside"]].iterrows():
            cv2.circle(out, (round(r.x), round(r.y)), 6, (0, 220, 100), 2, cv2.LINE_AA)
    for _, r in projections[projections["inside"]].iterrows():
        cv2.circle(out, (round(r.x), round(r.y)), 4, (255, 220, 0), -1, cv2.LINE_AA)
        cv2.putText(out, str(r.keypoint), (round(r.x) + 6, round(r.y) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 220, 0), 1, cv2.LINE_AA)
    return out
