"""`eval align` says, from the ground truth, whether a disconnected video truly shares views with another
video (co-visible true points) or has no true overlap (issue 14)."""

from __future__ import annotations

import numpy as np
import pycolmap

from pipeline.alignment.similarity import Sim3
from pipeline.evaluation.align import VideoTruth, true_overlap


def _truth(video: str, world: np.ndarray, seed: int) -> VideoTruth:
    """A model of the points ``world`` (metres) in a frame of its own: scaled, rotated and shifted, with the
    Sim(3) back to the world as its camera fit."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    to_world = Sim3(float(rng.uniform(0.5, 2.0)), q * np.sign(np.linalg.det(q)), rng.normal(size=3))
    rec = pycolmap.Reconstruction()
    for xyz in to_world.inverse().apply(world):
        rec.add_point3D(xyz, pycolmap.Track(), np.zeros(3, np.uint8))
    return VideoTruth(video, rec, None, {}, to_world)  # type: ignore[arg-type]


def test_shared_surface_counts_and_a_separate_one_does_not() -> None:
    rng = np.random.default_rng(0)
    bay = rng.uniform([0, 0, 0], [1.0, 0.6, 0.1], (3000, 3))
    truths = {
        "v01": _truth("v01", bay[:1500] + rng.normal(0, 0.002, (1500, 3)), 1),
        "v02": _truth("v02", bay[1000:2500] + rng.normal(0, 0.002, (1500, 3)), 2),  # shares a third with v01
        "v03": _truth("v03", bay[2500:] + np.array([3.0, 0, 0]), 3),  # another part of the car, 3 m away
    }
    result = true_overlap(truths, ["v01", "v02", "v03"])
    assert result["v01"]["overlap"] and result["v01"]["best"] == "v02" and result["v01"]["shared_points"] > 100
    assert result["v02"]["overlap"] and result["v02"]["best"] == "v01"
    assert not result["v03"]["overlap"] and result["v03"]["shared_points"] < 30, result["v03"]
    # a video with no model points overlaps nothing
    truths["v04"] = _truth("v04", np.zeros((0, 3)), 4)
    empty = true_overlap(truths, ["v04"])["v04"]
    assert not empty["overlap"] and empty["shared_points"] == 0
