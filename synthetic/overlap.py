"""Every generated video shares views with another video of its car model (issue 14, item 2).

Real collections of one task on one car model overlap: people film the same engine bay. The generator keeps
that true by construction: before rendering, each video's true camera path is checked for co-visible bay
surface with the car's other videos, and a video that shares too little is re-shot as a sweep of the whole
bay first (:func:`ensure_overlap`). The check is geometric (frustum and depth, no occlusion): it is cheap
(about a second per car) and it runs before a single frame is rendered.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np

from . import camera as cam
from .layout import Layout

GRID = 24  # surface samples per side of the bay
MAX_DEPTH_M = 1.5  # farther surface is too small in the image to be matched
MIN_FRAMES = 3  # a surface sample counts as seen by a video in at least this many of its frames
MIN_SHARED = 30  # co-visible samples (of GRID^2) for two videos to overlap, as eval align's min_points
FRAME_STEP = 2  # every 2nd frame of the path: the pipeline samples about one in four


def surface_samples(layout: Layout, grid: int = GRID) -> np.ndarray:
    """``(grid^2, 3)`` points on top of the bay's parts (world metres) over its whole footprint."""
    xs = np.linspace(-0.6, 0.6, grid)
    ys = np.linspace(0.05, 0.8, grid)
    return np.array([[x, y, layout.height_at(x, y)] for x in xs for y in ys])


def seen_samples(K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int, points: np.ndarray,
                 min_frames: int = MIN_FRAMES) -> np.ndarray:
    """``(P,)`` bool: the points in front of the camera, within MAX_DEPTH_M and inside the image in at least
    ``min_frames`` of the poses ``cam_from_world`` (F, 3, 4)."""
    counts = np.zeros(len(points), int)
    for pose in cam_from_world[::FRAME_STEP]:
        uv, depth = cam.project(K, pose, points)
        counts += ((depth > 0.05) & (depth < MAX_DEPTH_M) & (uv[:, 0] >= 0) & (uv[:, 0] < width)
                   & (uv[:, 1] >= 0) & (uv[:, 1] < height))
    return counts >= min_frames


def shared_samples(seen: Mapping[str, np.ndarray]) -> dict[str, tuple[str | None, int]]:
    """``{video: (the other video sharing most samples, how many)}``; (None, 0) for a video alone."""
    out = {}
    for video, own in seen.items():
        counts = {other: int((own & theirs).sum()) for other, theirs in seen.items() if other != video}
        best = max(counts, key=lambda o: (counts[o], o), default=None)
        out[video] = (best, counts.get(best, 0) if best is not None else 0)
    return out


def ensure_overlap(plans: Sequence, seen_of: Callable[[object], np.ndarray], min_shared: int = MIN_SHARED,
                   progress: Callable[[str], None] | None = None) -> list:
    """The video plans with every video that shares fewer than ``min_shared`` samples with all the others
    re-planned as a sweep (``sweep=True``: the whole bay first), the least-overlapping first, one at a time,
    until each overlaps another or is a sweep already. ``seen_of(plan)`` gives a plan's seen samples (P,).
    A car model with one video is left as it is."""
    plans = list(plans)
    if len(plans) < 2:
        return plans
    seen = {p.video_id: seen_of(p) for p in plans}
    while True:
        shared = shared_samples(seen)
        short = [p for p in plans if shared[p.video_id][1] < min_shared and not p.sweep]
        if not short:
            return plans
        worst = min(short, key=lambda p: (shared[p.video_id][1], p.video_id))
        i = plans.index(worst)
        plans[i] = replace(worst, sweep=True)
        seen[worst.video_id] = seen_of(plans[i])
        if progress is not None:
            progress(f"{worst.video_id}: shares {shared[worst.video_id][1]} of {len(seen[worst.video_id])} bay "
                     f"samples with the other videos (need {min_shared}); re-planned as a sweep")
