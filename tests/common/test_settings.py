"""One settings object: defaults come from the stage configs, every field is validated on construction,
the code location reads one HOWTO3D_<FIELD> variable per field, and the CLI refuses bad values at once."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.alignment.config import AlignmentConfig
from pipeline.common.store import (
    ALIGNMENT_FEATURES,
    FEATURE_MATCHES,
    FRAMES,
    GLOBAL_DESCRIPTORS,
    LOCAL_FEATURES,
    MATCHES_3D,
    SFM_MODEL,
)
from pipeline.reconstruction.frames import FrameSamplingConfig
from pipeline.reconstruction.local_features import create_extractor
from pipeline.settings import (
    ARTIFACT_FIELDS,
    DEFAULTS,
    PRESETS,
    SETTINGS_FILE,
    Settings,
    record_settings,
    recorded_settings,
    resolve_settings,
    stored_settings,
)
from resources.models import (
    AlignmentSettings,
    ReconstructionSettings,
    alignment_tags,
    build_resources,
    sfm_fallback,
    stamp_tags,
)


def test_defaults_are_the_stage_defaults() -> None:
    s = Settings("data", "store")
    assert s.num_frames == FrameSamplingConfig.num_frames and s.sampling == FrameSamplingConfig.strategy
    assert s.match_mode == AlignmentConfig.match_mode and s.num_frame_pairs == AlignmentConfig.num_frame_pairs
    assert ReconstructionSettings().num_frames == s.num_frames and AlignmentSettings().match_mode == s.match_mode
    assert alignment_tags(s) == ("", "")  # defaults leave the pairs' fingerprints as they were
    assert set(build_resources(s)) >= {"io_manager", "features", "settings", "alignment", "grounding_settings"}


@pytest.mark.parametrize(("field", "value", "message"), [
    ("features", "bogus", "features: unknown value 'bogus'; valid: aliked, disk, sift, xfeat"),
    ("dense_flow", "bogus", "dense_flow: unknown value 'bogus'; valid:"),
    ("match_mode", "nearest", "match_mode: unknown value 'nearest'; valid: combined, local, flow, verified"),
    ("num_frames", 0, "num_frames: 0 is too small; must be at least 2"),
    ("grounding_backends", ("centre", "eyes"), "grounding_backends: unknown value 'eyes'"),
])
def test_bad_values_name_the_field_and_the_valid_ones(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        Settings("data", "store", **{field: value})


def test_every_field_has_an_environment_variable() -> None:
    env = {"HOWTO3D_DATA": "/d", "HOWTO3D_STORE": "/s", "HOWTO3D_FEATURES": "sift", "HOWTO3D_NUM_FRAMES": "12",
           "HOWTO3D_FREEZE_ENCODER": "true", "HOWTO3D_GROUNDING_BACKENDS": "centre,hands", "HOWTO3D_WORKERS": "3"}
    s = Settings.from_env(env)
    assert (s.data_root, s.store_root, s.features, s.num_frames) == ("/d", "/s", "sift", 12)
    assert s.freeze_encoder is True and s.grounding_backends == ("centre", "hands") and s.workers == 3
    untouched = Settings.from_env({})
    changed = [f.name for f in fields(Settings) if getattr(s, f.name) != getattr(untouched, f.name)]
    assert sorted(changed) == ["data_root", "features", "freeze_encoder", "grounding_backends", "num_frames",
                               "store_root", "workers"]


def test_cli_refuses_a_bad_setting_before_any_work(tmp_path: Path) -> None:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "howto3d.cli", "run", "--data", str(tmp_path), "--store",
                           str(tmp_path / "store"), "--features", "bogus"], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "howto3d: error: features: unknown value 'bogus'; valid: aliked, disk, sift, xfeat"]
    assert not (tmp_path / "store").exists() and time.perf_counter() - t0 < 10  # about 3 s on an idle 2-core box


def test_the_store_records_its_settings_and_flags_override_them(tmp_path: Path) -> None:
    store = tmp_path / "store"
    assert recorded_settings(store) == {} and stored_settings(store) is None
    built = Settings(str(tmp_path / "data"), str(store), features="sift", num_frames=12,
                     grounding_backends=("centre",), freeze_encoder=True)
    record_settings(built)
    text = (store / SETTINGS_FILE).read_text()
    assert 'features = "sift"' in text and "num_frames = 12" in text and 'grounding_backends = ["centre"]' in text
    assert stored_settings(store) == built
    # a later run without flags uses what the store recorded; a flag overrides one field for that run
    assert resolve_settings(store, environ={}) == built
    again = resolve_settings(store, {"max_keypoints": 1024, "features": None}, environ={})
    assert again.features == "sift" and again.max_keypoints == 1024
    assert again.changes(built) == ["max_keypoints: 2048 -> 1024"]
    # the environment sits between the record and the flags (the code location reads it)
    env = {"HOWTO3D_STORE": str(store), "HOWTO3D_MATCHER": "lightglue"}
    from_env = Settings.from_env(env)
    assert (from_env.features, from_env.matcher, from_env.data_root) == ("sift", "lightglue", built.data_root)


def test_a_preset_sets_its_fields_over_the_record_and_flags_win_over_it(tmp_path: Path) -> None:
    store = tmp_path / "store"
    record_settings(Settings(str(tmp_path / "data"), str(store), max_keypoints=4096, num_frames=12))
    fast = resolve_settings(store, environ={}, preset="fast")
    assert {name: getattr(fast, name) for name in PRESETS["fast"]} == PRESETS["fast"]
    assert fast.max_keypoints == 1024 and fast.num_frames == 12  # over the record; the rest as recorded
    assert fast.tag(LOCAL_FEATURES) and fast.tag(FRAMES) and fast.tag(FEATURE_MATCHES)  # new artifacts
    assert resolve_settings(store, {"max_keypoints": 512}, environ={}, preset="fast").max_keypoints == 512
    assert resolve_settings(store, environ={"HOWTO3D_PRESET": "fast"}).max_long_side == 640  # the code location
    record_settings(fast)  # what it set is recorded: a later run without --preset keeps it ...
    assert resolve_settings(store, environ={}) == fast
    back = resolve_settings(store, environ={}, preset="accurate")  # ... and `accurate` sets it back
    assert {name: getattr(back, name) for name in PRESETS["fast"]} == {name: getattr(DEFAULTS, name)
                                                                        for name in PRESETS["fast"]}
    assert back.num_frames == 12
    with pytest.raises(ValueError, match="preset: unknown value 'quick'; valid: accurate, fast"):
        resolve_settings(store, environ={}, preset="quick")
    # `howto3d run --preset fast --max-keypoints 512`: the flag beside the preset wins
    from howto3d.cli import _config, build_parser

    args = build_parser().parse_args(["run", "--store", str(store), "--preset", "fast", "--max-keypoints", "512"])
    flagged = _config(args)
    assert (flagged.max_long_side, flagged.pair_window, flagged.max_keypoints) == (640, 3, 512)


def test_a_broken_settings_file_is_one_clear_error(tmp_path: Path) -> None:
    (tmp_path / SETTINGS_FILE).write_text("features = \n")
    with pytest.raises(ValueError, match=r"howto3d.toml: not valid TOML"):
        resolve_settings(tmp_path, environ={})
    (tmp_path / SETTINGS_FILE).write_text('featurs = "sift"\n')
    with pytest.raises(ValueError, match=r"unknown setting\(s\) featurs; valid: alignment_features, alignment_matcher, "
                                         r"ba_schedule, dagster_storage, dask_scheduler, data_root, dense_flow"):
        resolve_settings(tmp_path, {"data_root": "d"}, environ={})
    (tmp_path / SETTINGS_FILE).write_text('features = "bogus"\ndata_root = "d"\n')
    with pytest.raises(ValueError, match="features: unknown value 'bogus'"):
        resolve_settings(tmp_path, environ={})


def test_every_artifact_setting_changes_the_stamp_of_what_depends_on_it() -> None:
    """Each artifact-relevant field tags exactly the assets ARTIFACT_FIELDS names; the others stay ''."""
    base = stamp_tags(DEFAULTS)
    assert set(base.values()) == {""}
    changed = {"features": "sift", "max_keypoints": 1024, "matcher": "lightglue", "num_frames": 12,
               "sampling": "uniform", "max_long_side": 640, "seed": 3, "dense_flow": "none", "match_mode": "local",
               "num_frame_pairs": 5, "workers": 7, "global_descriptor": "gem_aliked", "max_concurrent_runs": 4,
               "second_chance": True, "pair_budget": 3,
               "grounding_warm_start": 10, "alignment_features": "aliked", "triangulate_untracked": True,
               "grounding_augment": 0.3, "grounding_pooling": "mean", "fallback_features": ""}
    # features sift: the cross-video SIFT is then the SfM features themselves, which turns the SIFT fallback off
    expected = {"features": {LOCAL_FEATURES, MATCHES_3D, ALIGNMENT_FEATURES, SFM_MODEL},
                "max_keypoints": {LOCAL_FEATURES, ALIGNMENT_FEATURES},
                "matcher": {FEATURE_MATCHES},
                "num_frames": {FRAMES}, "sampling": {FRAMES}, "max_long_side": {FRAMES}, "seed": {FRAMES, SFM_MODEL},
                "dense_flow": {MATCHES_3D}, "match_mode": {MATCHES_3D}, "num_frame_pairs": {MATCHES_3D},
                "workers": set(), "global_descriptor": {GLOBAL_DESCRIPTORS}, "max_concurrent_runs": set(),
                "second_chance": {MATCHES_3D}, "pair_budget": set(),
                "grounding_warm_start": set(), "alignment_features": {MATCHES_3D, ALIGNMENT_FEATURES},
                "triangulate_untracked": {MATCHES_3D}, "grounding_augment": set(), "grounding_pooling": set(),
                "fallback_features": {SFM_MODEL}}
    for name, value in changed.items():
        tags = stamp_tags(replace(DEFAULTS, **{name: value}))
        assert {asset for asset, tag in tags.items() if tag} == expected[name], name
    assert ARTIFACT_FIELDS[GLOBAL_DESCRIPTORS] == ("global_descriptor",)
    # cross-video features equal to the SfM ones are the SfM features themselves ('')
    same = stamp_tags(replace(DEFAULTS, alignment_features=DEFAULTS.features))
    assert same == stamp_tags(replace(DEFAULTS, alignment_features=""))


def test_the_sfm_fallback_applies_only_where_cross_video_matching_has_features_of_its_own() -> None:
    """A model rebuilt from fallback keypoints cannot be matched across videos by the SfM features' descriptors."""
    assert sfm_fallback(DEFAULTS) == "sift"
    assert sfm_fallback(replace(DEFAULTS, alignment_features="")) == ""
    assert sfm_fallback(replace(DEFAULTS, alignment_features=DEFAULTS.features)) == ""
    assert sfm_fallback(replace(DEFAULTS, features="sift", alignment_features="xfeat")) == ""  # the SfM backend
    assert sfm_fallback(replace(DEFAULTS, fallback_features="")) == ""
    # the fallback as it applies stamps the models: turning it off by the cross-video setting rebuilds them
    off = stamp_tags(replace(DEFAULTS, alignment_features=""))[SFM_MODEL]
    assert off and off == stamp_tags(replace(DEFAULTS, fallback_features=""))[SFM_MODEL]
    with pytest.raises(ValueError, match="fallback_features: unknown value 'bogus'"):
        replace(DEFAULTS, fallback_features="bogus")


