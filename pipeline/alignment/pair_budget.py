"""Which video pairs of a car model to align: all of them (the paper), or a budget of each video's most similar.

The paper aligns every pair of a car model's videos: n(n-1)/2 pairs, the part of the divide-and-conquer cost
that grows fastest (89 % of the time at 100 videos a car, docs/benchmarks.md). With a pair budget ``k``, each
video is aligned with the ``k`` other videos whose frames look most like its own, and the pairs to align are the
union over videos (each video gets at least ``k`` partners, some get more), plus a maximum spanning tree of the
similarities so that the candidate pairs connect every video. Adding a video then brings about ``2k`` pairs,
not ``n``.

The similarity of two videos is the mean cosine similarity of their ``top`` most similar frame pairs (capped at 3
per frame), after subtracting the mean descriptor of all of the car's frames
(:func:`~pipeline.alignment.frame_pairs.centre_descriptors`): the same retrieval score that picks a pair's N_M frame
pairs (:func:`~pipeline.alignment.frame_pairs.top_frame_pairs`), centred once for the whole car so that the scores
of different pairs are comparable.
"""

from __future__ import annotations

from collections.abc import Mapping
from itertools import combinations

import numpy as np

from pipeline.alignment.frame_pairs import centre_descriptors, top_frame_pairs

__all__ = ["budgeted_pairs", "spanning_pairs", "video_similarities"]

TOP_FRAME_PAIRS = 20  # frame pairs a video pair's similarity averages (the default N_M)


def video_similarities(descriptors: Mapping[str, np.ndarray],
                       top: int = TOP_FRAME_PAIRS) -> dict[tuple[str, str], float]:
    """Similarity of every pair of videos.

    Args:
        descriptors: ``{video: (N_v, D) global descriptors of its frames}``.
        top: frame pairs averaged per video pair.

    Returns:
        ``{(a, b): score}`` for ``a < b``; a video without frames scores -1 with everyone.
    """
    names = sorted(descriptors)
    centred = dict(zip(names, centre_descriptors(*(descriptors[v] for v in names)), strict=True))
    scores = {}
    for a, b in combinations(names, 2):
        _, sims = top_frame_pairs(centred[a], centred[b], top, max_per_frame=3, centre=False)
        scores[(a, b)] = float(sims.mean()) if len(sims) else -1.0
    return scores


def budgeted_pairs(descriptors: Mapping[str, np.ndarray], budget: int,
                   top: int = TOP_FRAME_PAIRS) -> set[tuple[str, str]]:
    """The video pairs ``(a, b)``, ``a < b``, to align: each video with its ``budget`` most similar others.

    ``budget`` 0 (or at least n - 1) gives every pair. Ties are broken by the videos' names, so the result is
    deterministic.
    """
    names = sorted(descriptors)
    every = set(combinations(names, 2))
    if budget <= 0 or budget >= len(names) - 1:
        return every
    scores = video_similarities(descriptors, top)
    chosen = set()
    for video in names:
        partners = [(scores[tuple(sorted((video, other)))], other) for other in names if other != video]
        partners.sort(key=lambda s: (-s[0], s[1]))
        chosen |= {tuple(sorted((video, other))) for _, other in partners[:budget]}
    return chosen | spanning_pairs(names, scores)


def spanning_pairs(names: list[str], scores: Mapping[tuple[str, str], float]) -> set[tuple[str, str]]:
    """The pairs of a maximum spanning tree of the similarity graph: with them the candidate pairs connect every
    video (each video's k nearest alone can leave groups of videos that only look like each other). Usually
    they are among the k nearest already; at most n - 1 pairs."""
    import networkx as nx  # where used: the asset graph loads without it

    graph = nx.Graph()
    graph.add_nodes_from(names)
    graph.add_weighted_edges_from((a, b, s) for (a, b), s in sorted(scores.items()))
    return {tuple(sorted((a, b))) for a, b in nx.maximum_spanning_tree(graph).edges()}
