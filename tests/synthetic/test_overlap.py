"""Every generated video overlaps another video of its car model (synthetic.overlap, issue 14 item 2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from synthetic import PRESETS
from synthetic import overlap as ov
from synthetic.dataroot import VideoPlan, overlapping_plans, plan_videos, prepare_shoot
from synthetic.layout import build_layout
from synthetic.realism import realism_level


def _plan(video_id: str, sweep: bool = False) -> VideoPlan:
    return VideoPlan(0, video_id, "air_filter", sweep, 60, 640, 360, 10.0)


def test_a_video_that_shares_nothing_is_replanned_as_a_sweep() -> None:
    left, right, whole = np.zeros(100, bool), np.zeros(100, bool), np.ones(100, bool)
    left[:50], right[60:] = True, True
    seen = {"a": left, "b": left, "c": right}  # c sees only what neither a nor b sees
    messages: list[str] = []
    plans = ov.ensure_overlap([_plan("a"), _plan("b"), _plan("c")],
                              lambda p: whole if p.sweep else seen[p.video_id], min_shared=10,
                              progress=messages.append)
    assert [p.sweep for p in plans] == [False, False, True]
    assert messages == ["c: shares 0 of 100 bay samples with the other videos (need 10); re-planned as a sweep"]


def test_videos_that_overlap_and_a_single_video_are_left_alone() -> None:
    half = np.arange(100) < 50
    plans = [_plan("a"), _plan("b")]
    assert ov.ensure_overlap(plans, lambda p: half, min_shared=10) == plans
    assert ov.ensure_overlap(plans[:1], lambda p: np.zeros(100, bool)) == plans[:1]
    # a sweep that still overlaps nothing is not re-planned forever
    lonely = [_plan("a", sweep=True), _plan("b", sweep=True)]
    assert ov.ensure_overlap(lonely, lambda p: half if p.video_id == "a" else ~half, min_shared=10) == lonely


def test_a_sweep_shares_more_of_the_bay_on_the_true_camera_paths() -> None:
    """On real camera paths: a video re-shot as a sweep sees at least what it saw, and shares more."""
    preset, seed = PRESETS["tiny"], 0
    layout, level = build_layout(preset.cars[0], seed), realism_level(preset.realism)
    points = ov.surface_samples(layout)

    def seen(plan: VideoPlan) -> np.ndarray:
        shoot = prepare_shoot(layout, seed, plan, level)
        return ov.seen_samples(shoot.K, shoot.path.cam_from_world, plan.width, plan.height, points)

    plans = plan_videos(preset, layout.car_model, seed)
    before = ov.shared_samples({p.video_id: seen(p) for p in plans})
    strict = max(n for _, n in before.values()) + 1  # more than the two videos share as planned
    replanned = ov.ensure_overlap(plans, seen, min_shared=strict)
    swept = [p for p in replanned if p.sweep]
    assert len(swept) >= 1
    after = ov.shared_samples({p.video_id: seen(p) for p in replanned})
    assert after[swept[0].video_id][1] > before[swept[0].video_id][1]
    assert replace(swept[0], sweep=False) in plans


@pytest.mark.parametrize(("preset", "seeds"), [("demo", (0, 11, 12, 13, 14, 15)), ("bench", (0,)),
                                                ("tiny", (0,)), ("scale", (0,))])
def test_every_preset_video_overlaps_another_as_planned(preset: str, seeds: tuple[int, ...]) -> None:
    """The presets at the seeds the benchmarks use already overlap: the guarantee changes none of their renders."""
    p = PRESETS[preset]
    for seed in seeds:
        for car in p.cars:
            layout = build_layout(car, seed)
            assert overlapping_plans(layout, p, seed, realism_level(p.realism)) == plan_videos(p, car, seed)
