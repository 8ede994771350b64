"""Report plots with matplotlib (axes, units, legends), written atomically as PNG or SVG.

Uses matplotlib's object API on an Agg canvas (no ``pyplot`` global state), so plots can be drawn
from any thread or worker process.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.common.artifacts import write_atomic_bytes
from pipeline.common.pictures import PALETTE, top_view_axes

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

FORMATS = {".png": "png", ".svg": "svg"}
BASELINES = ("chance", "majority")  # drawn dashed, grey-ish: what a curve must beat


def _figure(figsize: tuple[float, float], dpi: int) -> tuple[Figure, FigureCanvasAgg]:
    """A figure on its own Agg canvas. matplotlib is imported here, not with the module: it costs every process
    that imports the asset graph about 0.4 s (with pyparsing), and most of them never draw."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    return fig, FigureCanvasAgg(fig)


def plot_curves(path: Path, x: Sequence[float], curves: Mapping[str, Sequence[float]], title: str, xlabel: str,
                ylabel: str = "PCK (fraction within the threshold)") -> Path:
    """Several named curves over ``x`` (y in [0, 1]) with a legend, saved to ``path`` (.png or .svg)."""
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: plots are written as {' or '.join(FORMATS)}")
    fig, _ = _figure((6.4, 4.2), dpi=120)
    ax = fig.add_subplot()
    for name, ys in curves.items():
        baseline = name in BASELINES
        ax.plot(list(x), list(ys), label=name, linewidth=1.2 if baseline else 2.0,
                linestyle="--" if baseline else "-", color="0.45" if baseline else None)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel, ylim=(0, 1.02), xlim=(min(x), max(x)))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt)
    write_atomic_bytes(path, buffer.getvalue())
    return path


def top_view_image(points: np.ndarray, colours: np.ndarray, cameras: Mapping[str, np.ndarray], title: str,
                   units: str = "model units", size_px: int = 560) -> np.ndarray:
    """Top view of a point cloud with camera paths: points (P, 3) in their colours (P, 3) uint8, each
    entry of ``cameras`` (C, 3) centres drawn as a path in its own colour with a legend. The view looks
    along the normal of the points' best plane; axes in ``units``. Returns (H, W, 3) uint8 RGB."""
    centres = [np.asarray(c, float).reshape(-1, 3) for c in cameras.values()]
    everything = np.concatenate([np.asarray(points, float).reshape(-1, 3), *centres])
    basis = top_view_axes(points if len(points) >= 3 else everything)
    origin = np.median(everything, axis=0) if len(everything) else np.zeros(3)
    fig, canvas = _figure((size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_subplot()
    if len(points):
        xy = (np.asarray(points, float) - origin) @ basis[:2].T
        ax.scatter(xy[:, 0], xy[:, 1], s=0.4, c=np.asarray(colours, float).reshape(-1, 3) / 255, linewidths=0)
        lo, hi = np.percentile(xy, 1, axis=0), np.percentile(xy, 99, axis=0)  # stray points do not zoom out
    else:
        lo, hi = np.zeros(2), np.zeros(2)
    for k, (label, c) in enumerate(zip(cameras, centres, strict=True)):
        if len(c):
            xy = (c - origin) @ basis[:2].T
            ax.plot(xy[:, 0], xy[:, 1], "-o", markersize=2.5, linewidth=1.2, label=label,
                    color=PALETTE[k % len(PALETTE)] / 255)
            lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
    pad = 0.05 * max(float(np.max(hi - lo)), 1e-6)
    ax.set(xlim=(lo[0] - pad, hi[0] + pad), ylim=(lo[1] - pad, hi[1] + pad), title=title,
           xlabel=f"first in-plane axis ({units})", ylabel=f"second in-plane axis ({units})")
    ax.set_aspect("equal", adjustable="box")
    if cameras:
        ax.legend(loc="upper right", fontsize="x-small", markerscale=2)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
