"""Tests of the synthetic benchmark generator (synthetic)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from synthetic import CAR_MODELS, PRESETS, TARGET_OBJECTS, generate
from synthetic import dataroot as gen
from synthetic import textures as tx
from synthetic.camera import TASKS, project
from synthetic.geometry import Mesh, oriented
from synthetic.layout import build_layout, car_rng
from synthetic.render import Lighting, Renderer, pack_vertices

SEED = 7
CAR = PRESETS["tiny"].cars[0]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path], list[str]]:
    out = tmp_path_factory.mktemp("tiny_a")
    msgs: list[str] = []
    videos = generate("tiny", SEED, out, progress=msgs.append)
    return out, videos, msgs


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    r = Renderer(shadow_size=256)
    yield r
    r.release()


def _gt(video: Path) -> dict:
    return json.loads(video.with_name(video.name.replace(".mp4", ".gt.json")).read_text())


def _decode(video: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_api_constants() -> None:
    assert set(PRESETS) >= {"tiny", "demo", "bench"}
    assert len(CAR_MODELS) == 6 and all(re.fullmatch(r"[a-z0-9_]+", c) for c in CAR_MODELS)
    assert TARGET_OBJECTS == (
        "air_filter",
        "brake_fluid_reservoir",
        "negative_battery_cable",
        "positive_battery_cable",
        "dipstick",
        "spark_plugs",
    )


def test_layout_and_schema(tiny: tuple[Path, list[Path], list[str]]) -> None:
    out, videos, msgs = tiny
    assert len(videos) == 2 and len(msgs) == 2
    assert all(re.fullmatch(r"[a-z0-9_]+/v\d\d_[a-z0-9_]+: \d+ frames \d+x\d+ in [\d.]+ s", m) for m in msgs)
    for v in videos:
        assert v.parent == out / CAR and re.fullmatch(r"v\d\d_[a-z0-9_]+\.mp4", v.name)
        assert v.with_suffix(".srt").exists()
        gt = _gt(v)
        assert gt["units"] == "m" and set(gt["objects"]) == set(TARGET_OBJECTS)
        assert len(gt["keypoints"]) >= 12
        assert all(len(p) == 3 for p in list(gt["objects"].values()) + list(gt["keypoints"].values()))
        cap = cv2.VideoCapture(str(v))
        n_cap = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        n_dec = len(_decode(v))
        assert n_dec == n_cap == len(gt["frames"]) == gt["num_frames"]
        for i, fr in enumerate(gt["frames"]):
            assert fr["name"] == f"{i:06d}" and fr["time"] == pytest.approx(i / gt["fps"])
            K, P = np.array(fr["K"]), np.array(fr["cam_from_world"])
            assert K.shape == (3, 3) and P.shape == (3, 4) and K[0, 1] == 0 and K[2, 2] == 1
            R = P[:, :3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) == pytest.approx(
                1, abs=1e-6
            )
            assert (fr["width"], fr["height"]) == (640, 360)


def test_determinism(tiny: tuple[Path, list[Path], list[str]], tmp_path: Path) -> None:
    out, videos, _ = tiny
    again = generate("tiny", SEED, tmp_path)
    assert [v.relative_to(tmp_path) for v in again] == [v.relative_to(out) for v in videos]
    for a, b in zip(videos, again, strict=True):
        for suffix in (".gt.json", ".srt"):
            fa, fb = (p.with_name(p.name.replace(".mp4", suffix)) for p in (a, b))
            assert fa.read_bytes() == fb.read_bytes()
        assert a.read_bytes() == b.read_bytes()


def test_different_seed_differs() -> None:
    la, lb = build_layout(CAR, SEED), build_layout(CAR, SEED + 1)
    assert any(not np.allclose(la.objects[k], lb.objects[k]) for k in TARGET_OBJECTS)
    plan = gen.plan_videos(PRESETS["tiny"], CAR, SEED)[0]
    pa, pb = gen.prepare_shoot(la, SEED, plan), gen.prepare_shoot(lb, SEED + 1, plan)
    assert not np.allclose(pa.path.cam_from_world, pb.path.cam_from_world)


def _quad_scene(renderer: Renderer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bright tilted, rotated 0.3 x 0.2 m quad ~1 m in front of the camera (world = camera frame).
    Returns its corners (4,3), plane normal (3,) and offset c with n . X = c."""
    renderer.set_textures(np.full((1, 8, 8, 4), 255, np.uint8))
    c0 = np.array([0.04, -0.03, 1.0])
    a, b = np.deg2rad(20), np.deg2rad(35)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rot = ry @ rz
    corners = np.array(
        [c0 + rot @ [sx * 0.15, sy * 0.1, 0] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )
    tris = corners[[0, 1, 2, 0, 2, 3]]
    n = rot @ [0, 0, -1.0]
    mat = np.tile([0, 0, 0, 1], (6, 1))
    m = oriented(Mesh(tris, np.tile(n, (6, 1)), np.zeros((6, 2))))
    renderer.set_scene(pack_vertices(m.pos, m.nrm, m.uv, mat, np.full((6, 3), 30.0)))
    renderer.set_hand(None)
    return corners, n, float(n @ c0)


def _polygon_centroid(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6 * area)


@pytest.mark.parametrize("scale", [1, 2])
def test_projection_exact_centroid(renderer: Renderer, scale: int) -> None:
    """The rendered (anti-aliased) quad's intensity centroid equals the centroid of its K[R|t] projection."""
    corners, _, _ = _quad_scene(renderer)
    W, H = 320, 240
    K = np.array([[300.0, 0, 159.5 + 3.3], [0, 300.0, 119.5 - 2.2], [0, 0, 1]])
    pose = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    light = Lighting(np.array([0, 0, 1.0]), np.zeros(3), np.ones(3))
    img = renderer.render(K, pose, W, H, light, scale, background=(0, 0, 0)).rgb.mean(axis=2)
    v, u = np.mgrid[0:H, 0:W]
    centroid = np.array([(img * u).sum(), (img * v).sum()]) / img.sum()
    uv, _ = project(K, pose, corners)
    assert np.linalg.norm(centroid - _polygon_centroid(uv)) < 0.1
    x, y = uv[:, 0], uv[:, 1]
    area = abs((x * np.roll(y, -1) - np.roll(x, -1) * y).sum()) / 2
    assert img.sum() == pytest.approx(area, rel=0.01)


def test_projection_exact_depth(renderer: Renderer) -> None:
    """Depth at every pixel centre equals the analytic ray/plane intersection for the ray K^-1 (u, v, 1)."""
    _, n, c = _quad_scene(renderer)
    W, H = 320, 240
    K = np.array([[300.0, 0, 161.0], [0, 300.0, 117.0], [0, 0, 1]])
    pose = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    fr = renderer.render(
        K, pose, W, H, Lighting(np.array([0, 0, 1.0]), np.zeros(3), np.ones(3)), 1, with_depth=True
    )
    mask = cv2.erode((fr.ids == 1).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    v, u = np.nonzero(mask)
    rays = np.linalg.solve(K, np.stack([u, v, np.ones_like(u)]).astype(float))
    z_true = c / (n @ rays)
    assert len(u) > 3000
    assert np.abs(fr.depth[v, u] - z_true).max() < 2e-4  # a 0.5 px shift would give ~1.5 mm here


def test_video_matches_gt_pose(tiny: tuple[Path, list[Path], list[str]], renderer: Renderer) -> None:
    """Re-rendering a frame from the written K and pose lines up with the decoded (noisy, lossy) frame."""
    _, videos, _ = tiny
    layout = build_layout(CAR, SEED)
    plan = gen.plan_videos(PRESETS["tiny"], CAR, SEED)[0]
    shoot = gen.prepare_shoot(layout, SEED, plan)
    renderer.set_textures(tx.generate_textures(car_rng(SEED, CAR, 1), layout.labels).layers)
    gen.load_shoot(renderer, layout, shoot)
    gt = _gt(videos[0])
    frames = _decode(videos[0])
    for i in (10, 40):
        fr = gt["frames"][i]
        img = renderer.render(
            np.array(fr["K"]),
            np.array(fr["cam_from_world"]),
            plan.width,
            plan.height,
            shoot.light,
            2,
            shoot.hand_pose(fr["time"]),
        ).rgb
        a = cv2.cvtColor((img * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float64)
        b = cv2.cvtColor(frames[i], cv2.COLOR_BGR2GRAY).astype(np.float64)
        win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
        (dx, dy), _ = cv2.phaseCorrelate(a, b, win)
        assert np.hypot(dx, dy) < 0.3
        assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.85


def test_targets_centred_during_dwell(tiny: tuple[Path, list[Path], list[str]]) -> None:
    for v in tiny[1]:
        gt = _gt(v)
        dwell = [f for f in gt["frames"] if f["phase"] == "dwell"]
        assert len(dwell) > 0.4 * len(gt["frames"])
        offs = []
        for f in dwell:
            uv, z = project(
                np.array(f["K"]), np.array(f["cam_from_world"]), np.array([gt["objects"][f["focus"]]])
            )
            assert 0.35 < z[0] < 1.0
            offs.append(np.abs(uv[0] - [f["width"] / 2, f["height"] / 2]) / [f["width"], f["height"]])
        offs = np.array(offs)
        assert offs.max() < 0.25 and np.median(offs) < 0.1
        assert np.mean([f["focus"] in f["visible_objects"] for f in dwell]) > 0.7


def test_hand_and_narration(tiny: tuple[Path, list[Path], list[str]]) -> None:
    for v in tiny[1]:
        gt = _gt(v)
        fracs = [f["hand_fraction"] for f in gt["frames"]]
        assert max(fracs) < 0.35
        assert any(f["hand_box"] is not None for f in gt["frames"])
        srt = v.with_suffix(".srt").read_text()
        stamps = re.findall(r"(\d\d):(\d\d):(\d\d),(\d\d\d) --> (\d\d):(\d\d):(\d\d),(\d\d\d)", srt)
        assert len(stamps) == len(gt["narration"]) >= 2
        for seg in gt["narration"]:
            assert 0 <= seg["start"] < seg["end"] <= gt["num_frames"] / gt["fps"] + 1e-6
            assert seg["object"] is None or seg["object"] in TARGET_OBJECTS
        focus = {f["focus"] for f in gt["frames"] if f["focus"]}
        assert focus & {s["object"] for s in gt["narration"]}
        assert any(s["object"] is None for s in gt["narration"])


def test_features_on_decoded_frame(tiny: tuple[Path, list[Path], list[str]]) -> None:
    frames = _decode(tiny[1][0])
    for i in (0, len(frames) // 2):
        kp = cv2.SIFT_create().detect(cv2.cvtColor(frames[i], cv2.COLOR_BGR2GRAY), None)
        assert len(kp) > 500


def test_video_plans_of_presets() -> None:
    for name in ("demo", "bench", "scale"):
        p = PRESETS[name]
        for car in p.cars:
            plans = gen.plan_videos(p, car, SEED)
            assert p.videos_per_car[0] <= len(plans) <= p.videos_per_car[1]
            tasks = [q.task for q in plans]
            assert {"air_filter", "brake_fluid"} <= set(tasks) and set(tasks) <= set(TASKS)
            assert any(q.sweep for q in plans) and len({q.video_id for q in plans}) == len(plans)
    assert set(PRESETS["bench"].cars) == set(CAR_MODELS)
    scale = PRESETS["scale"]  # ten videos long enough for 60 distinct sampled frames each
    assert len(gen.plan_videos(scale, scale.cars[0], SEED)) == 10 and scale.frames[0] >= 2 * 60


def test_layouts_plausible() -> None:
    for car in CAR_MODELS:
        lay = build_layout(car, SEED)
        o = lay.objects
        assert len({p.group for p in lay.parts} - set(TARGET_OBJECTS)) >= 10
        assert np.linalg.norm(o["air_filter"][:2] - o["brake_fluid_reservoir"][:2]) > 0.6
        assert o["brake_fluid_reservoir"][1] > 0.7 * lay.style.depth
        assert np.linalg.norm(o["positive_battery_cable"] - o["negative_battery_cable"]) < 0.3
        for p in list(o.values()) + list(lay.keypoints.values()):
            assert abs(p[0]) < lay.style.half_width and 0 < p[1] < lay.style.depth and 0.3 < p[2] < 0.8


def _in_view(shoot: gen.Shoot, point: np.ndarray, phase: str | None = None) -> np.ndarray:
    """Per frame (F,): does ``point`` project inside the image (ignoring occlusion)?"""
    w, h = shoot.plan.width, shoot.plan.height
    out = []
    for t, pose in zip(shoot.path.times, shoot.path.cam_from_world, strict=True):
        ph = shoot.path.phase_at(float(t))
        uv, z = project(shoot.K, pose, point[None])
        inside = z[0] > 0 and 0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h
        out.append(inside and (phase is None or (ph is not None and ph.name == phase)))
    return np.array(out)


def test_view_overlap_design() -> None:
    """Air-filter and brake-fluid videos do not see each other's object while dwelling; sweeps see both."""
    preset = PRESETS["demo"]
    for car in preset.cars:
        layout = build_layout(car, SEED)
        shoots = {p.task: gen.prepare_shoot(layout, SEED, p) for p in gen.plan_videos(preset, car, SEED)}
        sweeps = [gen.prepare_shoot(layout, SEED, p) for p in gen.plan_videos(preset, car, SEED) if p.sweep]
        af, bf = layout.objects["air_filter"], layout.objects["brake_fluid_reservoir"]
        assert not _in_view(shoots["air_filter"], bf, "dwell").any()
        assert not _in_view(shoots["brake_fluid"], af, "dwell").any()
        assert all(_in_view(s, af).any() and _in_view(s, bf).any() for s in sweeps)
