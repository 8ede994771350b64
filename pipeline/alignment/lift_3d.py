"""2D-2D correspondences between videos to 3D-3D correspondences through each video's model (paper section 3.4).

A match between frame A of video ``v^A`` and frame B of ``v^B`` becomes a pair of 3D points, one in each video's
model frame, by lifting each side through its own reconstruction:

- a keypoint with a 3D track gives its triangulated 3D point (``image.points2D[k]`` corresponds to keypoint ``k``
  of the frame's :class:`pipeline.reconstruction.local_features.Features`, see :mod:`pipeline.reconstruction.sfm`);
- otherwise (a field target with index ``-1``, or an untracked keypoint), with ``interpolate_depth``, the depth is
  interpolated from the model's 3D points observed in that frame within ``radius_px`` (inverse-distance weighted
  median of their depths) and the pixel is unprojected with the frame's camera.

The pairs feed the robust similarity solver ``U`` (e.g. ``pycolmap.estimate_sim3d_robust``).
"""

from __future__ import annotations

import numpy as np
import pycolmap

from pipeline.alignment.cross_matching import CrossMatches

__all__ = ["MIN_NEIGHBOURS", "lift_matches", "lift_points", "observed_depths", "track_ids"]

#: Fewest observed 3D points within the radius for an interpolated depth.
MIN_NEIGHBOURS = 3


def _registered_image(rec: pycolmap.Reconstruction, image_name: str) -> pycolmap.Image | None:
    image = rec.find_image_with_name(image_name)
    if image is None or not image.has_pose:
        return None
    return image


def track_ids(image: pycolmap.Image) -> np.ndarray:
    """``(K,)`` int64 3D point id of each keypoint of ``image`` (``-1`` when it has no track)."""
    return np.array([p.point3D_id if p.has_point3D() else -1 for p in image.points2D], np.int64)


def keypoint_xy(image: pycolmap.Image) -> np.ndarray:
    """``(K, 2)`` float64 pixel position of each keypoint of ``image`` (its ``points2D``, COLMAP convention)."""
    return np.array([p.xy for p in image.points2D], np.float64).reshape(-1, 2)


