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
from pipeline.common.store import (
    FRAMES,
    LOCAL_FEATURES,
    SFM_REPORT,
    SIMILARITY_EDGE,
    UNPARTITIONED,
    Store,
    pair_key,
    split_pair,
)
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.local_features import Features, VideoFeatures
from resources.io_managers import StoreIOManager
from resources.models import (
    GlobalDescriptorResource,
    LocalFeaturesResource,
    MatcherResource,
    ReconstructionSettings,
)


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


def _frames(value: int) -> FrameSet:
    image = np.full((24, 32, 3), value, np.uint8)
    return FrameSet("car/v1", ["f0", "f1"], [0.0, 1.0], [image, image.copy()], [1.0, 1.0], [1.0, 1.0])


def test_store_io_manager_shares_decoded_frames_until_they_are_rewritten(tmp_path: Path) -> None:
    """The frames (read by five steps of a video's chain) and the local features (three) are decoded once per
    process, handed out read-only, and read again as soon as any writer (atomically) replaces them; other assets
    are read from disk every time."""
    io = StoreIOManager(store_root=str(tmp_path))
    key = ("car", FRAMES, "v1")
    io._write(key, _frames(10))
    first = io._read(key)
    assert io._read(key) is first and int(first.images[0][0, 0, 0]) == 10
    with pytest.raises(ValueError, match="read-only"):
        first.images[1][0, 0, 0] = 99  # a step writing into shared pictures would change the next step's input
    Store(tmp_path).save(_frames(20), "car", FRAMES, "v1")  # as another process re-materialising them would
    second = io._read(key)
    assert second is not first and int(second.images[0][0, 0, 0]) == 20
    features_key = ("car", LOCAL_FEATURES, "v1")  # read by the matching, the SfM and the training points
    rng = np.random.default_rng(0)
    io._write(features_key, VideoFeatures("car/v1", "xfeat", ["a"], [Features(
        rng.random((5, 2), dtype=np.float32), rng.random((5, 64), dtype=np.float32), np.ones(5, np.float32),
        (64, 48), "xfeat")]))
    features = io._read(features_key)
    assert io._read(features_key) is features
    with pytest.raises(ValueError, match="read-only"):
        features.features[0].keypoints[0, 0] = 1.0
    table_key = ("car", SFM_REPORT, UNPARTITIONED)
    io._write(table_key, ReportTable("sfm_report", pd.DataFrame({"video": ["v1"]})))
    assert io._read(table_key) is not io._read(table_key)


def test_colmap_takes_every_core_only_while_its_run_is_alone() -> None:
    settings = ReconstructionSettings(num_threads=1, alone_threads=-1)
    assert settings.sfm_config("xfeat", runs_in_progress=1).num_threads == -1
    assert settings.sfm_config("xfeat", runs_in_progress=2).num_threads == 1
    assert settings.sfm_config("xfeat").num_threads == 1  # unknown: the worker's share
    assert ReconstructionSettings(num_threads=1).sfm_config("xfeat", runs_in_progress=1).num_threads == 1  # e.g. Dask


def test_verification_trials_follow_the_sfm_features() -> None:
    assert ReconstructionSettings().sfm_config("xfeat").ransac_max_trials == 500
    assert ReconstructionSettings().sfm_config("sift").ransac_max_trials == 2000


def test_extractors_take_whole_frames_on_every_core_only_while_their_run_is_alone() -> None:
    features = LocalFeaturesResource(alone_frame_threads=-1)
    assert features.frame_threads(runs_in_progress=1) == -1
    assert features.frame_threads(runs_in_progress=2) == 1 and features.frame_threads(runs_in_progress=0) == 1
    assert LocalFeaturesResource().frame_threads(runs_in_progress=1) == 1  # e.g. Dask
    assert LocalFeaturesResource(alone_frame_threads=-1, device="cuda").frame_threads(runs_in_progress=1) == 1
    assert GlobalDescriptorResource(alone_frame_threads=2).frame_threads(runs_in_progress=1) == 2


def test_mnn_matching_takes_every_core_only_while_its_run_is_alone() -> None:
    matcher = MatcherResource(alone_threads=-1)
    assert matcher.pair_threads(runs_in_progress=1) == -1
    assert matcher.pair_threads(runs_in_progress=2) == 1 and matcher.pair_threads(runs_in_progress=0) == 1  # a share
    assert MatcherResource().pair_threads(runs_in_progress=1) == 1  # e.g. Dask
    assert MatcherResource(alone_threads=-1, device="cuda").pair_threads(runs_in_progress=1) == 1
    # a network's output depends on the threads: LightGlue keeps one per worker
    assert MatcherResource(name="lightglue", alone_threads=-1).pair_threads(runs_in_progress=1) == 1


def test_matcher_resource_matches_alone_as_in_a_share_and_restores_torchs_threads() -> None:
    """A lone run's matching (pairs on every core, one torch thread each) gives the matches of a worker's share (one
    pair at a time), and leaves torch's thread count as it found it once the matcher is built."""
    import torch

    from pipeline.reconstruction.matching import match_pairs

    rng = np.random.default_rng(4)
    desc = rng.normal(size=(5, 200, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=2, keepdims=True)
    feats = [Features(rng.uniform(0, 100, (200, 2)).astype(np.float32), d, np.ones(200, np.float32), (100, 100),
                      "xfeat") for d in desc]
    pairs = [(i, j) for i in range(5) for j in range(i + 1, 5)]
    matcher = MatcherResource(alone_threads=-1)
    matcher.matcher()  # building it caps torch at the worker's one thread (limit_torch_threads), as in a run
    capped = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        alone = matcher.match(feats, pairs, runs_in_progress=1)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(capped)
    share = match_pairs(feats, matcher.matcher(), pairs)
    assert list(alone) == list(share) == pairs
    for pair in pairs:
        np.testing.assert_array_equal(alone[pair], share[pair])
