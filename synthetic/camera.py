"""Pinhole intrinsics, look-at poses and hand-held camera paths for the maintenance tasks.

Poses are OpenCV ``cam_from_world`` (3,4): x_cam = R x_world + t, camera x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

from .layout import Layout

TASKS = ("air_filter", "spark_plugs", "battery", "oil_level", "coolant", "brake_fluid")
# task -> [(focus name, anchor name, is a target object)]
TASK_FOCUS = {
    "air_filter": [("air_filter", "air_filter")],
    "spark_plugs": [("spark_plugs", "spark_plugs")],
    "battery": [
        ("negative_battery_cable", "negative_battery_cable"),
        ("positive_battery_cable", "positive_battery_cable"),
    ],
    "oil_level": [("dipstick", "dipstick")],
    "coolant": [("coolant_reservoir", "coolant")],
    "brake_fluid": [("brake_fluid_reservoir", "brake_fluid")],
}


def intrinsics(
    width: int, height: int, hfov_deg: float, pp_offset: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """K (3,3), square pixels, principal point at the image centre ((W-1)/2, (H-1)/2) plus an offset."""
    f = (width / 2) / np.tan(np.deg2rad(hfov_deg) / 2)
    return np.array(
        [[f, 0.0, (width - 1) / 2 + pp_offset[0]], [0.0, f, (height - 1) / 2 + pp_offset[1]], [0.0, 0.0, 1.0]]
    )


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """cam_from_world (3,4) of a camera at ``position`` (3,) looking at ``target`` (3,), world z up."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    z = target - position
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    return np.concatenate([rot, (-rot @ position)[:, None]], axis=1)


def small_rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation (3,3) from a small rotation vector (radians), Rodrigues' formula."""
    v = np.array([rx, ry, rz])
    a = np.linalg.norm(v)
    if a < 1e-12:
        return np.eye(3)
    k = v / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def orbit(target: np.ndarray, dist: float, azim_deg: float, elev_deg: float) -> np.ndarray:
    """Camera position (3,) at ``dist`` from ``target``; azimuth 0 = in front of the car (-y), positive
    towards +x; elevation above the horizontal."""
    a, e = np.deg2rad(azim_deg), np.deg2rad(elev_deg)
    return target + dist * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])


@dataclass
class Key:
    """A camera keyframe at time ``t`` (s): position (3,) and look-at point (3,)."""

    t: float
    pos: np.ndarray
    look: np.ndarray


@dataclass
class Phase:
    """A labelled time span [start, end) of the path: establish / sweep / approach / dwell / leave; dwell
    spans run from the first to the last keyframe centred on ``focus``."""

    name: str
    start: float
    end: float
    focus: str | None = None


@dataclass
class CameraPath:
    """Sampled path: ``times`` (F,), ``cam_from_world`` (F,3,4), ``positions`` (F,3), ``phases``."""

    times: np.ndarray
    cam_from_world: np.ndarray
    positions: np.ndarray
    phases: list[Phase] = field(default_factory=list)

    def phase_at(self, t: float) -> Phase | None:
        for p in self.phases:
            if p.start <= t < p.end:
                return p
        return None


