"""A tabular artifact (one Parquet file) for per-car reports."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pipeline.common.artifacts import write_parquet


@dataclass
class ReportTable:
    name: str
    table: pd.DataFrame

    def save(self, folder: Path) -> None:
        write_parquet(folder / f"{self.name}.parquet", self.table)
        (folder / "name.txt").write_text(self.name)

    @classmethod
    def load(cls, folder: Path) -> ReportTable:
        name = (folder / "name.txt").read_text()
        return cls(name=name, table=pd.read_parquet(folder / f"{name}.parquet"))
