"""Cross-video matching with local features of their own, apart from the per-video SfM features (issue 10).

The paper uses one feature transform ``L`` for both jobs: the per-video reconstruction and the 2D matches between
videos (section 3.3). On real imagery the two jobs want different backends: SIFT at full resolution gives the most
accurate per-video models, while learned features (XFeat) match far better across the viewpoint and lighting
changes between two videos (docs/benchmarks.md, "Real imagery"). With ``alignment_features`` set to another
backend, the cross-video matches are made with that backend's keypoints (the per-video ``alignment_features``
asset: every sampled frame extracted once per video, not once per video pair), and each such keypoint is tied to
the model through the SfM keypoint it lands on:

- a cross-video keypoint within :data:`SNAP_PX` of an SfM keypoint with a 3D track takes that keypoint's index, so
  it lifts to exactly that track's 3D point (:func:`snap_to_tracks`);
- else, a track of its own: it is matched (mutual nearest neighbours) in the nearest registered frames of its own
  video and triangulated through the model's poses, kept when it reprojects within :data:`TRIANGULATION_PX` in
  both frames and the rays meet at least :data:`MIN_TRIANGULATION_DEG` apart (:func:`own_tracks`);
- else an interpolated depth (:func:`pipeline.alignment.lift_3d.lift_points` with ``interpolate_depth``).

The two-view triangulation is pycolmap's (``triangulate_point``); the checks around it are written here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pycolmap

from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.matching import mutual_nearest_neighbours

__all__ = ["MIN_TRIANGULATION_DEG", "OWN_TRACK_NEIGHBOURS", "SNAP_PX", "TRIANGULATION_PX", "neighbour_frames",
           "own_tracks", "snap_to_tracks", "triangulate_two_view"]

#: A cross-video keypoint this close (pixels, at the stored frame resolution) to a tracked SfM keypoint is that
#: keypoint: both detectors fire on the same corner within about a pixel, and a track's 3D point is more accurate
#: than any interpolated depth.
SNAP_PX = 1.5

#: Own tracks: largest reprojection error (pixels) in any frame, smallest angle between two rays (degrees), and in
#: how many neighbouring registered frames of the same video a keypoint is looked for.
TRIANGULATION_PX = 2.0
MIN_TRIANGULATION_DEG = 1.5
OWN_TRACK_NEIGHBOURS = 4


def snap_to_tracks(keypoints: np.ndarray, sfm_keypoints: np.ndarray, tracked: np.ndarray,
                   radius_px: float = SNAP_PX) -> np.ndarray:
    """The SfM keypoint each cross-video keypoint lands on.

    Args:
        keypoints: ``(M, 2)`` cross-video keypoints of one frame (COLMAP pixel convention).
        sfm_keypoints: ``(K, 2)`` the frame's SfM keypoints, same convention and resolution.
        tracked: ``(K,)`` bool, which SfM keypoints have a 3D point in the model.
        radius_px: largest distance for a snap.

    Returns:
        ``(M,)`` int64 index into ``sfm_keypoints`` of the nearest tracked SfM keypoint within ``radius_px``, or
        ``-1``.
    """
    keypoints = np.asarray(keypoints, np.float64).reshape(-1, 2)
    tracked = np.asarray(tracked, bool).reshape(-1)
    candidates = np.nonzero(tracked)[0]
    out = np.full(keypoints.shape[0], -1, np.int64)
    if candidates.size == 0 or keypoints.shape[0] == 0:
        return out
    from scipy.spatial import cKDTree  # where used: the asset graph loads without scipy

    tree = cKDTree(np.asarray(sfm_keypoints, np.float64).reshape(-1, 2)[candidates])
    dist, nearest = tree.query(keypoints, k=1, distance_upper_bound=float(radius_px))
    hit = np.isfinite(dist)
    out[hit] = candidates[nearest[hit]]
    return out


def _frame(rec: pycolmap.Reconstruction, name: str) -> tuple[pycolmap.Camera, pycolmap.Rigid3d] | None:
    image = rec.find_image_with_name(name)
    if image is None or not image.has_pose:
        return None
    return rec.cameras[image.camera_id], image.cam_from_world()


def _bearings(camera: pycolmap.Camera, xy: np.ndarray) -> np.ndarray:
    """``(M, 3)`` unit rays in the camera frame of pixels ``xy`` ``(M, 2)``."""
    rays = np.asarray(camera.cam_from_img(np.asarray(xy, np.float64).reshape(-1, 2)), np.float64).reshape(-1, 2)
    rays = np.hstack([rays, np.ones((rays.shape[0], 1))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _reprojects(camera: pycolmap.Camera, pose: pycolmap.Rigid3d, points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``(M,)`` bool: the points ``(M, 3)`` lie in front of the camera and project within TRIANGULATION_PX of
    ``xy`` ``(M, 2)`` (NaN points fail)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    in_cam = points @ np.asarray(pose.rotation.matrix()).T + np.asarray(pose.translation)
    ok = np.nan_to_num(in_cam[:, 2], nan=-1.0) > 0
    projected = np.full((points.shape[0], 2), np.inf)
    if ok.any():
        projected[ok] = np.asarray(camera.img_from_cam(in_cam[ok], check_cheirality=False)).reshape(-1, 2)
    return ok & (np.linalg.norm(projected - np.asarray(xy, np.float64).reshape(-1, 2), axis=1) <= TRIANGULATION_PX)


def _centre(pose: pycolmap.Rigid3d) -> np.ndarray:
    return -(np.asarray(pose.rotation.matrix()).T @ np.asarray(pose.translation))


def triangulate_two_view(rec: pycolmap.Reconstruction, name_1: str, xy_1: np.ndarray, name_2: str,
                         xy_2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points seen at ``xy_1`` in registered frame ``name_1`` and ``xy_2`` in ``name_2`` of ``rec``, triangulated
    through the model's poses and checked.

    Args:
        rec: the video's reconstruction (both frames registered).
        name_1: first frame; ``xy_1`` ``(M, 2)`` its pixels (COLMAP convention).
        name_2: second frame; ``xy_2`` ``(M, 2)`` the matching pixels.

    Returns:
        ``(M, 3)`` model-frame points (NaN where rejected), ``(M,)`` bool kept (in front of both cameras,
        reprojected within :data:`TRIANGULATION_PX` in both, rays at least :data:`MIN_TRIANGULATION_DEG` apart),
        ``(M,)`` ray angle in degrees (0 where rejected).
    """
    m = np.asarray(xy_1).reshape(-1, 2).shape[0]
    points = np.full((m, 3), np.nan)
    frames = [_frame(rec, n) for n in (name_1, name_2)]
    if m == 0 or frames[0] is None or frames[1] is None:
        return points, np.zeros(m, bool), np.zeros(m)
    (cam_1, pose_1), (cam_2, pose_2) = frames
    mat_1, mat_2 = np.asarray(pose_1.matrix()), np.asarray(pose_2.matrix())
    rays_1, rays_2 = _bearings(cam_1, xy_1), _bearings(cam_2, xy_2)
    for k in range(m):
        point = pycolmap.triangulate_point(mat_1, mat_2, rays_1[k], rays_2[k])
        if point is not None:
            points[k] = np.asarray(point).reshape(3)
    ok = _reprojects(cam_1, pose_1, points, xy_1) & _reprojects(cam_2, pose_2, points, xy_2)
    d1, d2 = _centre(pose_1) - points, _centre(pose_2) - points
    cosine = (d1 * d2).sum(axis=1) / np.maximum(np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1), 1e-12)
    angles = np.where(ok, np.degrees(np.arccos(np.clip(np.nan_to_num(cosine), -1.0, 1.0))), 0.0)
    ok &= angles >= MIN_TRIANGULATION_DEG
    points[~ok] = np.nan
    return points, ok, np.where(ok, angles, 0.0)


