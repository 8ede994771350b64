"""Write a synthetic data root: per car model, narrated maintenance videos with ground truth."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import camera as cam
from . import hand as hd
from . import narration as nar
from . import overlap as ov
from . import scene as sc
from . import speech as sp
from . import textures as tx
from .layout import CAR_MODELS, GROUP_IDS, TARGET_OBJECTS, Layout, build_layout, car_rng
from .presets import PRESETS, Preset
from .realism import REALISM, Realism, realism_level
from .render import HAND_ID, Lighting, Renderer
from .video import Effects, H264Writer, random_fx

WORLD_FRAME = (
    "metres; z up; x across the bay towards the car's left (driver) side; y rearwards from the "
    "radiator support (y=0) to the firewall; z=0 bay floor"
)
VISIBILITY_RADIUS_M = 0.025
SHADOW_CENTRE = np.array([0.0, 0.5, 0.3])
SHADOW_HALF_EXTENT = 1.2


@dataclass
class VideoPlan:
    """One video of a car: id, task, whether it starts with a whole-bay sweep, size and frame rate."""

    index: int
    video_id: str
    task: str
    sweep: bool
    n_frames: int
    width: int
    height: int
    fps: float


def plan_videos(preset: Preset, car: str, seed: int) -> list[VideoPlan]:
    """Task list of a car: air filter and brake fluid (opposite sides of the bay) are always present; other
    tasks fill up; one video in three or more sweeps the whole bay first (high overlap with the others)."""
    rng = car_rng(seed, car, 2)
    if preset.tasks:
        tasks = list(preset.tasks)
    else:
        n = int(rng.integers(preset.videos_per_car[0], preset.videos_per_car[1] + 1))
        others = [t for t in cam.TASKS if t not in ("air_filter", "brake_fluid")]
        pool = ["air_filter", "brake_fluid"] + [str(t) for t in rng.permutation(others)]
        pool += [str(t) for t in rng.permutation(list(cam.TASKS))]
        tasks = [pool[i] for i in rng.permutation(n)]
    sweeps = set()
    if len(tasks) >= 3:
        cands = [i for i, t in enumerate(tasks) if t not in ("air_filter", "brake_fluid")]
        sweeps = set(cands[::3][:2]) if cands else set()
    plans = []
    for i, task in enumerate(tasks):
        w, h = preset.resolutions[int(rng.integers(len(preset.resolutions)))]
        n_frames = int(rng.integers(preset.frames[0], preset.frames[1] + 1))
        plans.append(VideoPlan(i, f"v{i + 1:02d}_{task}", task, i in sweeps, n_frames, w, h, preset.fps))
    return plans


def random_lighting(rng: np.random.Generator) -> Lighting:
    """Sun or shop light from the front half-space or the sides (the open hood casts no shadow), warm or
    cool, with a matching ambient term."""
    az = -np.pi / 2 + rng.uniform(-1.9, 1.9)  # -pi/2: light in front of the car (-y)
    el = np.deg2rad(rng.uniform(40, 80))
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    warm = rng.uniform(-0.08, 0.08)
    key = rng.uniform(0.6, 0.95) * np.array([1 + warm, 1.0, 1 - warm])
    amb = rng.uniform(0.45, 0.65) * np.array([1 - warm / 2, 1.0, 1 + warm / 2])
    return Lighting(direction, key, amb, float(rng.uniform(0.3, 0.6)))


def _visible(
    ids: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray,
    points: dict[str, np.ndarray],
    scale: int,
    width: int,
    height: int,
) -> list[str]:
    """Targets whose group shows within VISIBILITY_RADIUS_M of their point in the id buffer (sH,sW)."""
    names = list(points)
    uv, z = cam.project(K, pose, np.stack([points[n] for n in names]))
    out = []
    for name, (u, v), depth in zip(names, uv, z, strict=True):
        if depth <= 0 or not (0 <= u <= width - 1 and 0 <= v <= height - 1):
            continue
        r = max(2, int(scale * K[0, 0] * VISIBILITY_RADIUS_M / depth))
        us, vs = int(scale * u + (scale - 1) / 2), int(scale * v + (scale - 1) / 2)
        win = ids[max(0, vs - r) : vs + r + 1, max(0, us - r) : us + r + 1]
        if np.any(win == GROUP_IDS[name]):
            out.append(name)
    return out


def _hand_box(ids: np.ndarray, scale: int) -> tuple[list[int] | None, float]:
    """Inclusive pixel box [x0, y0, x1, y1] of the hand at output resolution and its area fraction."""
    mask = ids == HAND_ID
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None, 0.0
    box = [int(cols[0] // scale), int(rows[0] // scale), int(cols[-1] // scale), int(rows[-1] // scale)]
    return box, round(float(mask.mean()), 5)


def _motion_px(K: np.ndarray, pose_a: np.ndarray, pose_b: np.ndarray, depth: float) -> np.ndarray:
    """Image motion (2,) of the scene point at the image centre (at ``depth``) from pose a to pose b."""
    ray = np.linalg.solve(K, np.array([K[0, 2], K[1, 2], 1.0])) * depth
    x = pose_a[:, :3].T @ (ray - pose_a[:, 3])
    uv, _ = cam.project(K, pose_b, x[None])
    return uv[0] - K[:2, 2]


def _hand_actions(
    path: cam.CameraPath, points: dict[str, np.ndarray], rng: np.random.Generator, realism: Realism
) -> list[hd.HandAction]:
    acts = []
    for ph in path.phases:
        if ph.name != "dwell":
            continue
        if not realism.hand_every_dwell and acts and rng.random() > 0.7:
            continue
        span = ph.end - ph.start
        if realism.hand_every_dwell:  # the hand works through (almost) the whole dwell
            t0, t1 = ph.start + span * realism.hand_span[0], ph.end - span * realism.hand_span[1]
        else:
            t0, t1 = ph.start + span * rng.uniform(0.2, 0.35), ph.end - span * rng.uniform(0.1, 0.2)
        mid = int(np.clip(np.searchsorted(path.times, (t0 + t1) / 2), 0, len(path.times) - 1))
        acts.append(hd.plan_action(points[ph.focus], path.cam_from_world[mid], t0, t1, rng))
    return acts


def focus_targets(layout: Layout) -> dict[str, np.ndarray]:
    """Points (3,) of everything a dwell can focus on: the six targets plus the coolant reservoir cap."""
    pts = dict(layout.objects)
    pts["coolant_reservoir"] = layout.anchors["coolant"]
    return pts


@dataclass
class Shoot:
    """Everything drawn for one video before rendering: instance, hand, light, intrinsics K (3,3), camera
    path, hand actions and the camera-effects pipeline."""

    plan: VideoPlan
    instance: sc.Instance
    hand: list
    light: Lighting
    K: np.ndarray
    path: cam.CameraPath
    actions: list[hd.HandAction]
    fx: Effects
    rng: np.random.Generator

    def hand_pose(self, t: float) -> np.ndarray | None:
        """world_from_hand (4,4) at time t, or None."""
        return next((p for p in (hd.hand_pose(a, t) for a in self.actions) if p is not None), None)


def prepare_shoot(layout: Layout, seed: int, plan: VideoPlan, realism: Realism = REALISM["clean"]) -> Shoot:
    """Draw the per-video randomness of ``plan`` (deterministic by seed, car and video index)."""
    rng = car_rng(seed, layout.car_model, 100 + plan.index)
    inst = sc.random_instance(layout, rng)
    hand = hd.hand_parts(rng)
    light = random_lighting(rng)
    light.specular_gain = realism.specular_gain
    K = cam.intrinsics(
        plan.width, plan.height, rng.uniform(56, 72), tuple(rng.normal(0, 0.006 * plan.width, 2))
    )
    pts = focus_targets(layout)
    keys, phases = cam.plan_keys(layout, plan.task, plan.n_frames / plan.fps, plan.sweep, rng, pts)
    path = cam.sample_path(layout, keys, phases, plan.fps, plan.n_frames, rng)
    actions = _hand_actions(path, pts, rng, realism)
    fx = Effects(random_fx(rng, realism, plan.fps), plan.width, plan.height, rng)
    return Shoot(plan, inst, hand, light, K, path, actions, fx, rng)


def load_shoot(renderer: Renderer, layout: Layout, shoot: Shoot) -> None:
    """Upload the instance's scene and hand and render its shadow map."""
    renderer.set_scene(sc.pack_parts(sc.instance_parts(layout, shoot.instance), shoot.instance))
    renderer.set_hand(sc.pack_parts(shoot.hand))
    no_shadow = tuple(GROUP_IDS[g] for g in ("hood", "windshield", "ground"))
    renderer.render_shadow_map(shoot.light.direction, SHADOW_CENTRE, SHADOW_HALF_EXTENT, no_shadow)


