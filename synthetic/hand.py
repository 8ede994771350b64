"""A simple right hand + forearm + sleeve mesh and its animation near the manipulated object.

Hand frame (metres): origin at the palm centre, +x towards the finger tips, +z out of the back of the
hand, +y = z x x (the thumb side of a right hand).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry as g
from . import textures as tx
from .layout import Part


def _finger(base: np.ndarray, length: float, radius: float, curl_deg: float, spread: float) -> g.Mesh:
    """Finger as a tapered tube bending towards the palm side (-z), with a rounded tip."""
    pts = [base]
    d = np.array([np.cos(spread), np.sin(spread), 0.0])
    seg = [0.45, 0.32, 0.23]
    ang = 0.0
    for k, frac in enumerate(seg):
        ang += np.deg2rad(curl_deg) * (0.6 + 0.4 * k)
        step = np.array([d[0] * np.cos(ang), d[1] * np.cos(ang), -np.sin(ang)]) * length * frac
        pts.append(pts[-1] + step)
    pts = np.array(pts)
    radii = np.linspace(radius, radius * 0.85, len(pts))
    tip = g.sphere(pts[-1], [radii[-1]] * 3, seg=8)
    return g.concat([g.tube(pts, radii, seg=8), tip])


def hand_parts(rng: np.random.Generator) -> list[Part]:
    """Skin-textured hand with fingers and thumb, forearm and a cloth sleeve (group ``hand``)."""
    scale = rng.uniform(0.92, 1.08)
    curl = rng.uniform(20, 40)
    skin = [g.sphere([0, 0, 0], [0.047, 0.041, 0.016], seg=12)]
    for y, length in zip((-0.03, -0.01, 0.01, 0.03), (0.058, 0.078, 0.086, 0.078), strict=True):
        skin.append(_finger(np.array([0.038, y, 0.0]), length, 0.0088, curl, y * 1.5))
    thumb = [[0.0, 0.034, -0.006], [0.025, 0.055, -0.014], [0.048, 0.064, -0.024], [0.066, 0.068, -0.032]]
    skin.append(g.tube(thumb, [0.0115, 0.0105, 0.0095, 0.009], seg=8))
    skin.append(g.sphere(thumb[-1], [0.009] * 3, seg=8))
    skin.append(g.tube([[-0.03, 0, 0.0], [-0.1, 0, 0.004], [-0.2, 0, 0.01]], [0.024, 0.027, 0.032], seg=12))
    mesh = g.concat(skin)
    tone = np.array([1.0, 0.92, 0.88]) * rng.uniform(0.55, 1.1)
    sleeve = g.tube([[-0.17, 0, 0.004], [-0.3, 0, 0.012], [-0.45, 0, 0.02]], [0.038, 0.043, 0.046], seg=12)
    sleeve_tint = tuple(float(v) for v in rng.uniform(0.2, 1.1, 3))
    return [
        Part(
            "hand_skin", "hand", g.Mesh(mesh.pos * scale, mesh.nrm, mesh.uv), tx.SKIN, tuple(tone), 0.15, 0.1
        ),
        Part(
            "hand_sleeve",
            "hand",
            g.Mesh(sleeve.pos * scale, sleeve.nrm, sleeve.uv),
            tx.CLOTH,
            sleeve_tint,
            0.02,
            0.3,
        ),
    ]


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


@dataclass
class HandAction:
    """The hand reaches to ``grip`` (3,) during [t0, t1] s, arriving from ``approach`` (3,, unit)."""

    t0: float
    t1: float
    grip: np.ndarray
    approach: np.ndarray
    fingers: np.ndarray
    back: np.ndarray


def plan_action(
    obj: np.ndarray, cam_from_world: np.ndarray, t0: float, t1: float, rng: np.random.Generator
) -> HandAction:
    """Hand reaching from the lower image border towards a point beside ``obj`` (3,), seen by the camera
    pose (3,4) at the middle of the dwell."""
    r = cam_from_world[:, :3]
    cam_pos = -r.T @ cam_from_world[:, 3]
    right, down = r[0], r[1]
    side = 1.0 if rng.random() < 0.7 else -1.0
    to_cam = cam_pos - obj
    to_cam /= np.linalg.norm(to_cam)
    arm = 0.5 * to_cam + 0.65 * down + 0.35 * side * right
    arm /= np.linalg.norm(arm)
    grip = obj + np.array([0, 0, 0.045]) + side * right * rng.uniform(0.04, 0.07) + arm * 0.05
    fingers = -arm + np.array([0, 0, -0.25])
    fingers /= np.linalg.norm(fingers)
    back = to_cam - (to_cam @ fingers) * fingers
    back /= np.linalg.norm(back)
    return HandAction(t0, t1, grip, arm, fingers, back)


def hand_pose(action: HandAction, t: float) -> np.ndarray | None:
    """world_from_hand (4,4) at time t (s), or None when the hand is out of the picture."""
    if not action.t0 <= t <= action.t1:
        return None
    ramp = min(0.9, (action.t1 - action.t0) / 3)
    a = _smoothstep((t - action.t0) / ramp) * _smoothstep((action.t1 - t) / ramp)
    wobble = 0.008 * np.array([np.sin(5.1 * t), np.sin(3.7 * t + 1.0), np.sin(4.3 * t + 2.0)])
    pos = action.grip + (1 - a) * 0.4 * action.approach + wobble
    x = action.fingers
    z = action.back
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    m[:3, 3] = pos
    return m