def neighbour_frames(i: int, registered: np.ndarray, count: int = OWN_TRACK_NEIGHBOURS) -> list[int]:
    """The ``count`` registered frames nearest to frame ``i`` in video order (``i`` itself excluded)."""
    others = [int(j) for j in registered if int(j) != i]
    return sorted(others, key=lambda j: (abs(j - i), j))[:count]


def own_tracks(rec: pycolmap.Reconstruction, names: Sequence[str], features: Sequence[Features], i: int,
               registered: np.ndarray) -> np.ndarray:
    """``(K, 3)`` model-frame point of each cross-video keypoint of frame ``i``, triangulated with its mutual
    nearest neighbours in the nearest registered frames of the same video (NaN where none passes).

    Each neighbour's match must pass :func:`triangulate_two_view` on its own; a keypoint with two or more such
    matches is triangulated from all of them at once (pycolmap's multi-view triangulation), kept when it
    reprojects within :data:`TRIANGULATION_PX` in every view, else the widest-angle two-view point is kept.
    """
    own = features[i]
    points, best = np.full((len(own), 3), np.nan), np.zeros(len(own))
    neighbours = neighbour_frames(i, registered)
    frames = {j: _frame(rec, names[j]) for j in [i, *neighbours]}  # looked up once, not once per keypoint
    if frames[i] is None or len(own) == 0:
        return points
    views: list[list[tuple[int, int]]] = [[] for _ in range(len(own))]  # per keypoint: (frame, its match there)
    matched: dict[int, np.ndarray] = {}  # frame -> (M, 2) pixels of the keypoints' matches there
    for j in neighbours:
        pairs = mutual_nearest_neighbours(own.descriptors, features[j].descriptors)
        if len(pairs) == 0:
            continue
        matched[j] = features[j].keypoints[pairs[:, 1]]
        xyz, ok, angle = triangulate_two_view(rec, names[i], own.keypoints[pairs[:, 0]], names[j], matched[j])
        for n in np.flatnonzero(ok):
            views[int(pairs[n, 0])].append((j, int(n)))
        better = ok & (angle > best[pairs[:, 0]])
        points[pairs[better, 0]] = xyz[better]
        best[pairs[better, 0]] = angle[better]
    multi = [k for k, seen in enumerate(views) if len(seen) >= 2]
    if multi:
        xyz, ok = _multi_view(frames, i, own.keypoints, matched, [(k, views[k]) for k in multi])
        points[np.asarray(multi)[ok]] = xyz[ok]
    return points


