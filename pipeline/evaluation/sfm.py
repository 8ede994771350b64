"""Scoring of per-video models against ground-truth cameras.

Per video: the fraction of sampled frames registered; after a robust Sim(3) fit of the
estimated camera centres onto the true ones, the median camera-centre error (cm); and after
aligning orientations by the mean relative rotation, the median rotation error (degrees).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pycolmap

from pipeline.alignment.similarity import Sim3, mean_rotation, pose_aware_similarity, ransac_umeyama, umeyama
from pipeline.common.geometry import registered_poses, rotation_angle_deg
from pipeline.evaluation.groundtruth import GroundTruth

UNIT_TO_CM = {"m": 100.0, "cm": 1.0, "mm": 0.1}
GROSS_FACTOR = 10.0  # a camera this many times the median centre error off is grossly misplaced


def fit_model_to_truth(est_centres: np.ndarray, true_centres: np.ndarray,
                       relative_rotations: Sequence[np.ndarray] | None = None) -> Sim3:
    """Sim(3) taking the model's camera centres (N, 3) onto the true ones (N, 3).

    Without ``relative_rotations``: robust Umeyama on the centres. With them ((N,) of
    R_true^T R_est, each equal to the model->world rotation for exact poses) the rotation is
    their chordal mean and only scale and translation come from the centres; this is much
    better conditioned for a camera path that is nearly a line.
    """
    if relative_rotations is None:
        spread = float(np.median(np.linalg.norm(true_centres - true_centres.mean(0), axis=1)))
        result = ransac_umeyama(est_centres, true_centres, threshold=max(0.05 * spread, 1e-6),
                                iterations=300, min_inliers=3)
        return result.sim if result.sim is not None else umeyama(est_centres, true_centres)
    return pose_aware_similarity(est_centres, true_centres, relative_rotations)


def pose_aware_fit(rec: pycolmap.Reconstruction, gt: GroundTruth) -> Sim3 | None:
    """Model -> ground-truth world similarity from registered cameras (centres and orientations)."""
    poses = {n: p for n, p in registered_poses(rec).items() if n in gt.frames}
    if len(poses) < 3:
        return None
    names = sorted(poses)
    return fit_model_to_truth(np.array([poses[n][1] for n in names]), np.array([gt.frames[n].centre for n in names]),
                              [gt.frames[n].cam_from_world[:, :3].T @ poses[n][0] for n in names])


def centre_errors_cm(est_centres: np.ndarray, true_centres: np.ndarray, units: str) -> np.ndarray:
    """``(N,)`` distances (cm) of the model's camera centres (N, 3) from the true ones (N, 3, in ``units``) after
    the robust Sim(3) fit of the first onto the second (:func:`fit_model_to_truth` on the centres)."""
    sim = fit_model_to_truth(est_centres, true_centres)
    return np.linalg.norm(sim.apply(est_centres) - true_centres, axis=1) * UNIT_TO_CM.get(units, 100.0)


def score_model(video: str, rec: pycolmap.Reconstruction, sampled: Sequence[str], gt: GroundTruth) -> dict[str, object]:
    """One evaluation row for ``video``: registration and pose errors against ``gt``."""
    poses = {n: p for n, p in registered_poses(rec).items() if n in gt.frames}
    row: dict[str, object] = {
        "video": video,
        "frames": len(sampled),
        "registered": len(poses),
        "registered_fraction": len(poses) / max(len(sampled), 1),
        "median_centre_error_cm": float("nan"),
        "median_rotation_error_deg": float("nan"),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
    }
    missing = [n for n in sampled if n not in gt.frames]
    if missing:
        row["note"] = f"{len(missing)} sampled frame(s) without ground truth (e.g. {missing[0]})"
    if len(poses) < 3:
        return row
    names = sorted(poses)
    est_c = np.array([poses[n][1] for n in names])
    true_c = np.array([gt.frames[n].centre for n in names])
    centre_err = centre_errors_cm(est_c, true_c, gt.units)
    # The aligning rotation comes from the camera orientations, not from the centres: a video's
    # camera path is often nearly a line, which leaves the rotation about it ill-determined.
    relative = [gt.frames[n].cam_from_world[:, :3].T @ poses[n][0] for n in names]  # = R_align if exact
    r_align = mean_rotation(relative)
    rot_err = [rotation_angle_deg(r_align.T @ r) for r in relative]
    row["median_centre_error_cm"] = float(np.median(centre_err))
    row["max_centre_error_cm"] = float(np.max(centre_err))
    row["median_rotation_error_deg"] = float(np.median(rot_err))
    gross = [n for n, e in zip(names, centre_err, strict=True) if e > GROSS_FACTOR * max(np.median(centre_err), 1e-9)]
    row["misplaced"] = len(gross)  # cameras more than GROSS_FACTOR x the median centre error off
    if gross:
        row["misplaced_frames"] = ", ".join(gross[:8])
    return row


def summarise(rows: Sequence[dict[str, object]]) -> dict[str, float]:
    """Pooled registered fraction and medians over all videos' per-video medians."""
    frames = sum(int(r["frames"]) for r in rows)
    registered = sum(int(r["registered"]) for r in rows)
    centre = [float(r["median_centre_error_cm"]) for r in rows if np.isfinite(float(r["median_centre_error_cm"]))]
    rot = [float(r["median_rotation_error_deg"]) for r in rows if np.isfinite(float(r["median_rotation_error_deg"]))]
    return {
        "videos": len(rows),
        "frames": frames,
        "registered": registered,
        "registered_fraction": registered / max(frames, 1),
        "median_centre_error_cm": float(np.median(centre)) if centre else float("nan"),
        "median_rotation_error_deg": float(np.median(rot)) if rot else float("nan"),
        "misplaced": int(sum(int(r.get("misplaced", 0)) for r in rows)),
        "removed_by_sanity": int(sum(int(r.get("removed_by_sanity", 0)) for r in rows)),
    }
