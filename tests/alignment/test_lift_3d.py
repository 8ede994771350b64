"""Tests of pipeline.alignment.lift_3d on hand-built pycolmap reconstructions with known cameras and 3D points."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from pipeline.alignment.cross_matching import CrossMatches
from pipeline.alignment.lift_3d import lift_matches, lift_points

SIZE = (640, 480)
FOCAL = 500.0


def _plane_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` points on the tilted plane z = 5 + 0.2 x - 0.1 y in front of a camera at the origin."""
    xy = rng.uniform([-2.5, -1.8], [2.5, 1.8], size=(n, 2))
    return np.column_stack([xy, 5.0 + 0.2 * xy[:, 0] - 0.1 * xy[:, 1]])


def _build(
    world_from_model: tuple[float, np.ndarray, np.ndarray] | None = None, n_points: int = 600, n_untracked: int = 200
) -> tuple[pycolmap.Reconstruction, np.ndarray, np.ndarray, np.ndarray]:
    """One registered frame ``f0`` seeing ``n_points`` tracked plane points, plus ``n_untracked`` keypoints on the
    plane without tracks; frame ``f1`` is in the model but unregistered.

    ``world_from_model`` = (scale, R, t) expresses the model in another frame (x_model = s R x + t), as another
    video's reconstruction would.

    Returns the reconstruction, ``(K, 2)`` keypoints of ``f0``, ``(K, 3)`` true model-frame points of every keypoint
    and ``(K,)`` bool "has a track".
    """
    rng = np.random.default_rng(0)
    s, R, t = world_from_model if world_from_model is not None else (1.0, np.eye(3), np.zeros(3))
    # camera at the origin of the "plane" frame, looking along +z; in the model frame x_m = s R x + t
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", FOCAL, *SIZE)
    cam.params = [FOCAL, FOCAL, SIZE[0] / 2, SIZE[1] / 2]
    rec.add_camera_with_trivial_rig(cam)
    plane = _plane_points(n_points + n_untracked, rng)
    uv = plane[:, :2] / plane[:, 2:] * FOCAL + np.array(SIZE) / 2  # COLMAP convention: principal point at W/2
    inside = (uv >= 1).all(1) & (uv <= np.array(SIZE) - 1).all(1)
    plane, uv = plane[inside], uv[inside]
    image = pycolmap.Image(name="f0", camera_id=1, image_id=1)
    image.points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in uv])
    # the model scales the whole scene by s (camera coordinates too): x_cam = R^T (x_m - t) = s x_plane, so
    # projections are unchanged and the pose stays rigid
    model = (s * (R @ plane.T)).T + t
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R.T), -R.T @ t)
    rec.add_image_with_trivial_frame(image, pose)
    cam_pts = (R.T @ (model - t).T).T
    uv_scaled = cam_pts[:, :2] / cam_pts[:, 2:] * FOCAL + np.array(SIZE) / 2
    assert np.allclose(uv_scaled, uv)
    tracked = np.zeros(len(uv), bool)
    tracked[: min(n_points, len(uv))] = True
    for k in np.nonzero(tracked)[0]:
        track = pycolmap.Track()
        track.add_element(1, int(k))
        rec.add_point3D(model[k], track)
    other = pycolmap.Image(name="f1", camera_id=1, image_id=2)
    other.points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in uv[:10]])
    rec.add_image_with_trivial_frame(other)  # no pose: not registered
    return rec, uv, model, tracked


def test_tracked_keypoints_give_their_points_exactly() -> None:
    rec, uv, model, tracked = _build()
    idx = np.nonzero(tracked)[0]
    pts, ok = lift_points(rec, "f0", uv[idx], idx)
    assert ok.all()
    assert np.array_equal(pts, model[idx])
    # with interpolation on, tracked keypoints still return their own points
    pts2, ok2 = lift_points(rec, "f0", uv[idx], idx, interpolate_depth=True)
    assert ok2.all() and np.array_equal(pts2, model[idx])


