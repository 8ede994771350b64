"""Asset checks: the quality gates of ``pipeline.evaluation.quality`` in the UI's Checks tab.

The checks are declared on the assets (``check_specs``) and evaluated in the same step as the
materialisation, from the value just computed: a separate ``@asset_check`` op would reload the
artifact from the store for every partition, and Dagster's partitioned ``@asset_check`` support does
not cover dynamic partitions yet. Failed checks never fail the run (no ``blocking``): a rejected
edge or a partly registered video is a result to look at, not a crash; their severity (WARN or
ERROR, per gate in ``pipeline.evaluation.quality``) colours the UI.
"""

from __future__ import annotations

from collections.abc import Iterable

from dagster import AssetCheckResult, AssetCheckSeverity, AssetCheckSpec, AssetKey

from pipeline.common.store import ALIGNMENT_GRAPH, GROUNDING_DATA, GROUNDING_MODEL, SFM_MODEL, SHARED, SIMILARITY_EDGE
from pipeline.evaluation.quality import Gate

CHECKS: dict[str, dict[str, str]] = {
    SFM_MODEL: {"registered": "Most sampled frames are registered in the model (WARN < 80 %, ERROR < 40 %).",
                "sanity": "No camera was de-registered by the model sanity check (view-graph consistency)."},
    SIMILARITY_EDGE: {"edge_accepted": "The pair's Sim(3) passed the fit rules and the reprojection and "
                                       "held-out frame-pair verification (WARN when rejected)."},
    ALIGNMENT_GRAPH: {"connected": "Every video of the car is aligned into the reference frame and no edge was "
                                   "dropped by the cycle check."},
    GROUNDING_DATA: {"usable_pairs": "Every trained supervision backend has enough (text, voxel) pairs for this "
                                     "car (ERROR when one has none)."},
    GROUNDING_MODEL: {"held_out": "On the narration texts held out of its training, every trained backend's top "
                                  "voxel lands within 2 voxels of a labelled one more often than chance."},
}
KEYS = {GROUNDING_MODEL: AssetKey([SHARED, GROUNDING_MODEL])}  # the shared assets' keys carry a prefix


def check_specs(asset_name: str) -> list[AssetCheckSpec]:
    key = KEYS.get(asset_name, AssetKey(asset_name))
    return [AssetCheckSpec(name, asset=key, description=text) for name, text in CHECKS[asset_name].items()]


def check_results(asset_name: str, gates: Iterable[Gate]) -> list[AssetCheckResult]:
    key = KEYS.get(asset_name, AssetKey(asset_name))
    return [AssetCheckResult(check_name=g.name, asset_key=key, passed=g.passed,
                             severity=AssetCheckSeverity(g.severity), description=g.description,
                             metadata={k: v for k, v in g.figures.items() if isinstance(v, int | float | str)})
            for g in gates]
