"""Back-projection of a 2D image point onto the surface of a video's sparse model (paper section 4.1).

A sparse SfM model has no surface, so the depth along the pixel's ray is estimated from the 3D points
that project near the pixel: the points seen in front of the camera within a search radius (grown until
enough are found), robust depth = a low quantile of their depths (the nearest surface, not what lies
behind an edge), then the ray is unprojected at that depth. Pixel coordinates follow OpenCV (pixel
centres at integers) in the stored frame's resolution, like the rest of the project's 2D annotations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from pipeline.alignment.keypoint_transfer import projection_matrix


@dataclass(frozen=True)
class BackProjectionConfig:
    radius_px: float = 0.04  # initial search radius, as a fraction of the image diagonal
    max_radius_px: float = 0.25  # give up beyond this fraction of the diagonal
    min_points: int = 8
    depth_quantile: float = 0.35


@dataclass(frozen=True)
class CameraView:
    """One registered frame: P = K [R | t] (OpenCV pixels) and its size."""

    projection: np.ndarray  # (3, 4)
    width: int
    height: int
    focal: float = 1.0  # pixels (for sizes of drawn things)


def camera_views(rec: pycolmap.Reconstruction) -> dict[str, CameraView]:
    """Frame name -> :class:`CameraView` for every registered image of ``rec``."""
    out = {}
    for image in rec.images.values():
        if image.has_pose:
            cam = rec.cameras[image.camera_id]
            out[image.name] = CameraView(projection_matrix(rec, image), int(cam.width), int(cam.height),
                                         float(cam.mean_focal_length()))
    return out


def model_points(rec: pycolmap.Reconstruction) -> np.ndarray:
    """All 3D points of ``rec``, (N, 3) (empty (0, 3) for an empty model)."""
    return np.array([p.xyz for p in rec.points3D.values()], float).reshape(-1, 3)


def project(view: CameraView, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of ``points`` (N, 3); depth <= 0 is behind the camera."""
    h = np.hstack([points, np.ones((len(points), 1))]) @ view.projection.T
    depth = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = h[:, :2] / depth[:, None]
    return xy, depth


def unproject(view: CameraView, xy: np.ndarray, depth: float) -> np.ndarray:
    """The 3D point (3,) at ``depth`` (z in the camera) along the ray of pixel ``xy`` (2,)."""
    m, p4 = view.projection[:, :3], view.projection[:, 3]
    # P [X; 1] = depth * [x; y; 1]  =>  X = M^-1 (depth * [x, y, 1] - p4)
    return np.linalg.solve(m, depth * np.array([xy[0], xy[1], 1.0]) - p4)


def back_project(view: CameraView, points: np.ndarray, xy: np.ndarray,
                 config: BackProjectionConfig | None = None) -> np.ndarray | None:
    """3D point (3,) on the model surface under pixel ``xy`` (2,), or None when no points are near it.

    ``points`` (N, 3) are the model's 3D points in the same frame as ``view``.
    """
    config = config or BackProjectionConfig()
    if len(points) == 0:
        return None
    pix, depth = project(view, points)
    inside = depth > 0
    dist = np.linalg.norm(pix - np.asarray(xy, float), axis=1)
    diagonal = float(np.hypot(view.width, view.height))
    radius = config.radius_px * diagonal
    while radius <= config.max_radius_px * diagonal:
        near = inside & (dist <= radius)
        if near.sum() >= config.min_points:
            return unproject(view, np.asarray(xy, float), float(np.quantile(depth[near], config.depth_quantile)))
        radius *= 1.5
    return None
