"""Training pairs for text grounding: (narration text, 3D point) per video, then (text, voxel) per car.

Per video (:func:`video_training_points`, no other video involved, so a new video adds its own rows
without touching the others): every narration segment -> its registered frames -> a 2D point per
supervision backend -> back-projected onto the video's own sparse model. Per car model
(:func:`car_training_pairs`): each video's points are mapped into the reference frame through the
alignment graph, the voxel grid is built around the aligned points, and each point becomes a voxel
label. Rows that cannot be used are kept with a ``status`` saying why, so the asset metadata counts them.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from pipeline.alignment.similarity import Sim3
from pipeline.common.artifacts import write_json, write_parquet
from pipeline.grounding.back_projection import (
    BackProjectionConfig,
    CameraView,
    back_project,
    camera_views,
    model_points,
)
from pipeline.grounding.hand_windows import HandDetection
from pipeline.grounding.narration import Cue, Narration
from pipeline.grounding.supervision import FrameLocator, MilConfig, MilFrame, locate_phrases_mil, segment_frames
from pipeline.grounding.voxels import VoxelGrid
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.local_features import Features

POINT_COLUMNS = ["segment", "start", "end", "text", "frame", "backend", "x", "y", "X", "Y", "Z", "status"]
OK = "ok"
BAG_COLUMNS = ["frame", "x", "y", "score", "descriptor"]

_ENGLISH = frozenset(str.split("the a an to and of is it you this that in on with we i your for be can so now "
                               "just get off out up here there then it's let's make sure check remove take"))
_FOREIGN = frozenset(str.split("el la los las de que y en un una es por para con se lo del al le les des et "
                               "est une der die das und ist nicht"))


def looks_english(text: str) -> bool:
    """Cheap language check for narration: mostly ASCII letters and more English than other function words."""
    letters = [c for c in text if c.isalpha()]
    if not letters or sum(c.isascii() for c in letters) < 0.9 * len(letters):
        return False
    words = re.findall(r"[a-z']+", text.lower())
    english, foreign = sum(w in _ENGLISH for w in words), sum(w in _FOREIGN for w in words)
    return english >= foreign and (english > 0 or len(words) <= 3)


def _row(i: int, seg: Cue, frame: str, backend: str, status: str, xy: Sequence[float] | None = None,
         xyz: Sequence[float] | None = None) -> dict:
    xy = (np.nan, np.nan) if xy is None else xy
    xyz = (np.nan, np.nan, np.nan) if xyz is None else xyz
    return {"segment": i, "start": seg.start, "end": seg.end, "text": seg.text, "frame": frame, "backend": backend,
            "x": float(xy[0]), "y": float(xy[1]), "X": float(xyz[0]), "Y": float(xyz[1]), "Z": float(xyz[2]),
            "status": status}


@dataclass
class TrainingPoints:
    """One video's (text, 2D point, 3D point in the video's model frame) rows, with skip reasons."""

    video: str
    table: pd.DataFrame  # POINT_COLUMNS
    bags: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=BAG_COLUMNS))  # see mil_bags

    def counts(self) -> dict[str, int]:
        return {str(k): int(v) for k, v in self.table["status"].value_counts().items()} if len(self.table) else {}

    def save(self, folder: Path) -> None:
        write_parquet(folder / "points.parquet", self.table)
        write_parquet(folder / "bags.parquet", self.bags)

    @classmethod
    def load(cls, folder: Path) -> TrainingPoints:
        bags = folder / "bags.parquet"
        return cls(folder.name, pd.read_parquet(folder / "points.parquet"),
                   pd.read_parquet(bags) if bags.is_file() else pd.DataFrame(columns=BAG_COLUMNS))


def video_training_points(narration: Narration, frames: FrameSet, rec: pycolmap.Reconstruction,
                          locators: Sequence[FrameLocator],
                          per_segment: int = 3, config: BackProjectionConfig | None = None,
                          features: Mapping[str, Features] | None = None,
                          hand_windows: Mapping[int, Sequence[HandDetection]] | None = None) -> TrainingPoints:
    """Rows for every (segment, registered frame, backend); ``rec`` is the video's pycolmap model.

    With ``features`` (frame name -> local features) the used frames' MIL bags are kept too. With
    ``hand_windows`` (segment -> detections inside its window, :func:`hand_window_detections`) the ``hands``
    rows come from those detections instead of from the segment's sampled frames.
    """
    views = camera_views(rec)
    points = model_points(rec)
    images = frames.by_name()
    per_frame = [loc for loc in locators if hand_windows is None or loc.name != "hands"]
    rows: list[dict] = []
    for i, seg in enumerate(narration.segments):
        if not looks_english(seg.text):
            rows.append(_row(i, seg, "", "*", "not_english"))
            continue
        chosen = segment_frames(seg.start, seg.end, frames.names, frames.times, set(views), per_segment)
        if not chosen:
            rows.append(_row(i, seg, "", "*", "no_registered_frame"))
        for name in chosen:
            for locator in per_frame:
                xy = locator.locate(images[name])
                if xy is None:
                    rows.append(_row(i, seg, name, locator.name, "not_located"))
                    continue
                xyz = back_project(views[name], points, xy, config)
                rows.append(_row(i, seg, name, locator.name, OK if xyz is not None else "no_surface", xy, xyz))
        if hand_windows is not None and chosen and len(per_frame) < len(locators):
            rows += _window_rows(i, seg, hand_windows.get(i, ()), views, points, config)
    table = pd.DataFrame(rows, columns=POINT_COLUMNS)
    bags = mil_bags(table, features) if features else pd.DataFrame(columns=BAG_COLUMNS)
    return TrainingPoints(narration.video, table, bags)


def _window_rows(i: int, seg: Cue, detections: Sequence[HandDetection], views: Mapping[str, CameraView],
                 points: np.ndarray, config: BackProjectionConfig | None) -> list[dict]:
    """The ``hands`` rows of one segment from its window's detections (one ``not_located`` row without any)."""
    if not detections:
        return [_row(i, seg, "", "hands", "not_located")]
    rows = []
    for d in detections:
        xyz = back_project(views[d.frame], points, d.xy, config)
        rows.append(_row(i, seg, d.frame, "hands", OK if xyz is not None else "no_surface", d.xy, xyz))
    return rows