def test_cross_video_features_at_other_settings_carry_the_local_features_version() -> None:
    """The default cross-video SIFT keeps its stamp across a local_features bump; other settings (which may be a
    local-features preset, e.g. xfeat) carry that version, so those features are re-extracted when it moves."""
    from assets.registration import _alignment_features_tag
    from assets.versions import VERSIONS

    assert _alignment_features_tag(stamp_tags(DEFAULTS)) == f"a{VERSIONS[ALIGNMENT_FEATURES]}"
    tags = stamp_tags(replace(DEFAULTS, alignment_features="xfeat", features="sift"))
    assert tags[ALIGNMENT_FEATURES] and _alignment_features_tag(tags) == (
        f"a{VERSIONS[ALIGNMENT_FEATURES]}{tags[ALIGNMENT_FEATURES]}l{VERSIONS[LOCAL_FEATURES]}")


def test_one_resource_names_the_cross_video_features_for_the_extractor_and_the_fingerprint() -> None:
    """A UI launch that overrides the pairs' features changes what extracts them and their stamp together."""
    resources = build_resources(Settings("data", "store"))
    sfm, alignment = resources["features"], resources["alignment"]
    assert "alignment_features" not in resources  # no second resource that could name another backend
    assert alignment.extractor(sfm).name == Settings.alignment_features != sfm.backend
    overridden = AlignmentSettings(features="aliked")
    assert overridden.extractor(sfm).name == "aliked" and overridden.match_tag("pixelmap") != ""
    for same in ("", sfm.backend):  # the SfM features themselves: no extractor of their own
        assert AlignmentSettings(features=same).extractor(sfm) is None