def observed_depths(rec: pycolmap.Reconstruction, image: pycolmap.Image) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and depths of the 3D points observed in a registered image.

    Returns:
        ``(P, 2)`` float64 observed keypoint positions (COLMAP convention) and ``(P,)`` depths along the camera's
        z axis, for the observations in front of the camera.
    """
    xy, xyz = [], []
    for p in image.points2D:
        if p.has_point3D():
            xy.append(p.xy)
            xyz.append(rec.points3D[p.point3D_id].xyz)
    if not xy:
        return np.zeros((0, 2)), np.zeros(0)
    pose = image.cam_from_world()
    cam = np.asarray(xyz, float) @ np.asarray(pose.rotation.matrix()).T + np.asarray(pose.translation)
    front = cam[:, 2] > 0
    return np.asarray(xy, float)[front], cam[front, 2]


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def lift_points(
    rec: pycolmap.Reconstruction,
    image_name: str,
    xy: np.ndarray,
    keypoint_index: np.ndarray,
    interpolate_depth: bool = False,
    radius_px: float = 12.0,
    min_neighbours: int = MIN_NEIGHBOURS,
) -> tuple[np.ndarray, np.ndarray]:
    """3D points, in the model frame of ``rec``, of points of the frame ``image_name``.

    Args:
        rec: the video's reconstruction.
        image_name: frame name as registered in ``rec``.
        xy: ``(M, 2)`` COLMAP-convention pixels of that frame.
        keypoint_index: ``(M,)`` keypoint index of each point in the frame's features, or ``-1``.
        interpolate_depth: lift points without a 3D track by an interpolated depth.
        radius_px: neighbourhood of observed 3D points used for the depth, in pixels.
        min_neighbours: fewest observed 3D points within ``radius_px`` for an interpolated depth.

    Returns:
        ``(M, 3)`` float64 points (NaN where invalid) and ``(M,)`` bool validity. A keypoint with a 3D track gives
        exactly its 3D point; everything is invalid when the frame is not registered in ``rec``.
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    index = np.asarray(keypoint_index, np.int64).reshape(-1)
    if index.shape[0] != xy.shape[0]:
        raise ValueError(f"xy {xy.shape} and keypoint_index {index.shape} differ in length")
    m = xy.shape[0]
    points = np.full((m, 3), np.nan)
    valid = np.zeros(m, bool)
    image = _registered_image(rec, image_name) if m else None
    if image is None:
        return points, valid
    ids = track_ids(image)
    in_range = (index >= 0) & (index < ids.shape[0])
    tracked = np.zeros(m, bool)
    tracked[in_range] = ids[index[in_range]] >= 0
    for k in np.nonzero(tracked)[0]:
        points[k] = rec.points3D[int(ids[index[k]])].xyz
    valid |= tracked
    if not interpolate_depth or tracked.all():
        return points, valid

    from scipy.spatial import cKDTree

    obs_xy, obs_depth = observed_depths(rec, image)
    todo = np.nonzero(~tracked & np.isfinite(xy).all(axis=1))[0]
    if obs_xy.shape[0] < max(1, min_neighbours) or todo.size == 0:
        return points, valid
    tree = cKDTree(obs_xy)
    depths = np.full(todo.size, np.nan)
    for n, neighbours in enumerate(tree.query_ball_point(xy[todo], r=float(radius_px))):
        if len(neighbours) < max(1, min_neighbours):
            continue
        nb = np.asarray(neighbours)
        dist = np.linalg.norm(obs_xy[nb] - xy[todo[n]], axis=1)
        depths[n] = _weighted_median(obs_depth[nb], 1.0 / (dist + 1.0))
    ok = np.isfinite(depths)
    if not ok.any():
        return points, valid
    sel = todo[ok]
    rays = np.asarray(rec.cameras[image.camera_id].cam_from_img(xy[sel]), np.float64).reshape(-1, 2)
    cam = np.hstack([rays, np.ones((sel.size, 1))]) * depths[ok, None]
    pose = image.cam_from_world()
    R, t = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
    world = (cam - t) @ R  # R^T (x_cam - t), row-wise
    good = np.isfinite(world).all(axis=1)
    points[sel[good]] = world[good]
    valid[sel[good]] = True
    return points, valid


def lift_matches(
    rec_a: pycolmap.Reconstruction,
    name_a: str,
    rec_b: pycolmap.Reconstruction,
    name_b: str,
    matches: CrossMatches,
    interpolate_depth: bool = False,
    radius_px: float = 12.0,
) -> tuple[np.ndarray, np.ndarray]:
    """3D-3D correspondences from the 2D-2D matches between frame ``name_a`` of ``rec_a`` and ``name_b`` of ``rec_b``.

    Args:
        rec_a: model of video A; ``name_a`` its frame.
        rec_b: model of video B; ``name_b`` its frame.
        matches: :class:`CrossMatches` from :func:`pipeline.alignment.cross_matching.match_frames`.
        interpolate_depth: see :func:`lift_points` (needed for ``flow`` matches, whose B side has index -1).
        radius_px: see :func:`lift_points`.

    Returns:
        ``(K, 3)`` points in A's model frame and ``(K, 3)`` in B's, for the matches valid on both sides, in match
        order.
    """
    src, ok_a = lift_points(rec_a, name_a, matches.xy_a, matches.index_a, interpolate_depth, radius_px)
    dst, ok_b = lift_points(rec_b, name_b, matches.xy_b, matches.index_b, interpolate_depth, radius_px)
    keep = ok_a & ok_b
    return src[keep].reshape(-1, 3), dst[keep].reshape(-1, 3)
