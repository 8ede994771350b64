"""Refinement of an accepted edge by its matches' epipolar geometry (pipeline.alignment.edge_refinement, issue 10).

Two videos look at one box of points from two arcs; video B's model is the world under a known Sim(3). The
3D-3D matches carry what real lifts carry: exact pixels (0.5 px noise) but depths off by 2 % (standard deviation) along
each camera's ray (interpolated depths, short-baseline tracks). The 3D-3D fit (RANSAC + Umeyama) then turns
and scales the edge; the refinement, which weighs the pixels, must bring it much closer to the truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pycolmap
import pytest
from scipy.spatial.transform import Rotation

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.edge_refinement import FramePoses, RefinementConfig, refine_edge, refine_similarity, sampson_px
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import Sim3, estimate_similarity
from pipeline.common.geometry import rotation_angle_deg
from synthetic.camera import look_at

SIZE, FOCAL = (640, 480), 500.0
TRUTH = Sim3(1.7, pycolmap.Rotation3d(np.array([0.3, -0.2, 0.5])).matrix(), np.array([2.0, -1.0, 0.5]))


def _model(angles: np.ndarray, world_to_model: Sim3) -> tuple[pycolmap.Reconstruction, list[np.ndarray]]:
    """A model whose frame is ``world_to_model`` of the world, one registered image per angle; returns the
    model and each image's world-to-camera ``(3, 4)`` pose."""
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", FOCAL, *SIZE)
    cam.params = [FOCAL, FOCAL, SIZE[0] / 2, SIZE[1] / 2]
    rec.add_camera_with_trivial_rig(cam)
    poses = []
    inv = world_to_model.inverse()
    for k, deg in enumerate(angles):
        a = np.deg2rad(deg)
        pose = look_at(np.array([5 * np.sin(a), -0.5, -5 * np.cos(a)]), np.zeros(3), up=np.array([0, 1.0, 0]))
        poses.append(pose)
        # x_cam = R x_world + t = R (inv(x_model)) + t: a similarity; the camera frame is scaled with the model
        r_m = pose[:, :3] @ inv.rotation
        t_m = world_to_model.scale * (pose[:, :3] @ inv.translation + pose[:, 3])
        image = pycolmap.Image(name=f"{k:03d}", camera_id=1, image_id=k + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(r_m), t_m))
    return rec, poses


def _project(pose: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cam = world @ pose[:, :3].T + pose[:, 3]
    return FOCAL * cam[:, :2] / cam[:, 2:] + np.array(SIZE) / 2, cam[:, 2]


def _noisy_depth(pose: np.ndarray, world: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """World points moved along the camera's ray by a relative depth error of ``sigma``."""
    centre = -pose[:, :3].T @ pose[:, 3]
    return centre + (world - centre) * (1 + rng.normal(0, sigma, (len(world), 1)))


@pytest.fixture(scope="module")
def scene() -> tuple[Matches3D, pycolmap.Reconstruction, pycolmap.Reconstruction]:
    rng = np.random.default_rng(0)
    world = rng.uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 0.5], (1500, 3))
    rec_a, poses_a = _model(np.linspace(-40, 0, 6), Sim3.identity())
    rec_b, poses_b = _model(np.linspace(10, 50, 6), TRUTH)
    rows = []
    for i in range(6):
        for j in range(6):
            if abs(i - j) > 1:
                continue
            pick = rng.choice(len(world), 120, replace=False)
            xa, za = _project(poses_a[i], world[pick])
            xb, zb = _project(poses_b[j], world[pick])
            inside = (za > 0) & (zb > 0) & (xa > 0).all(1) & (xa < SIZE).all(1) & (xb > 0).all(1) & (xb < SIZE).all(1)
            pick, xa, xb = pick[inside], xa[inside], xb[inside]
            pa = _noisy_depth(poses_a[i], world[pick], 0.02, rng)
            pb = TRUTH.apply(_noisy_depth(poses_b[j], world[pick], 0.02, rng))
            noise = rng.normal(0, 0.5, (2, len(pick), 2))
            rows.append(pd.DataFrame({"frame_a": f"{i:03d}", "frame_b": f"{j:03d}",
                                      "xa": xa[:, 0] + noise[0, :, 0], "ya": xa[:, 1] + noise[0, :, 1],
                                      "xb": xb[:, 0] + noise[1, :, 0], "yb": xb[:, 1] + noise[1, :, 1],
                                      "Xa": pa[:, 0], "Ya": pa[:, 1], "Za": pa[:, 2],
                                      "Xb": pb[:, 0], "Yb": pb[:, 1], "Zb": pb[:, 2]}))
    table = pd.concat(rows, ignore_index=True)
    return Matches3D("a~b", table, table.groupby(["frame_a", "frame_b"]).size().rename("matches_3d").reset_index()), \
        rec_a, rec_b


