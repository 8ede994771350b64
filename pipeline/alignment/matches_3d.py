"""Pairwise alignment of two videos' models (paper sections 3.2-3.4, Fig. 2 b-d).

frame pairs (global descriptors D, top N_M by nearest neighbours) -> 2D-2D matches (local
features L filtered by dense flow G) -> 3D-3D matches (lifted through each video's model)
-> Sim(3) by the solver U (RANSAC + Umeyama), accepted only with enough inliers and a sane
scale. Every rejection carries its reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.alignment_features import own_tracks, snap_to_tracks
from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.cross_matching import CrossMatches, epipolar_inliers, match_frames
from pipeline.alignment.dense_flow import DenseFlow
from pipeline.alignment.frame_pairs import rerank_frame_pairs, top_frame_pairs
from pipeline.alignment.lift_3d import keypoint_xy, lift_points, track_ids
from pipeline.common.artifacts import write_parquet
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.matching import Matcher


@dataclass
class VideoView:
    """What pairwise alignment needs of one video: frames, features, descriptors, model.

    ``features`` are the cross-video matching features. By default they are the SfM features themselves
    (``own_features`` False: keypoint ``k`` is the model's ``points2D[k]``); with ``own_features``, they are
    another backend's (:mod:`pipeline.alignment.alignment_features`) and :meth:`sfm_index` ties them to the model's
    own keypoints (its images' ``points2D``, whichever features built it: pipeline.reconstruction.fallback).
    """

    key: str
    names: list[str]
    images: list[np.ndarray]
    features: Sequence[Features]
    descriptors: np.ndarray  # (N, d) global descriptors, one per frame
    rec: pycolmap.Reconstruction
    own_features: bool = False  # with features of their own, interpolated depths lift what no track does
    _tracked: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    _snapped: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    _own_points: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def registered(self) -> np.ndarray:
        """Indices of the frames registered in the model."""
        names = {im.name for im in self.rec.images.values() if im.has_pose}
        return np.array([i for i, n in enumerate(self.names) if n in names], dtype=int)

    def sfm_tracked(self, i: int) -> np.ndarray:
        """``(K,)`` bool: which SfM keypoints of frame ``i`` have a 3D point in the model (all False if
        unregistered)."""
        if i not in self._tracked:
            image = self.rec.find_image_with_name(self.names[i])
            count = (0 if image is None else len(image.points2D)) if self.own_features else len(self.features[i])
            mask = np.zeros(count, bool)
            if image is not None and image.has_pose:
                ids = track_ids(image)[:len(mask)] >= 0
                mask[:len(ids)] = ids
            self._tracked[i] = mask
        return self._tracked[i]

    def sfm_keypoints(self, i: int) -> np.ndarray:
        """``(K, 2)`` the model's keypoints of frame ``i`` (its ``points2D``; ``(0, 2)`` where the model lacks it)."""
        image = self.rec.find_image_with_name(self.names[i])
        if image is None:
            return np.zeros((0, 2))
        return keypoint_xy(image)

    def sfm_index(self, i: int, index: np.ndarray) -> np.ndarray:
        """``(M,)`` SfM keypoint index (or -1) of the matching keypoints ``index`` (-1 allowed) of frame ``i``."""
        index = np.asarray(index, np.int64).reshape(-1)
        if not self.own_features:
            return index
        if i not in self._snapped:
            self._snapped[i] = snap_to_tracks(self.features[i].keypoints, self.sfm_keypoints(i), self.sfm_tracked(i))
        snapped = self._snapped[i]
        out = np.full(index.shape, -1, np.int64)
        ok = (index >= 0) & (index < snapped.shape[0])
        out[ok] = snapped[index[ok]]
        return out

    def own_points(self, i: int) -> np.ndarray:
        """``(K, 3)`` the triangulated own track of each matching keypoint of frame ``i`` (NaN where none;
        :func:`pipeline.alignment.alignment_features.own_tracks`)."""
        if i not in self._own_points:
            self._own_points[i] = own_tracks(self.rec, self.names, self.features, i, self.registered())
        return self._own_points[i]

    def tracked(self, i: int) -> np.ndarray:
        """``(K,)`` bool over ``features[i]``: which matching keypoints lift to a 3D track of the model (with
        features of their own: an SfM track they snap to, or a track of their own)."""
        if not self.own_features:
            return self.sfm_tracked(i)
        return (self.sfm_index(i, np.arange(len(self.features[i]))) >= 0) | np.isfinite(self.own_points(i)).all(1)

    def lift(self, i: int, xy: np.ndarray, index: np.ndarray, interpolate: bool,
             triangulate: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(M, 3)`` model-frame points of matches at ``xy`` (``(M, 2)``) with matching-keypoint ``index``
        (``(M,)``, -1 allowed) in frame ``i``, and ``(M,)`` validity: the SfM track, else (with ``triangulate``,
        always for features of their own) the keypoint's own track, else (with ``interpolate``, always for
        features of their own) an interpolated depth."""
        if not (self.own_features or triangulate):
            return lift_points(self.rec, self.names[i], xy, index, interpolate_depth=interpolate)
        index = np.asarray(index, np.int64).reshape(-1)
        points, ok = lift_points(self.rec, self.names[i], xy, self.sfm_index(i, index))
        own = self.own_points(i)
        todo = np.flatnonzero(~ok & (index >= 0) & (index < own.shape[0]))
        triangulated = todo[np.isfinite(own[index[todo]]).all(axis=1)]
        points[triangulated], ok[triangulated] = own[index[triangulated]], True
        rest = np.flatnonzero(~ok)
        if rest.size and (interpolate or self.own_features):
            more, more_ok = lift_points(self.rec, self.names[i], np.asarray(xy).reshape(-1, 2)[rest],
                                        np.full(rest.size, -1), interpolate_depth=True)
            points[rest[more_ok]], ok[rest[more_ok]] = more[more_ok], True
        return points, ok



def select_frame_pairs(a: VideoView, b: VideoView, config: AlignmentConfig) -> pd.DataFrame:
    """The top N_M cross-video frame pairs among registered frames: frame_a, frame_b, score."""
    ia, ib = a.registered(), b.registered()
    if len(ia) == 0 or len(ib) == 0:
        return pd.DataFrame(columns=["frame_a", "frame_b", "score"])
    if config.rerank_candidates <= config.num_frame_pairs:
        pairs, scores = top_frame_pairs(a.descriptors[ia], b.descriptors[ib], config.num_frame_pairs,
                                        config.max_pairs_per_frame)
    else:
        shortlist, _ = top_frame_pairs(a.descriptors[ia], b.descriptors[ib], config.rerank_candidates,
                                       config.rerank_max_per_frame)
        verified = [verified_track_matches(a, int(ia[i]), b, int(ib[j]), config.epipolar_px)
                    for i, j in shortlist]
        pairs, scores = rerank_frame_pairs(shortlist, np.array(verified, float), config.num_frame_pairs,
                                           config.max_pairs_per_frame)
    return pd.DataFrame({"frame_a": [a.names[ia[i]] for i, _ in pairs],
                         "frame_b": [b.names[ib[j]] for _, j in pairs], "score": scores.astype(float)})


def verified_track_matches(a: VideoView, i: int, b: VideoView, j: int, threshold_px: float = 4.0) -> int:
    """Mutual-nearest-neighbour matches of frame ``i`` of A and frame ``j`` of B that agree with one
    fundamental matrix (MAGSAC, ``threshold_px``) and have a 3D track in both models: the matches that can
    become 3D-3D matches. 0 when fewer than 8 matches or no epipolar geometry is found."""
    matches = match_frames(a.features[i], b.features[j], None, mode="local")
    inl = matches.subset(epipolar_inliers(matches, threshold_px))
    return int((a.tracked(i)[inl.index_a] & b.tracked(j)[inl.index_b]).sum())


@dataclass
class Matches3D:
    """Aggregated 3D-3D matches of a video pair (src in A's model, dst in B's)."""

    pair: str
    table: pd.DataFrame  # frame_a, frame_b, xa, ya (2D in A), xb, yb, Xa, Ya, Za, Xb, Yb, Zb
    per_frame_pair: pd.DataFrame  # frame_a, frame_b, matches_2d, matches_3d

    def src(self) -> np.ndarray:
        return self.table[["Xa", "Ya", "Za"]].to_numpy(float).reshape(-1, 3)

    def dst(self) -> np.ndarray:
        return self.table[["Xb", "Yb", "Zb"]].to_numpy(float).reshape(-1, 3)

    def frame_pair_labels(self) -> np.ndarray:
        """``(N,)`` int label of each match's frame pair."""
        if len(self.table) == 0:
            return np.zeros(0, np.int64)
        return self.table.groupby(["frame_a", "frame_b"], sort=False).ngroup().to_numpy(np.int64)

    def save(self, folder: Path) -> None:
        write_parquet(folder / "matches_3d.parquet", self.table)
        write_parquet(folder / "frame_pairs.parquet", self.per_frame_pair)
        (folder / "pair.txt").write_text(self.pair)

    @classmethod
    def load(cls, folder: Path) -> Matches3D:
        return cls((folder / "pair.txt").read_text(), pd.read_parquet(folder / "matches_3d.parquet"),
                   pd.read_parquet(folder / "frame_pairs.parquet"))


_COLUMNS = ["frame_a", "frame_b", "xa", "ya", "xb", "yb", "Xa", "Ya", "Za", "Xb", "Yb", "Zb"]


def match_pair_3d(a: VideoView, b: VideoView, frame_pairs: pd.DataFrame, flow: DenseFlow,
                  config: AlignmentConfig, matcher: Matcher | None = None) -> Matches3D:
    """2D-2D matches of every frame pair, lifted to 3D through both models and aggregated; ``matcher`` (None:
    mutual nearest neighbours) makes the local matches (:func:`pipeline.alignment.cross_matching.match_frames`)."""
    index_a = {n: i for i, n in enumerate(a.names)}
    index_b = {n: i for i, n in enumerate(b.names)}
    chunks, counts = [], []
    for fa, fb in zip(frame_pairs["frame_a"], frame_pairs["frame_b"], strict=True):
        i, j = index_a[fa], index_b[fb]
        dense = flow.field(a.images[i], b.images[j]) if config.match_mode != "local" else None
        m2d = match_frames(a.features[i], b.features[j], dense, mode=config.match_mode,
                           tolerance_px=config.tolerance_px, epipolar_px=config.epipolar_px, matcher=matcher)
        src, dst, xy_a, xy_b = _lift(a, i, b, j, m2d, config)
        counts.append({"frame_a": fa, "frame_b": fb, "matches_2d": len(m2d.index_a), "matches_3d": len(src)})
        chunks.append(pd.DataFrame(np.hstack([xy_a, xy_b, src, dst]), columns=_COLUMNS[2:]).assign(
            frame_a=fa, frame_b=fb))
    table = pd.concat(chunks, ignore_index=True)[_COLUMNS] if chunks else pd.DataFrame(columns=_COLUMNS)
    return Matches3D(f"{a.key}~{b.key}", table, pd.DataFrame(counts, columns=["frame_a", "frame_b", "matches_2d",
                                                                               "matches_3d"]))


def _lift(a: VideoView, i: int, b: VideoView, j: int, m2d: CrossMatches,
          config: AlignmentConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """3D points of both sides of frame ``i`` of A and ``j`` of B (:meth:`VideoView.lift`), and the 2D
    coordinates of the matches valid on both sides."""
    pa, ok_a = a.lift(i, m2d.xy_a, m2d.index_a, config.interpolate_depth, config.triangulate_untracked)
    pb, ok_b = b.lift(j, m2d.xy_b, m2d.index_b, config.interpolate_depth, config.triangulate_untracked)
    keep = ok_a & ok_b
    return pa[keep], pb[keep], m2d.xy_a[keep], m2d.xy_b[keep]
