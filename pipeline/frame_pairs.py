"""Candidate frame pairs across two videos (paper section 3.2) and their ground-truth evaluation.

Given the global descriptors ``{d^A_i}`` and ``{d^B_j}`` of the frames of videos A and B
(:mod:`pipeline.global_descriptors`), :func:`top_frame_pairs` returns the ``N_M`` best pairs ``(i, j)`` by cosine
similarity, optionally capped per frame so that the pairs spread over several frames (the next stage needs
2D matches on several frame pairs to get a well-conditioned 3D alignment); :func:`rerank_frame_pairs` re-ranks a
longer shortlist by spatial verification (the caller supplies the verified match counts). Two optional
refinements:
:func:`centre_descriptors` (subtract the mean of the frames being compared, which removes the component that
every frame of the scene shares) and :func:`temporal_smoothing` (sequential consistency: a frame's descriptor
borrows from its neighbours in time).

Evaluation helpers (they read ground truth, so only benchmarks and tests use them): :func:`pair_overlap` (3D
points seen by frame A that project into frame B), :func:`plane_overlap` (the same with points on a proxy plane,
when no reconstruction exists) and :func:`retrieval_precision`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pipeline.evaluate_sfm import fit_model_to_truth, registered_poses
from pipeline.groundtruth import GroundTruth, GtFrame
from pipeline.similarity import Sim3

__all__ = [
    "capped_pairs",
    "centre_descriptors",
    "model_to_truth",
    "pair_overlap",
    "plane_overlap",
    "points_overlap",
    "rerank_frame_pairs",
    "retrieval_precision",
    "similarity_matrix",
    "temporal_smoothing",
    "top_frame_pairs",
]


# --------------------------------------------------------------------------------------------------------------
# retrieval


def _as_descriptors(desc: np.ndarray, label: str) -> np.ndarray:
    desc = np.asarray(desc, np.float32)
    if desc.ndim == 1 and desc.size == 0:
        desc = desc.reshape(0, 0)
    if desc.ndim != 2:
        raise ValueError(f"{label} must be an (N, D) array, got shape {desc.shape}")
    return desc


def similarity_matrix(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """Cosine similarities of two descriptor sets.

    Args:
        desc_a: ``(N_A, D)`` descriptors of video A (rows L2-normalised, or zero).
        desc_b: ``(N_B, D)`` descriptors of video B.

    Returns:
        ``(N_A, N_B)`` float32; rows or columns of zero descriptors are 0.
    """
    a, b = _as_descriptors(desc_a, "desc_a"), _as_descriptors(desc_b, "desc_b")
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)), np.float32)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"descriptor dimensions differ: {a.shape[1]} vs {b.shape[1]}")
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    return (a @ b.T).astype(np.float32)


def top_frame_pairs(
    desc_a: np.ndarray,
    desc_b: np.ndarray,
    num_pairs: int,
    max_per_frame: int | None = 3,
    mutual_only: bool = False,
    centre: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``N_M`` most similar frame pairs between two videos.

    Pairs are taken greedily in decreasing cosine similarity; with ``max_per_frame`` a pair is skipped once its
    frame of A or its frame of B already belongs to ``max_per_frame`` accepted pairs, so the pairs spread over
    at least ``ceil(K / max_per_frame)`` frames of each video. Ties are broken by ``(i, j)``, so the result is
    deterministic.

    Args:
        desc_a: ``(N_A, D)`` L2-normalised descriptors of the frames of video A.
        desc_b: ``(N_B, D)`` descriptors of video B.
        num_pairs: ``N_M``, the most pairs to return (0 or less gives none).
        max_per_frame: cap on the pairs any one frame takes part in (``None``: no cap).
        mutual_only: keep only pairs that are mutual nearest neighbours (``j`` is ``i``'s best match in B and
            ``i`` is ``j``'s best in A); then ``K <= min(N_A, N_B)``.
        centre: first subtract the mean descriptor of both videos' frames (:func:`centre_descriptors`). Measured
            on synthetic car videos (bench/bench_retrieval.py) this raises the precision of the returned pairs
            markedly: pooled descriptors of one scene share a large common component that otherwise makes a few
            "hub" frames look similar to everything.

    Returns:
        ``pairs``: ``(K, 2)`` int64, ``(i, j)`` with ``i`` indexing ``desc_a`` and ``j`` indexing ``desc_b``;
        ``scores``: ``(K,)`` float32 cosine similarities (of the centred descriptors if ``centre``), best first.
        ``K <= num_pairs``.
    """
    if max_per_frame is not None and max_per_frame < 1:
        raise ValueError(f"max_per_frame must be >= 1 or None, got {max_per_frame}")
    desc_a, desc_b = _as_descriptors(desc_a, "desc_a"), _as_descriptors(desc_b, "desc_b")
    empty = np.zeros((0, 2), np.int64), np.zeros((0,), np.float32)
    if len(desc_a) == 0 or len(desc_b) == 0 or num_pairs <= 0:
        return empty
    if centre:
        if desc_a.shape[1] != desc_b.shape[1]:
            raise ValueError(f"descriptor dimensions differ: {desc_a.shape[1]} vs {desc_b.shape[1]}")
        desc_a, desc_b = centre_descriptors(desc_a, desc_b)
    sim = similarity_matrix(desc_a, desc_b)
    flat = sim.ravel()
    order = np.lexsort((np.arange(flat.size), -flat))  # descending score, then row-major index
    candidates = np.stack(np.unravel_index(order, sim.shape), axis=1)
    if mutual_only:
        best_b, best_a = sim.argmax(1), sim.argmax(0)
        keep = (best_b[candidates[:, 0]] == candidates[:, 1]) & (best_a[candidates[:, 1]] == candidates[:, 0])
        candidates = candidates[keep]
    pairs = capped_pairs(candidates, num_pairs, max_per_frame)
    return pairs, sim[pairs[:, 0], pairs[:, 1]].astype(np.float32)


