"""`eval align` scores the merged model's cameras against the truth after one Sim(3) of all of them."""

from __future__ import annotations

import numpy as np
import pycolmap
from scipy.spatial.transform import Rotation

from pipeline.alignment.similarity import Sim3
from pipeline.evaluation.align import merged_camera_errors
from pipeline.evaluation.groundtruth import GroundTruth, GtFrame
from synthetic.camera import look_at


def _truth(centres: list[np.ndarray]) -> GroundTruth:
    """Cameras at ``centres`` looking at the origin."""
    up = np.array([0.0, 1.0, 0.0])
    frames = {f"{k:06d}": GtFrame(f"{k:06d}", k / 10, 640, 480, np.eye(3), look_at(c, np.zeros(3), up))
              for k, c in enumerate(centres)}
    return GroundTruth("m", frames, {}, {}, {})


def _merged(truths: dict[str, GroundTruth], to_model: Sim3, shift: dict[str, np.ndarray]) -> pycolmap.Reconstruction:
    """The true cameras in a model frame of their own, each video's moved by ``shift`` (metres) first."""
    rec = pycolmap.Reconstruction()
    image_id = 0
    for cam_id, (video, gt) in enumerate(sorted(truths.items()), start=1):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480,
                                                        params=[500.0, 320.0, 240.0], camera_id=cam_id))
        for name, frame in gt.frames.items():
            image_id += 1
            centre = to_model.apply(frame.centre + shift.get(video, 0.0))
            rot = frame.cam_from_world[:, :3] @ to_model.rotation.T
            pose = pycolmap.Rigid3d(pycolmap.Rotation3d(rot), -rot @ centre)
            rec.add_image_with_trivial_frame(pycolmap.Image(name=f"{video}/{name}", keypoints=np.zeros((0, 2)),
                                                            camera_id=cam_id, image_id=image_id), pose)
    return rec


def test_agreeing_videos_score_zero_and_a_shifted_one_shows() -> None:
    angles = np.deg2rad(np.arange(20) * 6.0)
    ring = [np.array([4 * np.sin(a), -0.5, -4 * np.cos(a)]) for a in angles]
    truths = {"v01": _truth(ring[:10]), "v02": _truth(ring[10:])}
    to_model = Sim3(0.3, Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix(), np.array([1.0, 2, 3]))
    exact = merged_camera_errors(_merged(truths, to_model, {}), truths)
    assert exact["merged_cameras"] == 20 and exact["merged_camera_error_cm"] < 1e-6
    shifted = merged_camera_errors(_merged(truths, to_model, {"v02": np.array([0.0, 0.05, 0.0])}), truths)
    by_video = shifted["merged_camera_error_by_video_cm"]
    # one video 5 cm off: the one fit absorbs part of it by tilting the ring, the rest shows in cm
    assert shifted["merged_camera_error_cm"] > 0.5 and shifted["merged_camera_error_p90_cm"] > 1.5
    assert set(by_video) == {"v01", "v02"} and min(by_video.values()) > 0.5
    missing = merged_camera_errors(_merged(truths, to_model, {}), {})
    assert missing["merged_camera_error_cm"] is None and missing["merged_cameras"] == 0
