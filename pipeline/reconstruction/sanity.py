"""Model sanity check: catch registered cameras that are wrong although their reprojection error is low.

Not in the paper; added for real footage, where repeated parts (identical covers, facades) let
COLMAP register a camera or a block of cameras at a self-consistent but wrong place. Two tests that
reprojection error does not make:

- **View-graph consistency.** Each frame's best-matched pairs (``max_neighbours``) get a free two-view
  fit of their raw matches (GC-RANSAC essential matrix in normalised camera coordinates, then its relative
  pose), compared with the relative pose of the two cameras in the model. A pair *agrees* when the
  rotations differ by at most ``max_rotation_deg``, the translation directions by at most
  ``max_translation_deg`` (where parallax fixes the direction), and the model's epipolar geometry
  explains at least ``min_support`` of the free fit's inliers. A camera is suspect when the pairs that
  agree carry less than ``min_agreeing_fraction`` of its matches (weighted by the free fit's inliers);
  suspects are taken out worst first, and the fractions of the others recomputed without them.
- **Weak parts.** The co-visibility graph (cameras, shared 3D points) is cut where it is thinnest
  (Stoer-Wagner); when the cut shares less than ``weak_cut_ratio`` of the smaller side's own co-visibility,
  the model is two blocks held together by a few points, and the smaller block is split off.

:func:`check_model` returns what it found; :func:`apply_check` de-registers those frames.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pandas as pd
import pycolmap

from pipeline.common.geometry import rotation_angle_deg
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.matching import sampson_distance, skew

# what the check imports on its first use (0.4-0.5 s): a runner may import them ahead, beside COLMAP's mapping
IMPORTS = ("networkx", "scipy.sparse")

if TYPE_CHECKING:  # imported where used: the asset graph and a command's start load without it
    import networkx as nx


@dataclass(frozen=True)
class SanityConfig:
    min_pair_matches: int = 30  # raw matches a frame pair needs to take part
    max_neighbours: int = 6  # pairs checked per frame: those with the most raw matches
    epipolar_px: float = 4.0  # Sampson distance of an inlier, pixels
    max_rotation_deg: float = 5.0  # the free and the model's relative rotation may differ this much
    max_translation_deg: float = 30.0  # ... and the translation directions, where parallax fixes them
    min_parallax_deg: float = 2.0  # median ray angle below which the translation direction is not checked
    min_support: float = 0.5  # the model's geometry must explain this fraction of the free fit's inliers
    min_agreeing_fraction: float = 0.5  # share of a camera's (weighted) pairs that must agree
    min_free_inliers: int = 20  # a free fit with fewer inliers says nothing
    weak_cut_ratio: float = 0.02  # split when the thinnest cut < this x the smaller side's co-visibility
    min_block: int = 2  # smaller sides below this many cameras are left to the pair test
    num_threads: int = -1  # threads of the free fits (-1: every core); SfM passes its own share of the cores


@dataclass
class ModelCheck:
    """What :func:`check_model` found: suspect cameras (name -> reason), frames split off, and one row per
    checked pair (:data:`PAIR_COLUMNS`)."""

    suspects: dict[str, str] = field(default_factory=dict)
    split_off: list[str] = field(default_factory=list)
    pairs: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=PAIR_COLUMNS))
    weakest_cut_ratio: float = float("nan")

    @property
    def removed(self) -> list[str]:
        return sorted(set(self.suspects) | set(self.split_off))

    def summary(self) -> dict[str, object]:
        pairs = self.pairs
        return {"suspect_frames": len(self.suspects), "split_off_frames": len(self.split_off),
                "checked_pairs": len(pairs), "agreeing_pairs": int(pairs["agrees"].sum()) if len(pairs) else 0,
                "median_pair_rotation_error_deg": float(pairs["rotation_error_deg"].median()) if len(pairs)
                else float("nan"),
                "weakest_cut_ratio": self.weakest_cut_ratio if np.isfinite(self.weakest_cut_ratio) else float("nan")}


def _registered(rec: pycolmap.Reconstruction) -> dict[str, pycolmap.Image]:
    return {im.name: im for im in rec.images.values() if im.has_pose}


def _model_relative(image_a: pycolmap.Image, image_b: pycolmap.Image) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,))`` of camera B from camera A in the model."""
    b_from_a = image_b.cam_from_world() * image_a.cam_from_world().inverse()
    return b_from_a.rotation.matrix(), np.asarray(b_from_a.translation, float)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _rays(normalised: np.ndarray) -> np.ndarray:
    rays = np.hstack([normalised, np.ones((len(normalised), 1))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def pair_agreement(rec: pycolmap.Reconstruction, image_a: pycolmap.Image, image_b: pycolmap.Image,
                   xy_a: np.ndarray, xy_b: np.ndarray, config: SanityConfig) -> dict[str, float] | None:
    """The free relative pose of ``(M, 2)`` matches ``xy_a <-> xy_b`` (COLMAP pixel convention) against the
    model's: rotation error, translation-direction error (``nan`` below ``min_parallax_deg``, where the
    direction is not determined), free and model inliers. ``None`` when the free fit fails."""
    cam_a, cam_b = rec.cameras[image_a.camera_id], rec.cameras[image_b.camera_id]
    na, nb = cam_a.cam_from_img(xy_a.astype(float)), cam_b.cam_from_img(xy_b.astype(float))
    threshold = config.epipolar_px / (0.5 * (cam_a.mean_focal_length() + cam_b.mean_focal_length()))
    # USAC_ACCURATE (GC-RANSAC with local optimisation): on exact synthetic pairs its rotation is within 0.2 deg,
    # where USAC_MAGSAC in normalised coordinates was off by up to 9 deg.
    e_free, mask = cv2.findEssentialMat(na, nb, np.eye(3), method=cv2.USAC_ACCURATE, prob=0.999,
                                        threshold=threshold)
    if e_free is None or e_free.shape != (3, 3) or mask is None or int(mask.sum()) < config.min_free_inliers:
        return None
    inl = mask.ravel().astype(bool)
    _, r_free, t_free, _ = cv2.recoverPose(e_free, na[inl], nb[inl], np.eye(3))
    r_model, t_model = _model_relative(image_a, image_b)
    model_inliers = int((sampson_distance(skew(t_model) @ r_model, na, nb) < threshold).sum())
    parallax = np.degrees(np.arccos(np.clip(np.sum((_rays(na[inl]) @ r_model.T) * _rays(nb[inl]), 1), -1, 1)))
    t_err = _angle_deg(t_free.ravel(), t_model) if np.median(parallax) >= config.min_parallax_deg else np.nan
    return {"free_inliers": int(inl.sum()), "model_inliers": model_inliers,
            "rotation_error_deg": rotation_angle_deg(r_free.T @ r_model), "translation_error_deg": t_err}


def _checked_pairs(matches: Mapping[tuple[int, int], np.ndarray], config: SanityConfig) -> list[tuple[int, int]]:
    """Each frame's ``max_neighbours`` pairs with the most raw matches (the pairs that shape its pose)."""
    ranked: dict[int, list[tuple[int, tuple[int, int]]]] = {}
    for pair, m in matches.items():
        if len(m) >= config.min_pair_matches:
            for frame in pair:
                ranked.setdefault(frame, []).append((len(m), pair))
    keep = {pair for lst in ranked.values() for _, pair in sorted(lst, reverse=True)[:config.max_neighbours]}
    return sorted(keep)


PAIR_COLUMNS = ["frame_a", "frame_b", "free_inliers", "model_inliers", "rotation_error_deg",
                "translation_error_deg", "agrees"]


def pair_table(rec: pycolmap.Reconstruction, names: Sequence[str], features: Sequence[Features],
               matches: Mapping[tuple[int, int], np.ndarray], config: SanityConfig) -> pd.DataFrame:
    """:func:`pair_agreement` of the registered frame pairs :func:`_checked_pairs` picks, one row each.

    The free fits run on ``config.num_threads`` threads (-1: every core; OpenCV releases the GIL, and USAC sets its
    random state per call, so the rows do not depend on the number of threads: checked identical to the serial
    loop on demo and real models)."""
    images = _registered(rec)
    jobs = [(i, j) for i, j in _checked_pairs(matches, config) if names[i] in images and names[j] in images]

    def fit(pair: tuple[int, int]) -> dict[str, float] | None:
        i, j = pair
        m = matches[pair]
        return pair_agreement(rec, images[names[i]], images[names[j]], features[i].keypoints[m[:, 0]],
                              features[j].keypoints[m[:, 1]], config)

    threads = (os.cpu_count() or 1) if config.num_threads < 1 else config.num_threads
    with ThreadPoolExecutor(max_workers=max(1, min(len(jobs), threads))) as pool:
        found_all = list(pool.map(fit, jobs))
    rows = []
    for (i, j), found in zip(jobs, found_all, strict=True):
        if found is None:
            continue
        agrees = (found["rotation_error_deg"] <= config.max_rotation_deg
                  and not found["translation_error_deg"] > config.max_translation_deg
                  and found["model_inliers"] >= config.min_support * found["free_inliers"])
        rows.append({"frame_a": names[i], "frame_b": names[j], **found, "agrees": agrees})
    return pd.DataFrame(rows, columns=PAIR_COLUMNS)


def _agreeing_fractions(pairs: pd.DataFrame, excluded: set[str]) -> dict[str, float]:
    weights: dict[str, list[float]] = {}
    for row in pairs.itertuples():
        if row.frame_a in excluded or row.frame_b in excluded:
            continue
        agree = float(row.agrees)
        for name in (row.frame_a, row.frame_b):
            total, good = weights.get(name, [0.0, 0.0])
            weights[name] = [total + row.free_inliers, good + agree * row.free_inliers]
    return {name: good / total for name, (total, good) in weights.items() if total > 0}


def inconsistent_cameras(pairs: pd.DataFrame, config: SanityConfig) -> dict[str, str]:
    """Cameras whose pairs mostly disagree with the model, taken out worst first (name -> reason)."""
    suspects: dict[str, str] = {}
    while True:
        fractions = _agreeing_fractions(pairs, set(suspects))
        worst = min(fractions.items(), key=lambda kv: (kv[1], kv[0]), default=None)
        if worst is None or worst[1] >= config.min_agreeing_fraction:
            return suspects
        suspects[worst[0]] = (f"pose disagrees with its two-view geometries: {worst[1]:.0%} of its matched "
                              f"pairs agree (need {config.min_agreeing_fraction:.0%})")


def covisibility_graph(rec: pycolmap.Reconstruction, exclude: set[str] = frozenset()) -> nx.Graph:
    """Registered cameras (by name) linked by the number of 3D points they both observe."""
    import networkx as nx
    from scipy import sparse

    names = {im.image_id: im.name for im in rec.images.values() if im.has_pose and im.name not in exclude}
    ids = sorted(names)  # column k of the observation matrix is camera ids[k]
    column = {image_id: k for k, image_id in enumerate(ids)}
    rows, cols = [], []
    for row, point in enumerate(rec.points3D.values()):
        seen = {column[el.image_id] for el in point.track.elements if el.image_id in column}
        rows.extend([row] * len(seen))
        cols.extend(seen)
    # observations (points x cameras, 0/1); its Gram matrix counts the points each two cameras share
    seen_by = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(max(rec.num_points3D(), 1), len(column)))
    shared = sparse.triu(seen_by.T @ seen_by, k=1).tocoo()
    graph = nx.Graph()
    graph.add_nodes_from(names.values())
    graph.add_weighted_edges_from((names[ids[a]], names[ids[b]], int(w)) for a, b, w in
                                  zip(shared.row, shared.col, shared.data, strict=True))
    return graph


def weak_block(graph: nx.Graph, config: SanityConfig) -> tuple[list[str], float]:
    """The smaller side of the thinnest cut when it is a block held by a few points, else ``[]``; and the
    cut's ratio (cut weight / the smaller side's internal co-visibility)."""
    import networkx as nx

    if graph.number_of_nodes() == 0:
        return [], float("nan")
    parts = sorted(nx.connected_components(graph), key=len)
    if len(parts) > 1:  # no shared point at all: everything but the largest part is split off
        return sorted(set().union(*parts[:-1])), 0.0
    if graph.number_of_nodes() < 2 * config.min_block:
        return [], float("nan")
    cut, (side_a, side_b) = nx.stoer_wagner(graph)
    small = min(side_a, side_b, key=len)
    internal = graph.subgraph(small).size(weight="weight")
    ratio = cut / internal if internal else float("inf")
    if len(small) >= config.min_block and ratio < config.weak_cut_ratio:
        return sorted(small), ratio
    return [], ratio


def check_model(rec: pycolmap.Reconstruction, names: Sequence[str], features: Sequence[Features],
                matches: Mapping[tuple[int, int], np.ndarray], config: SanityConfig | None = None) -> ModelCheck:
    """Suspect cameras and weakly attached blocks of a per-video model (nothing is changed)."""
    config = config or SanityConfig()
    pairs = pair_table(rec, names, features, matches, config)
    suspects = inconsistent_cameras(pairs, config)
    block, ratio = weak_block(covisibility_graph(rec, set(suspects)), config)
    return ModelCheck(suspects, block, pairs, ratio)


def apply_check(rec: pycolmap.Reconstruction, check: ModelCheck) -> None:
    """De-register every frame the check removed (their points keep only the remaining observations)."""
    by_name = _registered(rec)
    for name in check.removed:
        image = by_name.get(name)
        if image is not None:
            rec.deregister_frame(image.frame_id)