def test_the_cross_video_sift_skips_the_upsampled_octave_the_sfm_sift_keeps() -> None:
    """ALIGNMENT_FEATURE_OPTIONS: the pairs' SIFT starts at the frame's own resolution (3x cheaper), SfM's SIFT
    upsamples once; each keypoint's ``scores`` is its scale, so only the SfM one finds keypoints below 1.6 px."""
    texture = cv2.resize(np.random.default_rng(0).integers(0, 255, (60, 80), dtype=np.uint8), (320, 240),
                         interpolation=cv2.INTER_CUBIC)
    sfm_sift = create_extractor("sift", max_keypoints=2048).extract(texture)
    resources = build_resources(Settings("data", "store"))
    pairs_sift = resources["alignment"].extractor(resources["features"]).extract(texture)
    assert sfm_sift.scores.min() < 1.5 and pairs_sift.scores.min() > 1.6
    assert 0.25 * len(sfm_sift) < len(pairs_sift) < len(sfm_sift)


def test_an_unwritable_store_is_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "data" / "car").mkdir(parents=True)
    (tmp_path / "data" / "car" / "v.mp4").write_bytes(b"x")
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    done = subprocess.run([sys.executable, "-m", "howto3d.cli", "run", "--data", str(tmp_path / "data"), "--store",
                           str(blocker / "store")], capture_output=True, text=True)
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("howto3d: error: Not a directory") and "a_file" in line