class _Writer:
    """Renders and writes the videos of one car."""

    def __init__(
        self, renderer: Renderer, layout: Layout, preset: Preset, seed: int, out: Path, realism: Realism,
        speech: bool = False,
    ) -> None:
        self.r, self.layout, self.preset, self.seed, self.out = renderer, layout, preset, seed, out
        self.realism, self.speech = realism, speech

    def video(self, plan: VideoPlan) -> tuple[Path, str]:
        t_start = time.time()
        shoot = prepare_shoot(self.layout, self.seed, plan, self.realism)
        load_shoot(self.r, self.layout, shoot)
        frames = self._render_frames(shoot)
        cues = self._narration(plan, shoot.path, shoot.rng)
        if self.speech:  # its own random stream: the videos and the rest of the data root stay as they were
            cues = sp.speak(cues, self.layout.car_model, car_rng(self.seed, self.layout.car_model, 300 + plan.index))
        (self.out / f"{plan.video_id}.srt").write_text(nar.to_srt(cues), encoding="utf-8")
        gt = self._gt(plan, shoot, frames, cues)
        (self.out / f"{plan.video_id}.gt.json").write_text(json.dumps(gt, indent=1), encoding="utf-8")
        msg = (
            f"{self.layout.car_model}/{plan.video_id}: {plan.n_frames} frames {plan.width}x{plan.height} "
            f"in {time.time() - t_start:.1f} s"
        )
        return self.out / f"{plan.video_id}.mp4", msg

    def _render_frames(self, shoot: Shoot) -> list[dict]:
        plan, K, s = shoot.plan, shoot.K, self.preset.supersample
        writer = H264Writer(
            self.out / f"{plan.video_id}.mp4", plan.width, plan.height, plan.fps, crf=self.realism.crf
        )
        info = []
        poses = shoot.path.cam_from_world
        try:
            for i, t in enumerate(shoot.path.times):
                fr = self.r.render(
                    K, poses[i], plan.width, plan.height, shoot.light, s, shoot.hand_pose(float(t))
                )
                j = i + 1 if i + 1 < len(poses) else i - 1
                motion = _motion_px(K, poses[i], poses[j], 0.55) * (1 if j > i else -1)
                writer.write(shoot.fx.apply(fr.rgb, float(t), motion))
                box, frac = _hand_box(fr.ids, s)
                vis = _visible(fr.ids, K, poses[i], self.layout.objects, s, plan.width, plan.height)
                fx = shoot.fx.fx
                blur = min(float(np.linalg.norm(motion)) * fx.shutter, fx.max_blur_px)
                info.append(
                    {
                        "hand_box": box,
                        "hand_fraction": frac,
                        "visible_objects": vis,
                        "blur_px": round(blur, 3),
                        "rolling_shutter_px": round(float(np.linalg.norm(motion)) * fx.readout, 3),
                    }
                )
        finally:
            writer.close()
        return info

    def _narration(self, plan: VideoPlan, path: cam.CameraPath, rng: np.random.Generator) -> list[nar.Cue]:
        lay = self.layout
        dwells = [(p.focus, p.start, p.end) for p in path.phases if p.name == "dwell"]
        pts = focus_targets(lay)
        wheres = {k: nar.where_phrase(v, lay.style.half_width, lay.style.depth, rng) for k, v in pts.items()}
        focus = {d[0] for d in dwells}
        others = [k for k in TARGET_OBJECTS if k not in focus]
        dist = [np.linalg.norm(pts[k] - pts[dwells[0][0]]) for k in others]
        cross = others[int(np.argmin(dist))] if others else None
        return nar.make_cues(plan.task, lay.car_model, plan.n_frames / plan.fps, dwells, wheres, cross, rng)

    def _gt(self, plan: VideoPlan, shoot: Shoot, info: list[dict], cues: list[nar.Cue]) -> dict:
        path, K, inst, light = shoot.path, shoot.K, shoot.instance, shoot.light
        lay = self.layout
        frames = []
        for i, t in enumerate(path.times):
            ph = path.phase_at(float(t))
            frames.append(
                {
                    "name": f"{i:06d}",
                    "time": round(float(t), 6),
                    "width": plan.width,
                    "height": plan.height,
                    "K": np.round(K, 6).tolist(),
                    "cam_from_world": np.round(path.cam_from_world[i], 9).tolist(),
                    "phase": ph.name if ph else None,
                    "focus": ph.focus if ph else None,
                    **info[i],
                }
            )
        targets = set(TARGET_OBJECTS)
        end_t = plan.n_frames / plan.fps
        return {
            "units": "m",
            "car_model": lay.car_model,
            "video_id": plan.video_id,
            "task": plan.task,
            "preset": self.preset.name,
            "realism": self.realism.name,
            "seed": self.seed,
            "fps": plan.fps,
            "num_frames": plan.n_frames,
            "world_frame": WORLD_FRAME,
            "camera_model": "PINHOLE",
            "sweep": plan.sweep,
            **({"speech": True} if self.speech else {}),  # absent: the generator's own wording
            "frames": frames,
            "objects": {k: np.round(lay.objects[k], 6).tolist() for k in TARGET_OBJECTS},
            "keypoints": {k: np.round(v, 6).tolist() for k, v in lay.keypoints.items()},
            "narration": [
                {
                    "start": c.start,
                    "end": c.end,
                    "text": c.text,
                    "object": c.part if c.part in targets else None,
                    "part": c.part,
                }
                for c in cues
            ],
            "phases": [
                {
                    "phase": p.name,
                    "start": round(p.start, 4),
                    "end": round(min(p.end, end_t), 4),
                    "focus": p.focus,
                }
                for p in path.phases
            ],
            "changes": inst.changes(),
            "lighting": {
                "direction": np.round(light.direction, 5).tolist(),
                "key_rgb": np.round(light.light_rgb, 4).tolist(),
                "ambient_rgb": np.round(light.ambient_rgb, 4).tolist(),
            },
            "group_ids": {**GROUP_IDS, "hand": HAND_ID},
        }


