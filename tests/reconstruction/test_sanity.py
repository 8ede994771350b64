"""Model sanity check: a clean model passes; a planted misregistration and a weakly attached block are
found, whatever their reprojection error."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest
from conftest import synthetic_arc_video

from pipeline.evaluation.quality import model_gates
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.sanity import SanityConfig, apply_check, check_model, weak_block
from pipeline.reconstruction.sfm import SfmConfig, SfmModel, model_stats, reconstruct_video


@pytest.fixture(scope="module")
def video() -> tuple[list[str], list[Features], dict, pycolmap.Reconstruction]:
    names, feats, matches, _ = synthetic_arc_video()
    model = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1))
    assert model.reconstruction.num_reg_images() == len(names)
    return names, feats, matches, model.reconstruction


def test_clean_model_passes(video: tuple) -> None:
    names, feats, matches, rec = video
    check = check_model(rec, names, feats, matches)
    assert check.suspects == {} and check.split_off == []
    assert len(check.pairs) >= 30 and check.pairs["agrees"].all()
    assert check.pairs["rotation_error_deg"].max() < 1.0  # exact correspondences: the poses agree closely
    gates = model_gates(SfmModel("test/arc", rec, names, stats=model_stats(rec, len(names))))
    assert [(g.name, g.passed) for g in gates] == [("registered", True), ("sanity", True)]


def test_planted_misregistration_is_flagged(video: tuple) -> None:
    names, feats, matches, rec = video
    rec = pycolmap.Reconstruction(rec)
    image = rec.find_image_with_name(names[4])
    pose = image.cam_from_world()
    spin = pycolmap.Rotation3d(np.array([0.0, np.sin(np.deg2rad(4)), 0.0, np.cos(np.deg2rad(4))]))
    rec.frames[image.frame_id].set_cam_from_world(image.camera_id, pycolmap.Rigid3d(
        spin * pose.rotation, np.asarray(pose.translation) + np.array([0.6, 0.0, 0.0])))
    check = check_model(rec, names, feats, matches)
    assert list(check.suspects) == [names[4]], check.suspects
    assert "two-view geometries" in check.suspects[names[4]]
    apply_check(rec, check)
    assert rec.num_reg_images() == len(names) - 1 and rec.find_image_with_name(names[4]).has_pose is False
    # the asset check (same function) flags the model: WARN, naming the de-registered camera
    model = SfmModel("test/arc", rec, names, stats=model_stats(rec, len(names)), removed=check.suspects)
    registered, sanity = model_gates(model)
    assert registered.passed and not sanity.passed and sanity.severity == "WARN" and names[4] in sanity.description


def test_weakly_attached_block_is_split_off() -> None:
    import networkx as nx

    graph = nx.Graph()
    for block in (range(0, 6), range(6, 10)):
        for a in block:
            for b in block:
                if a < b:
                    graph.add_edge(f"{a:02d}", f"{b:02d}", weight=400)
    graph.add_edge("05", "06", weight=10)  # two blocks held together by 10 shared points
    block, ratio = weak_block(graph, SanityConfig())
    assert block == ["06", "07", "08", "09"] and ratio < 0.01
    graph["05"]["06"]["weight"] = 2000  # a well-connected sequence is left alone
    assert weak_block(graph, SanityConfig())[0] == []