PAIR_COLUMNS = ["video", "backend", "segment", "text", "frame", "X", "Y", "Z", "voxel", "status"]


def to_reference(points: Mapping[str, pd.DataFrame], to_ref: Mapping[str, Sim3]) -> pd.DataFrame:
    """All videos' rows with X, Y, Z mapped into the reference frame; unconnected videos get a status."""
    parts = []
    for video, table in sorted(points.items()):
        t = table.copy()
        t.insert(0, "video", video)
        ok = t["status"] == OK
        if video in to_ref:
            xyz = t.loc[ok, ["X", "Y", "Z"]].to_numpy(float).reshape(-1, 3)
            t.loc[ok, ["X", "Y", "Z"]] = to_ref[video].apply(xyz) if len(xyz) else xyz
        else:
            t.loc[ok, "status"] = "video_not_connected"
        parts.append(t)
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["video", *POINT_COLUMNS])


def car_training_pairs(aligned: pd.DataFrame, grid: VoxelGrid) -> pd.DataFrame:
    """Voxel label per aligned row (``PAIR_COLUMNS``); points far from every kept voxel: status ``outside_voxels``."""
    t = aligned.copy()
    t["voxel"] = -1
    ok = (t["status"] == OK).to_numpy()
    if ok.any():
        labels = grid.label(t.loc[ok, ["X", "Y", "Z"]].to_numpy(float))
        t.loc[ok, "voxel"] = labels
        t.loc[t.index[ok][labels < 0], "status"] = "outside_voxels"
    return t[PAIR_COLUMNS].reset_index(drop=True)


def mil_bags(points: pd.DataFrame, features: Mapping[str, Features], limit: int = 512) -> pd.DataFrame:
    """The ``limit`` strongest keypoints (OpenCV pixels) and descriptors of every frame ``points`` uses:
    the instances ``phrase_mil`` compares across videos (kept with the video's training points)."""
    rows = []
    for frame in sorted(set(points["frame"]) - {""}):
        f = features.get(frame)
        if f is None or len(f) == 0:
            continue
        order = np.argsort(-f.scores)[:limit]
        rows += [{"frame": frame, "x": float(x) - 0.5, "y": float(y) - 0.5, "score": float(sc),
                  "descriptor": d.astype(np.float32)}  # COLMAP pixel convention -> OpenCV
                 for (x, y), sc, d in zip(f.keypoints[order], f.scores[order], f.descriptors[order], strict=True)]
    return pd.DataFrame(rows, columns=BAG_COLUMNS)


