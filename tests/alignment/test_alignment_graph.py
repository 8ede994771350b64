from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.alignment.alignment_graph import AlignmentEdge, build_alignment_graph
from pipeline.alignment.similarity import Sim3
from pipeline.common.geometry import rotation_angle_deg


def _world_from(rng: np.random.Generator) -> Sim3:
    """A random model frame: maps model coordinates into a common world."""
    return Sim3(float(rng.uniform(0.5, 2)), Rotation.random(random_state=int(rng.integers(1e6))).as_matrix(),
                rng.normal(size=3))


def _edge(worlds: dict[str, Sim3], a: str, b: str, inliers: int = 100, noise: Sim3 | None = None) -> AlignmentEdge:
    sim = worlds[b].inverse().compose(worlds[a])  # a -> world -> b
    if noise is not None:
        sim = noise.compose(sim)
    return AlignmentEdge(a, b, sim, inliers)


def _close(s: Sim3, t: Sim3) -> bool:
    x = np.random.default_rng(0).normal(size=(20, 3))
    return np.abs(s.apply(x) - t.apply(x)).max() < 1e-6


def test_chain_gives_every_video_the_composed_similarity_to_the_reference() -> None:
    rng = np.random.default_rng(0)
    worlds = {n: _world_from(rng) for n in "abcd"}
    edges = [_edge(worlds, "a", "b", 50), _edge(worlds, "b", "c", 300), _edge(worlds, "c", "d", 40)]
    graph = build_alignment_graph(list(worlds) + ["e"], edges)
    assert graph.reference in {"b", "c"}
    ref = graph.reference
    for n in "abcd":
        assert _close(graph.to_reference[n], worlds[ref].inverse().compose(worlds[n]))
    assert graph.disconnected == ["e"] and graph.connected_fraction() == 0.8
    assert _close(graph.sim_between("a", "d"), worlds["d"].inverse().compose(worlds["a"]))
    assert graph.sim_between("a", "e") is None
    assert graph.paths["a"][0] == "a" and graph.paths["a"][-1] == ref


def test_inconsistent_edge_in_a_cycle_is_dropped() -> None:
    rng = np.random.default_rng(1)
    worlds = {n: _world_from(rng) for n in "abcd"}
    wrong = Sim3(1.0, Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.zeros(3))
    edges = [_edge(worlds, "a", "b"), _edge(worlds, "b", "c"), _edge(worlds, "c", "a"),
             _edge(worlds, "c", "d"), _edge(worlds, "a", "d", 20, noise=wrong)]
    graph = build_alignment_graph(list(worlds), edges, extents={n: 1.0 for n in worlds})
    assert [(d.source, d.target) for d in graph.dropped] == [("a", "d")]
    assert all(c.consistent for c in graph.checks)
    truth = worlds[graph.reference].inverse().compose(worlds["d"])
    assert rotation_angle_deg(graph.to_reference["d"].rotation.T @ truth.rotation) < 1e-4


def test_single_video_is_its_own_reference_and_empty_graph_has_none() -> None:
    graph = build_alignment_graph(["only"], [])
    assert graph.reference == "only" and graph.connected_fraction() == 1.0
    assert build_alignment_graph([], []).reference is None


def test_graph_artifact_round_trip(tmp_path: Path) -> None:
    import pandas as pd

    from pipeline.alignment.alignment_graph import AlignmentGraphArtifact

    rng = np.random.default_rng(3)
    worlds = {n: _world_from(rng) for n in "abc"}
    wrong = Sim3(1.0, Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.zeros(3))
    edges = [_edge(worlds, "a", "b"), _edge(worlds, "b", "c", 40), _edge(worlds, "a", "c", 10, noise=wrong)]
    centres = {n: rng.normal(size=3) for n in "abc"}
    graph = build_alignment_graph(list(worlds) + ["z"], edges, extents={n: 1.0 for n in "abcz"}, centres=centres)
    assert len(graph.dropped) == 1 and len(graph.checks) == 0  # a tree is left: nothing to check
    AlignmentGraphArtifact("car", graph, pd.DataFrame({"pair": ["a~z"], "reason": ["no overlap"]})).save(tmp_path)
    back = AlignmentGraphArtifact.load(tmp_path).graph
    assert back.reference == graph.reference and back.disconnected == ["z"]
    assert back.dropped == graph.dropped and back.checks == graph.checks
    assert all(np.allclose(back.centres[n], centres[n]) for n in "abc") and "z" not in back.centres
    for n in "abc":
        assert _close(back.to_reference[n], graph.to_reference[n])
    assert _close(back.sim_between("a", "c"), graph.sim_between("a", "c"))