def overlapping_plans(layout: Layout, preset: Preset, seed: int, realism: Realism,
                      progress: Callable[[str], None] | None = None) -> list[VideoPlan]:
    """The car's video plans, every video sharing views with another (synthetic.overlap.ensure_overlap)."""
    points = ov.surface_samples(layout)

    def seen(plan: VideoPlan) -> np.ndarray:
        shoot = prepare_shoot(layout, seed, plan, realism)
        return ov.seen_samples(shoot.K, shoot.path.cam_from_world, plan.width, plan.height, points)

    say = (lambda m: progress(f"{layout.car_model}/{m}")) if progress is not None else None
    return ov.ensure_overlap(plan_videos(preset, layout.car_model, seed), seen, progress=say)


def generate(
    preset: str,
    seed: int,
    out_dir: Path,
    progress: Callable[[str], None] | None = None,
    cars: Sequence[str] | None = None,
    realism: str | None = None,
    speech: bool = False,
) -> list[Path]:
    """Write a data root; return the paths of the written video files. Deterministic by seed.

    ``realism`` overrides the preset's level (``clean``, ``real``: see :mod:`synthetic.realism`); ``speech``
    re-words the narrations as auto-captions of real speech read (:mod:`synthetic.speech`).
    Layout: ``out_dir/<car_model>/<video_id>.{mp4,srt,gt.json}`` (see docs/synthetic.md).
    """
    p = PRESETS[preset]
    level = realism_level(realism or p.realism)
    car_list = list(cars) if cars is not None else list(p.cars)
    unknown = [c for c in car_list if c not in CAR_MODELS]
    if unknown:
        raise ValueError(f"unknown car models: {unknown}")
    out_dir = Path(out_dir)
    renderer = Renderer()
    written: list[Path] = []
    try:
        for car in car_list:
            layout = build_layout(car, seed)
            textures = tx.generate_textures(car_rng(seed, car, 1), layout.labels)
            renderer.set_textures(tx.degrade(textures, level).layers)
            car_dir = out_dir / car
            car_dir.mkdir(parents=True, exist_ok=True)
            writer = _Writer(renderer, layout, p, seed, car_dir, level, speech)
            for plan in overlapping_plans(layout, p, seed, level, progress):
                path, msg = writer.video(plan)
                written.append(path)
                if progress is not None:
                    progress(msg)
    finally:
        renderer.release()
    return written
