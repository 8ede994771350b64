"""Report plots with matplotlib (axes, units, legends), written atomically as PNG or SVG.

Uses matplotlib's object API on an Agg canvas (no ``pyplot`` global state), so plots can be drawn
from any thread or worker process.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.common.artifacts import write_atomic_bytes

FORMATS = {".png": "png", ".svg": "svg"}
BASELINES = ("chance", "majority")  # drawn dashed, grey-ish: what a curve must beat


def plot_curves(path: Path, x: Sequence[float], curves: Mapping[str, Sequence[float]], title: str, xlabel: str,
                ylabel: str = "PCK (fraction within the threshold)") -> Path:
    """Several named curves over ``x`` (y in [0, 1]) with a legend, saved to ``path`` (.png or .svg)."""
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: plots are written as {' or '.join(FORMATS)}")
    fig = Figure(figsize=(6.4, 4.2), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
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
