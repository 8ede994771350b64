"""Per-video SfM: a video whose mapping yields no usable model is verified and mapped again at the next COLMAP
seeds, and a video that fails at every seed fails with one error naming it; the kept model's final robust bundle
adjustment resists wrong observations a squared loss follows.

COLMAP's own failure on a knife-edge video depends on the seed and the threads (docs/benchmarks.md, "A failed
mapping retried at other seeds"), so the first attempts' failure is planted by wrapping the mapper or the sanity
check; every model kept is COLMAP's, checked against the truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
import pytest
from conftest import synthetic_arc_video

from pipeline.alignment.similarity import umeyama
from pipeline.reconstruction import sfm
from pipeline.reconstruction.sfm import ReconstructionError, SfmConfig, SfmModel, reconstruct_video, refine_model


def _arc_centres(n: int) -> np.ndarray:
    """The true camera centres of :func:`synthetic_arc_video` (radius 5, 80 degrees from -40)."""
    angles = np.deg2rad(-40.0 + 80 * np.arange(n) / (n - 1))
    return np.stack([5 * np.sin(angles), np.full(n, -0.5), -5 * np.cos(angles)], 1)


def _seeds_used(monkeypatch: pytest.MonkeyPatch, mapper_failures: int = 0) -> dict[str, list[int]]:
    """Record the seeds verification and mapping ran with; the first ``mapper_failures`` mappings build no model."""
    seeds: dict[str, list[int]] = {"verification": [], "mapping": []}
    real_mapper, real_options = sfm.run_mapper, sfm._verification_options

    def mapper(db_path: Path, image_dir: Path, out_dir: Path, config: SfmConfig,
               num_frames: int) -> dict[int, pycolmap.Reconstruction]:
        seeds["mapping"].append(config.random_seed)
        failed = len(seeds["mapping"]) <= mapper_failures
        return {} if failed else real_mapper(db_path, image_dir, out_dir, config, num_frames)

    def options(config: SfmConfig) -> Any:
        opts = real_options(config)
        seeds["verification"].append(opts.ransac.random_seed)
        return opts

    monkeypatch.setattr(sfm, "run_mapper", mapper)
    monkeypatch.setattr(sfm, "_verification_options", options)
    return seeds


def _assert_true_arc(model: SfmModel, names: list[str]) -> None:
    """Every frame registered, the camera centres on the true arc (a similarity, within 1 % of its radius)."""
    assert model.reconstruction.num_reg_images() == len(names)
    by_name = {im.name: im.projection_center() for im in model.reconstruction.images.values()}
    centres = np.array([by_name[n] for n in names])
    sim = umeyama(centres, _arc_centres(len(names)))
    assert np.linalg.norm(sim.apply(centres) - _arc_centres(len(names)), axis=1).max() < 0.05


def test_a_failed_mapping_is_verified_and_mapped_again_at_the_next_seed(monkeypatch: pytest.MonkeyPatch) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    seeds = _seeds_used(monkeypatch, mapper_failures=1)
    said: list[str] = []
    model = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1, random_seed=5),
                              progress=said.append)
    assert seeds == {"verification": [5, 6], "mapping": [5, 6]}  # a fresh verification, not the first database
    assert model.stats["mapper_attempts"] == 2
    assert any("could not initialise" in m and "verifying and mapping again at seed 6" in m for m in said), said
    _assert_true_arc(model, names)


def test_a_model_the_sanity_check_rejects_is_tried_again(monkeypatch: pytest.MonkeyPatch) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    seeds = _seeds_used(monkeypatch)
    real_sane, calls = sfm._sane, []

    def sane(model: SfmModel, *args: Any) -> SfmModel:
        calls.append(model.stats["registered"])
        if len(calls) == 1:
            raise ReconstructionError("test/arc: after the sanity check only 1/10 frames remain registered")
        return real_sane(model, *args)

    monkeypatch.setattr(sfm, "_sane", sane)
    model = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1))
    assert calls == [10, 10] and seeds["mapping"] == [0, 1] and model.stats["mapper_attempts"] == 2
    _assert_true_arc(model, names)


@pytest.mark.parametrize(("attempts", "suffix", "seeds"), [
    (3, r" \(the last of 3 attempts, COLMAP seeds 2-4\)", [2, 3, 4]),  # every attempt fails: one error, its seeds
    (1, "", [2]),  # one attempt: COLMAP's own reason only, no retry
])
def test_a_video_failing_at_every_attempt_names_it_and_the_seeds(monkeypatch: pytest.MonkeyPatch, attempts: int,
                                                                   suffix: str, seeds: list[int]) -> None:
    names, feats, matches, _ = synthetic_arc_video()
    used = _seeds_used(monkeypatch, mapper_failures=99)
    reason = r"^test/arc: COLMAP could not initialise a model from 10 frames \(too little parallax or too few verified"
    with pytest.raises(ReconstructionError, match=reason + r" matches\)" + suffix + "$"):
        reconstruct_video("test/arc", names, feats, matches,
                          config=SfmConfig(num_threads=1, random_seed=2, mapper_attempts=attempts))
    assert used == {"verification": seeds, "mapping": seeds}


def _model_with_wrong_observations(seed: int) -> tuple[pycolmap.Reconstruction, dict[str, np.ndarray]]:
    """pycolmap's synthetic scene (2 cameras, 12 frames each, 300 points in tracks of 2-4) at its true poses and
    points, with 0.5 px of noise on every observation and a quarter of them moved 3.5 px (wrong, yet inside COLMAP's
    4 px filter); and the true camera centres by image name."""
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_frames_per_rig, options.num_points3D, options.track_length = 12, 300, 4
    options.camera_width, options.camera_height = 640, 480
    rec = pycolmap.synthesize_dataset(options)
    truth = {im.name: np.array(im.projection_center()) for im in rec.images.values()}
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = 0.5
    pycolmap.synthesize_noise(noise, rec)
    rng = np.random.default_rng(seed)
    for image in rec.images.values():
        for point in image.points2D:
            if point.has_point3D() and rng.random() < 0.25:
                angle = rng.uniform(0, 2 * np.pi)
                point.xy = point.xy + 3.5 * np.array([np.cos(angle), np.sin(angle)])
    return rec, truth


def _centre_error(rec: pycolmap.Reconstruction, truth: dict[str, np.ndarray]) -> float:
    names = sorted(truth)
    centres = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    true = np.array([truth[n] for n in names])
    return float(np.median(np.linalg.norm(umeyama(centres, true).apply(centres) - true, axis=1)))


def test_the_final_robust_adjustment_resists_wrong_observations() -> None:
    ratios = []
    for seed in (0, 1, 2, 3, 5, 6, 7):
        rec, truth = _model_with_wrong_observations(seed)
        squared, _ = refine_model(rec, replace(SfmConfig(num_threads=1), final_ba_loss_px=1e6))  # Cauchy ~ squared
        robust, stats = refine_model(rec, SfmConfig(num_threads=1))
        ratios.append(_centre_error(robust, truth) / _centre_error(squared, truth))
        assert _centre_error(rec, truth) < 1e-9  # the input model is left as it was (a copy is adjusted)
        assert stats["final_ba_applied"] == 1 and stats["final_ba_filtered_observations"] > 0
    # measured: 0.23-0.87 (median 0.61) of the squared loss's median centre error, better at every seed
    assert max(ratios) < 1.0 and np.median(ratios) < 0.75, ratios


def test_a_model_the_final_adjustment_cannot_use_is_kept_as_it_was(monkeypatch: pytest.MonkeyPatch) -> None:
    rec, _ = _model_with_wrong_observations(0)
    monkeypatch.setattr(sfm, "robust_bundle_adjustment", lambda *args: False)  # Ceres: no usable solution
    kept, stats = refine_model(rec, SfmConfig(num_threads=1))
    assert kept is rec and stats["final_ba_applied"] == 0 and stats["final_ba_filtered_observations"] == 0
    monkeypatch.undo()
    for point_id in list(rec.point3D_ids()):  # nothing left to adjust
        rec.delete_point3D(point_id)
    kept, stats = refine_model(rec, SfmConfig(num_threads=1))
    assert kept is rec and stats["final_ba_applied"] == 0 and stats["points3D"] == 0


def test_reconstruct_video_records_the_final_adjustment() -> None:
    names, feats, matches, _ = synthetic_arc_video()
    model = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1))
    off = reconstruct_video("test/arc", names, feats, matches, config=SfmConfig(num_threads=1, final_ba_loss_px=0))
    assert model.stats["final_ba_applied"] == 1 and "final_ba_applied" not in off.stats
    # the same mapping (one thread, one seed), then the adjustment: the model returned is the adjusted one
    assert model.stats["final_ba_reprojection_before_px"] == pytest.approx(off.stats["mean_reprojection_error_px"])
    assert model.stats["mean_reprojection_error_px"] < off.stats["mean_reprojection_error_px"]
    assert model.stats["points3D"] == model.reconstruction.num_points3D()
    _assert_true_arc(model, names)


#: The final adjustment's OPENCV upgrade, the default's (asked for explicitly: these tests are about the upgrade).
OPENCV = {"final_ba_camera_model": "OPENCV", "final_ba_upgrade_min_frames": 10}


def _lens_with_tangential_distortion(seed: int, focal_y: float = 1272.0) -> tuple[pycolmap.Reconstruction,
                                                                                 dict[str, np.ndarray]]:
    """pycolmap's synthetic scene seen through an OPENCV lens (focal lengths 1280 and ``focal_y``, a radial and two
    tangential terms; 0.5 px of noise), its cameras then given to the adjustment as the mapper's SIMPLE_RADIAL
    approximation (mean focal length, the first radial term), poses and points true; and the true camera centres by
    name."""
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_frames_per_rig, options.num_points3D, options.track_length = 12, 1000, 6
    options.camera_width, options.camera_height = 1024, 768
    options.camera_model_id = pycolmap.CameraModelId.OPENCV
    options.camera_params = [1280.0, focal_y, 512.0, 384.0, 0.05, 0.0, 0.004, -0.003]
    rec = pycolmap.synthesize_dataset(options)
    truth = {im.name: np.array(im.projection_center()) for im in rec.images.values()}
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = 0.5
    pycolmap.synthesize_noise(noise, rec)
    for camera_id, camera in list(rec.cameras.items()):
        fx, fy, cx, cy, k1 = camera.params[:5]
        rec.cameras[camera_id] = pycolmap.Camera(model="SIMPLE_RADIAL", width=camera.width, height=camera.height,
                                                 params=[(fx + fy) / 2, cx, cy, k1], camera_id=camera_id)
    return rec, truth


def test_an_upgraded_camera_projects_as_before_and_a_lens_it_cannot_nest_is_refused() -> None:
    camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[500.0, 321.0, 239.0, 0.02])
    pixels = np.array([[3.0, 5.0], [630.0, 470.0], [321.0, 239.0], [100.0, 400.0]])
    for model in ("RADIAL", "OPENCV", "FULL_OPENCV"):
        upgraded = sfm.upgraded_camera(camera, model)
        assert upgraded.model.name == model and upgraded.camera_id == camera.camera_id
        np.testing.assert_allclose(upgraded.cam_from_img(pixels), camera.cam_from_img(pixels), atol=1e-12)
    for source, target in (("OPENCV", "RADIAL"), ("RADIAL", "SIMPLE_RADIAL"), ("SIMPLE_RADIAL", "FISHEYE")):
        lens = pycolmap.Camera.create_from_model_name(1, source, 500.0, 640, 480)
        with pytest.raises(ValueError, match=f"cannot upgrade camera model {source} to {target}"):
            sfm.upgraded_camera(lens, target)


def test_the_final_adjustment_on_an_upgraded_camera_fits_the_lens_the_mapper_could_not() -> None:
    for seed in (0, 1, 2):
        rec, truth = _lens_with_tangential_distortion(seed)
        kept, _ = refine_model(rec, SfmConfig(num_threads=1, final_ba_camera_model=""))
        upgraded, stats = refine_model(rec, SfmConfig(num_threads=1, **OPENCV))
        assert {c.model.name for c in rec.cameras.values()} == {"SIMPLE_RADIAL"}  # the input is left as it was
        assert {c.model.name for c in upgraded.cameras.values()} == {"OPENCV"}
        assert stats["final_ba_applied"] == stats["final_ba_upgraded"] == 1
        # measured: 0.519-0.525 px against 0.70-0.72 px, and 0.28-0.41x the SIMPLE_RADIAL adjustment's centre error
        assert stats["mean_reprojection_error_px"] < 0.6 < 0.68 < kept.compute_mean_reprojection_error()
        assert _centre_error(upgraded, truth) < 0.5 * _centre_error(kept, truth)


def test_an_upgraded_adjustment_with_implausible_intrinsics_falls_back_to_the_cameras_own_model() -> None:
    # focal lengths 3 % apart (no real sensor's pixels are that far from square): over the 1 % bound
    rec, _ = _lens_with_tangential_distortion(1, focal_y=1240.0)
    kept, _ = refine_model(rec, SfmConfig(num_threads=1, final_ba_camera_model=""))
    fallen_back, stats = refine_model(rec, SfmConfig(num_threads=1, **OPENCV))
    assert stats["final_ba_applied"] == 1 and stats["final_ba_upgraded"] == 0
    assert {c.model.name for c in fallen_back.cameras.values()} == {"SIMPLE_RADIAL"}
    assert stats["mean_reprojection_error_px"] == pytest.approx(kept.compute_mean_reprojection_error())
    looser = SfmConfig(num_threads=1, **OPENCV, final_ba_max_focal_spread=0.05)
    _, loose = refine_model(rec, looser)
    assert loose["final_ba_upgraded"] == 1  # the same lens within a looser bound
    rec, _ = _lens_with_tangential_distortion(0, focal_y=1240.0)  # and COLMAP's own bound: here k2 ends above 1
    _, loose = refine_model(rec, looser)
    assert loose["final_ba_upgraded"] == 0 and loose["final_ba_applied"] == 1


def test_the_asset_metadata_names_the_kept_camera_model() -> None:
    """What the Dagster UI shows of the final adjustment (assets.reconstruction._final_adjustment_metadata)."""
    from assets.reconstruction import _final_adjustment_metadata

    def shown(config: SfmConfig, focal_y: float = 1272.0) -> dict[str, object]:
        rec, _ = _lens_with_tangential_distortion(1, focal_y)
        kept, stats = refine_model(rec, config)
        return _final_adjustment_metadata(SfmModel("test/lens", kept, sorted(im.name for im in kept.images.values()),
                                                   stats))

    upgrade = SfmConfig(num_threads=1, **OPENCV)
    assert shown(upgrade)["camera_model"] == "OPENCV"
    assert shown(SfmConfig(num_threads=1))["camera_model"] == "OPENCV"  # the default, in 10 frames or more
    assert shown(SfmConfig(num_threads=1, final_ba_camera_model=""))["camera_model"] == "SIMPLE_RADIAL"  # the mapper's
    short = SfmConfig(num_threads=1, **{**OPENCV, "final_ba_upgrade_min_frames": 25})  # the scene has 24 frames
    assert shown(short)["camera_model"] == "SIMPLE_RADIAL (too few frames for the upgraded camera)"
    fallen_back = shown(upgrade, focal_y=1240.0)
    assert fallen_back["camera_model"] == "SIMPLE_RADIAL (the upgraded camera's adjustment ended implausible or failed)"
    assert fallen_back["final_ba_applied"] is True


def test_the_top_view_is_drawn_once_for_the_file_and_again_for_another_reconstruction(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The stored top_view.png is the picture the asset's metadata shows, drawn once; a model given another
    reconstruction (as the final adjustment does) is drawn again."""
    from pipeline.common.artifacts import read_png

    drawn: list[pycolmap.Reconstruction] = []
    real = sfm.draw_top_view

    def counting(rec: pycolmap.Reconstruction) -> np.ndarray:
        drawn.append(rec)
        return real(rec)

    monkeypatch.setattr(sfm, "draw_top_view", counting)
    rec, _ = _lens_with_tangential_distortion(0)
    model = SfmModel("test/lens", rec, sorted(im.name for im in rec.images.values()))
    shown = model.top_view()
    model.save(tmp_path)
    assert drawn == [rec]
    assert np.array_equal(read_png(tmp_path / "top_view.png"), shown)
    assert shown.ndim == 3 and shown.shape[2] == 3 and shown.std() > 0  # a picture, not a blank
    model.reconstruction = pycolmap.Reconstruction(rec)
    model.top_view()
    assert len(drawn) == 2 and drawn[1] is model.reconstruction
