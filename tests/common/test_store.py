"""The store API: layout, load/save by (car, asset, partition), and artifacts written before the layout by
paper stage (manifests naming the old ``module:Class``) still loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.alignment.global_descriptors import GlobalDescriptors
from pipeline.alignment.similarity import Sim3, SimilarityEdge
from pipeline.common.artifacts import LEGACY_TYPES, MANIFEST, artifact_type
from pipeline.common.report import ReportTable
from pipeline.common.store import SFM_REPORT, SIMILARITY_EDGE, UNPARTITIONED, Store, pair_key, split_pair


def _make_legacy(folder: Path) -> None:
    """Rewrite a manifest as the previous layout wrote it (e.g. ``pipeline.video_alignment:SimilarityEdge``)."""
    old_names = {new: old for old, new in LEGACY_TYPES.items()}
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["type"] = old_names[manifest["type"]]
    (folder / MANIFEST).write_text(json.dumps(manifest))


def test_layout_and_round_trip(tmp_path: Path) -> None:
    store = Store(tmp_path)
    assert store.folder("car", SFM_REPORT) == tmp_path / "artifacts" / "car" / SFM_REPORT / UNPARTITIONED
    assert store.dagster_home == tmp_path / ".dagster"
    assert pair_key("b", "a") == "a~b" and split_pair("a~b") == ("a", "b")
    assert not store.has("car", SFM_REPORT) and store.load_if_present("car", SFM_REPORT) is None
    with pytest.raises(FileNotFoundError, match=r"car/sfm_report.*howto3d run"):
        store.load("car", SFM_REPORT)
    table = ReportTable("sfm_report", pd.DataFrame({"video": ["v1"], "registered": [12]}))
    store.save(table, "car", SFM_REPORT)
    loaded = store.load("car", SFM_REPORT)
    assert isinstance(loaded, ReportTable) and loaded.table.equals(table.table)


def test_every_legacy_type_resolves_to_a_loadable_class() -> None:
    for old, new in LEGACY_TYPES.items():
        cls = artifact_type(old)
        assert cls is artifact_type(new), old
        assert callable(getattr(cls, "load", None)), old


def test_artifacts_with_old_manifests_load(tmp_path: Path) -> None:
    store = Store(tmp_path)
    sim = Sim3(2.0, np.eye(3), np.array([1.0, 2.0, 3.0]))
    edge = SimilarityEdge("a", "b", True, "accepted", 120, 80, 0.66, 0.01, sim, {"inlier_spread": 0.3})
    desc = GlobalDescriptors("a", "gem_xfeat", ["000001", "000002"], np.eye(2, 4, dtype=np.float32))
    store.save(edge, "car", SIMILARITY_EDGE, "a~b")
    store.save(desc, "car", "global_descriptors", "a")
    for folder in (store.folder("car", SIMILARITY_EDGE, "a~b"), store.folder("car", "global_descriptors", "a")):
        _make_legacy(folder)
        assert json.loads((folder / MANIFEST).read_text())["type"].startswith("pipeline.video_alignment:")
    back = store.load("car", SIMILARITY_EDGE, "a~b")
    assert back.accepted and back.num_inliers == 80 and np.allclose(back.sim.apply(np.zeros((1, 3))), [[1, 2, 3]])
    loaded = store.load("car", "global_descriptors", "a")
    assert loaded.names == desc.names and np.array_equal(loaded.descriptors, desc.descriptors)
