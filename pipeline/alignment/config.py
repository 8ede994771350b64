"""Options of pairwise video alignment (paper sections 3.2-3.4): frame pairs, 2D and 3D matches, the Sim(3) fit
and its acceptance rules."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: Extractor options of the cross-video features (``alignment_features``) that differ from the SfM preset of the
#: same backend (pipeline.reconstruction.local_features.LOCAL_FEATURE_PRESETS). SIFT without the upsampled first
#: octave, with a lower peak threshold to keep the keypoint count up (1608 instead of 2048 on 960x540 demo
#: frames), is 3x cheaper per frame (0.21 s against 0.62 s) and aligns as well: seeds 13 and 15 and the real
#: splits side by side in docs/benchmarks.md ("The cross-video SIFT without the upsampled octave").
ALIGNMENT_FEATURE_OPTIONS: dict[str, dict[str, Any]] = {
    "sift": {"first_octave": 0, "peak_threshold": 0.004},
}


#: RANSAC's inlier tests for the Sim(3) of a video pair (AlignmentConfig.inlier_metric): the paper's 3D distance,
#: reprojection in pixels, or the 3D distance with a second, reprojection-scored RANSAC where it finds no edge.
INLIER_METRICS = ("3d", "reprojection", "3d-then-reprojection")


@dataclass(frozen=True)
class AlignmentConfig:
    num_frame_pairs: int = 20  # N_M
    max_pairs_per_frame: int = 3
    # Spatial re-ranking: a shortlist this long (0: off) is verified by local matches that pass an epipolar
    # RANSAC and have a 3D track on both sides; the N_M best verified pairs are kept. See bench/bench_align.py.
    rerank_candidates: int = 0
    rerank_max_per_frame: int = 8
    # Second-chance retrieval (pipeline.alignment.second_chance): a pair whose first N_M frame pairs give no
    # accepted Sim(3) gets N_M more, re-ranked by verified local matches over a shortlist of this many candidates
    # (most of the two videos' registered frame pairs), for videos the global descriptor alone cannot connect.
    second_chance: bool = False
    second_chance_candidates: int = 400
    second_chance_max_per_frame: int = 12
    epipolar_px: float = 4.0
    match_mode: str = "combined"  # combined | local | flow (the paper's Fig. 3 ablation) | verified
    tolerance_px: float = 8.0  # t: local match kept when the dense field agrees within t pixels
    interpolate_depth: bool = False
    # A matched keypoint without a 3D track in its video's model is triangulated in the nearest frames of its own
    # video through the model's poses (pipeline.alignment.alignment_features.own_tracks), so that more 2D matches
    # become 3D matches where tracks are sparse (issue 14: a 2x zoom between two videos left 13 of 15).
    triangulate_untracked: bool = False
    # RANSAC's inlier test: "3d", the paper's (the distance of the mapped points, inlier_threshold of the target
    # model's extent), "reprojection" (each side's point reprojects into the other video's frame within
    # reprojection_px: pipeline.alignment.verification.reprojection_test), or "3d-then-reprojection" (a second
    # RANSAC with the reprojection test where the 3D one finds no acceptable Sim(3): pipeline.alignment.
    # verification.fit_edge)
    inlier_metric: str = "3d-then-reprojection"
    inlier_threshold: float = 0.02  # RANSAC inlier distance, as a fraction of the target model's extent
    reprojection_px: float = 8.0
    # Where the reprojection test decides, the inliers must be at least this share of the matches: reprojection
    # is looser than a 3D distance, and a partly consistent wrong set (a mirrored or symmetric model: 23 % of the
    # test's matches within 8 px) shows as a low ratio, where the correct edges it exists for hold 88-100 % of
    # theirs (the realistic renders' v01~v02: 23 of 23; the real splits: 94-98 %; docs/benchmarks.md).
    reprojection_min_inlier_ratio: float = 0.5
    min_inliers: int = 15
    min_inlier_ratio: float = 0.1
    # The inliers must spread over at least this fraction of the target model's extent (standard deviation
    # along their main axis): a Sim(3) fitted on one small patch extrapolates badly, and a repeated part
    # (two identical bolts 90 cm apart) gives a compact, self-consistent and wrong set of matches.
    min_inlier_spread: float = 0.1
    min_scale: float = 1e-3
    max_scale: float = 1e3
    ransac_iterations: int = 2000
    sample_per_frame_pair: bool = True  # RANSAC draws half its samples within one frame pair (see ransac_umeyama)
    seed: int = 0
