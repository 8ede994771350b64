"""The voxel vocabulary of text grounding (paper section 5, implementation details).

The axis-aligned box around a car model's aligned points is split into ``divisions`` parts per
axis (20 -> 8000 voxels); only the ``keep`` voxels holding the most points (500) are classes of
the grounding classifier, since most of the box above a flat engine bay is empty. A 3D point
outside every kept voxel is labelled with the nearest kept voxel when it lies within
``snap_voxels`` voxel sizes of it, else it gets no label.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common.artifacts import write_json


@dataclass(frozen=True)
class VoxelGrid:
    origin: np.ndarray  # (3,) lower corner of the box
    size: np.ndarray  # (3,) voxel edge lengths
    divisions: int
    cells: np.ndarray  # (K, 3) int grid indices of the kept voxels, class k = row k
    counts: np.ndarray  # (K,) points per kept voxel

    @property
    def num_classes(self) -> int:
        return len(self.cells)

    @property
    def centres(self) -> np.ndarray:
        """(K, 3) voxel centres in the model frame."""
        return self.origin + (self.cells + 0.5) * self.size

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) int grid index of each point (clipped to the box)."""
        idx = np.floor((np.asarray(points, float).reshape(-1, 3) - self.origin) / self.size).astype(int)
        return np.clip(idx, 0, self.divisions - 1)

    def label(self, points: np.ndarray, snap_voxels: float = 1.5) -> np.ndarray:
        """(N,) class of each point (N, 3): its kept voxel, else the nearest within ``snap_voxels``, else -1."""
        points = np.asarray(points, float).reshape(-1, 3)
        if len(points) == 0 or self.num_classes == 0:
            return np.full(len(points), -1, int)
        from scipy.spatial import cKDTree  # where used: the asset graph loads without scipy

        dist, nearest = cKDTree(self.centres).query(points)
        return np.where(dist <= snap_voxels * float(np.linalg.norm(self.size)), nearest, -1).astype(int)

    def to_json(self) -> dict[str, object]:
        return {"origin": self.origin.tolist(), "size": self.size.tolist(), "divisions": self.divisions,
                "cells": self.cells.tolist(), "counts": self.counts.tolist()}

    @classmethod
    def from_json(cls, raw: dict) -> VoxelGrid:
        return cls(np.asarray(raw["origin"], float), np.asarray(raw["size"], float), int(raw["divisions"]),
                   np.asarray(raw["cells"], int).reshape(-1, 3), np.asarray(raw["counts"], int))

    def save(self, path: Path) -> None:
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: Path) -> VoxelGrid:
        return cls.from_json(json.loads(path.read_text()))


def build_voxel_grid(points: np.ndarray, divisions: int = 20, keep: int = 500,
                     trim_quantile: float = 0.005) -> VoxelGrid:
    """Voxel grid over ``points`` (N, 3); the box drops the ``trim_quantile`` outliers of each axis.

    Raises ``ValueError`` for fewer than 4 points (no box to split).
    """
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 4:
        raise ValueError(f"a voxel grid needs at least 4 points, got {len(points)}")
    lo, hi = np.quantile(points, trim_quantile, axis=0), np.quantile(points, 1 - trim_quantile, axis=0)
    size = np.maximum(hi - lo, 1e-9) / divisions
    grid = VoxelGrid(lo, size, divisions, np.zeros((0, 3), int), np.zeros(0, int))
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    cells, counts = np.unique(grid.cell_of(points[inside]), axis=0, return_counts=True)
    order = np.argsort(-counts, kind="stable")[:keep]
    return VoxelGrid(lo, size, divisions, cells[order], counts[order])
