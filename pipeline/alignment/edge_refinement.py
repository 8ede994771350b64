"""Refinement of an accepted Sim(3) edge by the epipolar geometry of its matches (added for real footage, issue 10).

The solver U (:mod:`pipeline.alignment.similarity`) fits the Sim(3) to 3D-3D distances: every coordinate of a
lifted point weighs the same, although a point's depth along its camera ray is far less certain than where it
appears in the image (a short-baseline track, an interpolated depth). On fountain-P11 split in two, an edge
with 1160 inliers was still turned 0.36 degrees, 9 cm at the far cameras.

What both videos observed exactly are the keypoints. Given the Sim(3), the pose of frame ``b`` of B relative to
frame ``a`` of A is known (both models' poses and the Sim(3)), so every 2D match has an epipolar residual that
does not depend on any depth: the Sampson distance of its two keypoints under that relative pose, in pixels of
B. Across frame pairs at different places these residuals pin rotation, translation and (through the
cameras' baselines) scale. The refinement minimises, over the matches that pass the gate, the Sampson residuals
(in units of ``pixel_sigma``) together with the 3D-3D distances (in units of their own robust spread under the
RANSAC fit, so that the 3D term keeps the scale when baselines are short) under a robust Huber loss (scipy's
``least_squares`` over rotation vector, translation and log scale, starting from the RANSAC Sim(3)). A
refinement that raises the median Sampson residual or turns the edge by more than ``max_rotation_deg`` is
dropped and the RANSAC Sim(3) stays. The figures go into the edge's stats (``refine_*``) and the
verification (:mod:`pipeline.alignment.verification`) then judges the refined Sim(3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import Sim3, SimilarityEdge
from pipeline.common.geometry import rotation_angle_deg

__all__ = ["FramePoses", "RefinementConfig", "refine_edge", "refine_similarity", "sampson_px"]


@dataclass(frozen=True)
class RefinementConfig:
    gate_px: float = 8.0  # matches used: Sampson residual under the RANSAC Sim(3) within this many pixels ...
    gate_spread: float = 3.0  # ... and 3D-3D distance within this many robust spreads of the gated matches'
    pixel_sigma: float = 1.0  # the keypoints' noise, the unit of the epipolar residuals
    min_matches: int = 15  # fewer gated matches: no refinement
    max_rotation_deg: float = 5.0  # a refinement turning the edge further than this is not trusted
    max_evaluations: int = 200


class FramePoses:
    """Per match: its frame's rotation ``(N, 3, 3)``, translation ``(N, 3)``, unit-depth ray ``(N, 3)`` of its
    keypoint and the camera's mean focal length ``(N,)``."""

    def __init__(self, rec: pycolmap.Reconstruction, frames: np.ndarray, xy: np.ndarray) -> None:
        n = len(frames)
        self.rotation, self.translation = np.zeros((n, 3, 3)), np.zeros((n, 3))
        self.rays, self.focal = np.ones((n, 3)), np.zeros(n)
        for name in np.unique(frames):
            image = rec.find_image_with_name(str(name))
            camera, pose, sel = rec.cameras[image.camera_id], image.cam_from_world(), frames == name
            self.rotation[sel], self.translation[sel] = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
            self.rays[sel, :2] = np.asarray(camera.cam_from_img(xy[sel])).reshape(-1, 2)
            self.focal[sel] = camera.mean_focal_length()


