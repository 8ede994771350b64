"""The 3D alignment graph (paper section 3.4 and appendix A).

One node per video model, one edge per accepted pairwise alignment ``S_ab`` (maps points of
model a into model b's frame). Any two connected models are aligned by composing the
similarities along the shortest path (Dijkstra); every video of a car model is brought
into the frame of one *reference* node. Edges are weighted by ``1 / inliers`` so that paths
prefer well-supported alignments. A cycle-consistency check compares every edge with the
best alternative path between its end nodes and flags (or drops) edges that disagree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from pipeline.alignment.similarity import Sim3
from pipeline.common.artifacts import write_parquet
from pipeline.common.geometry import rotation_angle_deg
from pipeline.common.store import pair_key, split_pair

if TYPE_CHECKING:  # imported where used: the asset graph and a command's start load without it
    import networkx as nx

#: Cycle-check tolerances. Measured on the bench (35 videos, 70 accepted edges, every one within 4 cm of the
#: truth): a correct edge disagrees with its best alternative path by up to 4.6 deg and 0.20 extents at the
#: probe points, because a path composes several edges' errors; a wrong edge (a repeated part, a mirrored fit)
#: is off by tens of degrees or whole extents. 5 deg / 0.1 dropped 14 correct edges.
MAX_CYCLE_ROTATION_DEG = 10.0
MAX_CYCLE_TRANSLATION_REL = 0.25


@dataclass(frozen=True)
class AlignmentEdge:
    """An accepted alignment: ``sim`` maps model ``source`` into model ``target``'s frame."""

    source: str
    target: str
    sim: Sim3
    num_inliers: int
    inlier_ratio: float = 1.0
    median_residual: float = 0.0  # relative to the target model's extent

    @property
    def weight(self) -> float:
        return 1.0 / max(self.num_inliers, 1)


@dataclass(frozen=True)
class CycleCheck:
    source: str
    target: str
    rotation_deg: float
    scale_ratio: float
    translation_rel: float  # disagreement at the source model's extent, relative to the target's extent
    consistent: bool


@dataclass
class AlignmentGraph:
    """Nodes, accepted edges and the derived per-video similarities to the reference."""

    nodes: list[str]
    edges: list[AlignmentEdge]
    extents: dict[str, float] = field(default_factory=dict)  # node -> model extent (median point radius)
    centres: dict[str, np.ndarray] = field(default_factory=dict)  # node -> median of the model's points
    reference: str | None = None
    to_reference: dict[str, Sim3] = field(default_factory=dict)
    paths: dict[str, list[str]] = field(default_factory=dict)
    dropped: list[CycleCheck] = field(default_factory=list)
    checks: list[CycleCheck] = field(default_factory=list)

    def graph(self) -> nx.Graph:
        import networkx as nx

        g = nx.Graph()
        g.add_nodes_from(self.nodes)
        for e in self.edges:
            g.add_edge(e.source, e.target, weight=e.weight, edge=e)
        return g

    @property
    def disconnected(self) -> list[str]:
        return sorted(n for n in self.nodes if n not in self.to_reference)

    def connected_fraction(self) -> float:
        return len(self.to_reference) / max(len(self.nodes), 1)

    def sim_between(self, source: str, target: str) -> Sim3 | None:
        """S mapping model ``source`` into model ``target`` through the graph, or None."""
        return path_sim(self.graph(), source, target)


def _edge_sim(g: nx.Graph, a: str, b: str) -> Sim3:
    edge: AlignmentEdge = g.edges[a, b]["edge"]
    return edge.sim if edge.source == a else edge.sim.inverse()


def compose_path(g: nx.Graph, path: Sequence[str]) -> Sim3:
    """Compose the edge similarities along ``path`` (maps path[0]'s frame into path[-1]'s)."""
    sim = Sim3.identity()
    for a, b in zip(path[:-1], path[1:], strict=True):
        sim = _edge_sim(g, a, b).compose(sim)
    return sim


def path_sim(g: nx.Graph, source: str, target: str) -> Sim3 | None:
    import networkx as nx

    if source == target:
        return Sim3.identity()
    try:
        path = nx.dijkstra_path(g, source, target, weight="weight")
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        return None
    return compose_path(g, path)


