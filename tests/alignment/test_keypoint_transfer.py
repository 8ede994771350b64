"""Keypoint triangulation/transfer/projection and model merging on a hand-built reconstruction."""

import numpy as np
import pandas as pd
import pycolmap
from scipy.spatial.transform import Rotation

from pipeline.alignment.keypoint_transfer import project_keypoints, transfer, triangulate_keypoints
from pipeline.alignment.merged_model import merge_models
from pipeline.alignment.similarity import Sim3

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])  # OpenCV convention


def _reconstruction(points: np.ndarray) -> pycolmap.Reconstruction:
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=640, height=480,
                                                    params=[500.0, 500.0, 320.0, 240.0], camera_id=1))
    for i, x in enumerate((-0.3, 0.0, 0.3)):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(Rotation.from_euler("y", -x * 20, degrees=True).as_matrix()),
                                np.array([-x, 0.0, 2.0]))
        image = pycolmap.Image(name=f"{i:06d}", keypoints=np.zeros((0, 2)), camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pose)
    return rec


def _annotate(rec: pycolmap.Reconstruction, points: dict[str, np.ndarray]) -> pd.DataFrame:
    rows = []
    for image in rec.images.values():
        for name, xyz in points.items():
            cam = image.cam_from_world() * xyz
            u, v = (K @ cam)[:2] / cam[2]
            rows.append({"frame": image.name, "keypoint": name, "x": u, "y": v})
    return pd.DataFrame(rows)


def test_triangulate_transfer_and_project_are_exact_on_exact_data() -> None:
    points = {"a": np.array([0.1, -0.2, 0.3]), "b": np.array([-0.25, 0.1, -0.1])}
    rec = _reconstruction(np.array(list(points.values())))
    est = triangulate_keypoints(rec, _annotate(rec, points))
    for k in points:
        np.testing.assert_allclose(est[k], points[k], atol=1e-6)
    sim = Sim3(2.0, Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([1.0, 2.0, 3.0]))
    moved = transfer(est, sim)
    np.testing.assert_allclose(moved["a"], sim.apply(points["a"]), atol=1e-6)
    proj = project_keypoints(rec, est)
    truth = _annotate(rec, points)
    merged = proj.merge(truth, on=["frame", "keypoint"], suffixes=("", "_true"))
    np.testing.assert_allclose(merged["x"], merged["x_true"], atol=1e-4)
    assert merged["inside"].all()


def test_single_view_keypoints_are_not_triangulated() -> None:
    rec = _reconstruction(np.zeros((1, 3)))
    ann = _annotate(rec, {"a": np.array([0.0, 0.0, 0.0])})
    assert triangulate_keypoints(rec, ann[ann["frame"] == "000000"]) == {}


def test_merge_prefixes_names_and_moves_cameras_into_the_reference() -> None:
    rec = _reconstruction(np.zeros((1, 3)))
    sim = Sim3(0.5, Rotation.from_euler("x", 10, degrees=True).as_matrix(), np.array([0.0, 1.0, 0.0]))
    merged = merge_models({"v1": rec, "v2": rec}, {"v1": Sim3.identity(), "v2": sim})
    names = sorted(im.name for im in merged.images.values())
    assert names == [f"v{k}/{i:06d}" for k in (1, 2) for i in range(3)]
    by_name = {im.name: im for im in merged.images.values()}
    for i in range(3):
        c1 = np.asarray(by_name[f"v1/{i:06d}"].projection_center())
        c2 = np.asarray(by_name[f"v2/{i:06d}"].projection_center())
        np.testing.assert_allclose(c2, sim.apply(c1), atol=1e-9)
    assert rec.images[1].name == "000000"  # the input model is left untouched
