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

from dataclasses import dataclass

import numpy as np
import pycolmap

from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import Sim3, SimilarityEdge, umeyama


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