def choose_reference(g: nx.Graph) -> str | None:
    """The node of the largest connected component with the most total inliers (ties: name).

    The best-connected video minimises path lengths, so composed errors stay small.
    """
    import networkx as nx

    if g.number_of_nodes() == 0:
        return None
    components = sorted(nx.connected_components(g), key=lambda c: (-len(c), min(c)))
    best = components[0]  # the largest; among equals, deterministic by name

    def support(n: str) -> float:
        return sum(g.edges[n, m]["edge"].num_inliers for m in g.neighbors(n))

    return sorted(best, key=lambda n: (-support(n), n))[0]


def check_edge(g: nx.Graph, edge: AlignmentEdge, extents: Mapping[str, float], max_rotation_deg: float,
               max_translation_rel: float, centres: Mapping[str, np.ndarray] | None = None) -> CycleCheck | None:
    """Compare ``edge`` with the best path between its nodes that avoids it (None if no cycle).

    The two similarities are compared where the source model's scene is (its centre and
    six points one extent away), not at the model origin: COLMAP puts the origin at a
    camera, and a small rotation disagreement read far from the scene would condemn a
    correct edge.
    """
    h = g.copy()
    h.remove_edge(edge.source, edge.target)
    alternative = path_sim(h, edge.source, edge.target)
    if alternative is None:
        return None
    rot = rotation_angle_deg(edge.sim.rotation.T @ alternative.rotation)
    scale_ratio = alternative.scale / edge.sim.scale
    centre = (centres or {}).get(edge.source, np.zeros(3))
    probe = _probe_points(extents.get(edge.source, 1.0)) + np.asarray(centre, float)
    gap = np.linalg.norm(edge.sim.apply(probe) - alternative.apply(probe), axis=1).max()
    rel = float(gap / max(extents.get(edge.target, 1.0), 1e-9))
    ok = rot <= max_rotation_deg and rel <= max_translation_rel
    return CycleCheck(edge.source, edge.target, rot, float(scale_ratio), rel, ok)


def _probe_points(extent: float) -> np.ndarray:
    """Origin and the six axis points at ``extent``: where two similarities are compared."""
    return np.vstack([np.zeros(3), extent * np.eye(3), -extent * np.eye(3)])


def build_alignment_graph(nodes: Sequence[str], edges: Sequence[AlignmentEdge], extents: dict[str, float] | None = None,
                          reference: str | None = None, max_rotation_deg: float = MAX_CYCLE_ROTATION_DEG,
                          max_translation_rel: float = MAX_CYCLE_TRANSLATION_REL, drop_inconsistent: bool = True,
                          centres: Mapping[str, np.ndarray] | None = None) -> AlignmentGraph:
    """Build the graph, check cycles, pick the reference and derive every video's Sim(3) to it.

    Inconsistent edges (rotation or relative translation disagreement with an alternative
    path above the thresholds) are dropped one at a time, weakest first, when
    ``drop_inconsistent``; otherwise only flagged in ``checks``.
    """
    import networkx as nx

    result = AlignmentGraph(nodes=sorted(nodes), edges=list(edges), extents=dict(extents or {}),
                            centres={k: np.asarray(v, float) for k, v in (centres or {}).items()})
    while True:
        g = result.graph()
        checks = [c for e in result.edges if (c := check_edge(g, e, result.extents, max_rotation_deg,
                                                              max_translation_rel, result.centres)) is not None]
        result.checks = checks
        bad = [c for c in checks if not c.consistent]
        if not bad or not drop_inconsistent:
            break
        weakest = min(bad, key=lambda c: (g.edges[c.source, c.target]["edge"].num_inliers, -c.rotation_deg))
        result.dropped.append(weakest)
        result.edges = [e for e in result.edges if {e.source, e.target} != {weakest.source, weakest.target}]
    g = result.graph()
    result.reference = reference if reference in g else choose_reference(g)
    if result.reference is None:
        return result
    _, paths = nx.single_source_dijkstra(g, result.reference, weight="weight")
    for node, path in paths.items():
        back = list(reversed(path))  # node -> ... -> reference
        result.paths[node] = back
        result.to_reference[node] = compose_path(g, back)
    return result


