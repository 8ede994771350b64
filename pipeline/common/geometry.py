"""Small geometric helpers shared by several paper stages (no Dagster, no I/O).

``l2_normalise`` for descriptor rows, ``rotation_angle_deg`` of a rotation matrix, ``model_extent`` /
``model_centre`` for a COLMAP model's size and scene position, ``registered_poses`` of its cameras, and
``magsac_fundamental`` for an epipolar inlier mask.
"""

from __future__ import annotations

import cv2
import numpy as np
import pycolmap


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Row-wise L2 normalisation of an ``(N, D)`` array as float32 (zero rows stay zero)."""
    x = np.asarray(x, np.float32)
    return (x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def magsac_fundamental(xy_a: np.ndarray, xy_b: np.ndarray, threshold_px: float, confidence: float,
                       max_iters: int) -> np.ndarray:
    """``(M,)`` bool inliers of a MAGSAC++ fundamental matrix between ``(M, 2)`` point sets (OpenCV); all
    False for fewer than 8 points or when no matrix is found."""
    keep = np.zeros(len(xy_a), bool)
    if len(xy_a) < 8:
        return keep
    _, mask = cv2.findFundamentalMat(np.asarray(xy_a, np.float64), np.asarray(xy_b, np.float64), cv2.USAC_MAGSAC,
                                     threshold_px, confidence, max_iters)
    return keep if mask is None else mask.ravel().astype(bool)


def model_extent(rec: pycolmap.Reconstruction) -> float:
    """Median distance of the model's points to their median: its size in model units."""
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    if len(pts) == 0:
        return 1.0
    return float(np.median(np.linalg.norm(pts - np.median(pts, axis=0), axis=1))) or 1.0


def largest_distance(points: np.ndarray) -> float:
    """Largest distance between two of the points (N,3) (e.g. the extent of a camera path); 0 for fewer than 2."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) < 2:
        return 0.0
    return float(np.max(np.linalg.norm(pts[:, None] - pts[None], axis=2)))


def model_centre(rec: pycolmap.Reconstruction) -> np.ndarray:
    """``(3,)`` median of the model's points: where its scene is (the origin is at a camera)."""
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    return np.median(pts, axis=0) if len(pts) else np.zeros(3)


def registered_poses(rec: pycolmap.Reconstruction) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Image name -> (R (3, 3) cam_from_world, centre (3,)) for every registered image."""
    poses = {}
    for im in rec.images.values():
        if im.has_pose:
            pose = im.cam_from_world()
            poses[im.name] = (pose.rotation.matrix(), np.asarray(im.projection_center()))
    return poses


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees."""
    cos = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
