"""Quality gates without ground truth (pipeline.evaluation.quality) and their asset checks (assets.checks)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from dagster import AssetCheckSeverity, AssetKey

from assets.checks import CHECKS, check_results, check_specs
from pipeline.alignment.alignment_graph import AlignmentEdge, build_alignment_graph
from pipeline.alignment.similarity import Sim3
from pipeline.common.store import ALIGNMENT_GRAPH, GROUNDING_DATA
from pipeline.evaluation.quality import MIN_USABLE_PAIRS, gates_table, graph_gates, grounding_data_gates


def _edge(a: str, b: str, shift: float = 0.0) -> AlignmentEdge:
    return AlignmentEdge(a, b, Sim3(1.0, np.eye(3), np.array([1.0 + shift, 0.0, 0.0])), 200, 0.5, 0.01)


def test_graph_gate_flags_disconnected_videos_and_dropped_cycles() -> None:
    good = build_alignment_graph(["a", "b", "c"], [_edge("a", "b"), _edge("b", "c"), _edge("a", "c", 1.0)],
                                 {k: 1.0 for k in "abc"})
    (gate,) = graph_gates(good)
    assert gate.passed and gate.figures["connected_fraction"] == 1.0
    broken = build_alignment_graph(["a", "b", "c", "d"], [_edge("a", "b"), _edge("b", "c"), _edge("a", "c", 1.5)],
                                   {k: 1.0 for k in "abcd"})  # a~c disagrees with a~b~c by half an extent
    (gate,) = graph_gates(broken)
    assert not gate.passed and gate.severity == "WARN"
    assert "disconnected: d" in gate.description and "dropped by the cycle check" in gate.description
    assert gate.figures["disconnected"] == 1 and gate.figures["dropped_by_cycle_check"] == 1


def test_grounding_gate_is_an_error_for_a_backend_without_pairs() -> None:
    pairs = pd.DataFrame({"backend": ["centre"] * 8 + ["hands"] * 2 + ["hands"] * 3,
                          "status": ["ok"] * 10 + ["no voxel"] * 3})
    (gate,) = grounding_data_gates(pairs, ["centre", "hands"])
    assert not gate.passed and gate.severity == "WARN" and gate.figures == {"pairs_centre": 8, "pairs_hands": 2}
    (gate,) = grounding_data_gates(pairs, ["centre", "phrase_mil"])
    assert not gate.passed and gate.severity == "ERROR" and gate.figures["pairs_phrase_mil"] == 0
    (gate,) = grounding_data_gates(pairs, ["centre"])
    assert gate.passed and MIN_USABLE_PAIRS <= 8


def test_checks_carry_the_gates_severity_and_figures() -> None:
    specs = check_specs(GROUNDING_DATA)
    assert [s.name for s in specs] == list(CHECKS[GROUNDING_DATA]) and specs[0].asset_key == AssetKey(GROUNDING_DATA)
    broken = build_alignment_graph(["a", "b"], [], {"a": 1.0, "b": 1.0})
    (result,) = check_results(ALIGNMENT_GRAPH, graph_gates(broken))
    assert result.passed is False and result.severity == AssetCheckSeverity.WARN
    assert result.metadata["disconnected"].value == 1
    table = gates_table([("car", g) for g in graph_gates(broken)])
    assert list(table.columns) == ["subject", "check", "passed", "severity", "description"] and len(table) == 1
