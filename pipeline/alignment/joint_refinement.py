"""Joint refinement of the merged model: the cross-video matches as tracks, then one bundle adjustment.

Beyond the paper (which stops at the Sim(3) of each video, section 3.5). Each video's model is bundle-adjusted
alone, and an edge is one similarity between two such models, so the merged model inherits both models' small
deformations: on the real splits its cameras were 2-3x further from the truth than one joint pycolmap
reconstruction of the same frames, though every edge reprojected its matches within 0.6 px (docs/benchmarks.md,
"The merged model refined by one bundle adjustment"). Here every accepted edge's matches that its verification
confirmed (reprojecting within ``reprojection_px`` in both videos, :func:`~pipeline.alignment.verification.
confirmed_matches`) and that are RANSAC inliers become two-view tracks between the matched frames, and the merged
model is bundle-adjusted once with a robust (Cauchy) loss: poses, points and each video's intrinsics, as COLMAP's
own global bundle adjustment. The result is re-anchored on the reference video's cameras, so the merged model
stays in the reference frame that ``sim3.parquet`` and the alignment graph name.

The per-video models and the graph's similarities are unchanged: keypoint transfer and the grounding's training
points use those; the refined merged model is what ``howto3d export`` and ``view`` show and what the grounding's
voxel grid is cut from.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.merged_model import merge_models, to_pycolmap
from pipeline.alignment.similarity import Sim3, SimilarityEdge, pose_aware_similarity
from pipeline.alignment.verification import VerificationConfig, confirmed_matches
from pipeline.common.geometry import largest_distance, registered_poses
from pipeline.reconstruction.sfm import robust_bundle_adjustment


@dataclass(frozen=True)
class RefinementConfig:
    reprojection_px: float = VerificationConfig.reprojection_px  # a match becomes a track when confirmed ...
    inlier_threshold: float = AlignmentConfig.inlier_threshold  # ... and a RANSAC inlier under the edge (x extent)
    loss_scale_px: float = 1.0  # Cauchy loss scale of the bundle adjustment
    max_error_px: float = 4.0  # points reprojecting worse than this after the adjustment are removed
    # Ceres iterations: from the merged starting point 20 reached what 100 do (demo car, 120 frames: 0.347 against
    # 0.346 cm median camera error, 8.5 s against 31 s; real splits within 0.01 cm / 0.01 %), and 10 what 20 do
    # (session 26: median camera error equal or lower on the demo cars, a `real` bench car, the 10 x 60 cell and
    # the three real splits; 0.54-0.71x the time; docs/benchmarks.md "The merged model's refinement at 10 iterations")
    max_iterations: int = 10


@dataclass
class RefinementReport:
    """What the refinement did (also the merged model's metadata)."""

    edges: int = 0  # accepted edges whose matches became tracks
    cross_tracks: int = 0
    reprojection_before_px: float = float("nan")  # mean, every observation of the merged model
    reprojection_after_px: float = float("nan")  # after, over the points kept (a handful diverge: points_removed)
    points_removed: int = 0
    camera_shift_rel: float = 0.0  # median camera-centre move / largest distance between two cameras
    reason: str = ""  # why it did not run ('' when it did)

    def to_metadata(self) -> dict[str, float | int | str]:
        return {f"refinement_{k}": v for k, v in asdict(self).items()}


CROSS_TRACK_COLUMNS = ["frame_a", "xa", "ya", "frame_b", "xb", "yb", "Xa", "Ya", "Za", "Xb", "Yb", "Zb"]


def cross_video_tracks(matches: Matches3D, edge: SimilarityEdge, rec_a: pycolmap.Reconstruction,
                       rec_b: pycolmap.Reconstruction, config: RefinementConfig | None = None) -> pd.DataFrame:
    """The matches of an accepted edge that become tracks: RANSAC inliers (3D distance under the edge below
    ``inlier_threshold`` x B's extent) that reproject within ``reprojection_px`` in both videos. Columns
    :data:`CROSS_TRACK_COLUMNS` (frames, 2D in each video, 3D in each model); empty for a rejected edge."""
    config = config or RefinementConfig()
    if not edge.accepted or edge.sim is None or len(matches.table) == 0:
        return pd.DataFrame(columns=CROSS_TRACK_COLUMNS)
    extent = float(edge.stats.get("target_extent", np.nan))
    close = np.linalg.norm(edge.sim.apply(matches.src()) - matches.dst(), axis=1) < config.inlier_threshold * extent
    keep = close & confirmed_matches(matches, edge.sim, rec_a, rec_b, config.reprojection_px)
    return matches.table.loc[keep, CROSS_TRACK_COLUMNS].reset_index(drop=True)


def graph_tracks(edges: Sequence[tuple[str, str]], matches: Mapping[str, Matches3D],
                 similarity: Mapping[str, SimilarityEdge], models: Mapping[str, pycolmap.Reconstruction],
                 config: RefinementConfig | None = None) -> dict[tuple[str, str], pd.DataFrame]:
    """:func:`cross_video_tracks` of every graph edge ``(source, target)`` whose pair (``source~target`` in
    ``matches`` and ``similarity``) and models are at hand."""
    tracks = {}
    for a, b in edges:
        key = f"{a}~{b}"
        if key in matches and key in similarity and a in models and b in models:
            tracks[(a, b)] = cross_video_tracks(matches[key], similarity[key], models[a], models[b], config)
    return tracks


def refine_merged(models: Mapping[str, pycolmap.Reconstruction], to_reference: Mapping[str, Sim3], reference: str,
                  tracks: Mapping[tuple[str, str], pd.DataFrame],
                  config: RefinementConfig | None = None) -> tuple[pycolmap.Reconstruction, RefinementReport]:
    """The merged model (:func:`~pipeline.alignment.merged_model.merge_models`) with ``tracks`` (video pair
    ``(a, b)`` -> :func:`cross_video_tracks` rows) added and one bundle adjustment. The plain merged model, with
    the reason in the report, when no pair of connected videos has a track, when the reference video has fewer
    than 3 registered cameras to re-anchor on, or when the adjustment fails or ends worse than it started."""
    config = config or RefinementConfig()
    usable = {pair: t for pair, t in tracks.items() if len(t) and pair[0] in to_reference and pair[1] in to_reference}
    reason = ("fewer than two connected videos" if len(to_reference) < 2 else
              "no accepted edge between connected videos" if not usable else
              "the reference video has fewer than 3 registered cameras" if reference not in models
              or models[reference].num_reg_images() < 3 else "")
    if reason:
        return merge_models(models, to_reference), RefinementReport(reason=reason)
    try:
        return _refine(models, to_reference, reference, usable, config)
    except (RuntimeError, ValueError) as exc:  # pycolmap / Ceres errors surface as RuntimeError
        return merge_models(models, to_reference), RefinementReport(reason=f"bundle adjustment failed: {exc}")


def _refine(models: Mapping[str, pycolmap.Reconstruction], to_reference: Mapping[str, Sim3], reference: str,
            tracks: Mapping[tuple[str, str], pd.DataFrame],
            config: RefinementConfig) -> tuple[pycolmap.Reconstruction, RefinementReport]:
    extra = _extra_keypoints(models, tracks)
    merged = merge_models(models, to_reference, {name: np.array(xy, float) for name, (_, xy) in extra.items()})
    report = RefinementReport(edges=len(tracks))
    own_ids = set(merged.point3D_ids())
    report.cross_tracks = _add_cross_tracks(merged, to_reference, tracks, extra)
    _colour_from_neighbours(merged, [pid for pid in merged.point3D_ids() if pid not in own_ids])
    merged.update_point_3d_errors()
    report.reprojection_before_px = float(merged.compute_mean_reprojection_error())
    before = registered_poses(merged)
    points = merged.num_points3D()
    if not robust_bundle_adjustment(merged, config.loss_scale_px, config.max_iterations):
        raise RuntimeError("Ceres found no usable solution")
    report.points_removed = _remove_bad_points(merged, config.max_error_px)
    report.reprojection_after_px = float(merged.compute_mean_reprojection_error())
    if not report.reprojection_after_px <= report.reprojection_before_px or report.points_removed > 0.1 * points:
        raise RuntimeError(f"it diverged: reprojection {report.reprojection_before_px:.2f} -> "
                           f"{report.reprojection_after_px:.2f} px, {report.points_removed} of {points} points "
                           f"above {config.max_error_px:g} px")
    _reanchor(merged, before, reference)
    report.camera_shift_rel = _median_shift(before, registered_poses(merged))
    return merged, report


def _extra_keypoints(models: Mapping[str, pycolmap.Reconstruction], tracks: Mapping[tuple[str, str], pd.DataFrame]
                     ) -> dict[str, tuple[int, list[tuple[float, float]]]]:
    """Merged image name (``video/frame``) -> (index of its first appended keypoint, the appended keypoints), in
    the order :func:`_add_cross_tracks` uses them: pair by pair, row by row. Every frame is registered in its
    model (``cross_video_tracks`` keeps only matches that reproject in both)."""
    extra: dict[str, tuple[int, list[tuple[float, float]]]] = {}
    for (a, b), table in tracks.items():
        for video, side in ((a, "a"), (b, "b")):
            for frame, x, y in zip(table[f"frame_{side}"], table[f"x{side}"], table[f"y{side}"], strict=True):
                name = f"{video}/{frame}"
                if name not in extra:
                    extra[name] = (len(models[video].find_image_with_name(str(frame)).points2D), [])
                extra[name][1].append((float(x), float(y)))
    return extra


def _add_cross_tracks(merged: pycolmap.Reconstruction, to_reference: Mapping[str, Sim3],
                      tracks: Mapping[tuple[str, str], pd.DataFrame],
                      extra: Mapping[str, tuple[int, list[tuple[float, float]]]]) -> int:
    """One two-view point per track at the midpoint of its two lifted points in the reference frame; the
    keypoints were appended to the images in the order :func:`_extra_keypoints` listed them."""
    image_ids = {image.name: image.image_id for image in merged.images.values()}
    used = dict.fromkeys(extra, 0)
    added = 0
    for (a, b), table in tracks.items():
        mid = (to_reference[a].apply(table[["Xa", "Ya", "Za"]].to_numpy(float))
               + to_reference[b].apply(table[["Xb", "Yb", "Zb"]].to_numpy(float))) / 2
        for k, (fa, fb) in enumerate(zip(table["frame_a"], table["frame_b"], strict=True)):
            track = pycolmap.Track()
            for name in (f"{a}/{fa}", f"{b}/{fb}"):
                track.add_element(image_ids[name], extra[name][0] + used[name])
                used[name] += 1
            merged.add_point3D(mid[k], track, np.zeros(3, np.uint8))
            added += 1
    assert all(used[name] == len(xy) for name, (_, xy) in extra.items()), "appended keypoints left unused"
    return added


def _colour_from_neighbours(rec: pycolmap.Reconstruction, point_ids: Sequence[int]) -> None:
    """Give the new points the colour of their nearest point among the videos' own (black otherwise)."""
    new = set(point_ids)
    own = [(pid, p) for pid, p in rec.points3D.items() if pid not in new]
    if not own or not new:
        return
    from scipy.spatial import cKDTree  # where used: the asset graph loads without scipy

    tree = cKDTree(np.array([p.xyz for _, p in own]))
    ids = sorted(new)
    _, nearest = tree.query(np.array([rec.points3D[pid].xyz for pid in ids]))
    for pid, k in zip(ids, nearest, strict=True):
        rec.points3D[pid].color = own[int(k)][1].color


def _remove_bad_points(rec: pycolmap.Reconstruction, max_error_px: float) -> int:
    """Delete the points whose mean reprojection error exceeds ``max_error_px`` (or is not finite)."""
    rec.update_point_3d_errors()
    bad = [pid for pid, p in rec.points3D.items() if not np.isfinite(p.error) or p.error > max_error_px]
    for pid in bad:
        rec.delete_point3D(pid)
    return len(bad)


Poses = dict[str, tuple[np.ndarray, np.ndarray]]  # image name -> (R cam_from_world (3, 3), centre (3,))


def _reanchor(rec: pycolmap.Reconstruction, before: Poses, reference: str) -> None:
    """Map ``rec`` so that the reference video's cameras return to where they were before the adjustment (the
    rotation from their orientations, scale and shift from their centres: well posed for a path that is nearly
    a line); the adjustment's gauge (two fixed cameras) may sit anywhere in the merged model."""
    after = registered_poses(rec)
    names = [n for n in before if n.split("/", 1)[0] == reference and n in after]
    sim = pose_aware_similarity(np.array([after[n][1] for n in names]), np.array([before[n][1] for n in names]),
                                [before[n][0].T @ after[n][0] for n in names])
    rec.transform(to_pycolmap(sim))


def _median_shift(before: Poses, after: Poses) -> float:
    """Median camera-centre move, relative to the largest distance between two cameras before."""
    names = [n for n in before if n in after]
    if len(names) < 2:
        return 0.0
    extent = largest_distance(np.array([before[n][1] for n in names])) or 1.0
    return float(np.median([np.linalg.norm(after[n][1] - before[n][1]) for n in names]) / extent)