def _about(centre: np.ndarray, angle_deg: float) -> Sim3:
    """A rotation about the z axis through ``centre``."""
    rot = Rotation.from_euler("z", angle_deg, degrees=True).as_matrix()
    return Sim3(1.0, rot, centre - rot @ centre)


def test_cycle_check_compares_where_the_scene_is_not_at_the_model_origin() -> None:
    # COLMAP's origin is a camera, here 20 extents from the scene. A correct weak edge that is 2 degrees off
    # about the scene centre moves the scene by 3 % of its extent, but the far-away origin by 70 %.
    rng = np.random.default_rng(4)
    worlds = {n: _world_from(rng) for n in "abc"}
    centres = {n: worlds[n].inverse().apply(np.array([20.0, 0.0, 0.0])) for n in worlds}
    extents = {n: 1.0 / worlds[n].scale for n in worlds}  # the same 1 m scene in every model's units
    noisy = _edge(worlds, "a", "c", 20, noise=_about(centres["c"], 2.0))
    edges = [_edge(worlds, "a", "b"), _edge(worlds, "b", "c"), noisy]
    at_origin = build_alignment_graph(list(worlds), edges, extents)
    assert [(d.source, d.target) for d in at_origin.dropped] == [("a", "c")]
    at_scene = build_alignment_graph(list(worlds), edges, extents, centres=centres)
    assert at_scene.dropped == [] and len(at_scene.edges) == 3
    wrong = _edge(worlds, "a", "c", 20, noise=_about(centres["c"], 30.0))
    graph = build_alignment_graph(list(worlds), edges[:2] + [wrong], extents, centres=centres)
    assert [(d.source, d.target) for d in graph.dropped] == [("a", "c")]


def test_eval_reads_only_the_edges_the_graph_was_built_from(tmp_path: Path) -> None:
    """An edge file of a pair a budget left out since (stale) is not scored as a current result."""
    from howto3d.evaluate import stored_edges
    from pipeline.alignment.alignment_graph import AlignmentGraphArtifact
    from pipeline.alignment.similarity import SimilarityEdge, edges_table
    from pipeline.common.store import SIMILARITY_EDGE, Store, pair_key

    worlds = {v: Sim3(1.0, np.eye(3), np.array([float(i), 0.0, 0.0])) for i, v in enumerate("abcd")}
    graph = build_alignment_graph(list("abcd"), [_edge(worlds, "a", "b"), _edge(worlds, "b", "c")])
    rejected = SimilarityEdge("c", "d", False, "5 inliers (need 15)", 40)
    artifact = AlignmentGraphArtifact("car", graph, edges_table({pair_key("c", "d"): rejected}))
    store = Store(tmp_path)
    for a, b in ("ab", "bc", "cd", "ad"):  # a~d: aligned once, left out of the current graph
        store.save(SimilarityEdge(a, b, True, "", 100, 90, 0.9, 0.01, worlds[a]), "car", SIMILARITY_EDGE,
                   pair_key(a, b))
    assert artifact.pairs_built_from() == {"a~b", "b~c", "c~d"}
    assert set(stored_edges(store, "car", list("abcd"), artifact.pairs_built_from())) == {("a", "b"), ("b", "c"),
                                                                                           ("c", "d")}
    assert ("a", "d") in stored_edges(store, "car", list("abcd"))  # without the graph's pairs: every file
