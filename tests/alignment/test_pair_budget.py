"""Pair budget (issue 12, incremental cost): which video pairs of a car are aligned, and how the plan the CLI and
the sensor share keeps, adds and removes pair partitions under it."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import networkx as nx
import numpy as np
from dagster import DagsterInstance

from assets.partitions import PAIRS, partition_key
from assets.registration import (
    SIMILARITY_EDGE,
    alignment_features_stamp,
    descriptors_stamp,
    edge_fingerprint,
    match_fingerprint,
    model_fingerprint,
    plan_pairs,
)
from pipeline.alignment.pair_budget import budgeted_pairs, video_similarities
from pipeline.common.data_root import VideoSource
from pipeline.common.store import ALIGNMENT_FEATURES, GLOBAL_DESCRIPTORS, SFM_MODEL, pair_key


def _scenes(seed: int = 0) -> dict[str, np.ndarray]:
    """Six videos of 12 frames, 32-D descriptors: v0-v2 film one part of the car, v3-v5 another. Each part has
    four views; video i of a part shows view 0 (all three videos of the part share it) and view i + 1."""
    rng = np.random.default_rng(seed)
    views = rng.normal(size=(2, 4, 32))  # part, view
    videos = {}
    for v in range(6):
        part, own = v // 3, v % 3 + 1
        frames = np.stack([views[part, 0 if k % 2 else own] + 0.3 * rng.normal(size=32) for k in range(12)])
        videos[f"v{v}"] = (frames / np.linalg.norm(frames, axis=1, keepdims=True)).astype(np.float32)
    return videos


def test_budget_keeps_each_videos_most_similar_partners_and_zero_keeps_every_pair() -> None:
    desc = _scenes()
    scores = video_similarities(desc)
    assert set(scores) == set(combinations(sorted(desc), 2))
    within = [s for (a, b), s in scores.items() if int(a[1]) // 3 == int(b[1]) // 3]
    across = [s for (a, b), s in scores.items() if int(a[1]) // 3 != int(b[1]) // 3]
    assert min(within) > max(across)  # the same part of the car scores above any other
    assert budgeted_pairs(desc, 0) == set(combinations(sorted(desc), 2))
    assert budgeted_pairs(desc, 5) == set(combinations(sorted(desc), 2))  # n - 1 partners: every pair
    two = budgeted_pairs(desc, 2)
    within_parts = {("v0", "v1"), ("v0", "v2"), ("v1", "v2"), ("v3", "v4"), ("v3", "v5"), ("v4", "v5")}
    # each video's two nearest stay inside its part; one more pair (the best across) connects the two parts
    across = max(((a, b) for a, b in scores if int(a[1]) // 3 != int(b[1]) // 3), key=scores.get)
    assert two == within_parts | {across}
    assert nx.is_connected(nx.Graph(list(two)))
    one = budgeted_pairs(desc, 1)
    assert all(sum(v in p for p in one) >= 1 for v in desc) and nx.is_connected(nx.Graph(list(one)))
    assert sum(int(a[1]) // 3 != int(b[1]) // 3 for a, b in one) == 1
    shuffled = {k: desc[k] for k in reversed(list(desc))}
    assert budgeted_pairs(shuffled, 1) == one  # the same whatever order the videos come in


def test_a_video_without_frames_scores_lowest_and_is_still_paired() -> None:
    desc = {**_scenes(), "empty": np.zeros((0, 32), np.float32)}
    scores = video_similarities(desc)
    assert all(s == -1.0 for (a, b), s in scores.items() if "empty" in (a, b))
    assert any("empty" in p for p in budgeted_pairs(desc, 1))


class _Stamps:
    """Recorded stamps: every model and descriptor current; the pairs of ``current`` aligned from these models,
    those of ``old`` from other models, those of ``refit`` with current 3D matches but an older edge; the rest
    never aligned."""

    def __init__(self, videos: dict[str, VideoSource], current: set[str], old: set[str] = frozenset(),
                 refit: set[str] = frozenset()) -> None:
        self.videos, self.current, self.old, self.refit = videos, current, old, refit

    def get(self, name: str, car: str, key: str) -> str | None:
        if name == SFM_MODEL:
            return model_fingerprint(self.videos[key])
        if name == GLOBAL_DESCRIPTORS:
            return descriptors_stamp(self.videos[key])
        if name == ALIGNMENT_FEATURES:
            return alignment_features_stamp(self.videos[key])
        a, b = (self.videos[k] for k in key.split("~"))
        if key in self.old:
            return "from-older-models"
        if name == SIMILARITY_EDGE:
            return edge_fingerprint(a, b) if key in self.current else ("older-edge" if key in self.refit else None)
        return match_fingerprint(a, b) if key in self.current | self.refit else None


def test_plan_aligns_only_the_budgets_pairs_keeps_current_edges_and_drops_stale_ones(tmp_path: Path) -> None:
    desc = _scenes()
    videos = {}
    for name in desc:
        path = tmp_path / "car" / f"{name}.mp4"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(name.encode())
        videos[name] = VideoSource("car", name, path, None, None)
    instance = DagsterInstance.ephemeral()
    # four pairs outside the budget: one aligned with a current edge, one from older models, one with current 3D
    # matches but an older edge, one requested but never aligned (an earlier sensor tick)
    wanted = {pair_key(a, b) for a, b in budgeted_pairs(desc, 2)}
    outside = sorted({pair_key(a, b) for a, b in combinations(sorted(desc), 2)} - wanted)
    kept, stale, refit, queued = outside[:4]
    instance.add_dynamic_partitions(PAIRS.name, [partition_key("car", k) for k in (kept, stale, refit, queued)])
    loads = []

    def load(video: VideoSource) -> np.ndarray:
        loads.append(video.video_key)
        return desc[video.video_key]

    stamps = _Stamps(videos, {kept}, old={stale}, refit={refit})
    plan = plan_pairs(instance, videos.values(), stamps=stamps, budget=2, descriptors=load)
    assert sorted(loads) == sorted(desc)  # one read of each video's descriptors
    runs = {r.video_key: r.asset_names for r in plan.runs}
    assert set(runs) == wanted | {refit} and runs[refit] == (SIMILARITY_EDGE,)  # a cheap re-fit
    assert sorted(plan.new_partitions[PAIRS.name]) == sorted(partition_key("car", k) for k in wanted)
    assert plan.removed_partitions == {PAIRS.name: [partition_key("car", stale)]}
    plan.apply_partitions(instance)
    assert set(instance.get_dynamic_partitions(PAIRS.name)) == {
        partition_key("car", k) for k in wanted | {kept, refit, queued}}
    # budget 0 is the paper's every pair: nothing is removed, the stale pair is re-aligned
    every = plan_pairs(instance, videos.values(), stamps=stamps)
    assert {r.video_key for r in every.runs} == {pair_key(a, b) for a, b in combinations(sorted(desc), 2)} - {kept}
    assert every.removed_partitions == {}

    def missing(video: VideoSource) -> np.ndarray:
        raise FileNotFoundError(video.label)

    # a descriptor artifact gone from the store: that car aligns every pair rather than guess
    fallback = plan_pairs(instance, videos.values(), stamps=stamps, budget=2, descriptors=missing)
    assert {r.video_key for r in fallback.runs} == {r.video_key for r in every.runs}
