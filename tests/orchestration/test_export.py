"""``howto3d export`` on a finished tiny run: a COLMAP project other tools open, named by the videos' ids."""

from __future__ import annotations

from pathlib import Path

import cv2
import pandas as pd
import pycolmap

from howto3d.cli import main
from pipeline.common.data_root import scan_data_root
from pipeline.evaluation.groundtruth import load_ground_truth
from pipeline.settings import Settings


def test_export_with_images_is_a_colmap_project_named_by_video_ids(tiny_run: Settings, tmp_path: Path) -> None:
    videos = {v.video_id: v for v in scan_data_root(tiny_run.data_root)}
    car = next(iter(videos.values())).car_model
    out = tmp_path / "project"
    assert main(["export", "--store", tiny_run.store_root, "--car", car, "--out", str(out), "--images"]) == 0
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert rec.num_images() >= 7 and rec.num_points3D() > 100
    truths = {vid: load_ground_truth(v.ground_truth) for vid, v in videos.items()}
    for image in rec.images.values():
        video_id, file = image.name.split("/")
        assert video_id in videos and file.endswith(".png")
        assert Path(file).stem in truths[video_id].frames  # joins with the ground truth by frame name
        picture = cv2.imread(str(out / "images" / image.name))  # the file COLMAP's GUI opens
        camera = rec.cameras[image.camera_id]
        assert picture is not None and picture.shape[:2] == (camera.height, camera.width)
    table = pd.read_csv(out / "videos.csv")
    assert set(table["video_id"]) == {im.name.split("/")[0] for im in rec.images.values()}
    assert table["images"].sum() == rec.num_images()
    assert pycolmap.Reconstruction(str(out / "model")).num_images() == rec.num_images()
    assert (out / "points.ply").stat().st_size > 1000 and (out / "sim3.parquet").is_file()
    # one video's own model
    one = tmp_path / "one"
    first = sorted(videos)[0]
    assert main(["export", "--store", tiny_run.store_root, "--car", car, "--video", first, "--out", str(one)]) == 0
    names = [im.name for im in pycolmap.Reconstruction(str(one / "model")).images.values()]
    assert names and all(n.startswith(f"{first}/") for n in names)
