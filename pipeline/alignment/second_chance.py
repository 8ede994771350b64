"""Second-chance retrieval of frame pairs for a video pair the global descriptor alone cannot connect (issue 14).

The top N_M frame pairs by global descriptor D (:func:`~pipeline.alignment.matches_3d.select_frame_pairs`) miss
the overlap when D ranks the wrong frames first (repeated views, lighting changes, hands in the way). When the
3D matches of those pairs give no acceptable Sim(3) (the same test the ``similarity_edge`` asset applies), a
second pass takes N_M more frame pairs, re-ranked by verified local matches (matches that pass an epipolar
RANSAC and have a 3D track on both sides) over a shortlist of most of the two videos' registered frame pairs,
and the 3D matches of both passes go on together.
"""

from __future__ import annotations

from dataclasses import replace

import pandas as pd

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.dense_flow import DenseFlow
from pipeline.alignment.matches_3d import Matches3D, VideoView, match_pair_3d, select_frame_pairs
from pipeline.alignment.verification import fit_edge
from pipeline.reconstruction.matching import Matcher


def second_chance_config(config: AlignmentConfig) -> AlignmentConfig:
    """The retrieval of the second pass: N_M pairs re-ranked by verified matches over a wide shortlist."""
    return replace(config, rerank_candidates=max(config.second_chance_candidates, config.num_frame_pairs + 1),
                   rerank_max_per_frame=config.second_chance_max_per_frame)


def pair_matches_3d(a: VideoView, b: VideoView, flow: DenseFlow, config: AlignmentConfig,
                    matcher: Matcher | None = None) -> tuple[pd.DataFrame, Matches3D, bool]:
    """Frame pairs and their 3D matches, with the second pass when ``config.second_chance`` is on and the first
    pass's matches give no accepted Sim(3): the frame pairs of both passes, their matches, whether it ran."""
    pairs = select_frame_pairs(a, b, config)
    result = match_pair_3d(a, b, pairs, flow, config, matcher)
    if not config.second_chance or fit_edge(result, a.key, b.key, a.rec, b.rec, config, verify=False).accepted:
        return pairs, result, False
    seen = set(zip(pairs["frame_a"], pairs["frame_b"], strict=True))
    extra = select_frame_pairs(a, b, second_chance_config(config))
    extra = extra[[(fa, fb) not in seen for fa, fb in zip(extra["frame_a"], extra["frame_b"], strict=True)]]
    more = match_pair_3d(a, b, extra, flow, config, matcher)
    both = Matches3D(result.pair, _concat(result.table, more.table),
                     _concat(result.per_frame_pair, more.per_frame_pair))
    return _concat(pairs, extra), both, True


def _concat(first: pd.DataFrame, second: pd.DataFrame) -> pd.DataFrame:
    """Rows of both tables (same columns); an empty table adds nothing (and no dtype change)."""
    parts = [t for t in (first, second) if len(t)]
    return pd.concat(parts, ignore_index=True) if len(parts) == 2 else (parts[0] if parts else first)