def capped_pairs(candidates: np.ndarray, num_pairs: int, max_per_frame: int | None) -> np.ndarray:
    """The first ``num_pairs`` of ``candidates`` (``(K, 2)``, best first) such that no frame of either side
    takes part in more than ``max_per_frame`` of them (``None``: no cap). Returns ``(<=num_pairs, 2)`` int64."""
    candidates = np.asarray(candidates, np.int64).reshape(-1, 2)
    if max_per_frame is None:
        return np.ascontiguousarray(candidates[:max(num_pairs, 0)])
    used_a: dict[int, int] = {}
    used_b: dict[int, int] = {}
    picked: list[int] = []
    for k, (i, j) in enumerate(candidates.tolist()):
        if len(picked) >= num_pairs:
            break
        if used_a.get(i, 0) < max_per_frame and used_b.get(j, 0) < max_per_frame:
            used_a[i] = used_a.get(i, 0) + 1
            used_b[j] = used_b.get(j, 0) + 1
            picked.append(k)
    return np.ascontiguousarray(candidates[picked]).reshape(-1, 2)


def rerank_frame_pairs(candidates: np.ndarray, verified: np.ndarray, num_pairs: int,
                       max_per_frame: int | None = 3) -> tuple[np.ndarray, np.ndarray]:
    """Re-rank a retrieval shortlist by a spatial-verification score (hloc-style re-ranking).

    A global descriptor says two frames look alike, not that they can be matched: two views of the same part
    from 60 degrees apart often score higher than a nearby view at a similar angle, and yield no local match.
    Counting geometrically verified local matches on a shortlist several times ``N_M`` long and keeping the best
    ``N_M`` puts the matchable pairs first.

    Args:
        candidates: ``(K, 2)`` int64 shortlist, best first by the global descriptor (:func:`top_frame_pairs`).
        verified: ``(K,)`` verification score of each candidate (e.g. verified match count); ties keep the
            shortlist order, so with no verified match at all the result is the plain retrieval order.
        num_pairs: ``N_M``.
        max_per_frame: per-frame cap, as in :func:`top_frame_pairs`.

    Returns:
        ``pairs`` ``(<=N_M, 2)`` int64 and their ``(<=N_M,)`` float32 verification scores, best first.
    """
    candidates = np.asarray(candidates, np.int64).reshape(-1, 2)
    verified = np.asarray(verified, float).reshape(-1)
    if len(verified) != len(candidates):
        raise ValueError(f"{len(candidates)} candidates but {len(verified)} scores")
    order = np.lexsort((np.arange(len(verified)), -verified))
    pairs = capped_pairs(candidates[order], num_pairs, max_per_frame)
    lookup = {(int(i), int(j)): float(v) for (i, j), v in zip(candidates, verified, strict=True)}
    return pairs, np.array([lookup[(int(i), int(j))] for i, j in pairs], np.float32)


