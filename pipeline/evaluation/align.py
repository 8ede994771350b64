"""Keypoint-transfer evaluation of cross-video alignment (paper section 5.1, Fig. 3).

For every ordered (source, target) pair of videos of a car model: the ground-truth 3D
keypoints are projected into several registered source frames (the "annotations"),
triangulated with the source model's cameras, mapped into the target model with the
estimated similarity (direct edge or alignment graph), and compared with the target's own
ground-truth keypoints expressed in the target model's frame. Each model is put in metres
by the Sim(3) that fits its camera centres to the ground truth, so errors are in cm.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.alignment_graph import AlignmentGraph
from pipeline.alignment.keypoint_transfer import triangulate_keypoints
from pipeline.alignment.similarity import Sim3
from pipeline.common.geometry import registered_poses, rotation_angle_deg
from pipeline.evaluation.groundtruth import GroundTruth
from pipeline.evaluation.sfm import centre_errors_cm, pose_aware_fit
from pipeline.grounding.back_projection import model_points

THRESHOLDS_CM = np.arange(1, 31, dtype=float)


@dataclass
class VideoTruth:
    """A video's model with its ground truth and the fitted model -> metres similarity."""

    video: str
    rec: pycolmap.Reconstruction
    gt: GroundTruth
    frame_scales: Mapping[str, float]  # stored / source size per frame
    model_to_world: Sim3


def video_truth(video: str, rec: pycolmap.Reconstruction, gt: GroundTruth,
                frame_scales: Mapping[str, float] | None = None) -> VideoTruth | None:
    sim = pose_aware_fit(rec, gt)
    return None if sim is None else VideoTruth(video, rec, gt, dict(frame_scales or {}), sim)


def gt_annotations(truth: VideoTruth, max_frames: int = 6) -> pd.DataFrame:
    """Ground-truth keypoints projected into up to ``max_frames`` registered frames, spread in time."""
    names = sorted(n for n in registered_poses(truth.rec) if n in truth.gt.frames)
    picked = [names[i] for i in np.unique(np.linspace(0, len(names) - 1, min(max_frames, len(names))).astype(int))]
    rows = []
    for name in picked:
        f = truth.gt.frames[name]
        s = truth.frame_scales.get(name, 1.0)
        for kp, xyz in truth.gt.keypoints.items():
            cam = f.cam_from_world @ np.append(xyz, 1.0)
            if cam[2] <= 0:
                continue
            u, v = (f.K @ cam)[:2] / cam[2]
            if 0 <= u < f.width and 0 <= v < f.height:  # stored-frame pixels, OpenCV convention
                rows.append({"frame": name, "keypoint": kp, "x": (u + 0.5) * s - 0.5, "y": (v + 0.5) * s - 0.5})
    return pd.DataFrame(rows, columns=["frame", "keypoint", "x", "y"])


def transfer_errors_cm(source: VideoTruth, target: VideoTruth, sim: Sim3 | None) -> dict[str, float]:
    """Keypoint -> transfer error in cm, for the keypoints triangulable in the source (the
    "annotated" ones); inf for all of them when there is no similarity."""
    kps_src = triangulate_keypoints(source.rec, gt_annotations(source))
    to_target_model = target.model_to_world.inverse()
    errors = {}
    for name, xyz in kps_src.items():
        if sim is None:
            errors[name] = float("inf")
            continue
        d_model = np.linalg.norm(sim.apply(xyz) - to_target_model.apply(target.gt.keypoints[name]))
        errors[name] = float(d_model * target.model_to_world.scale * 100.0)
    return errors


def pck_curve(errors: Sequence[Mapping[str, float]], thresholds: np.ndarray = THRESHOLDS_CM) -> np.ndarray:
    """Mean over pairs of the fraction of keypoints within each threshold: (T,)."""
    per_pair = [np.mean([[e <= t for e in pair.values()] for t in thresholds], axis=1) for pair in errors if pair]
    # No annotated keypoint at all (e.g. real data without keypoints): undefined, not zero.
    return np.mean(per_pair, axis=0) if per_pair else np.full(len(thresholds), np.nan)


def evaluate_pairs(truths: Mapping[str, VideoTruth],
                   sim_for: Callable[[str, str], Sim3 | None]) -> list[dict[str, float]]:
    """Transfer errors for every ordered pair (source != target) of ``truths``."""
    return [transfer_errors_cm(truths[s], truths[t], sim_for(s, t)) for s in sorted(truths) for t in sorted(truths)
            if s != t]


