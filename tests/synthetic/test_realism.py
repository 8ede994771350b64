"""Realism levels of the synthetic generator (synthetic.realism): ``clean`` changes nothing, ``real``
degrades what the module promises (issue 10, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from synthetic import PRESETS, REALISM
from synthetic import dataroot as gen
from synthetic import textures as tx
from synthetic.layout import build_layout, car_rng
from synthetic.realism import realism_level
from synthetic.video import Effects, blur_kernel, random_fx, rolling_shutter

SEED = 3
CAR = PRESETS["tiny"].cars[0]


def test_levels_and_presets() -> None:
    assert set(REALISM) == {"clean", "real"}
    assert PRESETS["bench"].realism == "real" and PRESETS["tiny"].realism == PRESETS["demo"].realism == "clean"
    with pytest.raises(ValueError, match="unknown level 'grainy'; valid: clean, real"):
        realism_level("grainy")


def test_clean_draws_what_the_generator_always_drew() -> None:
    """The clean level keeps the random stream: the same draws as the pre-realism defaults."""
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    fx = random_fx(a, REALISM["clean"], 12.0)
    gains = np.clip(1 + b.normal(0, 0.05, 3), 0.88, 1.12)
    drawn = (b.uniform(0.006, 0.014), b.uniform(0.1, 0.3), b.uniform(0.25, 0.5), b.uniform(0, 0.04))
    assert np.array_equal(fx.gains, gains) and (fx.noise, fx.vignette, fx.shutter, fx.drift) == drawn
    assert fx.readout == 0.0 and fx.white_balance_drift == 0.0 and fx.max_blur_px == 2.5


def test_clean_textures_unchanged_real_textures_flat_and_repeating() -> None:
    layout = build_layout(CAR, SEED)
    textures = tx.generate_textures(car_rng(SEED, CAR, 1), layout.labels)
    assert np.array_equal(tx.degrade(textures, REALISM["clean"]).layers, textures.layers)
    real = REALISM["real"]
    degraded = tx.degrade(textures, real).layers
    p = real.repeat_texels
    for k in tx.REPEATED:
        assert np.array_equal(degraded[k, p : 2 * p, 2 * p : 3 * p], degraded[k, :p, :p])
    for k in set(tx.LOW_TEXTURE) - set(tx.REPEATED):
        before, after = textures.layers[k, :, :, :3].std(), degraded[k, :, :, :3].std()
        assert after == pytest.approx(real.texture_contrast * before, rel=0.05)
    untouched = [k for k in range(tx.N_LAYERS) if k not in tx.REPEATED + tx.LOW_TEXTURE]
    assert np.array_equal(degraded[untouched], textures.layers[untouched])


def test_rolling_shutter_shears_about_the_middle_row() -> None:
    img = np.zeros((101, 200, 1), np.float32)
    img[:, 100] = 1.0  # a vertical line
    out = rolling_shutter(img, np.array([8.0, 0.0]))
    cols = [float(np.argmax(out[r].reshape(-1))) for r in (0, 50, 100)]
    # the scene moves +8 px per readout: the top row is read first, when it had moved 4 px less than at the middle
    assert cols == [96.0, 100.0, 104.0]
    assert rolling_shutter(img, np.array([0.1, 0.0])) is img


def test_real_blur_longer_than_clean_cap() -> None:
    motion = np.array([20.0, 0.0])
    assert blur_kernel(motion).shape[1] < blur_kernel(motion, REALISM["real"].max_blur_px).shape[1]


def test_real_level_occludes_every_dwell_with_a_hand_for_most_of_it() -> None:
    layout = build_layout(CAR, SEED)
    for plan in gen.plan_videos(PRESETS["tiny"], CAR, SEED):
        shoot = gen.prepare_shoot(layout, SEED, plan, REALISM["real"])
        dwells = [p for p in shoot.path.phases if p.name == "dwell"]
        assert len(shoot.actions) == len(dwells)
        for action, dwell in zip(shoot.actions, dwells, strict=True):
            assert action.t1 - action.t0 >= 0.85 * (dwell.end - dwell.start)
        assert shoot.light.specular_gain == REALISM["real"].specular_gain
        clean = gen.prepare_shoot(layout, SEED, plan)
        assert clean.light.specular_gain == 1.0 and clean.fx.fx.readout == 0.0
        assert shoot.fx.fx.readout == pytest.approx(REALISM["real"].readout_s * plan.fps)


def test_real_effects_drift_white_balance() -> None:
    fx = random_fx(np.random.default_rng(0), REALISM["real"], 10.0)
    effects = Effects(fx, 64, 48, np.random.default_rng(1))
    grey = np.full((48, 64, 3), 0.4, np.float32)
    means = []
    for t in np.linspace(0, 15, 16):
        img = effects.apply(grey, float(t), np.zeros(2)).astype(float)
        means.append(img.mean(axis=(0, 1)) / img.mean())
    spread = np.ptp(np.array(means), axis=0)
    assert spread.max() > 0.03  # the channel balance moves over time; with clean it stays put
    clean = Effects(random_fx(np.random.default_rng(0)), 64, 48, np.random.default_rng(1))
    clean_means = [clean.apply(grey, float(t), np.zeros(2)).astype(float) for t in np.linspace(0, 15, 16)]
    clean_balance = np.array([m.mean(axis=(0, 1)) / m.mean() for m in clean_means])
    assert np.ptp(clean_balance, axis=0).max() < 0.01
