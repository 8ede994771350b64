"""Plain-text tables for terminals (the CLI and the benchmarks print these)."""

from __future__ import annotations

import math

import pandas as pd


def format_table(df: pd.DataFrame, floatfmt: str = ".3g") -> str:
    """Plain-text table for terminals."""
    if df.empty:
        return "(no rows)"

    def fmt(v: object) -> str:
        if isinstance(v, float):
            return "-" if math.isnan(v) else format(v, floatfmt)
        return str(v)

    cells = [[str(c) for c in df.columns]] + [[fmt(v) for v in row] for row in df.itertuples(index=False)]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
