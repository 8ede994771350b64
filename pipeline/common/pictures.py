"""Small diagnostic pictures (RGB uint8 arrays) for asset metadata and reports."""

from __future__ import annotations

import base64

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


def draw_top_view(rec: pycolmap.Reconstruction, size: int = 480) -> np.ndarray:
    """Top view of one reconstruction (matplotlib): points in their colours, the camera path."""
    from pipeline.common.plots import top_view_image

    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    cols = np.array([p.color for p in rec.points3D.values()], dtype=np.uint8).reshape(-1, 3)
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    centres = np.array([im.projection_center() for im in images]).reshape(-1, 3)
    return top_view_image(pts, cols, {"cameras": centres}, "top view", size_px=size)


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
