"""``howto3d view --save``: the recording of a finished tiny run holds the expected entities."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from howto3d.cli import main
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import MERGED_MODEL, Store
from pipeline.settings import Settings


def test_view_saves_cameras_points_graph_and_grounded_steps(tiny_run: Settings, tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="the viewer needs rerun-sdk (pip install -e '.[viewer]')")
    from howto3d.view import recorded_entities

    video = scan_data_root(tiny_run.data_root)[0]
    guide = tmp_path / "guide.json"
    guide.write_text(json.dumps({"steps": [{"step": 1, "text": "check the oil", "point": [0.1, 0.2, 0.3]},
                                           {"step": 2, "text": "unknown part", "point": None}]}))
    out = tmp_path / "view.rrd"
    assert main(["view", "--store", tiny_run.store_root, "--car", video.car_model, "--save", str(out),
                 "--ground", "remove the air filter", "--guide", str(guide)]) == 0
    entities = recorded_entities(out)
    merged = Store(tiny_run.store_root).load(video.car_key, MERGED_MODEL).reconstruction
    cameras = {f"/world/videos/{im.name}" for im in merged.images.values()}
    assert cameras and cameras <= set(entities)
    for path in cameras:
        assert {"Transform3D", "Pinhole", "Image"} <= entities[path], (path, entities[path])
    assert "Points3D" in entities["/world/points"]
    assert {"/world/ground/0", "/world/ground/1", "/world/ground/0/top_voxels"} <= set(entities)
    assert "/world/ground/2" not in entities  # the guide's step without a point is not drawn
    assert "Boxes3D" in entities["/world/ground/0/top_voxels"]
