"""One model per car: every connected video's cameras and points in the reference frame.

Image names become ``<video>/<frame source name>`` so that they stay unique and joinable.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.lift_3d import keypoint_xy
from pipeline.alignment.similarity import Sim3
from pipeline.common.artifacts import write_json, write_parquet, write_png
from pipeline.common.plots import top_view_image


def to_pycolmap(sim: Sim3) -> pycolmap.Sim3d:
    return pycolmap.Sim3d(np.hstack([sim.scale * sim.rotation, sim.translation.reshape(3, 1)]))


def _add_video(merged: pycolmap.Reconstruction, video: str, rec: pycolmap.Reconstruction, sim: Sim3,
               ids: dict[str, int], extra_keypoints: Mapping[str, np.ndarray]) -> None:
    rec = pycolmap.Reconstruction(rec)  # transform a copy: the caller's model stays in its own frame
    rec.transform(to_pycolmap(sim))
    camera_ids: dict[int, int] = {}
    for cam_id, cam in rec.cameras.items():
        ids["camera"] += 1
        camera_ids[cam_id] = ids["camera"]
        merged.add_camera_with_trivial_rig(pycolmap.Camera(model=cam.model, width=cam.width, height=cam.height,
                                                           params=cam.params, camera_id=ids["camera"]))
    image_ids: dict[int, int] = {}
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        ids["image"] += 1
        image_ids[image.image_id] = ids["image"]
        name = f"{video}/{image.name}"
        keypoints = keypoint_xy(image)
        if name in extra_keypoints:
            keypoints = np.vstack([keypoints, np.asarray(extra_keypoints[name], float).reshape(-1, 2)])
        new = pycolmap.Image(name=name, keypoints=keypoints,
                             camera_id=camera_ids[image.camera_id], image_id=ids["image"])
        merged.add_image_with_trivial_frame(new, image.cam_from_world())
    for point in rec.points3D.values():
        track = pycolmap.Track()
        for el in point.track.elements:
            if el.image_id in image_ids:
                track.add_element(image_ids[el.image_id], el.point2D_idx)
        if track.length() >= 2:
            merged.add_point3D(point.xyz, track, point.color)


def merge_models(models: Mapping[str, pycolmap.Reconstruction], to_reference: Mapping[str, Sim3],
                 extra_keypoints: Mapping[str, np.ndarray] | None = None) -> pycolmap.Reconstruction:
    """A new reconstruction holding every model of ``to_reference`` mapped into the reference.

    ``extra_keypoints``: merged image name (``video/frame``) -> ``(K, 2)`` keypoints appended after the image's
    own (for tracks added later, :mod:`pipeline.alignment.joint_refinement`)."""
    merged = pycolmap.Reconstruction()
    ids = {"camera": 0, "image": 0}
    for video in sorted(to_reference):
        if video in models:
            _add_video(merged, video, models[video], to_reference[video], ids, extra_keypoints or {})
    merged.update_point_3d_errors()
    return merged


def sim3_table(reference: str, to_reference: Mapping[str, Sim3], paths: Mapping[str, list[str]]) -> pd.DataFrame:
    """video, reference, scale, qw qx qy qz, tx ty tz, path length (edges) per aligned video."""
    rows = []
    for video in sorted(to_reference):
        rows.append({"video": video, "reference": reference, **to_reference[video].to_row(),
                     "path_length": len(paths.get(video, [video])) - 1})
    return pd.DataFrame(rows)


def top_view_by_video(merged: pycolmap.Reconstruction, size: int = 560) -> np.ndarray:
    """Top view of the merged model: points in colour, camera centres coloured by video."""
    pts = np.array([p.xyz for p in merged.points3D.values()]).reshape(-1, 3)
    cols = np.array([p.color for p in merged.points3D.values()], np.uint8).reshape(-1, 3)
    by_video: dict[str, list[np.ndarray]] = {}
    for image in sorted(merged.images.values(), key=lambda im: im.name):
        by_video.setdefault(image.name.split("/")[0], []).append(np.asarray(image.projection_center()))
    return top_view_image(pts, cols, {video: np.array(v) for video, v in by_video.items()},
                          "merged model, reference frame", size_px=size)


@dataclass
class MergedModel:
    car: str
    reconstruction: pycolmap.Reconstruction
    sim3: pd.DataFrame

    @cached_property
    def top_view(self) -> np.ndarray:
        """:func:`top_view_by_video` of the model, (H, W, 3) uint8, drawn once (the file and the asset's metadata
        show the same picture; drawing it takes about a second for 600 images)."""
        return top_view_by_video(self.reconstruction)

    def save(self, folder: Path) -> None:
        (folder / "model").mkdir()
        self.reconstruction.write(str(folder / "model"))
        self.reconstruction.export_PLY(str(folder / "points.ply"))
        write_parquet(folder / "sim3.parquet", self.sim3)
        write_png(folder / "top_view.png", self.top_view)
        write_json(folder / "meta.json", {"car": self.car})

    @classmethod
    def load(cls, folder: Path) -> MergedModel:
        return cls(car=json.loads((folder / "meta.json").read_text())["car"],
                   reconstruction=pycolmap.Reconstruction(str(folder / "model")),
                   sim3=pd.read_parquet(folder / "sim3.parquet"))