def sim_error_to_reference(video: VideoTruth, reference: VideoTruth, estimated: Sim3) -> dict[str, float]:
    """Error of an estimated video->reference similarity against the one implied by ground truth."""
    true = reference.model_to_world.inverse().compose(video.model_to_world)
    centroid = np.mean([p.xyz for p in video.rec.points3D.values()], axis=0)
    gap = np.linalg.norm(estimated.apply(centroid) - true.apply(centroid)) * reference.model_to_world.scale
    # The video's cameras carried into the reference frame by the estimate, then to metres by the
    # reference's own fit, against their true centres.
    poses = registered_poses(video.rec)
    names = sorted(n for n in poses if n in video.gt.frames)
    mapped = reference.model_to_world.apply(estimated.apply(np.array([poses[n][1] for n in names])))
    true_c = np.array([video.gt.frames[n].centre for n in names])
    return {"rotation_deg": rotation_angle_deg(estimated.rotation.T @ true.rotation),
            "translation_cm": float(gap * 100.0),
            "scale_error_pct": float(abs(estimated.scale / true.scale - 1.0) * 100.0),
            "camera_centre_error_cm": float(np.median(np.linalg.norm(mapped - true_c, axis=1)) * 100.0)}


def direct_lookup(edges: Mapping[tuple[str, str], Sim3]) -> Callable[[str, str], Sim3 | None]:
    """``sim_for(source, target)`` from pairwise edges keyed ``(a, b)`` (used in either direction)."""
    def sim_for(s: str, t: str) -> Sim3 | None:
        if (s, t) in edges:
            return edges[(s, t)]
        return edges[(t, s)].inverse() if (t, s) in edges else None
    return sim_for


def world_points(truth: VideoTruth) -> np.ndarray:
    """``(P, 3)`` the video's model points in metres in the world frame (through its camera fit)."""
    points = model_points(truth.rec)
    return truth.model_to_world.apply(points) if len(points) else points


def true_overlap(truths: Mapping[str, VideoTruth], videos: Sequence[str], radius_m: float = 0.02,
                 min_points: int = 30) -> dict[str, dict[str, object]]:
    """For each of ``videos``: does it truly share views with another video of ``truths``?

    Co-visible true points: a point of the video's model (in world metres through its camera fit) counts when
    another video's model has a point within ``radius_m`` of it, i.e. both reconstructed that surface. The
    video overlaps the other video with the most such points when there are at least ``min_points``.

    Returns:
        ``{video: {"overlap": bool, "best": other video or None, "shared_points": int}}``.
    """
    from scipy.spatial import cKDTree

    clouds = {v: world_points(t) for v, t in truths.items()}
    trees = {v: cKDTree(c) for v, c in clouds.items() if len(c)}
    out: dict[str, dict[str, object]] = {}
    for video in videos:
        own = clouds.get(video, np.zeros((0, 3)))
        shared = {u: int(np.isfinite(tree.query(own, distance_upper_bound=radius_m)[0]).sum()) if len(own) else 0
                  for u, tree in trees.items() if u != video}
        best = max(shared, key=lambda u: (shared[u], u), default=None)
        count = shared.get(best, 0) if best is not None else 0
        out[video] = {"overlap": count >= min_points, "best": best, "shared_points": count}
    return out