def _error(sim: Sim3) -> tuple[float, float, float]:
    """Rotation (deg), relative scale and the median displacement of the box's corners against the truth."""
    corners = np.array([[x, y, z] for x in (-1.5, 1.5) for y in (-1, 1) for z in (-0.5, 0.5)])
    shift = np.linalg.norm(sim.apply(corners) - TRUTH.apply(corners), axis=1)
    turn = rotation_angle_deg(sim.rotation @ TRUTH.rotation.T)
    return turn, abs(sim.scale / TRUTH.scale - 1), float(np.median(shift))


def test_the_refinement_brings_a_depth_noisy_edge_to_the_truth(scene: tuple) -> None:
    matches, rec_a, rec_b = scene
    assert np.median(np.abs(sampson_px_of(matches, TRUTH, rec_a, rec_b))) < 0.6  # the truth: pixel noise only
    edge = estimate_similarity(matches, "a", "b", 6.0 * TRUTH.scale, AlignmentConfig())
    assert edge.accepted, edge.reason
    before = _error(edge.sim)
    refined = refine_edge(dataclasses.replace(edge, stats=dict(edge.stats)), matches, rec_a, rec_b)
    after = _error(refined.sim)
    stats = refined.stats
    assert stats["refine_used"] == 1 and stats["refine_matches"] > 0.8 * len(matches.table), stats
    assert stats["refine_sampson_px_after"] < stats["refine_sampson_px_before"], stats
    assert after[0] < 0.3 * before[0], (before, after)  # the RANSAC fit's rotation error: 0.84 degrees
    assert after[2] < 0.5 * before[2], (before, after)  # the box's corners: 4.2 cm from the truth
    assert after[1] < 0.003, after


def sampson_px_of(matches: Matches3D, sim: Sim3, rec_a: pycolmap.Reconstruction,
                  rec_b: pycolmap.Reconstruction) -> np.ndarray:
    t = matches.table
    return sampson_px(sim, FramePoses(rec_a, t["frame_a"].to_numpy(), t[["xa", "ya"]].to_numpy(float)),
                      FramePoses(rec_b, t["frame_b"].to_numpy(), t[["xb", "yb"]].to_numpy(float)))


def test_no_refinement_without_enough_matches_or_of_a_rejected_edge(scene: tuple) -> None:
    matches, rec_a, rec_b = scene
    few = Matches3D(matches.pair, matches.table.head(10), matches.per_frame_pair)
    sim, figures = refine_similarity(few, TRUTH, rec_a, rec_b)
    assert sim is TRUTH and figures == {"refine_matches": 0, "refine_used": 0}
    # a Sim(3) whose epipolar geometry no match satisfies within the gate is left alone
    far = Sim3(TRUTH.scale, Rotation.from_rotvec([0, 0.5, 0]).as_matrix() @ TRUTH.rotation, TRUTH.translation + 3.0)
    sim, figures = refine_similarity(matches, far, rec_a, rec_b, RefinementConfig(gate_px=1.0))
    assert sim is far and figures["refine_used"] == 0 and figures["refine_matches"] < 15, figures
    edge = estimate_similarity(Matches3D(matches.pair, matches.table.head(0), matches.per_frame_pair), "a", "b",
                               10.0, AlignmentConfig())
    assert refine_edge(edge, matches, rec_a, rec_b) is edge and edge.sim is None
