"""``howto3d transfer``: annotations of a source video -> 3D -> target video's frames."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.alignment.keypoint_transfer import (
    draw_overlay,
    load_annotations,
    project_keypoints,
    transfer,
    triangulate_keypoints,
)
from pipeline.common.artifacts import write_json, write_png
from pipeline.common.data_root import sanitise_key
from pipeline.common.store import ALIGNMENT_GRAPH, FRAMES, SFM_MODEL, Store


def run_transfer(store: str, car: str, source: str, target: str, keypoints: Path, out: Path,
                 max_overlays: int = 6) -> int:
    car_key, src, tgt = sanitise_key(car), sanitise_key(source), sanitise_key(target)
    artifacts = Store(store)
    graph = artifacts.load(car_key, ALIGNMENT_GRAPH).graph
    sim = graph.sim_between(src, tgt)
    if sim is None:
        raise ValueError(f"{car}: videos {source} and {target} are not connected in the alignment graph "
                         f"(disconnected: {graph.disconnected})")
    src_model = artifacts.load(car_key, SFM_MODEL, src)
    tgt_model = artifacts.load(car_key, SFM_MODEL, tgt)
    points = triangulate_keypoints(src_model.reconstruction, load_annotations(keypoints))
    if not points:
        raise ValueError(f"{keypoints}: no keypoint is annotated in two or more registered frames of {source}")
    moved = transfer(points, sim)
    proj = project_keypoints(tgt_model.reconstruction, moved)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "keypoints_3d.json", {"car": car, "source": source, "target": target, "frame": "target model",
                                           "keypoints": {k: v.tolist() for k, v in moved.items()},
                                           "source_keypoints": {k: v.tolist() for k, v in points.items()}})
    proj.to_csv(out / "projections.csv", index=False)
    frames = artifacts.load(car_key, FRAMES, tgt)
    images = frames.by_name()
    visible = proj[proj["inside"]].groupby("frame").size().sort_values(ascending=False)
    for name in list(visible.index[:max_overlays]):
        write_png(out / f"overlay_{name}.png", draw_overlay(images[name], proj[proj["frame"] == name]))
    print(json.dumps({"keypoints": len(moved), "overlays": min(len(visible), max_overlays), "out": str(out)}))
    return 0
