"""Ground-truth evaluation of cross-video frame retrieval (paper section 3.2).

:func:`pair_overlap` (3D points seen by frame A that project into frame B), :func:`plane_overlap` (the
same with points on a proxy plane, when no reconstruction exists) and :func:`retrieval_precision`. They
read ground truth, so only benchmarks and tests use them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pipeline.alignment.similarity import Sim3
from pipeline.common.geometry import registered_poses
from pipeline.evaluation.groundtruth import GroundTruth, GtFrame
from pipeline.evaluation.sfm import fit_model_to_truth


def _frames_of(gt: GroundTruth | Mapping[str, GtFrame]) -> Mapping[str, GtFrame]:
    return gt.frames if isinstance(gt, GroundTruth) else gt


def _reconstruction_of(model: Any) -> Any:
    """A ``pycolmap.Reconstruction`` from an :class:`~pipeline.reconstruction.sfm.SfmModel` or a reconstruction."""
    return getattr(model, "reconstruction", model)


def model_to_truth(model: Any, gt: GroundTruth | Mapping[str, GtFrame]) -> Sim3 | None:
    """Sim(3) from a video's model frame to the ground-truth world, fitted on the camera centres.

    Uses :func:`pipeline.evaluation.sfm.fit_model_to_truth` (RANSAC + Umeyama) on the registered frames that have
    ground truth. Returns ``None`` with fewer than 3 such frames.
    """
    frames = _frames_of(gt)
    poses = {n: p for n, p in registered_poses(_reconstruction_of(model)).items() if n in frames}
    if len(poses) < 3:
        return None
    names = sorted(poses)
    est = np.array([poses[n][1] for n in names])
    true = np.array([frames[n].centre for n in names])
    if np.linalg.norm(est - est.mean(0), axis=1).max() < 1e-12:
        return None
    return fit_model_to_truth(est, true)


def points_overlap(points_world: np.ndarray, frame_b: GtFrame, min_depth: float = 1e-6,
                   centre_a: np.ndarray | None = None, max_angle_deg: float | None = None) -> float:
    """Fraction of world points that frame B sees: in front of its camera and projecting inside its image.

    Args:
        points_world: ``(N, 3)`` points in the ground-truth world frame.
        frame_b: the ground-truth camera of frame B (OpenCV convention: the image covers
            ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``).
        min_depth: smallest depth (world units) counted as in front of the camera.
        centre_a: ``(3,)`` centre of the camera that observed the points; with ``max_angle_deg``, points whose
            viewing rays from A and from B differ by more than that angle are not counted.
        max_angle_deg: see ``centre_a``.

    Returns:
        A value in [0, 1]; NaN when there are no points.
    """
    pts = np.asarray(points_world, float).reshape(-1, 3)
    if len(pts) == 0:
        return float("nan")
    rot, trans = frame_b.cam_from_world[:, :3], frame_b.cam_from_world[:, 3]
    cam = pts @ rot.T + trans
    z = cam[:, 2]
    front = z > min_depth
    uv = cam[:, :2] / np.where(front, z, 1.0)[:, None] @ frame_b.K[:2, :2].T + frame_b.K[:2, 2]
    inside = (
        front
        & (uv[:, 0] >= -0.5) & (uv[:, 0] <= frame_b.width - 0.5)
        & (uv[:, 1] >= -0.5) & (uv[:, 1] <= frame_b.height - 0.5)
    )
    if max_angle_deg is not None and centre_a is not None:
        ray_a = pts - np.asarray(centre_a, float)
        ray_b = pts - frame_b.centre
        cos = np.sum(ray_a * ray_b, axis=1) / np.maximum(
            np.linalg.norm(ray_a, axis=1) * np.linalg.norm(ray_b, axis=1), 1e-12)
        inside &= cos >= np.cos(np.radians(max_angle_deg))
    return float(inside.mean())


def observed_points(model: Any, name: str) -> np.ndarray:
    """``(N, 3)`` model-frame positions of the 3D points that frame ``name`` observes (empty if unregistered)."""
    rec = _reconstruction_of(model)
    image = rec.find_image_with_name(name)
    if image is None or not image.has_pose:
        return np.zeros((0, 3))
    ids = {p.point3D_id for p in image.points2D if p.has_point3D()}
    if not ids:
        return np.zeros((0, 3))
    return np.array([rec.points3D[i].xyz for i in sorted(ids)], float)


def pair_overlap(
    model_a: Any,
    gt_a: GroundTruth | Mapping[str, GtFrame],
    name_a: str,
    gt_b: GroundTruth | Mapping[str, GtFrame],
    name_b: str,
    sim_a: Sim3 | None = None,
    max_angle_deg: float | None = None,
) -> float:
    """Ground-truth overlap of frame ``name_a`` of video A with frame ``name_b`` of video B, in [0, 1].

    Definition: let ``P`` be the 3D points of video A's reconstruction that frame A observes (keypoints of A
    with a triangulated point). They are mapped to the ground-truth world by ``sim_a``, the Sim(3) fitted on
    A's registered camera centres against their ground-truth centres (:func:`model_to_truth`; computed here
    when not given). The overlap is the fraction of ``P`` that lies in front of frame B's ground-truth camera
    (positive depth) and projects inside frame B's image. Occlusion in B is not modelled. Optionally
    (``max_angle_deg``) points whose viewing directions from the two true camera centres differ by more than
    that angle do not count. The measure is directional (A's view content seen by B); average both directions
    for a symmetric one.

    Args:
        model_a: video A's :class:`~pipeline.reconstruction.sfm.SfmModel` (or its ``pycolmap.Reconstruction``); image
        names are
            frame names.
        gt_a: video A's ground truth (:class:`~pipeline.evaluation.groundtruth.GroundTruth` or its ``frames`` mapping).
        name_a: frame name in video A.
        gt_b: video B's ground truth, in the same world frame as ``gt_a`` (one world per car).
        name_b: frame name in video B.
        sim_a: A's model-to-world Sim(3), to avoid refitting it for every pair.
        max_angle_deg: optional viewing-angle limit, see above.

    Returns:
        The overlap; NaN when it is undefined: frame A is not registered or sees no 3D point, A's model
        cannot be fitted to the ground truth, or a frame has no ground truth.
    """
    frames_a, frames_b = _frames_of(gt_a), _frames_of(gt_b)
    if name_a not in frames_a or name_b not in frames_b:
        return float("nan")
    if sim_a is None:
        sim_a = model_to_truth(model_a, frames_a)
        if sim_a is None:
            return float("nan")
    points = observed_points(model_a, name_a)
    if len(points) == 0:
        return float("nan")
    return points_overlap(sim_a.apply(points), frames_b[name_b], centre_a=frames_a[name_a].centre,
                          max_angle_deg=max_angle_deg)


def plane_points(frame: GtFrame, normal: Sequence[float] = (0.0, 0.0, 1.0), offset: float = 0.0,
                 grid: int = 16) -> np.ndarray:
    """World points where a ``grid x grid`` lattice of frame's pixel rays meets the plane ``normal . x = offset``.

    Rays parallel to the plane or meeting it behind the camera give no point. Returns ``(M, 3)``, ``M <= grid^2``.
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    us = (np.arange(grid) + 0.5) / grid * frame.width - 0.5
    vs = (np.arange(grid) + 0.5) / grid * frame.height - 0.5
    uu, vv = np.meshgrid(us, vs)
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    rot = frame.cam_from_world[:, :3]
    dirs = np.linalg.solve(frame.K, pix.T).T @ rot  # camera rays rotated into the world frame
    centre = frame.centre
    denom = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (offset - centre @ n) / denom
    ok = np.isfinite(lam) & (lam > 0) & (np.abs(denom) > 1e-9)
    return centre + lam[ok, None] * dirs[ok]


def plane_overlap(frame_a: GtFrame, frame_b: GtFrame, normal: Sequence[float] = (0.0, 0.0, 1.0),
                  offset: float = 0.0, grid: int = 16) -> float:
    """Overlap of two ground-truth cameras when no reconstruction exists: the scene is approximated by a plane.

    The fraction of the points of :func:`plane_points` of frame A (its pixel lattice cast onto the plane) that
    frame B sees (:func:`points_overlap`). For an engine bay seen from above, a horizontal plane at the height of
    the engine's top is a fair proxy. NaN if frame A's rays miss the plane.
    """
    return points_overlap(plane_points(frame_a, normal, offset, grid), frame_b)


def retrieval_precision(overlaps: Sequence[float] | np.ndarray, threshold: float = 0.3) -> float:
    """Fraction of the returned pairs that truly overlap (``overlap >= threshold``).

    Args:
        overlaps: ``(K,)`` ground-truth overlaps of the returned pairs; NaN (undefined) entries are left out.
        threshold: the overlap from which a pair counts as correct.

    Returns:
        The precision in [0, 1]; NaN when no pair has a defined overlap.
    """
    values = np.asarray(overlaps, float).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan")
    return float(np.mean(values >= threshold))