def test_scale_out_settings_are_checked_and_a_scheduler_implies_dask(tmp_path: Path) -> None:
    from howto3d.cli import _config, build_parser

    with pytest.raises(ValueError, match="executor: unknown value 'spark'; valid: local, dask"):
        Settings(data_root="d", store_root="s", executor="spark")
    with pytest.raises(ValueError, match="dask_scheduler: '127.0.0.1:8786' is not an address like tcp://HOST:PORT"):
        Settings(data_root="d", store_root="s", executor="dask", dask_scheduler="127.0.0.1:8786")
    with pytest.raises(ValueError, match="dagster_storage: unknown value 'mysql'; valid: sqlite, postgres"):
        Settings(data_root="d", store_root="s", dagster_storage="mysql")
    args = build_parser().parse_args(["run", "--data", "d", "--store", str(tmp_path),
                                      "--dask-scheduler", "tcp://10.0.0.5:8786", "--dagster-storage", "postgres"])
    config = _config(args)
    assert (config.executor, config.dask_scheduler, config.dagster_storage) == \
        ("dask", "tcp://10.0.0.5:8786", "postgres")
    assert config.changes(Settings(data_root="d", store_root=str(tmp_path))) == []  # no artifact depends on them


def test_max_long_side_flag_sets_the_frames_size(tmp_path: Path) -> None:
    from howto3d.cli import _config, build_parser

    default, wanted = Settings.max_long_side, Settings.max_long_side + 512
    args = build_parser().parse_args(["run", "--data", "d", "--store", str(tmp_path), "--max-long-side", str(wanted)])
    config = _config(args)
    assert config.max_long_side == wanted
    assert build_resources(config)["settings"].sampling_config().max_long_side == wanted
    defaults = Settings(data_root="d", store_root=str(tmp_path))
    assert config.changes(defaults) == [f"max_long_side: {default} -> {wanted}"]
    assert config.tag(FRAMES) and not defaults.tag(FRAMES)
    with pytest.raises(ValueError, match="max_long_side"):
        _config(build_parser().parse_args(["run", "--data", "d", "--store", str(tmp_path), "--max-long-side", "0"]))
