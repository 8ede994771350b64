"""2D-2D correspondences between frames of two different videos (paper section 3.3).

Given a candidate frame pair ``(v_A_i, v_B_j)``, mutual nearest neighbours of the local features are computed and
kept only where they agree with the dense field ``T = G(v_A_i, v_B_j)`` (:mod:`pipeline.alignment.dense_flow`) up to a
tolerance ``t``: local features localise precisely, the field enforces global consistency. The two ingredients
alone are the ablation of the paper's Fig. 3:

- ``combined``: MNN matches with ``|T(p_a) - p_b| <= t`` (the paper's method);
- ``local``: MNN matches only (no field);
- ``flow``: every keypoint of A mapped through the field; the B side is the field's target, not a keypoint of B
  (``index_b == -1``), so lifting it to 3D needs depth interpolation (:func:`pipeline.alignment.lift_3d.lift_points`);
- ``verified`` (not in the paper): ``combined``, plus the MNN matches that are inliers of a fundamental matrix
  fitted to all MNN matches (MAGSAC, ``epipolar_px``). The offline fields lose most correct matches between
  views 40-60 degrees apart, where the epipolar test still keeps them.

When the field keeps fewer than :data:`FALLBACK_MIN_INLIERS` matches (pixelmap's round-trip check rejects every
pixel, or all but a few per cent, of two views of one engine bay filmed a factor of 2 apart in scale; a field valid
on under :data:`FIELD_FAILED_FRACTION` of A's pixels counts as none), ``combined`` cannot tell good matches from
bad ones by the field and adds the epipolar inliers, as ``verified`` would, provided they look like a real geometry
(enough of them, a large enough share of the matches: :func:`_epipolar_fallback`). The geometry is fitted on the
MNN matches that pass Lowe's ratio test (:data:`FALLBACK_RATIO`): on blurred, compressed frames most MNN matches
are ambiguous, and over all of them no fundamental matrix holds a quarter (docs/benchmarks.md, "The epipolar
fallback on distinctive matches"). Without the fallback such a video pair found "no overlap" (the seed sweep's
two disconnected brake-fluid videos and the realistic renders' two, docs/benchmarks.md).

All coordinates follow COLMAP's pixel convention (centre of the top-left pixel at ``(0.5, 0.5)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.alignment.dense_flow import DenseField
from pipeline.common.geometry import magsac_fundamental
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.matching import Matcher, mutual_nearest_neighbours

__all__ = ["DEFAULT_TOLERANCE_PX", "FIELD_FAILED_FRACTION", "MATCH_MODES", "CrossMatches", "epipolar_inliers",
           "match_frames"]

#: The paper's Fig. 3 ablation (local features + dense flow, local features only, dense flow only), and
#: ``verified``: combined, plus the MNN matches that agree with the frame pair's epipolar geometry.
MATCH_MODES = ("combined", "local", "flow", "verified")

#: Default tolerance ``t`` in pixels of B, for frames ~640-960 px wide. Measured on fountain-P11 wide pairs at
#: 768x512 with XFeat and the ``xfeat_star`` / ``pixelmap`` fields (bench/bench_flow.py): t = 2 / 4 / 8 / 16 / 32
#: keeps 460-590 / 815-855 / ~1085 / ~1180 / ~1220 of 1678 MNN matches; t = 8 keeps ~82 % of the correct ones
#: (within 2 px of the true epipolar geometry) and removes nearly all gross outliers (> 10 px: 11.5 % -> 0-0.1 %);
#: from t = 32 gross outliers come back (0.7-1 %). Scale it with the frame size.
DEFAULT_TOLERANCE_PX = 8.0

#: A field valid on less than this fraction of A's pixels has failed: ``combined`` keeps the epipolar inliers,
#: when there are at least FALLBACK_MIN_INLIERS of them and they are FALLBACK_MIN_INLIER_RATIO of the MNN matches
#: (the seed sweep's failed pair: 217 of 546, 40 %; MNN matches of frames that share no view: a few %).
FIELD_FAILED_FRACTION = 0.01
FALLBACK_MIN_INLIERS = 15
FALLBACK_MIN_INLIER_RATIO = 0.25
#: Lowe's ratio of the matches the fallback's geometry is fitted on. On the realistic renders' zoomed brake-fluid pair
#: (ford_explorer_5g v01~v04, GT epipolar check): the MNN matches of the overlapping frame pairs hold 9-13 %
#: epipolar inliers, of frame pairs that share no view 6-8 %; after the ratio test at 0.85, 31-52 % and 18-24 %.
FALLBACK_RATIO = 0.85


@dataclass(frozen=True, eq=False)
class CrossMatches:
    """Correspondences between frame A of one video and frame B of another.

    Attributes:
        xy_a: ``(M, 2)`` float32 COLMAP-convention points of A (keypoints of A).
        xy_b: ``(M, 2)`` float32 points of B (keypoints of B, or field targets in ``flow`` mode).
        index_a: ``(M,)`` int64 keypoint index in A's :class:`Features` (always valid).
        index_b: ``(M,)`` int64 keypoint index in B's :class:`Features`, ``-1`` where the B side is a field
            target.
    """

    xy_a: np.ndarray
    xy_b: np.ndarray
    index_a: np.ndarray
    index_b: np.ndarray

    def __post_init__(self) -> None:
        m = self.index_a.shape[0]
        if self.xy_a.shape != (m, 2) or self.xy_b.shape != (m, 2) or self.index_b.shape != (m,):
            raise ValueError(
                f"inconsistent shapes: xy_a {self.xy_a.shape}, xy_b {self.xy_b.shape}, "
                f"index_a {self.index_a.shape}, index_b {self.index_b.shape}"
            )

    def __len__(self) -> int:
        return int(self.index_a.shape[0])

    @staticmethod
    def empty() -> CrossMatches:
        """No matches."""
        return CrossMatches(
            np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64)
        )

    def subset(self, keep: np.ndarray) -> CrossMatches:
        """The matches selected by a boolean ``(M,)`` mask or an index array."""
        return CrossMatches(self.xy_a[keep], self.xy_b[keep], self.index_a[keep], self.index_b[keep])


def _from_indices(feat_a: Features, feat_b: Features, pairs: np.ndarray) -> CrossMatches:
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    return CrossMatches(
        xy_a=np.ascontiguousarray(feat_a.keypoints[pairs[:, 0]], np.float32).reshape(-1, 2),
        xy_b=np.ascontiguousarray(feat_b.keypoints[pairs[:, 1]], np.float32).reshape(-1, 2),
        index_a=np.ascontiguousarray(pairs[:, 0]),
        index_b=np.ascontiguousarray(pairs[:, 1]),
    )


def match_frames(
    feat_a: Features,
    feat_b: Features,
    field: DenseField | None,
    mode: str = "combined",
    tolerance_px: float = DEFAULT_TOLERANCE_PX,
    epipolar_px: float = 4.0,
    matcher: Matcher | None = None,
    **mnn_options: Any,
) -> CrossMatches:
    """Correspondences between two frames of different videos.

    Args:
        feat_a: features of frame A (``N_a`` keypoints).
        feat_b: features of frame B (``N_b`` keypoints).
        field: dense field from A to B (:meth:`pipeline.alignment.dense_flow.DenseFlow.field`), or ``None`` (the
        ``none``
            backend). ``combined`` with ``None`` falls back to ``local``; ``flow`` with ``None`` gives no matches.
        mode: one of :data:`MATCH_MODES`.
        tolerance_px: ``combined`` / ``verified``: the paper's ``t``, the largest distance in pixels of B between
            the field's image of a keypoint of A and its MNN match in B.
        epipolar_px: ``verified`` (and ``combined`` where the field failed): the largest distance of a match to
            its epipolar line, in pixels.
        matcher: the local matches' matcher (e.g. LightGlue, :func:`pipeline.reconstruction.matching.create_matcher`);
            ``None``: mutual nearest neighbours, the paper's. Its matches take the place of the MNN matches in
            every mode but ``flow``.
        **mnn_options: passed to :func:`pipeline.reconstruction.matching.mutual_nearest_neighbours` (``max_distance``,
            ``ratio``, ``chunk_size``, ``device``).

    Returns:
        :class:`CrossMatches` ordered by ``index_a``; empty when either side has no keypoints.

    Raises:
        ValueError: unknown ``mode`` or negative tolerance.
    """
    if mode not in MATCH_MODES:
        raise ValueError(f"unknown match mode {mode!r}; expected one of {MATCH_MODES}")
    if tolerance_px < 0:
        raise ValueError(f"tolerance_px must be >= 0, got {tolerance_px}")
    if mode == "flow":
        if field is None or len(feat_a) == 0:
            return CrossMatches.empty()
        target, ok = field.lookup(feat_a.keypoints)
        idx = np.nonzero(ok)[0].astype(np.int64)
        return CrossMatches(
            xy_a=np.ascontiguousarray(feat_a.keypoints[idx], np.float32).reshape(-1, 2),
            xy_b=np.ascontiguousarray(target[idx], np.float32).reshape(-1, 2),
            index_a=idx,
            index_b=np.full(idx.shape[0], -1, np.int64),
        )
    if len(feat_a) == 0 or len(feat_b) == 0:
        return CrossMatches.empty()
    if matcher is not None and mnn_options:
        raise ValueError(f"MNN options {sorted(mnn_options)} given with the matcher {matcher!r}")
    pairs = (matcher.match(feat_a, feat_b) if matcher is not None
             else mutual_nearest_neighbours(feat_a.descriptors, feat_b.descriptors, **mnn_options))
    matches = _from_indices(feat_a, feat_b, pairs)
    if mode == "local" or len(matches) == 0 or (field is None and mode == "combined"):
        return matches
    keep = np.zeros(len(matches), bool)
    if field is not None and field.valid_fraction >= FIELD_FAILED_FRACTION:
        target, ok = field.lookup(matches.xy_a)
        keep = ok & (np.linalg.norm(np.nan_to_num(target, nan=np.inf) - matches.xy_b, axis=1) <= tolerance_px)
    if mode == "verified":
        keep |= epipolar_inliers(matches, epipolar_px)
    elif keep.sum() < FALLBACK_MIN_INLIERS:
        distinct = matches if matcher is not None or "ratio" in mnn_options else _from_indices(
            feat_a, feat_b, mutual_nearest_neighbours(feat_a.descriptors, feat_b.descriptors, ratio=FALLBACK_RATIO,
                                                      **mnn_options))
        keep |= np.isin(matches.index_a, _epipolar_fallback(distinct, epipolar_px).index_a)
    return matches.subset(keep)


def _epipolar_fallback(matches: CrossMatches, epipolar_px: float) -> CrossMatches:
    """The epipolar inliers of a frame pair where the field keeps too few matches, when they are a real geometry:
    at least :data:`FALLBACK_MIN_INLIERS` and :data:`FALLBACK_MIN_INLIER_RATIO` of the matches (a fundamental
    matrix fitted to the MNN matches of two frames that share no view still finds a few inliers by chance; a field
    also fails when the frames do not overlap)."""
    inliers = epipolar_inliers(matches, epipolar_px)
    if inliers.sum() < FALLBACK_MIN_INLIERS or inliers.mean() < FALLBACK_MIN_INLIER_RATIO:
        return matches.subset(np.zeros(len(matches), bool))
    return matches.subset(inliers)


def epipolar_inliers(matches: CrossMatches, threshold_px: float = 4.0) -> np.ndarray:
    """``(M,)`` bool: the matches consistent with one fundamental matrix (OpenCV MAGSAC); all False for fewer
    than 8 matches or when no matrix is found."""
    return magsac_fundamental(matches.xy_a, matches.xy_b, threshold_px, 0.999, 2000)
