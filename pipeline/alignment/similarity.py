"""Similarity transforms Sim(3) and the paper's solver U: RANSAC around Umeyama's fit."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.alignment.config import AlignmentConfig
from pipeline.alignment.matches_3d import Matches3D
from pipeline.common.artifacts import write_json


@dataclass(frozen=True)
class Sim3:
    """x' = scale * rotation @ x + translation."""

    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    @staticmethod
    def identity() -> Sim3:
        return Sim3(1.0, np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points (or one (3,) point)."""
        pts = np.asarray(points, dtype=float)
        return self.scale * pts @ self.rotation.T + self.translation

    def inverse(self) -> Sim3:
        r_inv = self.rotation.T
        return Sim3(1.0 / self.scale, r_inv, -(r_inv @ self.translation) / self.scale)

    def compose(self, first: Sim3) -> Sim3:
        """The transform that applies ``first`` then ``self``."""
        return Sim3(
            self.scale * first.scale,
            self.rotation @ first.rotation,
            self.scale * self.rotation @ first.translation + self.translation,
        )

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def quaternion_wxyz(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation  # where used: the asset graph loads without scipy

        x, y, z, w = Rotation.from_matrix(self.rotation).as_quat()
        return np.array([w, x, y, z])

    def to_row(self) -> dict[str, float]:
        """``scale, qw, qx, qy, qz, tx, ty, tz``: one table row (sim3.parquet, the graph's tables)."""
        qw, qx, qy, qz = self.quaternion_wxyz()
        tx, ty, tz = self.translation
        return {"scale": float(self.scale), "qw": qw, "qx": qx, "qy": qy, "qz": qz, "tx": tx, "ty": ty, "tz": tz}

    @staticmethod
    def from_row(row: Mapping[str, float]) -> Sim3:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_quat([row["qx"], row["qy"], row["qz"], row["qw"]]).as_matrix()
        return Sim3(float(row["scale"]), rot, np.array([row["tx"], row["ty"], row["tz"]], float))


def umeyama(src: np.ndarray, dst: np.ndarray) -> Sim3:
    """Least-squares similarity mapping ``src`` (N, 3) onto ``dst`` (N, 3), N >= 3 (Umeyama 1991)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if len(src) < 3 or src.shape != dst.shape:
        raise ValueError(f"umeyama needs two (N>=3, 3) arrays of equal shape, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    if var_s < 1e-18:
        raise ValueError("umeyama: source points are all identical")
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rot = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / var_s)
    return Sim3(scale, rot, mu_d - scale * rot @ mu_s)


def mean_rotation(rotations: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean of (3, 3) rotation matrices."""
    u, _, vt = np.linalg.svd(np.sum(rotations, axis=0))
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ fix @ vt


def pose_aware_similarity(src_centres: np.ndarray, dst_centres: np.ndarray,
                          relative_rotations: Sequence[np.ndarray]) -> Sim3:
    """Sim(3) taking camera centres ``src_centres`` (N, 3) onto ``dst_centres`` (N, 3) whose rotation is the chordal
    mean of ``relative_rotations`` ((N,) of R_dst^T R_src, each the src -> dst rotation for exact poses); only
    scale and translation come from the centres. Much better conditioned than Umeyama on the centres alone for
    a camera path that is nearly a line (or a point: a camera panning on a tripod)."""
    rot = mean_rotation(relative_rotations)
    rotated = np.asarray(src_centres, float) @ rot.T
    dst = np.asarray(dst_centres, float)
    a, b = rotated - rotated.mean(0), dst - dst.mean(0)
    scale = float(np.sum(a * b) / max(np.sum(a * a), 1e-18))
    return Sim3(scale, rot, dst.mean(0) - scale * rotated.mean(0))


def _is_degenerate(points: np.ndarray, tol: float = 1e-3) -> bool:
    """True when the points are (nearly) collinear: a Sim(3) is then not determined."""
    centred = points - points.mean(0)
    s = np.linalg.svd(centred, compute_uv=False)
    return s[0] < 1e-12 or s[1] / s[0] < tol


@dataclass(frozen=True)
class RansacResult:
    sim: Sim3 | None
    inliers: np.ndarray  # (N,) bool
    residuals: np.ndarray  # (N,) distances in the destination frame after the final fit
    reason: str = ""

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


#: An inlier test: the ``(N,)`` bool inliers of a Sim(3) hypothesis among the matches being fitted.
InlierTest = Callable[[Sim3], np.ndarray]


def distance_test(src: np.ndarray, dst: np.ndarray, threshold: float) -> InlierTest:
    """The paper's inlier test: ``|S(src) - dst| < threshold`` in ``dst`` units."""
    return lambda sim: np.linalg.norm(sim.apply(src) - dst, axis=1) < threshold


def ransac_umeyama(src: np.ndarray, dst: np.ndarray, threshold: float, iterations: int = 1000,
                   min_inliers: int = 6, seed: int = 0, groups: np.ndarray | None = None,
                   inlier_test: InlierTest | None = None) -> RansacResult:
    """Robust Sim(3) from 3D-3D matches ``src`` (N, 3) -> ``dst`` (N, 3).

    ``threshold`` is the inlier distance in ``dst`` units; ``inlier_test`` (e.g.
    :func:`pipeline.alignment.verification.reprojection_test`) replaces that test where given, for the
    hypotheses and the refinement alike. ``groups`` (N,) optionally labels
    where each match comes from (its frame pair): then every other minimal sample is drawn
    from one group. Matches aggregated over many frame pairs mix a few good pairs with many bad ones,
    so the pooled inlier ratio can be 5 % (a 3-sample is clean once in 8000 draws) while the
    good pair alone holds 25 % (once in 64). Hypotheses are still scored on all matches.
    Returns ``sim=None`` with a ``reason`` (too few matches, degenerate geometry, too few
    inliers) instead of raising.
    """
    src = np.asarray(src, float).reshape(-1, 3)
    dst = np.asarray(dst, float).reshape(-1, 3)
    n = len(src)
    none = np.zeros(n, bool)
    if n < max(3, min_inliers):
        return RansacResult(None, none, np.full(n, np.inf), f"only {n} 3D-3D matches (need {max(3, min_inliers)})")
    rng = np.random.default_rng(seed)
    draw = _sampler(n, groups, rng)
    test = inlier_test or distance_test(src, dst, threshold)
    best = none
    for it in range(iterations):
        sample = draw(it)
        if _is_degenerate(src[sample], 1e-2) or _is_degenerate(dst[sample], 1e-2):
            continue
        inl = test(umeyama(src[sample], dst[sample]))
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < max(3, min_inliers):
        return RansacResult(None, best, np.full(n, np.inf), f"{int(best.sum())} inliers (need {min_inliers})")
    if _is_degenerate(src[best]):
        return RansacResult(None, best, np.full(n, np.inf), "degenerate: inlier matches are collinear")
    sim, inl = _refine(src, dst, best, test)
    return RansacResult(sim, inl, np.linalg.norm(sim.apply(src) - dst, axis=1))


def _sampler(n: int, groups: np.ndarray | None, rng: np.random.Generator) -> Callable[[int], np.ndarray]:
    """Minimal-sample drawer ``draw(iteration)``: 3 of all ``n`` matches; with ``groups``, even iterations take
    a group (in proportion to its size, among those with at least 3 matches) and 3 of its members."""
    members: list[np.ndarray] = []
    if groups is not None:
        labels = np.asarray(groups).reshape(-1)
        if len(labels) != n:
            raise ValueError(f"groups has {len(labels)} labels for {n} matches")
        _, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
        members = [np.nonzero(inverse == g)[0] for g in np.nonzero(counts >= 3)[0]]
    weights = np.array([len(m) for m in members], float)

    def draw(iteration: int) -> np.ndarray:
        if members and iteration % 2 == 0:
            return rng.choice(members[rng.choice(len(members), p=weights / weights.sum())], 3, replace=False)
        return rng.choice(n, 3, replace=False)
    return draw


def _refine(src: np.ndarray, dst: np.ndarray, inliers: np.ndarray, test: InlierTest) -> tuple[Sim3, np.ndarray]:
    """Refit on the inliers until the inlier set stops changing (local optimisation)."""
    sim = umeyama(src[inliers], dst[inliers])
    for _ in range(5):
        new = test(sim)
        if new.sum() < 3 or np.array_equal(new, inliers) or _is_degenerate(src[new]) or _is_degenerate(dst[new]):
            break
        inliers = new
        sim = umeyama(src[inliers], dst[inliers])
    return sim, inliers


@dataclass
class SimilarityEdge:
    """The outcome of aligning model A into model B: accepted with a Sim(3), or rejected with a reason."""

    source: str
    target: str
    accepted: bool
    reason: str
    num_matches: int
    num_inliers: int = 0
    inlier_ratio: float = 0.0
    median_residual_rel: float = float("nan")  # median inlier residual / target extent
    sim: Sim3 | None = None
    stats: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        d = asdict(self)
        d["sim"] = None if self.sim is None else {"scale": self.sim.scale, "rotation": self.sim.rotation.tolist(),
                                                   "translation": self.sim.translation.tolist()}
        return d

    @classmethod
    def from_json(cls, d: dict) -> SimilarityEdge:  # type: ignore[type-arg]
        s = d.pop("sim")
        sim = None if s is None else Sim3(float(s["scale"]), np.array(s["rotation"]), np.array(s["translation"]))
        return cls(sim=sim, **d)

    def save(self, folder: Path) -> None:
        write_json(folder / "edge.json", self.to_json())

    @classmethod
    def load(cls, folder: Path) -> SimilarityEdge:
        return cls.from_json(json.loads((folder / "edge.json").read_text()))


def inlier_spread(points: np.ndarray) -> float:
    """Standard deviation of ``(N, 3)`` points along their principal axis (0 for fewer than two points)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.svd(pts - pts.mean(0), compute_uv=False)[0] / np.sqrt(len(pts)))


def estimate_similarity(matches: Matches3D, source: str, target: str, target_extent: float,
                        config: AlignmentConfig, inlier_test: InlierTest | None = None) -> SimilarityEdge:
    """Solver U on the aggregated 3D-3D matches, with the acceptance rules of the config; ``inlier_test``
    replaces RANSAC's 3D distance test (``config.inlier_threshold``) where given (:func:`ransac_umeyama`)."""
    src, dst = matches.src(), matches.dst()
    n = len(src)
    edge = SimilarityEdge(source, target, False, "", n)
    if n == 0:
        edge.reason = "no 3D-3D matches (no overlap found between the videos)"
        return edge
    groups = matches.frame_pair_labels() if config.sample_per_frame_pair else None
    result = ransac_umeyama(src, dst, threshold=config.inlier_threshold * target_extent,
                            iterations=config.ransac_iterations, min_inliers=config.min_inliers, seed=config.seed,
                            groups=groups, inlier_test=inlier_test)
    edge.num_inliers = result.num_inliers
    edge.inlier_ratio = result.num_inliers / n
    if result.sim is None:
        edge.reason = result.reason
        return edge
    edge.sim = result.sim
    edge.median_residual_rel = float(np.median(result.residuals[result.inliers]) / target_extent)
    edge.stats = {"target_extent": target_extent, "scale": result.sim.scale}
    spread = inlier_spread(dst[result.inliers]) / target_extent
    edge.stats["inlier_spread"] = spread
    if edge.inlier_ratio < config.min_inlier_ratio:
        edge.reason = f"inlier ratio {edge.inlier_ratio:.1%} below {config.min_inlier_ratio:.0%}"
    elif spread < config.min_inlier_spread:
        edge.reason = (f"inliers cover too small a patch: spread {spread:.1%} of the model extent "
                       f"(need {config.min_inlier_spread:.0%})")
    elif not config.min_scale <= result.sim.scale <= config.max_scale:
        edge.reason = f"implausible scale {result.sim.scale:.3g}"
    else:
        edge.accepted, edge.reason = True, "accepted"
    return edge


EDGE_SUMMARY_COLUMNS = ("pair", "accepted", "inliers", "confirmed", "frame_pairs_confirmed", "reason")


def edges_table(edges: dict[str, SimilarityEdge]) -> pd.DataFrame:
    """One row per edge: outcome, RANSAC figures and the verification figures (pipeline.alignment.verification)."""
    return pd.DataFrame([{"pair": k, "accepted": e.accepted, "reason": e.reason, "matches": e.num_matches,
                          "inliers": e.num_inliers, "inlier_ratio": e.inlier_ratio,
                          "scale": e.sim.scale if e.sim else np.nan,
                          "confirmed": e.stats.get("verify_confirmed_matches", np.nan),
                          "frame_pairs_confirmed": e.stats.get("verify_frame_pairs_confirmed", np.nan)}
                         for k, e in sorted(edges.items())])
