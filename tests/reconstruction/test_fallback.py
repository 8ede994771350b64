"""The per-video SfM fallback (pipeline.reconstruction.fallback): a video whose first model keeps too few frames is
reconstructed again from other features, and the model that keeps more frames is the video's.

The first features are :func:`synthetic_arc_video`'s with the frame pairs of the last frames left unmatched (a
detector that found nothing there), so COLMAP registers only the first frames. The fallback's extractor gives the
same scene's keypoints with descriptors that identify each point, matched by the real mutual-nearest-neighbour
matcher; every model is COLMAP's, checked against the true arc."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import ARC_SIZE, synthetic_arc_video

from pipeline.alignment.matches_3d import VideoView
from pipeline.alignment.similarity import umeyama
from pipeline.reconstruction.fallback import Fallback, FallbackConfig, fallback_reason, reconstruct_with_fallback
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.matching import create_matcher
from pipeline.reconstruction.sfm import (
    ReconstructionError,
    SfmConfig,
    SfmModel,
    reconstruct_video,
    verification_trials,
)

FRAMES = 12
CONFIG = SfmConfig(num_threads=1, final_ba_loss_px=0)
POINT_DESCRIPTORS = np.random.default_rng(7).normal(size=(1500, 32))


class _ArcExtractor:
    """The fallback's extractor: the arc's keypoints of the frame an image stands for (its first pixel's value),
    with a descriptor per point, so that mutual nearest neighbours are the true correspondences; frames in
    ``blind`` get no keypoints."""

    name = "arc"
    descriptor_dim = 32

    def __init__(self, blind: set[int] | None = None) -> None:
        _, features, _, visible = synthetic_arc_video(FRAMES, noise_seed=4)
        # in another order than the first features' keypoints, as another detector's would be
        order = [np.random.default_rng(k).permutation(len(v)) for k, v in enumerate(visible)]
        self.keypoints = [f.keypoints[o] for f, o in zip(features, order, strict=True)]
        self.visible = [v[o] for v, o in zip(visible, order, strict=True)]
        self.blind = blind or set()
        self.calls = 0

    def extract(self, image: np.ndarray) -> Features:
        self.calls += 1
        k = int(image[0, 0, 0])
        if k in self.blind:
            return Features.empty(self.descriptor_dim, ARC_SIZE, self.name)
        desc = POINT_DESCRIPTORS[self.visible[k]]
        desc = (desc / np.linalg.norm(desc, axis=1, keepdims=True)).astype(np.float32)
        return Features(self.keypoints[k], desc, np.ones(len(desc), np.float32), ARC_SIZE, self.name)


def _fallback(blind: set[int] | None = None) -> Fallback:
    return Fallback(_ArcExtractor(blind), create_matcher("mnn", features="sift"), FallbackConfig("arc"))


def _video(unmatched_from: int) -> tuple[list[str], list[Features], dict, dict[str, np.ndarray]]:
    """The arc's first features, with no match for pairs that involve frames ``unmatched_from`` onwards."""
    names, feats, matches, _ = synthetic_arc_video(FRAMES)
    kept = {p: m for p, m in matches.items() if max(p) < unmatched_from}
    images = {n: np.full((4, 4, 3), k, np.uint8) for k, n in enumerate(names)}
    return names, feats, kept, images


def _rebuild(unmatched_from: int, fallback: Fallback, matches: dict | None = None) -> SfmModel:
    """:func:`reconstruct_with_fallback` of :func:`_video`, the fallback matching every pair of frames."""
    names, feats, first, images = _video(unmatched_from)
    every = [(i, j) for i in range(FRAMES) for j in range(i + 1, FRAMES)]
    return reconstruct_with_fallback("test/arc", names, feats, first if matches is None else matches, images, CONFIG,
                                     fallback, every)


def _assert_on_the_arc(model: SfmModel, names: list[str]) -> None:
    angles = np.deg2rad(-40.0 + 80 * np.arange(FRAMES) / (FRAMES - 1))
    truth = np.stack([5 * np.sin(angles), np.full(FRAMES, -0.5), -5 * np.cos(angles)], 1)
    by_name = {im.name: im.projection_center() for im in model.reconstruction.images.values() if im.has_pose}
    index = [i for i, n in enumerate(names) if n in by_name]
    centres = np.array([by_name[names[i]] for i in index])
    sim = umeyama(centres, truth[index])
    assert np.linalg.norm(sim.apply(centres) - truth[index], axis=1).max() < 0.05


@pytest.fixture(scope="module")
def rebuilt() -> tuple[SfmModel, Fallback, int]:
    """A model whose first features keep 7 of the 12 frames, rebuilt from the fallback's (shared by the tests that
    only read it); the fallback; how many frames it extracted."""
    fallback = _fallback()
    model = _rebuild(7, fallback)
    return model, fallback, fallback.extractor.calls


def test_a_model_keeping_too_few_frames_is_rebuilt_from_the_fallback_features(rebuilt: tuple) -> None:
    names, _, _, images = _video(unmatched_from=7)
    model, fallback, calls = rebuilt
    assert calls == FRAMES
    assert model.keypoints == "arc"
    assert model.reconstruction.num_reg_images() == FRAMES
    assert model.stats["fallback_tried"] == 1 and model.stats["fallback_kept"] == 1
    assert model.stats["first_registered"] == 7 and model.stats["fallback_registered"] == FRAMES
    _assert_on_the_arc(model, names)
    # the model's keypoints are the fallback's: each registered image holds all of them
    image = model.reconstruction.find_image_with_name(names[3])
    kp = fallback.extractor.extract(images[names[3]]).keypoints
    assert np.allclose([p.xy for p in image.points2D], kp)


def test_the_fallback_verifies_its_matches_with_its_own_backends_ransac_trials(monkeypatch: pytest.MonkeyPatch) -> None:
    """XFeat's matches are verified at 500 trials; the fallback (SIFT on weakly textured objects) keeps 2000."""
    import pipeline.reconstruction.fallback as fallback_module

    trials: list[int] = []

    def recording(*args: object, **kwargs: object) -> SfmModel:
        trials.append(args[5].ransac_max_trials)  # type: ignore[attr-defined]
        return reconstruct_video(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(fallback_module, "reconstruct_video", recording)
    names, feats, first, images = _video(7)
    every = [(i, j) for i in range(FRAMES) for j in range(i + 1, FRAMES)]
    reconstruct_with_fallback("test/arc", names, feats, first, images, replace(CONFIG, ransac_max_trials=500),
                              _fallback(), every)
    assert trials == [500, verification_trials("arc")] == [500, SfmConfig.ransac_max_trials]
    assert verification_trials("xfeat") == 500 and verification_trials("sift") == 2000


def test_a_model_keeping_enough_frames_never_extracts_the_fallback() -> None:
    fallback = _fallback()
    model = _rebuild(FRAMES, fallback)
    assert fallback.extractor.calls == 0 and model.keypoints == "" and model.stats["fallback_tried"] == 0
    assert model.reconstruction.num_reg_images() == FRAMES


def test_a_fallback_model_keeping_fewer_frames_leaves_the_first() -> None:
    names = _video(unmatched_from=8)[0]
    model = _rebuild(8, _fallback(blind=set(range(6, FRAMES))))
    assert model.keypoints == "" and model.stats["fallback_kept"] == 0
    assert model.stats["first_registered"] == 8 and model.stats["fallback_registered"] < 8
    assert model.reconstruction.num_reg_images() == 8
    _assert_on_the_arc(model, names)


def test_a_video_without_a_first_model_gets_the_fallback_one() -> None:
    names, _, matches, _ = _video(unmatched_from=FRAMES)
    too_few = {p: m[:10] for p, m in matches.items()}  # under SfmConfig.min_num_matches on every pair
    model = _rebuild(FRAMES, _fallback(), too_few)
    assert model.stats["first_registered"] == -1 and model.keypoints == "arc"
    assert model.reconstruction.num_reg_images() == FRAMES
    _assert_on_the_arc(model, names)


def test_a_video_neither_features_reconstruct_names_both_reasons() -> None:
    with pytest.raises(ReconstructionError, match=r"^test/arc: .*; with arc features: ") as error:
        _rebuild(2, _fallback(blind=set(range(2, FRAMES))))  # 2 of 12 frames: under SfmConfig.min_registered_fraction
    assert "\n" not in str(error.value)


def test_the_reason_names_the_kept_fraction() -> None:
    names, feats, matches, _ = _video(unmatched_from=FRAMES)
    full = reconstruct_video("test/arc", names, feats, matches, config=CONFIG)
    assert fallback_reason(full, None, FRAMES, FallbackConfig()) is None
    assert fallback_reason(full, None, 20, FallbackConfig()) == "12/20 frames kept (below 75%)"
    assert fallback_reason(None, ReconstructionError("x: no model"), FRAMES, FallbackConfig()).startswith("no model")


def test_the_asset_metadata_names_the_keypoints_and_both_models(rebuilt: tuple) -> None:
    """What the Dagster UI shows of a model the fallback rebuilt (assets.reconstruction._fallback_metadata)."""
    from assets.reconstruction import _fallback_metadata

    model = rebuilt[0]
    meta = _fallback_metadata(model, "xfeat")
    assert meta == {"keypoints": "arc", "fallback": "xfeat kept 7/12 frames; the fallback 12/12: fallback model kept"}
    first = _rebuild(FRAMES, _fallback())
    assert _fallback_metadata(first, "xfeat") == {"keypoints": "xfeat"}


def test_cross_video_keypoints_lift_through_the_fallback_models_own_keypoints(rebuilt: tuple) -> None:
    """A fallback model's points2D are its own features' keypoints, in their own order: the cross-video lift
    snaps to those (VideoView.sfm_keypoints), so a keypoint of other features takes its own point's track."""
    names, first, _, images = _video(unmatched_from=7)
    model, fallback, _ = rebuilt
    _, _, _, first_visible = synthetic_arc_video(FRAMES)
    view = VideoView("arc", names, list(images.values()), first, np.eye(FRAMES), model.reconstruction,
                     own_features=True)
    for i in (0, 5, 11):
        index = view.sfm_index(i, np.arange(len(first[i])))
        snapped = index >= 0
        assert snapped.mean() > 0.5
        same_point = fallback.extractor.visible[i][index[snapped]] == first_visible[i][snapped]
        assert same_point.mean() > 0.95  # (the first features' own index would hit the same point by chance only)
        points, ok = view.lift(i, first[i].keypoints, np.arange(len(first[i])), interpolate=False)
        tracked = np.array([model.reconstruction.points3D[p].xyz for p in _track_ids(model, names[i], index[snapped])])
        assert ok[snapped].all() and np.allclose(points[snapped], tracked)


def _track_ids(model: SfmModel, name: str, keypoints: np.ndarray) -> list[int]:
    image = model.reconstruction.find_image_with_name(name)
    return [image.points2D[int(k)].point3D_id for k in keypoints]


def test_a_fallback_model_cannot_meet_cross_video_matching_by_the_sfm_features(rebuilt: tuple) -> None:
    """Matching across videos with the SfM features would index fallback keypoints by XFeat ones: refused."""
    from types import SimpleNamespace

    from assets.alignment import _views

    names, first, _, images = _video(unmatched_from=7)
    model = rebuilt[0]
    frames = {"v": SimpleNamespace(names=names, images=list(images.values()))}
    descriptors = {"v": SimpleNamespace(descriptors=np.eye(FRAMES))}
    with pytest.raises(ValueError, match="v: its model was built from arc keypoints"):
        _views(frames, {"v": _Feats(first, "xfeat")}, descriptors, {"v": model}, {"v": _Feats([], "sift")})


class _Feats:
    def __init__(self, features: list[Features], backend: str) -> None:
        self.features, self.backend = features, backend

    def __len__(self) -> int:
        return len(self.features)


def test_the_sift_fallback_preset_builds_what_the_benchmark_measured() -> None:
    """SIFT at 4096 keypoints with a Lowe ratio of 0.8, on by default, off where the pairs match with the SfM
    features (resources.models)."""
    from dataclasses import replace

    from pipeline.settings import DEFAULTS
    from resources.models import build_resources

    fallback = Fallback.create(FallbackConfig("sift"))
    assert fallback is not None and fallback.extractor.name == "sift"
    assert fallback.extractor.max_keypoints == 4096 and fallback.matcher.ratio == 0.8
    assert Fallback.create(FallbackConfig("")) is None
    assert build_resources(DEFAULTS)["features"].fallback().features == "sift"
    assert build_resources(replace(DEFAULTS, alignment_features=""))["features"].fallback() is None


def test_a_crashing_fallback_keeps_the_first_model() -> None:
    """The fallback is an extra: an error inside it (here its extractor) leaves the first model, not a failure."""
    class _Broken(_ArcExtractor):
        def extract(self, image: np.ndarray) -> Features:
            raise RuntimeError("no SIFT today")

    fallback = Fallback(_Broken(), create_matcher("mnn", features="sift"), FallbackConfig("arc"))
    model = _rebuild(7, fallback)
    assert model.keypoints == "" and model.reconstruction.num_reg_images() == 7
    assert model.stats["fallback_tried"] == 1 and model.stats["fallback_registered"] == -1