def _bag_features(bag: pd.DataFrame) -> Features:
    desc = np.stack(bag["descriptor"].to_numpy()).astype(np.float32) if len(bag) else np.zeros((0, 1), np.float32)
    return Features(bag[["x", "y"]].to_numpy(np.float32) + 0.5, desc, bag["score"].to_numpy(np.float32), (0, 0), "bag")


LOCATED_COLUMNS = ["car", "video", "segment", "start", "end", "text", "frame", "x", "y", "status"]


def locate_phrases(videos: Mapping[tuple[str, str], TrainingPoints], embed: Callable[[list[str]], np.ndarray],
                   config: MilConfig | None = None) -> pd.DataFrame:
    """``phrase_mil`` 2D points for every (segment, frame) of every video of every car model.

    ``videos`` maps (car, video) -> its training points (with bags); ``embed`` texts -> (N, d)
    L2-normalised embeddings. Positives may come from any other video, of any car model, whose
    narration means the same: one car model rarely has two videos about the same part.
    """
    keys, frames = [], []
    for (car, video), tp in sorted(videos.items()):
        bags = dict(tuple(tp.bags.groupby("frame"))) if len(tp.bags) else {}
        used = tp.table[tp.table["frame"] != ""].drop_duplicates(["segment", "frame"])
        for r in used.itertuples():
            if r.frame in bags:
                keys.append((car, video, r))
                frames.append(_bag_features(bags[r.frame]))
    if not keys:
        return pd.DataFrame(columns=LOCATED_COLUMNS)
    emb = embed([r.text for _, _, r in keys])
    located = locate_phrases_mil([MilFrame(f"{c}/{v}", emb[i], frames[i]) for i, (c, v, _) in enumerate(keys)],
                                 config)
    rows = [{"car": c, "video": v, "segment": r.segment, "start": r.start, "end": r.end, "text": r.text,
             "frame": r.frame, "x": np.nan if xy is None else float(xy[0]), "y": np.nan if xy is None else float(xy[1]),
             "status": OK if xy is not None else "not_located"}
            for (c, v, r), xy in zip(keys, located, strict=True)]
    return pd.DataFrame(rows, columns=LOCATED_COLUMNS)


def back_project_located(located: pd.DataFrame, models: Mapping[str, object],
                         config: BackProjectionConfig | None = None) -> dict[str, pd.DataFrame]:
    """Per video, ``phrase_mil`` rows (POINT_COLUMNS) back-projected through the video's model."""
    out: dict[str, pd.DataFrame] = {}
    for video, group in located.groupby("video"):
        if video not in models:
            continue
        views, cloud = camera_views(models[video]), model_points(models[video])
        rows = []
        for r in group.itertuples():
            seg = Cue(r.start, r.end, r.text)
            if r.status != OK or r.frame not in views:
                rows.append(_row(r.segment, seg, r.frame, "phrase_mil", "not_located"))
                continue
            xy = np.array([r.x, r.y])
            xyz = back_project(views[r.frame], cloud, xy, config)
            rows.append(_row(r.segment, seg, r.frame, "phrase_mil", OK if xyz is not None else "no_surface", xy, xyz))
        out[str(video)] = pd.DataFrame(rows, columns=POINT_COLUMNS)
    return out


@dataclass
class PhraseLocations:
    """The artifact of the cross-video ``phrase_mil`` step: one 2D point (or a reason) per (segment, frame)."""

    table: pd.DataFrame  # LOCATED_COLUMNS

    def save(self, folder: Path) -> None:
        write_parquet(folder / "located.parquet", self.table)

    @classmethod
    def load(cls, folder: Path) -> PhraseLocations:
        return cls(pd.read_parquet(folder / "located.parquet"))


@dataclass
class GroundingData:
    """The per-car artifact: voxel grid (reference frame) and all training pairs with their status."""

    car: str
    reference: str
    grid: VoxelGrid
    pairs: pd.DataFrame  # PAIR_COLUMNS

    def usable(self, backend: str) -> pd.DataFrame:
        return self.pairs[(self.pairs["backend"] == backend) & (self.pairs["status"] == OK)]

    def save(self, folder: Path) -> None:
        self.grid.save(folder / "voxels.json")
        write_parquet(folder / "pairs.parquet", self.pairs)
        write_json(folder / "info.json", {"car": self.car, "reference": self.reference})

    @classmethod
    def load(cls, folder: Path) -> GroundingData:
        info = json.loads((folder / "info.json").read_text())
        return cls(info["car"], info["reference"], VoxelGrid.load(folder / "voxels.json"),
                   pd.read_parquet(folder / "pairs.parquet"))