def graph_tables(graph: AlignmentGraph) -> dict[str, pd.DataFrame]:
    """The graph as tables: nodes (with Sim(3) to the reference), edges, cycle checks."""
    nodes = pd.DataFrame([{"video": n, "reference": graph.reference or "", "connected": n in graph.to_reference,
                           "extent": graph.extents.get(n, np.nan),
                           **dict(zip(("cx", "cy", "cz"), graph.centres.get(n, np.full(3, np.nan)).tolist(),
                                      strict=True)),
                           "path": "/".join(graph.paths.get(n, [])),
                           "path_length": max(len(graph.paths.get(n, [])) - 1, 0),
                           **(graph.to_reference[n].to_row() if n in graph.to_reference else {})}
                          for n in graph.nodes])
    edges = pd.DataFrame([{"source": e.source, "target": e.target, "num_inliers": e.num_inliers,
                           "inlier_ratio": e.inlier_ratio, "median_residual": e.median_residual, **e.sim.to_row()}
                          for e in graph.edges])
    checks = pd.DataFrame([{**c.__dict__, "dropped": c in graph.dropped} for c in graph.checks + graph.dropped])
    return {"nodes": nodes, "edges": edges, "checks": checks}


def graph_from_tables(nodes: pd.DataFrame, edges: pd.DataFrame, checks: pd.DataFrame | None = None) -> AlignmentGraph:
    """Rebuild the derived graph (reference, Sim(3)s, paths, cycle checks) from stored tables."""
    graph = AlignmentGraph(nodes=[str(v) for v in nodes["video"]] if len(nodes) else [],
                           edges=[AlignmentEdge(str(r["source"]), str(r["target"]), Sim3.from_row(r),
                                                int(r["num_inliers"]), float(r["inlier_ratio"]),
                                                float(r["median_residual"])) for r in edges.to_dict("records")])
    for r in nodes.to_dict("records"):
        graph.extents[str(r["video"])] = float(r["extent"])
        centre = np.array([r.get("cx", np.nan), r.get("cy", np.nan), r.get("cz", np.nan)], float)
        if np.isfinite(centre).all():
            graph.centres[str(r["video"])] = centre
        graph.reference = str(r["reference"]) or None
        if r["connected"]:
            graph.to_reference[str(r["video"])] = Sim3.from_row(r)
            graph.paths[str(r["video"])] = str(r["path"]).split("/")
    for r in ([] if checks is None else checks.to_dict("records")):
        check = CycleCheck(str(r["source"]), str(r["target"]), float(r["rotation_deg"]), float(r["scale_ratio"]),
                           float(r["translation_rel"]), bool(r["consistent"]))
        (graph.dropped if r["dropped"] else graph.checks).append(check)
    return graph


@dataclass
class AlignmentGraphArtifact:
    """Stored form of a car model's alignment graph (Parquet tables)."""

    car: str
    graph: AlignmentGraph
    rejected: pd.DataFrame  # pair, reason, matches, inliers of every rejected edge

    def save(self, folder: Path) -> None:
        for name, table in graph_tables(self.graph).items():
            write_parquet(folder / f"{name}.parquet", table)
        write_parquet(folder / "rejected_edges.parquet", self.rejected)
        (folder / "car.txt").write_text(self.car)

    def pairs_built_from(self) -> set[str]:
        """The pair keys (``a~b``) of every edge this graph was built from: kept, dropped by the cycle check or
        rejected. An edge file in the store outside this set is stale (a pair a budget left out since)."""
        kept = [(e.source, e.target) for e in self.graph.edges]
        dropped = [(c.source, c.target) for c in self.graph.dropped]
        rejected = [split_pair(str(k).rsplit("/", 1)[-1]) for k in self.rejected.get("pair", [])]
        return {pair_key(a, b) for a, b in kept + dropped + rejected}

    @classmethod
    def load(cls, folder: Path) -> AlignmentGraphArtifact:
        checks = folder / "checks.parquet"
        graph = graph_from_tables(pd.read_parquet(folder / "nodes.parquet"), pd.read_parquet(folder / "edges.parquet"),
                                  pd.read_parquet(checks) if checks.is_file() else None)
        return cls((folder / "car.txt").read_text(), graph, pd.read_parquet(folder / "rejected_edges.parquet"))
