"""``howto3d export``: a car model's merged model (or one video's model) in files other tools open.

Image names are ``<video id>/<frame>`` with the user's own video id (the file or folder name in the
data root, not the sanitised partition key), and ``videos.csv`` maps each key to its id and file.
With ``--images`` the folder is also a COLMAP project: ``images/<video id>/<frame>.png`` (the stored
frames the model was reconstructed from, at the model's camera resolution) beside ``sparse/0/``, as the
COLMAP GUI and nerfstudio-style COLMAP loaders expect.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pandas as pd
import pycolmap

from pipeline.common.artifacts import write_png
from pipeline.common.data_root import VideoSource, sanitise_key, scan_data_root
from pipeline.common.store import FRAMES, MERGED_MODEL, SFM_MODEL, Store
from pipeline.settings import stored_settings


def _videos(store_root: str | Path, car_key: str) -> dict[str, VideoSource]:
    """The car's videos by key, from the data root the store records (empty when it is gone)."""
    settings = stored_settings(store_root)
    try:
        found = scan_data_root(settings.data_root, car=car_key) if settings is not None else []
    except FileNotFoundError:
        found = []
    return {v.video_key: v for v in found}


def export_model(store_root: str | Path, car: str, out: Path, images: bool = False,
                 video: str | None = None) -> dict[str, object]:
    """Write ``out/model/`` (COLMAP binary), ``points.ply``, ``videos.csv`` and for the merged model
    ``sim3.parquet``; with ``images``, ``out/images/`` and ``out/sparse/0/`` as well. Returns a summary."""
    store, car_key = Store(store_root), sanitise_key(car)
    known = _videos(store_root, car_key)
    if video is not None:
        video_key = sanitise_key(video)
        rec = pycolmap.Reconstruction(store.load(car_key, SFM_MODEL, video_key).reconstruction)
        for image in rec.images.values():
            image.name = f"{video_key}/{image.name}"
        sim3 = None
    else:
        merged = store.load(car_key, MERGED_MODEL)
        rec, sim3 = pycolmap.Reconstruction(merged.reconstruction), merged.sim3
    keys = sorted({image.name.split("/", 1)[0] for image in rec.images.values()})
    ids = {key: known[key].video_id if key in known else key for key in keys}
    for image in rec.images.values():
        key, frame = image.name.split("/", 1)
        image.name = f"{ids[key]}/{frame}"
    _write(rec, out / "model")
    rec.export_PLY(str(out / "points.ply"))
    if sim3 is not None:
        sim3.assign(video_id=sim3["video"].map(ids)).to_parquet(out / "sim3.parquet", index=False)
    images_of = Counter(image.name.split("/", 1)[0] for image in rec.images.values())
    table = pd.DataFrame([{"video_key": key, "video_id": ids[key],
                           "car_model": known[key].car_model if key in known else car,
                           "file": str(known[key].path) if key in known else "", "images": images_of[ids[key]]}
                          for key in keys])
    table.to_csv(out / "videos.csv", index=False)
    written = _write_images(store, car_key, rec, ids, out) if images else 0
    return {"images": rec.num_images(), "points3D": rec.num_points3D(), "videos": len(keys),
            "image_files": written, "table": table}


def _write(rec: pycolmap.Reconstruction, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rec.write(str(folder))


def _write_images(store: Store, car_key: str, rec: pycolmap.Reconstruction, ids: dict[str, str], out: Path) -> int:
    """``images/<video id>/<frame>.png`` for every image of the model, and ``sparse/0`` naming them."""
    by_id = {video_id: key for key, video_id in ids.items()}
    frames: dict[str, dict[str, object]] = {}
    for image in rec.images.values():
        video_id, frame = image.name.split("/", 1)
        if video_id not in frames:
            frames[video_id] = store.load(car_key, FRAMES, by_id[video_id]).by_name()
        # the stored frames are PNG: 000123 -> 000123.png, img7.jpg -> img7.png
        stem = Path(frame).stem if Path(frame).suffix.lower() in (".png", ".jpg", ".jpeg") else frame
        image.name = f"{video_id}/{stem}.png"
        write_png(out / "images" / image.name, frames[video_id][frame])
    _write(rec, out / "sparse" / "0")
    return rec.num_images()
