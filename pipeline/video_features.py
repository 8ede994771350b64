"""Per-video containers of local features and matches, stored as Parquet tables.

``features.parquet``: one row per keypoint (frame, x, y, score, descriptor as a fixed-size
float32 list); ``frames.parquet``: one row per frame (name, width, height, count).
``matches.parquet``: one row per match (frame_a, frame_b, index_a, index_b) where indices
refer to the keypoint order of each frame.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.artifacts import write_json, write_parquet
from pipeline.local_features import Features


@dataclass
class VideoFeatures:
    """Local features of every sampled frame of one video (frame order = FrameSet order)."""

    video: str
    backend: str
    names: list[str]
    features: list[Features]

    def __len__(self) -> int:
        return len(self.names)

    def keypoint_counts(self) -> list[int]:
        return [len(f) for f in self.features]

    def save(self, folder: Path) -> None:
        dim = max((f.descriptors.shape[1] for f in self.features if f.descriptors.ndim == 2), default=0)
        frame_idx = np.concatenate([np.full(len(f), i, np.int32) for i, f in enumerate(self.features)] or [[]])
        kps = np.concatenate([f.keypoints.reshape(-1, 2) for f in self.features] or [np.zeros((0, 2))])
        scores = np.concatenate([f.scores.reshape(-1) for f in self.features] or [np.zeros(0)])
        desc = np.concatenate([f.descriptors.reshape(-1, dim) for f in self.features] or [np.zeros((0, dim))])
        flat = pa.array(desc.astype(np.float32).reshape(-1))
        table = pa.table({
            "frame": pa.array(frame_idx.astype(np.int32)),
            "x": pa.array(kps[:, 0].astype(np.float32)),
            "y": pa.array(kps[:, 1].astype(np.float32)),
            "score": pa.array(scores.astype(np.float32)),
            "descriptor": pa.FixedSizeListArray.from_arrays(flat, dim) if dim else pa.nulls(len(kps)),
        })
        pq.write_table(table, folder / "features.parquet")  # the folder itself is renamed atomically
        write_parquet(folder / "frames.parquet", pd.DataFrame({
            "name": self.names,
            "width": [f.image_size[0] for f in self.features],
            "height": [f.image_size[1] for f in self.features],
            "keypoints": self.keypoint_counts(),
        }))
        write_json(folder / "meta.json", {"video": self.video, "backend": self.backend, "descriptor_dim": dim})

    @classmethod
    def load(cls, folder: Path) -> VideoFeatures:
        meta = json.loads((folder / "meta.json").read_text())
        frames = pd.read_parquet(folder / "frames.parquet")
        table = pq.read_table(folder / "features.parquet")
        dim = int(meta["descriptor_dim"])
        frame = table["frame"].to_numpy()
        xy = np.stack([table["x"].to_numpy(), table["y"].to_numpy()], 1).astype(np.float32)
        scores = table["score"].to_numpy().astype(np.float32)
        desc = (table["descriptor"].combine_chunks().flatten().to_numpy().reshape(-1, dim).astype(np.float32)
                if dim else np.zeros((len(xy), 0), np.float32))
        feats = []
        for i, row in enumerate(frames.itertuples()):
            sel = frame == i
            feats.append(Features(keypoints=xy[sel], descriptors=desc[sel], scores=scores[sel],
                                  image_size=(int(row.width), int(row.height)), backend=meta["backend"]))
        return cls(video=meta["video"], backend=meta["backend"], names=[str(n) for n in frames["name"]],
                   features=feats)


@dataclass
class VideoMatches:
    """Pairwise keypoint matches between the frames of one video."""

    video: str
    matcher: str
    pairs: dict[tuple[int, int], np.ndarray]  # (i, j) -> (M, 2) keypoint indices

    def num_matches(self) -> int:
        return int(sum(len(m) for m in self.pairs.values()))

    def save(self, folder: Path) -> None:
        rows = [(i, j, m) for (i, j), m in self.pairs.items() if len(m)]
        table = pd.DataFrame({
            "frame_a": np.concatenate([np.full(len(m), i, np.int32) for i, _, m in rows] or [[]]).astype(np.int32),
            "frame_b": np.concatenate([np.full(len(m), j, np.int32) for _, j, m in rows] or [[]]).astype(np.int32),
            "index_a": np.concatenate([m[:, 0] for *_, m in rows] or [[]]).astype(np.int32),
            "index_b": np.concatenate([m[:, 1] for *_, m in rows] or [[]]).astype(np.int32),
        })
        write_parquet(folder / "matches.parquet", table)
        write_json(folder / "meta.json", {"video": self.video, "matcher": self.matcher,
                                          "pairs": [[i, j] for (i, j) in self.pairs]})

    @classmethod
    def load(cls, folder: Path) -> VideoMatches:
        meta = json.loads((folder / "meta.json").read_text())
        table = pd.read_parquet(folder / "matches.parquet")
        pairs: dict[tuple[int, int], np.ndarray] = {(int(i), int(j)): np.zeros((0, 2), np.int64)
                                                    for i, j in meta["pairs"]}
        for (i, j), grp in table.groupby(["frame_a", "frame_b"]):
            pairs[(int(i), int(j))] = grp[["index_a", "index_b"]].to_numpy(np.int64)
        return cls(video=meta["video"], matcher=meta["matcher"], pairs=pairs)


def names_to_images(names: Sequence[str], images: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    return dict(zip(names, images, strict=True))