def _stance(layout: Layout, p: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """Natural (azimuth, elevation) in degrees to look at point p: from the side it is closest to."""
    hw = layout.style.half_width
    az = float(np.clip(p[0] / hw, -1, 1) * 45 + rng.uniform(-10, 10))
    if p[1] > 0.7:
        az *= 1.25
    el = float(rng.uniform(52, 66) + (6 if p[1] > 0.7 else 0))
    return az, el


def clear_position(layout: Layout, pos: np.ndarray, min_clear: float = 0.22) -> np.ndarray:
    """Move a camera position up out of parts (``min_clear`` above the local height) and out of the hood."""
    p = pos.copy()
    p[2] = max(p[2], layout.height_at(p[0], p[1], 0.08) + min_clear)
    rel = p - layout.hood_hinge
    n = np.array([0.0, -layout.hood_dir[2], layout.hood_dir[1]])  # hood normal towards the front of the car
    n /= np.linalg.norm(n)
    depth_in_front = float(rel @ n)
    if depth_in_front < 0.22:
        p += n * (0.22 - depth_in_front)
    return p


def _focus_points(layout: Layout, task: str, points: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    return [(name, points.get(anchor, layout.anchors.get(anchor))) for name, anchor in TASK_FOCUS[task]]


def plan_keys(
    layout: Layout,
    task: str,
    duration: float,
    sweep: bool,
    rng: np.random.Generator,
    points: dict[str, np.ndarray],
) -> tuple[list[Key], list[Phase]]:
    """Keyframes and phases for one video: an establishing view (or a whole-bay sweep), an approach, one
    dwell per focus point (slow orbit keeping it centred) and a short retreat."""
    focus = _focus_points(layout, task, points)
    keys: list[Key] = []
    phases: list[Phase] = []
    t_dwell0 = duration * (0.38 if sweep else 0.22)
    centre = np.array([0.0, 0.45, 0.35])
    if sweep:
        sx = 1 if rng.random() < 0.5 else -1
        for k, f in enumerate(np.linspace(-1, 1, 4)):
            look = centre + [sx * f * 0.45, rng.uniform(-0.05, 0.1), 0]
            pos = orbit(look, rng.uniform(0.85, 1.0), sx * f * 25 + rng.uniform(-5, 5), rng.uniform(50, 60))
            keys.append(Key(k * t_dwell0 * 0.22, pos, look))
        phases.append(Phase("sweep", 0.0, keys[-1].t))
    else:
        p0 = focus[0][1]
        look = p0 + (centre - p0) * np.array([0.45, 0.45, 0]) + rng.uniform(-0.05, 0.05, 3) * [1, 1, 0]
        az, el = _stance(layout, look, rng)
        keys.append(Key(0.0, orbit(look, rng.uniform(0.85, 1.0), az + rng.uniform(-15, 15), el), look))
        phases.append(Phase("establish", 0.0, t_dwell0 * 0.45))
    prev_end = keys[-1].t if sweep else phases[-1].end
    t = t_dwell0
    dwell_total = duration * 0.9 - t_dwell0
    stance = None
    for name, p in focus:
        td = dwell_total / len(focus)
        if stance is None:
            az, el = _stance(layout, p, rng)
            d = rng.uniform(0.42, 0.58)
        else:  # a neighbouring part of the same task: stay where we are
            az, el, d = (
                stance[0] + rng.uniform(-8, 8),
                stance[1] + rng.uniform(-4, 4),
                stance[2] + rng.uniform(-0.03, 0.03),
            )
        swing = rng.uniform(12, 20) * (1 if rng.random() < 0.5 else -1) if stance is None else -stance[3]
        stance = (az, el, d, swing)
        n_k = 3
        for k in range(n_k):
            f = k / (n_k - 1)
            look = p + rng.normal(0, 0.008, 3)
            pos = orbit(p, d + rng.uniform(-0.04, 0.04), az + swing * (f - 0.5) * 2, el + rng.uniform(-5, 5))
            keys.append(Key(t + td * (0.1 + 0.8 * f), pos, look))
        d0, d1 = keys[-n_k].t, keys[-1].t
        phases += [Phase("approach", prev_end, d0), Phase("dwell", d0, d1, name)]
        prev_end = d1
        t += td
    last = keys[-1]
    back = last.pos + (last.pos - last.look) * rng.uniform(0.3, 0.5) + rng.uniform(-0.1, 0.1, 3) * [1, 1, 0]
    keys.append(Key(duration, back, last.look + (centre - last.look) * 0.3))
    phases.append(Phase("leave", prev_end, duration + 1e-6))
    for k in keys:
        k.pos = clear_position(layout, k.pos)
    return keys, phases


def _jitter(times: np.ndarray, rng: np.random.Generator, amp: float, dims: int) -> np.ndarray:
    """Smooth hand-held shake (F,dims): three random sinusoids per dimension, total amplitude ~amp."""
    out = np.zeros((len(times), dims))
    for d in range(dims):
        for _ in range(3):
            f = rng.uniform(0.4, 2.5)
            out[:, d] += (
                amp / 3 * rng.uniform(0.5, 1.5) * np.sin(2 * np.pi * f * times + rng.uniform(0, 2 * np.pi))
            )
    return out


def sample_path(
    layout: Layout, keys: list[Key], phases: list[Phase], fps: float, n_frames: int, rng: np.random.Generator
) -> CameraPath:
    """Interpolate keyframes with cubic splines at frame times, add hand-held shake, keep clearances."""
    kt = np.array([k.t for k in keys])
    times = np.arange(n_frames) / fps
    pos = CubicSpline(kt, np.stack([k.pos for k in keys]), bc_type="natural")(times)
    look = PchipInterpolator(kt, np.stack([k.look for k in keys]))(times)  # no overshoot while dwelling
    pos += _jitter(times, rng, 0.006, 3)
    pos = np.stack([clear_position(layout, p, 0.18) for p in pos])
    rot_j = _jitter(times, rng, np.deg2rad(0.7), 3)
    poses = []
    for p, target, rj in zip(pos, look, rot_j, strict=True):
        pose = look_at(p, target)
        r = small_rotation(*rj) @ pose[:, :3]
        poses.append(np.concatenate([r, (-r @ p)[:, None]], axis=1))
    return CameraPath(times, np.stack(poses), pos, phases)


def project(K: np.ndarray, cam_from_world: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N,2) and camera depths (N,) of world points (N,3)."""
    xc = points @ cam_from_world[:, :3].T + cam_from_world[:, 3]
    uv = xc @ K.T
    return uv[:, :2] / uv[:, 2:3], xc[:, 2]
