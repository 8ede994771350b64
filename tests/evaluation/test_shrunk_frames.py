"""`eval align` scores keypoint transfer in the stored frames' pixels when the frames were shrunk
(``--max-long-side`` below the source size): the ground truth's keypoints are in source pixels."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pycolmap
import pytest

import howto3d.evaluate as evaluate
from pipeline.alignment.similarity import Sim3
from pipeline.common.store import FRAMES, SFM_MODEL, Store
from pipeline.evaluation import align
from pipeline.evaluation.groundtruth import GroundTruth, GtFrame
from pipeline.reconstruction.frames import FrameSet
from synthetic.camera import look_at

SOURCE, SHRUNK = (1280, 960), 0.5  # source frame size; stored / source


def _scene() -> tuple[GroundTruth, pycolmap.Reconstruction]:
    """Six true cameras on an arc around three keypoints; the model holds the same cameras at the stored size."""
    k_source = np.array([[1000.0, 0, 640], [0, 1000.0, 480], [0, 0, 1]])
    angles = np.deg2rad(np.arange(6) * 8.0)
    up = np.array([0.0, 1.0, 0.0])
    frames = {f"{k:06d}": GtFrame(f"{k:06d}", k / 6, *SOURCE, k_source,
                                  look_at(np.array([3 * np.sin(a), 0.2, -3 * np.cos(a)]), np.zeros(3), up))
              for k, a in enumerate(angles)}
    keypoints = {"cap": np.array([0.1, 0.05, 0.0]), "bolt": np.array([-0.2, 0.1, 0.1]),
                 "hose": np.array([0.0, -0.15, -0.1])}
    gt = GroundTruth("m", frames, {}, keypoints, {})
    rec = pycolmap.Reconstruction()
    w, h = (round(s * SHRUNK) for s in SOURCE)
    # COLMAP's pixel centres are at +0.5 of OpenCV's: the source's OpenCV principal point (640, 480) is stored at
    # ((640 + 0.5) * SHRUNK - 0.5) in OpenCV's convention, + 0.5 in COLMAP's
    cx, cy = (640 + 0.5) * SHRUNK, (480 + 0.5) * SHRUNK
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=w, height=h,
                                                    params=[1000.0 * SHRUNK, cx, cy], camera_id=1))
    for image_id, (name, frame) in enumerate(sorted(frames.items()), start=1):
        rot, t = frame.cam_from_world[:, :3], frame.cam_from_world[:, 3]
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, keypoints=np.zeros((0, 2)), camera_id=1,
                                                        image_id=image_id),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(rot), t))
    return gt, rec


def test_keypoint_transfer_is_scored_in_the_stored_frames_pixels(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    gt, rec = _scene()
    store = Store(tmp_path / "store")
    frames = FrameSet("v01", sorted(gt.frames), [f.time for _, f in sorted(gt.frames.items())],
                      [np.zeros((4, 4, 3), np.uint8)] * len(gt.frames), [SHRUNK] * len(gt.frames),
                      [1.0] * len(gt.frames))
    frames.save(store.folder("car", FRAMES, "v01"))
    assert FrameSet.stored_scales(store.folder("car", FRAMES, "v01")) == dict.fromkeys(gt.frames, SHRUNK)
    assert FrameSet.stored_scales(store.folder("car", FRAMES, "v02")) == {}
    models = {("car", SFM_MODEL, "v01"): SimpleNamespace(reconstruction=rec)}
    monkeypatch.setattr(Store, "load_if_present", lambda _self, *key: models.get(key))
    monkeypatch.setattr(evaluate, "load_ground_truth", lambda path: gt)
    truth = evaluate._video_truths(store, "car", [SimpleNamespace(video_key="v01", ground_truth="v01.gt.json")])["v01"]
    errors = align.transfer_errors_cm(truth, truth, Sim3.identity())
    assert set(errors) == set(gt.keypoints) and max(errors.values()) < 1e-3  # exact cameras: no error
    # read as stored pixels, the source pixels triangulate elsewhere: what eval align scored before
    unscaled = align.video_truth("v01", rec, gt)
    assert unscaled is not None
    assert min(align.transfer_errors_cm(unscaled, unscaled, Sim3.identity()).values()) > 5.0