def _multi_view(frames: dict[int, tuple[pycolmap.Camera, pycolmap.Rigid3d] | None], i: int, keypoints: np.ndarray,
                matched: dict[int, np.ndarray], tracks: list[tuple[int, list[tuple[int, int]]]]
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 3)`` points and ``(T,)`` kept: each track (keypoint ``k`` of frame ``i`` at ``keypoints[k]`` and its
    matches ``matched[j][n]`` in frames ``j``) triangulated from all its views at once, kept where it reprojects
    in every view. Rays and reprojections are computed per frame for all tracks together."""
    mats = {j: np.asarray(f[1].matrix()) for j, f in frames.items() if f is not None}
    xy_i = keypoints[[k for k, _ in tracks]]
    rays_i = _bearings(frames[i][0], xy_i)
    rays = {j: _bearings(frames[j][0], xy) for j, xy in matched.items()}
    points = np.full((len(tracks), 3), np.nan)
    seen_in: dict[int, list[tuple[int, int]]] = {j: [] for j in matched}  # frame -> (track row, its match there)
    for row, (_, seen) in enumerate(tracks):
        for j, n in seen:
            seen_in[j].append((row, n))
        point = pycolmap.triangulate_multi_view_point([mats[i]] + [mats[j] for j, _ in seen],
                                                      np.vstack([rays_i[row]] + [rays[j][n] for j, n in seen]))
        if point is not None:
            points[row] = np.asarray(point, np.float64).reshape(3)
    ok = _reprojects(*frames[i], points, xy_i)
    for j, here in seen_in.items():
        if here:  # a track has at most one view per frame (mutual nearest neighbours), so rows are unique
            rows, ns = np.array(here, int).T
            ok[rows] &= _reprojects(*frames[j], points[rows], matched[j][ns])
    return points, ok
