"""Cross-video matching with local features of their own, apart from the per-video SfM features (issue 10).

The paper uses one feature transform ``L`` for both jobs: the per-video reconstruction and the 2D matches between
videos (section 3.3). On real imagery the two jobs want different backends: SIFT at full resolution gives the most
accurate per-video models, while learned features (XFeat) match far better across the viewpoint and lighting
changes between two videos (docs/benchmarks.md, "Real imagery"). With ``alignment_features`` set to another
backend, the cross-video matches are made with that backend's keypoints, extracted on demand for the few frames
retrieval picks (``N_M`` per video pair), and each such keypoint is tied to the model through the SfM keypoint it
lands on:

- a cross-video keypoint within :data:`SNAP_PX` of an SfM keypoint with a 3D track takes that keypoint's index, so
  it lifts to exactly that track's 3D point;
- any other gets index ``-1`` and is lifted by an interpolated depth
  (:func:`pipeline.alignment.lift_3d.lift_points` with ``interpolate_depth``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import overload

import numpy as np
from scipy.spatial import cKDTree

from pipeline.reconstruction.local_features import Features, LocalFeatureExtractor

__all__ = ["SNAP_PX", "FeaturesOnDemand", "snap_to_tracks"]

#: A cross-video keypoint this close (pixels, at the stored frame resolution) to a tracked SfM keypoint is that
#: keypoint: both detectors fire on the same corner within about a pixel, and a track's 3D point is more accurate
#: than any interpolated depth.
SNAP_PX = 1.5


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
    tree = cKDTree(np.asarray(sfm_keypoints, np.float64).reshape(-1, 2)[candidates])
    dist, nearest = tree.query(keypoints, k=1, distance_upper_bound=float(radius_px))
    hit = np.isfinite(dist)
    out[hit] = candidates[nearest[hit]]
    return out


class FeaturesOnDemand(Sequence[Features]):
    """The cross-video features of a video's frames, extracted the first time a frame is asked for.

    Alignment looks at ``N_M`` frames of each video, not all of them, so extracting lazily costs a few frames per
    pair. Lives as long as one ``matches_3d`` step (not pickled, nothing global).
    """

    def __init__(self, images: Sequence[np.ndarray], extractor: LocalFeatureExtractor) -> None:
        self._images = images
        self._extractor = extractor
        self._cache: dict[int, Features] = {}

    def __len__(self) -> int:
        return len(self._images)

    @overload
    def __getitem__(self, index: int) -> Features: ...

    @overload
    def __getitem__(self, index: slice) -> list[Features]: ...

    def __getitem__(self, index: int | slice) -> Features | list[Features]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = index + len(self) if index < 0 else index
        if not 0 <= i < len(self):
            raise IndexError(index)
        if i not in self._cache:
            self._cache[i] = self._extractor.extract(self._images[i])
        return self._cache[i]

    def extracted(self) -> int:
        """How many frames were extracted so far."""
        return len(self._cache)