def centre_descriptors(*sets: np.ndarray) -> list[np.ndarray]:
    """Subtract the mean descriptor of all the given sets pooled together, then re-normalise every row.

    Pooled descriptors of one scene share a large common component (cosine similarities all near 1); removing
    it spreads the similarities and reduces "hub" frames that are close to everything.

    Args:
        *sets: ``(N_k, D)`` descriptor arrays (e.g. the frames of video A and of video B).

    Returns:
        The centred ``(N_k, D)`` float32 arrays, rows L2-normalised (rows equal to the mean become zero).
    """
    arrays = [_as_descriptors(s, "descriptors") for s in sets]
    non_empty = [a for a in arrays if len(a)]
    if not non_empty:
        return [a.copy() for a in arrays]
    mean = np.concatenate(non_empty).mean(0, keepdims=True)
    out = []
    for a in arrays:
        c = a - mean if len(a) else a
        norms = np.linalg.norm(c, axis=1, keepdims=True)
        out.append(np.where(norms > 1e-6, c / np.maximum(norms, 1e-12), 0.0).astype(np.float32))
    return out


def temporal_smoothing(desc: np.ndarray, radius: int = 1, weight: float = 0.5) -> np.ndarray:
    """Sequential consistency: blend each frame's descriptor with its temporal neighbours.

    ``d'_i = normalise(d_i + weight * sum_{0 < |k| <= radius} d_{i+k})``; frames must be in time order (as
    :class:`pipeline.frames.FrameSet` keeps them). A frame that is similar to a frame of the other video *and*
    whose neighbours are similar to that frame's neighbours then ranks higher than an isolated look-alike.

    Args:
        desc: ``(N, D)`` descriptors of one video's frames, in time order.
        radius: neighbours on each side (0 returns a copy).
        weight: weight of each neighbour relative to the frame itself.

    Returns:
        ``(N, D)`` float32, rows L2-normalised.
    """
    desc = _as_descriptors(desc, "desc")
    if radius <= 0 or len(desc) == 0:
        return desc.copy()
    out = desc.astype(np.float64).copy()
    for k in range(1, radius + 1):
        out[k:] += weight * desc[:-k]
        out[:-k] += weight * desc[k:]
    norms = np.linalg.norm(out, axis=1, keepdims=True)
    return (out / np.maximum(norms, 1e-12)).astype(np.float32)


# --------------------------------------------------------------------------------------------------------------
# ground-truth evaluation


def _frames_of(gt: GroundTruth | Mapping[str, GtFrame]) -> Mapping[str, GtFrame]:
    return gt.frames if isinstance(gt, GroundTruth) else gt


def _reconstruction_of(model: Any) -> Any:
    """A ``pycolmap.Reconstruction`` from an :class:`~pipeline.sfm.SfmModel` or a reconstruction."""
    return getattr(model, "reconstruction", model)


def model_to_truth(model: Any, gt: GroundTruth | Mapping[str, GtFrame]) -> Sim3 | None:
    """Sim(3) from a video's model frame to the ground-truth world, fitted on the camera centres.

    Uses :func:`pipeline.evaluate_sfm.fit_model_to_truth` (RANSAC + Umeyama) on the registered frames that have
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
        model_a: video A's :class:`~pipeline.sfm.SfmModel` (or its ``pycolmap.Reconstruction``); image names are
            frame names.
        gt_a: video A's ground truth (:class:`~pipeline.groundtruth.GroundTruth` or its ``frames`` mapping).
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
