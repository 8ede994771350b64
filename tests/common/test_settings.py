"""One settings object: defaults come from the stage configs, every field is validated on construction,
the code location reads one HOWTO3D_<FIELD> variable per field, and the CLI refuses bad values at once."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path

import pytest

from pipeline.alignment.config import AlignmentConfig
from pipeline.reconstruction.frames import FrameSamplingConfig
from pipeline.settings import Settings
from resources.models import AlignmentSettings, ReconstructionSettings, alignment_tags, build_resources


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
    assert not (tmp_path / "store").exists() and time.perf_counter() - t0 < 30
