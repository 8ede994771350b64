"""Verification of a pairwise Sim(3) edge by evidence its RANSAC did not use (added for real footage).

RANSAC accepts the largest set of 3D-3D matches that agree in 3D; repeated parts (two identical covers,
a facade) give large, self-consistent and wrong sets. An accepted edge must also pass:

- **Reprojection in both videos.** Each 3D match of B is mapped into A through the edge and projected into
  A's frame, and each of A into B's frame; the match is *confirmed* when both land within
  ``reprojection_px`` of its 2D keypoints and in front of both cameras. This is a test in pixels of the
  cameras the matches were seen from, not of the inliers' 3D distances.
- **Agreement across frame pairs.** For every frame pair with enough confirmed matches (``min_pair_matches``
  and ``min_pair_fraction`` of its matches), the Sim(3) is re-fitted (Umeyama) on the confirmed matches of
  *the other* frame pairs and must confirm at least ``min_pair_support`` of this
  pair's confirmed matches. At least ``min_frame_pairs`` frame pairs must pass: a Sim(3) supported by one
  frame pair (one patch, one repeated part) is rejected.

:func:`verify_edge` returns the figures (also stored with the edge and shown in the UI) and, when the
edge fails, the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pycolmap

from pipeline.alignment.config import INLIER_METRICS, AlignmentConfig
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import InlierTest, Sim3, SimilarityEdge, estimate_similarity, umeyama
from pipeline.common.geometry import model_extent


@dataclass(frozen=True)
class VerificationConfig:
    reprojection_px: float = 8.0  # a confirmed match reprojects within this many pixels in both videos
    min_confirmed: int = 15  # confirmed matches an edge needs
    min_pair_matches: int = 5  # confirmed matches a frame pair needs to count ...
    min_pair_fraction: float = 0.1  # ... and this fraction of its matches (chance coincidences stay below 1 %)
    min_frame_pairs: int = 2  # frame pairs the others' Sim(3) must confirm
    min_pair_support: float = 0.5  # fraction of a frame pair's confirmed matches the others' Sim(3) confirms


def reprojection_errors(rec: pycolmap.Reconstruction, frames: np.ndarray, points: np.ndarray,
                        xy: np.ndarray) -> np.ndarray:
    """``(N,)`` pixel distance between ``points`` (N, 3, model frame) projected into the frames named
    ``frames`` (N,) and ``xy`` (N, 2); ``inf`` behind the camera or for an unregistered frame."""
    errors = np.full(len(points), np.inf)
    for name in np.unique(frames):
        image = rec.find_image_with_name(str(name))
        if image is None or not image.has_pose:
            continue
        sel = frames == name
        pose = image.cam_from_world()
        cam = points[sel] @ pose.rotation.matrix().T + np.asarray(pose.translation)
        front = cam[:, 2] > 1e-9
        err = np.full(len(cam), np.inf)
        if front.any():
            projected = rec.cameras[image.camera_id].img_from_cam(cam[front])
            err[front] = np.linalg.norm(projected - xy[sel][front], axis=1)
        errors[sel] = err
    return errors


class _Observations:
    """One side's matches as seen from their frames: per match the frame's pose, the observation as a normalised
    image point and the camera's focal length, so that a reprojection error of any ``(N, 3)`` points is one
    vectorised expression (pixels measured at the focal length: the lens distortion's local scale left out)."""

    def __init__(self, rec: pycolmap.Reconstruction, frames: np.ndarray, xy: np.ndarray) -> None:
        n = len(frames)
        self.rotation, self.translation = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
        self.normalised, self.focal, self.registered = np.zeros((n, 2)), np.ones(n), np.zeros(n, bool)
        for name in np.unique(frames):
            image = rec.find_image_with_name(str(name))
            if image is None or not image.has_pose:
                continue
            sel = frames == name
            pose, camera = image.cam_from_world(), rec.cameras[image.camera_id]
            self.rotation[sel], self.translation[sel] = pose.rotation.matrix(), np.asarray(pose.translation)
            self.normalised[sel] = np.asarray(camera.cam_from_img(xy[sel]), float).reshape(-1, 2)
            self.focal[sel], self.registered[sel] = camera.mean_focal_length(), True

    def within(self, points: np.ndarray, threshold_px: float) -> np.ndarray:
        """``(N,)`` bool: ``points`` (N, 3) lie in front of their frames and reproject within ``threshold_px``."""
        cam = np.einsum("nij,nj->ni", self.rotation, points) + self.translation
        front = self.registered & (cam[:, 2] > 1e-9)
        projected = cam[:, :2] / np.where(front, cam[:, 2], 1.0)[:, None]
        return front & (np.linalg.norm(projected - self.normalised, axis=1) * self.focal < threshold_px)


def reprojection_test(matches: Matches3D, rec_a: pycolmap.Reconstruction, rec_b: pycolmap.Reconstruction,
                      threshold_px: float) -> InlierTest:
    """RANSAC's inlier test in pixels (``AlignmentConfig.inlier_metric`` ``reprojection``): a match is an
    inlier of a Sim(3) (A -> B) when A's point reprojects within ``threshold_px`` into B's frame and B's point
    into A's frame, as :func:`confirmed_matches` tests. Unlike a 3D distance it does not punish the depth
    error of points triangulated from a short baseline (real and realistic video: the points of a correct
    match lie centimetres apart along the viewing ray while their images agree within a few pixels)."""
    t = matches.table
    side_a = _Observations(rec_a, t["frame_a"].to_numpy(), t[["xa", "ya"]].to_numpy(float))
    side_b = _Observations(rec_b, t["frame_b"].to_numpy(), t[["xb", "yb"]].to_numpy(float))
    src, dst = matches.src(), matches.dst()
    return lambda sim: (side_b.within(sim.apply(src), threshold_px)
                        & side_a.within(sim.inverse().apply(dst), threshold_px))


def fit_edge(matches: Matches3D, source: str, target: str, rec_a: pycolmap.Reconstruction,
             rec_b: pycolmap.Reconstruction, config: AlignmentConfig, verify: bool = True) -> SimilarityEdge:
    """Solver U with the inlier test(s) ``config.inlier_metric`` names, then (``verify``) :func:`apply_verification`.

    ``3d-then-reprojection``: where the paper's 3D test gives no acceptable Sim(3) (too few inliers, mostly: the
    points of a correct match lie apart along the viewing ray where the videos' baselines are short), RANSAC runs
    again with :func:`reprojection_test`; the same acceptance rules (with an inlier ratio of at least
    ``config.reprojection_min_inlier_ratio``, as wherever the reprojection test decides) and the same verification
    apply to its edge, and its stats say ``reprojection_retry`` 1. An edge the 3D test accepts is kept as it is.
    """
    if config.inlier_metric not in INLIER_METRICS:
        raise ValueError(f"unknown inlier metric {config.inlier_metric!r}; expected one of {INLIER_METRICS}")
    extent = model_extent(rec_b)

    def reprojection() -> InlierTest:
        return reprojection_test(matches, rec_a, rec_b, config.reprojection_px)

    in_pixels = replace(config, min_inlier_ratio=max(config.min_inlier_ratio, config.reprojection_min_inlier_ratio))
    if config.inlier_metric == "reprojection":
        edge = estimate_similarity(matches, source, target, extent, in_pixels, reprojection())
    else:
        edge = estimate_similarity(matches, source, target, extent, config)
    if not edge.accepted and config.inlier_metric == "3d-then-reprojection" and len(matches.table):
        retry = estimate_similarity(matches, source, target, extent, in_pixels, reprojection())
        if retry.accepted:
            retry.stats["reprojection_retry"] = 1.0
            edge = retry
    return apply_verification(edge, matches, rec_a, rec_b) if verify else edge


def confirmed_matches(matches: Matches3D, sim: Sim3, rec_a: pycolmap.Reconstruction,
                      rec_b: pycolmap.Reconstruction, threshold_px: float) -> np.ndarray:
    """``(N,)`` bool: the matches that reproject within ``threshold_px`` in both videos under ``sim`` (A -> B)."""
    t = matches.table
    if len(t) == 0:
        return np.zeros(0, bool)
    xy_a, xy_b = t[["xa", "ya"]].to_numpy(float), t[["xb", "yb"]].to_numpy(float)
    in_b = reprojection_errors(rec_b, t["frame_b"].to_numpy(), sim.apply(matches.src()), xy_b)
    in_a = reprojection_errors(rec_a, t["frame_a"].to_numpy(), sim.inverse().apply(matches.dst()), xy_a)
    return (in_a < threshold_px) & (in_b < threshold_px)


def _held_out_support(matches: Matches3D, confirmed: np.ndarray, rec_a: pycolmap.Reconstruction,
                      rec_b: pycolmap.Reconstruction, config: VerificationConfig) -> dict[int, float]:
    """Per frame pair with enough confirmed matches: the fraction of them that a Sim(3) fitted on the other
    frame pairs' confirmed matches confirms too (0 when the others cannot fit one)."""
    labels = matches.frame_pair_labels()
    size = labels.max() + 1 if len(labels) else 0
    counts, totals = np.bincount(labels[confirmed], minlength=size), np.bincount(labels, minlength=size)
    src, dst = matches.src(), matches.dst()
    support = {}
    for group in np.flatnonzero((counts >= config.min_pair_matches) & (counts >= config.min_pair_fraction * totals)):
        others, own = confirmed & (labels != group), confirmed & (labels == group)
        if others.sum() < 3:
            support[int(group)] = 0.0
            continue
        try:
            sim = umeyama(src[others], dst[others])
        except ValueError:
            support[int(group)] = 0.0
            continue
        subset = Matches3D(matches.pair, matches.table[own].reset_index(drop=True), matches.per_frame_pair)
        support[int(group)] = float(confirmed_matches(subset, sim, rec_a, rec_b, config.reprojection_px).mean())
    return support


def verify_edge(matches: Matches3D, sim: Sim3, rec_a: pycolmap.Reconstruction, rec_b: pycolmap.Reconstruction,
                config: VerificationConfig | None = None) -> tuple[dict[str, float], str]:
    """The verification figures of an accepted edge and ``""``, or the figures and why it fails."""
    config = config or VerificationConfig()
    confirmed = confirmed_matches(matches, sim, rec_a, rec_b, config.reprojection_px)
    support = _held_out_support(matches, confirmed, rec_a, rec_b, config)
    passed = [g for g, s in support.items() if s >= config.min_pair_support]
    figures = {"confirmed_matches": int(confirmed.sum()),
               "confirmed_fraction": float(confirmed.mean()) if len(confirmed) else 0.0,
               "frame_pairs_with_matches": len(support), "frame_pairs_confirmed": len(passed),
               "median_held_out_support": float(np.median(list(support.values()))) if support else 0.0}
    if confirmed.sum() < config.min_confirmed:
        return figures, (f"only {int(confirmed.sum())} matches reproject within {config.reprojection_px:g} px in "
                         f"both videos (need {config.min_confirmed})")
    if len(passed) < config.min_frame_pairs:
        return figures, (f"not confirmed across frame pairs: {len(passed)} of {len(support)} frame pairs agree "
                         f"with the Sim(3) of the others (need {config.min_frame_pairs})")
    return figures, ""


def apply_verification(edge: SimilarityEdge, matches: Matches3D, rec_a: pycolmap.Reconstruction,
                       rec_b: pycolmap.Reconstruction, config: VerificationConfig | None = None) -> SimilarityEdge:
    """``edge`` with the verification figures in its stats; an accepted edge that fails is rejected with
    the reason (its Sim(3) is kept, for inspection)."""
    if not edge.accepted or edge.sim is None:
        return edge
    figures, failure = verify_edge(matches, edge.sim, rec_a, rec_b, config)
    edge.stats.update({f"verify_{k}": v for k, v in figures.items()})
    if failure:
        edge.accepted, edge.reason = False, f"failed verification: {failure}"
    return edge