def sampson_px(sim: Sim3, a: FramePoses, b: FramePoses) -> np.ndarray:
    """``(N,)`` signed Sampson distance, in pixels of B, of each match under the relative pose its two frames
    have through ``sim`` (A -> B)."""
    # x_b = R_b (s R X_A + T) + t_b with X_A = R_a^T (x_a - t_a): b from a is (s R_b R R_a^T, ...) up to scale
    rel_rotation = np.einsum("nij,jk,nlk->nil", b.rotation, sim.rotation, a.rotation)
    shift = sim.translation - sim.scale * np.einsum("ij,nkj,nk->ni", sim.rotation, a.rotation, a.translation)
    rel_translation = (np.einsum("nij,nj->ni", b.rotation, shift) + b.translation) / sim.scale
    tx, ty, tz = rel_translation.T
    cross = np.zeros((len(rel_translation), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -tz, ty, -tx
    essential = (cross - cross.transpose(0, 2, 1)) @ rel_rotation  # [t]_x R
    ea = np.einsum("nij,nj->ni", essential, a.rays)
    eb = np.einsum("nji,nj->ni", essential, b.rays)
    numerator = np.einsum("ni,ni->n", b.rays, ea)
    return b.focal * numerator / np.sqrt(np.maximum(ea[:, 0] ** 2 + ea[:, 1] ** 2 + eb[:, 0] ** 2 + eb[:, 1] ** 2,
                                                    1e-24))


def _perturbed(sim: Sim3, x: np.ndarray) -> Sim3:
    """``sim`` turned by rotation vector ``x[:3]``, moved by ``x[3:6]`` and scaled by ``exp(x[6])``."""
    turn = Rotation.from_rotvec(x[:3]).as_matrix()
    return Sim3(sim.scale * float(np.exp(x[6])), turn @ sim.rotation, turn @ sim.translation + x[3:6])


def refine_similarity(matches: Matches3D, sim: Sim3, rec_a: pycolmap.Reconstruction, rec_b: pycolmap.Reconstruction,
                      config: RefinementConfig | None = None) -> tuple[Sim3, dict[str, float]]:
    """The Sim(3) (A -> B) that best satisfies the gated matches' epipolar geometry and 3D distances, and its
    figures. Returns ``sim`` itself (the figures say why) when too few matches pass the gate or the refinement
    does not help.
    """
    config = config or RefinementConfig()
    t = matches.table
    figures: dict[str, float] = {"refine_matches": 0, "refine_used": 0}
    if len(t) < config.min_matches:
        return sim, figures
    a = FramePoses(rec_a, t["frame_a"].to_numpy(), t[["xa", "ya"]].to_numpy(float))
    b = FramePoses(rec_b, t["frame_b"].to_numpy(), t[["xb", "yb"]].to_numpy(float))
    src, dst = matches.src(), matches.dst()
    distance = np.linalg.norm(sim.apply(src) - dst, axis=1)
    gated = np.abs(sampson_px(sim, a, b)) <= config.gate_px
    if gated.sum() < config.min_matches:
        figures["refine_matches"] = int(gated.sum())
        return sim, figures
    spread = max(1.4826 * float(np.median(distance[gated])), 1e-12)
    gated &= distance <= config.gate_spread * spread
    figures["refine_matches"] = int(gated.sum())
    if gated.sum() < config.min_matches:
        return sim, figures
    a, b = _subset(a, gated), _subset(b, gated)
    src, dst = src[gated], dst[gated]

    def residuals(x: np.ndarray) -> np.ndarray:
        s = _perturbed(sim, x)
        return np.concatenate([sampson_px(s, a, b) / config.pixel_sigma,
                               np.linalg.norm(s.apply(src) - dst, axis=1) / spread])

    before = float(np.median(np.abs(sampson_px(sim, a, b))))
    solved = least_squares(residuals, np.zeros(7), loss="huber", f_scale=1.0, x_scale="jac",
                           max_nfev=config.max_evaluations)
    refined = _perturbed(sim, solved.x)
    after = float(np.median(np.abs(sampson_px(refined, a, b))))
    turn = rotation_angle_deg(refined.rotation @ sim.rotation.T)
    figures.update({"refine_sampson_px_before": before, "refine_sampson_px_after": after,
                    "refine_rotation_deg": turn, "refine_scale_change": float(np.exp(solved.x[6]) - 1)})
    if not solved.success or after > before or turn > config.max_rotation_deg:
        return sim, figures
    figures["refine_used"] = 1
    return refined, figures


def _subset(poses: FramePoses, keep: np.ndarray) -> FramePoses:
    out = object.__new__(FramePoses)
    out.rotation, out.translation = poses.rotation[keep], poses.translation[keep]
    out.rays, out.focal = poses.rays[keep], poses.focal[keep]
    return out


def refine_edge(edge: SimilarityEdge, matches: Matches3D, rec_a: pycolmap.Reconstruction,
                rec_b: pycolmap.Reconstruction, config: RefinementConfig | None = None) -> SimilarityEdge:
    """``edge`` with its Sim(3) refined by its matches' epipolar geometry (:func:`refine_similarity`) and the
    figures in its
    stats; a rejected edge is returned as it is."""
    if not edge.accepted or edge.sim is None:
        return edge
    edge.sim, figures = refine_similarity(matches, edge.sim, rec_a, rec_b, config)
    edge.stats.update(figures)
    return edge