def test_untracked_without_interpolation_is_invalid() -> None:
    rec, uv, _, tracked = _build()
    idx = np.nonzero(~tracked)[0]
    assert idx.size > 50
    pts, ok = lift_points(rec, "f0", uv[idx], idx)
    assert not ok.any() and np.isnan(pts).all()
    flow_side, ok = lift_points(rec, "f0", uv[idx], np.full(idx.size, -1))
    assert not ok.any()


def test_interpolated_depth_on_a_plane_is_accurate() -> None:
    rec, uv, model, tracked = _build()
    idx = np.nonzero(~tracked)[0]
    for index in (idx, np.full(idx.size, -1)):  # untracked keypoints, and flow targets without an index
        pts, ok = lift_points(rec, "f0", uv[idx], index, interpolate_depth=True, radius_px=40.0)
        assert ok.mean() > 0.9
        err = np.linalg.norm(pts[ok] - model[idx][ok], axis=1)
        depth = np.linalg.norm(model[idx][ok], axis=1)
        # weighted median of neighbour depths on a tilted plane: measured 0.985 valid, median 0.2 %, max 1.1 %
        assert np.median(err / depth) < 0.01
        assert np.max(err / depth) < 0.05


def test_interpolation_needs_enough_neighbours() -> None:
    rec, uv, _, tracked = _build(n_points=20)
    idx = np.nonzero(~tracked)[0]
    _, ok = lift_points(rec, "f0", uv[idx], idx, interpolate_depth=True, radius_px=5.0)
    assert ok.mean() < 0.2  # 20 points over the image: almost never 3 within 5 px
    far = np.array([[-100.0, -100.0]])
    _, ok = lift_points(rec, "f0", far, np.array([-1]), interpolate_depth=True, radius_px=12.0)
    assert not ok.any()


def test_unknown_or_unregistered_frame_and_empty_input() -> None:
    rec, uv, _, _ = _build()
    for name in ("missing", "f1"):
        pts, ok = lift_points(rec, name, uv[:5], np.arange(5), interpolate_depth=True)
        assert pts.shape == (5, 3) and not ok.any()
    pts, ok = lift_points(rec, "f0", np.zeros((0, 2)), np.zeros(0, np.int64), interpolate_depth=True)
    assert pts.shape == (0, 3) and ok.shape == (0,)
    with pytest.raises(ValueError):
        lift_points(rec, "f0", uv[:3], np.arange(2))
    # an out-of-range index is untracked, not an error
    _, ok = lift_points(rec, "f0", uv[:1], np.array([10**6]))
    assert not ok.any()


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_lift_matches_recovers_the_similarity_between_models() -> None:
    s, R, t = 2.5, _rotation(np.array([0.3, -1.0, 0.5]), 0.7), np.array([1.0, -2.0, 0.5])
    rec_a, uv_a, model_a, tracked_a = _build()
    rec_b, uv_b, model_b, tracked_b = _build((s, R, t))
    assert np.allclose(uv_a, uv_b)
    n = len(uv_a)
    # the same keypoints in both "videos"; every other B side is a flow target (-1) at the same pixel
    index_b = np.where(np.arange(n) % 2 == 0, np.arange(n), -1)
    matches = CrossMatches(uv_a.astype(np.float32), uv_b.astype(np.float32), np.arange(n), index_b)
    src, dst = lift_matches(rec_a, "f0", rec_b, "f0", matches)
    expected = int(np.sum(tracked_a & tracked_b & (index_b >= 0)))
    assert len(src) == len(dst) == expected
    assert np.allclose(dst, (s * (R @ src.T)).T + t, atol=1e-9)
    src_i, dst_i = lift_matches(rec_a, "f0", rec_b, "f0", matches, interpolate_depth=True)
    assert len(src_i) > expected
    residual = np.linalg.norm(dst_i - ((s * (R @ src_i.T)).T + t), axis=1)
    assert np.median(residual) < 0.01 * s * 5.0
    empty_src, empty_dst = lift_matches(rec_a, "f0", rec_b, "f0", CrossMatches.empty(), interpolate_depth=True)
    assert empty_src.shape == (0, 3) and empty_dst.shape == (0, 3)
