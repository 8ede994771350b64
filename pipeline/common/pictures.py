"""Small diagnostic pictures (RGB uint8 arrays) for asset metadata and reports."""

from __future__ import annotations

import base64
from collections.abc import Sequence

import cv2
import numpy as np
import pycolmap

PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [170, 110, 40], [128, 0, 0]],
    dtype=np.uint8,
)


def top_view_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) rows: the two principal in-plane axes then the normal of the points' best plane."""
    if len(points) < 3:
        return np.eye(3)
    centred = points - np.median(points, axis=0)
    _, _, vt = np.linalg.svd(centred[: min(len(points), 20000)], full_matrices=False)
    return vt


def _fit_canvas(xy: np.ndarray, size: int, keep: np.ndarray | None = None,
                margin: int = 12) -> tuple[np.ndarray, float]:
    """Origin and scale mapping ``xy`` (N, 2) onto the canvas: robust to stray points (1-99 %
    percentiles) but always including every row of ``keep`` (K, 2), e.g. the cameras."""
    lo, hi = np.percentile(xy, 1, axis=0), np.percentile(xy, 99, axis=0)
    if keep is not None and len(keep):
        lo, hi = np.minimum(lo, keep.min(axis=0)), np.maximum(hi, keep.max(axis=0))
    scale = (size - 2 * margin) / max(float(np.max(hi - lo)), 1e-9)
    return lo - margin / scale, scale


def draw_cloud_top_view(points: np.ndarray, colours: np.ndarray, cameras: Sequence[np.ndarray],
                        camera_groups: Sequence[int] | None = None, size: int = 480) -> np.ndarray:
    """Top view of a point cloud with camera centres.

    points (P, 3), colours (P, 3) uint8, cameras: list of (C_k, 3) centre arrays, one per
    group (e.g. per video) drawn in the palette colour of its index. Returns (size, size, 3).
    """
    canvas = np.full((size, size, 3), 255, np.uint8)
    all_centres = np.concatenate([c for c in cameras if len(c)] or [np.zeros((0, 3))])
    basis = top_view_axes(points if len(points) >= 3 else all_centres)
    ref = np.concatenate([points, all_centres]) if len(points) else all_centres
    if len(ref) == 0:
        return canvas
    origin, scale = _fit_canvas(ref @ basis[:2].T, size, keep=all_centres @ basis[:2].T)

    def to_px(xyz: np.ndarray) -> np.ndarray:
        return ((xyz @ basis[:2].T - origin) * scale).astype(int)

    if len(points):
        px = to_px(points)
        ok = np.all((px >= 0) & (px < size), axis=1)
        canvas[px[ok, 1], px[ok, 0]] = colours[ok]
    for k, centres in enumerate(cameras):
        colour = tuple(int(c) for c in PALETTE[(camera_groups[k] if camera_groups else k) % len(PALETTE)])
        pts = to_px(centres)
        for a, b in zip(pts[:-1], pts[1:], strict=False):
            cv2.line(canvas, tuple(map(int, a)), tuple(map(int, b)), colour, 1, cv2.LINE_AA)
        for p in pts:
            cv2.circle(canvas, tuple(map(int, p)), 3, colour, -1, cv2.LINE_AA)
    return canvas


def draw_top_view(rec: pycolmap.Reconstruction, size: int = 480) -> np.ndarray:
    """Top view of one reconstruction: points in their colours, camera centres in red."""
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    cols = np.array([p.color for p in rec.points3D.values()], dtype=np.uint8).reshape(-1, 3)
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    centres = np.array([im.projection_center() for im in images]).reshape(-1, 3)
    return draw_cloud_top_view(pts, cols, [centres], size=size)


def draw_keypoints(image: np.ndarray, keypoints: np.ndarray, colour: tuple[int, int, int] = (0, 255, 0)) -> np.ndarray:
    """Copy of ``image`` (H, W, 3) with ``keypoints`` (N, 2, COLMAP convention) drawn as dots."""
    out = image.copy()
    for x, y in np.asarray(keypoints).reshape(-1, 2):
        cv2.circle(out, (int(x - 0.5), int(y - 0.5)), 2, colour, -1, cv2.LINE_AA)
    return out


def png_markdown(image_rgb: np.ndarray, title: str, max_width: int = 480) -> str:
    """Markdown with the picture embedded as a base64 PNG (rendered by the Dagster UI)."""
    s = max_width / image_rgb.shape[1]
    if s < 1:
        image_rgb = cv2.resize(image_rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        return f"({title}: picture could not be encoded)"
    return f"![{title}](data:image/png;base64,{base64.b64encode(buf.tobytes()).decode()})"
