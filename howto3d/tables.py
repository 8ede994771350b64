"""Plain-text tables for terminals (the CLI and the benchmarks print these)."""

from __future__ import annotations

import json
import math
from pathlib import Path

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


def print_rows(rows: list[dict], json_path: Path | None = None) -> None:
    """A benchmark's result rows: printed as a table, and written as JSON when a path is given."""
    print(format_table(pd.DataFrame(rows)))
    if json_path is not None:
        Path(json_path).write_text(json.dumps(rows, indent=1, default=str))