def evaluate_car(car_key: str, videos: int, truths: Mapping[str, VideoTruth], graph: AlignmentGraph,
                 direct_edges: Mapping[tuple[str, str], Sim3]) -> dict[str, object]:
    """PCK curves (direct / graph), per-video Sim(3) errors and connected fraction of one car.

    ``videos``: how many of its videos have ground truth; ``truths``: those with a model too;
    ``direct_edges``: every accepted pairwise edge (direct matching, the paper's baseline, uses the
    pairwise estimate itself, including edges the graph's cycle check later dropped).
    """
    errors_direct = evaluate_pairs(truths, direct_lookup(direct_edges))
    errors_graph = evaluate_pairs(truths, graph.sim_between)
    ref = graph.reference
    sim_rows = [{"video": k, **sim_error_to_reference(truths[k], truths[ref], graph.to_reference[k])}
                for k in sorted(truths) if ref in truths and k in graph.to_reference and k != ref]
    # a disconnected video that truly overlaps no other one cannot be connected: said, and not held against
    # the pipeline in connected_of_connectable
    overlap = true_overlap(truths, [v for v in graph.disconnected if v in truths])
    no_overlap = sorted(v for v, o in overlap.items() if not o["overlap"])
    return {"car": car_key, "videos": videos, "reference": ref, "connected": len(graph.to_reference),
            "connected_fraction": len(graph.to_reference) / max(videos, 1),
            "disconnected_overlap": overlap, "no_true_overlap": no_overlap,
            "connected_of_connectable": len(graph.to_reference) / max(videos - len(no_overlap), 1),
            "pck_direct": pck_curve(errors_direct).tolist(), "pck_graph": pck_curve(errors_graph).tolist(),
            "pairs": len(errors_graph), "sim3_errors": sim_rows, "disconnected": graph.disconnected}


def merged_camera_errors(merged: pycolmap.Reconstruction, truths: Mapping[str, GroundTruth]) -> dict[str, object]:
    """The merged model's cameras (``<video>/<frame>``) against the truth after one robust Sim(3) of all of them
    (as ``eval sfm`` fits one video): ``merged_camera_error_cm`` (median), ``merged_camera_error_p90_cm``,
    ``merged_cameras`` and the median per video (``merged_camera_error_by_video_cm``); None where fewer than 3
    cameras have a truth, or where the videos' truths are in different units (one fit cannot mix them). Scores
    what the merged model itself is responsible for: how well the videos' cameras agree in one frame (joint
    refinement, pipeline.alignment.joint_refinement)."""
    poses = registered_poses(merged)
    truth = {f"{video}/{name}": frame.centre for video, gt in truths.items() for name, frame in gt.frames.items()}
    names = sorted(n for n in poses if n in truth)
    units = {gt.units for gt in truths.values()}
    if len(names) < 3 or len(units) != 1:
        return {"merged_camera_error_cm": None, "merged_camera_error_p90_cm": None, "merged_cameras": len(names),
                "merged_camera_error_by_video_cm": {}}
    errors = centre_errors_cm(np.array([poses[n][1] for n in names]), np.array([truth[n] for n in names]),
                              units.pop())
    by_video: dict[str, list[float]] = {}
    for name, error in zip(names, errors, strict=True):
        by_video.setdefault(name.split("/", 1)[0], []).append(float(error))
    return {"merged_camera_error_cm": float(np.median(errors)),
            "merged_camera_error_p90_cm": float(np.percentile(errors, 90)), "merged_cameras": len(names),
            "merged_camera_error_by_video_cm": {v: float(np.median(e)) for v, e in sorted(by_video.items())}}


def summarise(per_car: Sequence[dict[str, object]]) -> dict[str, object]:
    """Per-car results of :func:`evaluate_car` and a pooled summary (curves averaged over all ordered pairs)."""
    weights = np.array([max(int(r["pairs"]), 0) for r in per_car], float)

    def pooled(key: str) -> np.ndarray:
        curves = np.array([r[key] for r in per_car], float).reshape(len(per_car), len(THRESHOLDS_CM))
        ok = ~np.isnan(curves[:, 0]) & (weights > 0)
        if not ok.any():
            return np.full(len(THRESHOLDS_CM), np.nan)
        return np.average(curves[ok], axis=0, weights=weights[ok])

    graph_curve, direct_curve = pooled("pck_graph"), pooled("pck_direct")
    videos = sum(int(r["videos"]) for r in per_car)
    summary = {"cars": len(per_car), "pck_graph_8cm": float(graph_curve[7]), "pck_direct_10cm": float(direct_curve[9]),
               "pck_graph_10cm": float(graph_curve[9]), "pck_direct_8cm": float(direct_curve[7]),
               "connected_fraction": sum(int(r["connected"]) for r in per_car) / max(videos, 1),
               "connected_of_connectable": sum(int(r["connected"]) for r in per_car)
               / max(videos - sum(len(r.get("no_true_overlap", [])) for r in per_car), 1)}
    return {"summary": summary, "thresholds_cm": THRESHOLDS_CM.tolist(), "pck_graph": graph_curve.tolist(),
            "pck_direct": direct_curve.tolist(), "cars": per_car}
