"""Candidate frame pairs across two videos (paper section 3.2).

Given the global descriptors ``{d^A_i}`` and ``{d^B_j}`` of the frames of videos A and B
(:mod:`pipeline.alignment.global_descriptors`), :func:`top_frame_pairs` returns the ``N_M`` best pairs ``(i, j)`` by
cosine
similarity, optionally capped per frame so that the pairs spread over several frames (the next stage needs
2D matches on several frame pairs to get a well-conditioned 3D alignment); :func:`rerank_frame_pairs` re-ranks a
longer shortlist by spatial verification (the caller supplies the verified match counts). Two optional
refinements:
:func:`centre_descriptors` (subtract the mean of the frames being compared, which removes the component that
every frame of the scene shares) and :func:`temporal_smoothing` (sequential consistency: a frame's descriptor
borrows from its neighbours in time).

Their ground-truth evaluation is in :mod:`pipeline.evaluation.retrieval`.
"""

from __future__ import annotations

import numpy as np

from pipeline.common.geometry import l2_normalise

__all__ = [
    "capped_pairs",
    "centre_descriptors",
    "rerank_frame_pairs",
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
    a, b = l2_normalise(a), l2_normalise(b)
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
        # not l2_normalise: a frame (almost) equal to the mean carries no information and becomes zero
        norms = np.linalg.norm(c, axis=1, keepdims=True)
        out.append(np.where(norms > 1e-6, c / np.maximum(norms, 1e-12), 0.0).astype(np.float32))
    return out


def temporal_smoothing(desc: np.ndarray, radius: int = 1, weight: float = 0.5) -> np.ndarray:
    """Sequential consistency: blend each frame's descriptor with its temporal neighbours.

    ``d'_i = normalise(d_i + weight * sum_{0 < |k| <= radius} d_{i+k})``; frames must be in time order (as
    :class:`pipeline.reconstruction.frames.FrameSet` keeps them). A frame that is similar to a frame of the other
    video *and*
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
    return l2_normalise(out)


# --------------------------------------------------------------------------------------------------------------
# ground-truth evaluation


















