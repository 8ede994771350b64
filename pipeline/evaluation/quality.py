"""Quality gates that need no ground truth: is a model, an edge, a car's graph, its grounding data usable?

One function per artifact, each returning :class:`Gate` values. The Dagster asset checks
(``assets/checks.py``) publish them in the UI's Checks tab, and ``howto3d eval`` prints the same
gates, so what the UI flags is what the evaluation reports. Severity: ``ERROR`` when the artifact
should not be trusted downstream (most frames unregistered, no usable grounding pairs), ``WARN``
when it is usable but worth a look (some cameras de-registered, an edge rejected, a video left
unconnected).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import pandas as pd

from pipeline.alignment.alignment_graph import AlignmentGraph
from pipeline.alignment.similarity import SimilarityEdge
from pipeline.reconstruction.sfm import SfmModel

WARN, ERROR = "WARN", "ERROR"
MIN_REGISTERED_FRACTION = 0.8  # below: WARN; below half of it: ERROR
MIN_USABLE_PAIRS = 5  # grounding pairs per backend a head can learn from


@dataclass(frozen=True)
class Gate:
    """One check of one artifact: its name, whether it passed, how bad a failure is, and its figures."""

    name: str
    passed: bool
    severity: str
    description: str
    figures: dict[str, object] = field(default_factory=dict)


def model_gates(model: SfmModel) -> list[Gate]:
    """``registered`` (fraction of sampled frames in the model) and ``sanity`` (no camera de-registered by
    the model sanity check)."""
    s = model.stats
    fraction = float(s.get("registered_fraction", 0.0))
    registered = Gate(
        "registered", fraction >= MIN_REGISTERED_FRACTION,
        ERROR if fraction < MIN_REGISTERED_FRACTION / 2 else WARN,
        f"{int(s.get('registered', 0))}/{int(s.get('frames', 0))} sampled frames registered "
        f"(gate: {MIN_REGISTERED_FRACTION:.0%})",
        {"registered": int(s.get("registered", 0)), "frames": int(s.get("frames", 0)), "fraction": fraction})
    removed = sorted(model.removed)
    sanity = Gate(
        "sanity", not removed, WARN,
        "every registered camera agrees with its two-view geometries" if not removed else
        f"{len(removed)} camera(s) de-registered by the sanity check: {', '.join(removed)}",
        {"removed": len(removed), "agreeing_pairs": int(s.get("sanity_agreeing_pairs", 0)),
         "checked_pairs": int(s.get("sanity_checked_pairs", 0))})
    return [registered, sanity]


def edge_gates(edge: SimilarityEdge) -> list[Gate]:
    """``edge_accepted``: the Sim(3) passed the fit rules and the verification (a rejection is a WARN: two
    videos may simply not overlap)."""
    figures = {"inliers": int(edge.num_inliers), "matches": int(edge.num_matches),
               "inlier_ratio": float(edge.inlier_ratio),
               **{k: v for k, v in edge.stats.items() if k.startswith("verify_")}}
    return [Gate("edge_accepted", bool(edge.accepted), WARN, str(edge.reason), figures)]


def graph_gates(graph: AlignmentGraph) -> list[Gate]:
    """``connected``: every video of the car aligned into the reference frame, and no edge dropped by the
    cycle check (a dropped edge means two paths disagreed)."""
    fraction = graph.connected_fraction()
    dropped = [f"{d.source}~{d.target}" for d in graph.dropped]
    problems = ([f"disconnected: {', '.join(graph.disconnected)}"] if graph.disconnected else []) + (
        [f"dropped by the cycle check: {', '.join(dropped)}"] if dropped else [])
    return [Gate("connected", not problems, WARN,
                 "; ".join(problems) or f"all {len(graph.nodes)} videos connected, every cycle consistent",
                 {"connected_fraction": fraction, "videos": len(graph.nodes), "disconnected": len(graph.disconnected),
                  "dropped_by_cycle_check": len(dropped)})]


def grounding_data_gates(pairs: pd.DataFrame, backends: Iterable[str]) -> list[Gate]:
    """``usable_pairs``: each trained supervision backend has at least MIN_USABLE_PAIRS (text, voxel) pairs
    for this car (ERROR when one has none: its head learns nothing here)."""
    usable = pairs[pairs["status"] == "ok"] if len(pairs) else pairs
    counts = {b: int((usable["backend"] == b).sum()) if len(usable) else 0 for b in backends}
    short = {b: n for b, n in counts.items() if n < MIN_USABLE_PAIRS}
    return [Gate("usable_pairs", not short, ERROR if any(n == 0 for n in short.values()) else WARN,
                 "usable grounding pairs per backend: " + ", ".join(f"{b} {n}" for b, n in counts.items())
                 + (f" (gate: {MIN_USABLE_PAIRS})" if short else ""), {f"pairs_{b}": n for b, n in counts.items()})]


def grounding_model_gates(held_out: Mapping[str, Mapping[str, float]]) -> list[Gate]:
    """``held_out``: on the texts held out of its training, every trained backend puts its top voxel near a
    labelled one more often than chance (WARN otherwise). The cross-entropy against the uniform prior's is
    reported beside it but does not decide: with a handful of held-out texts, one confidently wrong text
    outweighs several right ones (measured on the demo: 1 of 3 texts right, 7x chance, at a loss above the
    prior's). ``held_out`` maps backend -> the figures of ``pipeline.grounding.model.held_out_figures``
    (empty when no car model had enough texts to hold some out)."""
    checked = {b: f for b, f in held_out.items() if f}
    worse = [b for b, f in checked.items() if f["hit_rate"] <= f["chance"]]
    if not checked:
        return [Gate("held_out", True, WARN, "no held-out texts: no car model has enough distinct texts to hold "
                     "some out of training (or the hold-out fraction is 0)", {})]
    text = "; ".join(f"{b}: loss {f['held_out_loss']:.2f} vs uniform {f['uniform_loss']:.2f}, hits "
                     f"{f['hit_rate']:.0%} vs chance {f['chance']:.0%} over {int(f['held_out_texts'])} texts"
                     for b, f in checked.items())
    figures = {f"{b}_{k}": v for b, f in checked.items() for k, v in f.items()}
    return [Gate("held_out", not worse, WARN, ("no better than chance on held-out texts: " + ", ".join(worse) + ". "
                                               if worse else "") + text, figures)]


def gates_table(rows: Iterable[tuple[str, Gate]]) -> pd.DataFrame:
    """(subject, gate) pairs as a table: subject, check, passed, severity, description."""
    records = [{"subject": subject, "check": g.name, "passed": g.passed, "severity": g.severity,
                "description": g.description} for subject, g in rows]
    return pd.DataFrame(records, columns=["subject", "check", "passed", "severity", "description"])
