"""Evaluation of 3D text grounding (paper section 5.2): PCK of grounded queries against chance.

Queries are instruction sentences about the six target objects in the style of repair manuals and
WikiHow articles, written for this evaluation and kept apart from the synthetic generator's narration
vocabulary (``pipeline/synthetic/narration.py``); a CSV ``object,query`` replaces them. For every car
model and query the prediction is the centre of the best voxel, mapped to metres through the
reference video's ground truth (a Sim(3) fitted on its registered cameras), and compared with the
object's true point. Baselines: chance (a uniformly random point of the aligned model: the exact
expectation over all points) and the text-blind majority voxel (the voxel with most training pairs).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from pipeline.alignment.similarity import Sim3
from pipeline.grounding.coverage import Coverage
from pipeline.grounding.model import GroundingModels
from pipeline.grounding.training_pairs import GroundingData

THRESHOLDS_CM = np.arange(1, 101, dtype=float)

DEFAULT_QUERIES: dict[str, list[str]] = {
    "air_filter": [
        "lift the filter out of the housing",
        "release the clamps on the air intake housing and open the cover",
        "inspect the paper element for dirt and debris",
        "install a new air filter with the rubber rim facing up",
        "close the air cleaner cover and secure the latches",
    ],
    "brake_fluid_reservoir": [
        "locate the brake master cylinder reservoir near the firewall",
        "clean the reservoir cap before removing it so dirt does not fall into the fluid",
        "add DOT 3 brake fluid until it reaches the full mark",
        "check that the brake fluid is clear and not dark brown",
        "screw the brake fluid cap back on tightly",
    ],
    "negative_battery_cable": [
        "disconnect the negative cable from the battery first",
        "use a wrench to loosen the nut on the black negative terminal clamp",
        "remove the ground strap from the battery post marked with a minus sign",
        "reconnect the negative terminal last",
        "keep the negative lead away from the battery while you work",
    ],
    "positive_battery_cable": [
        "use a wrench to loosen the positive cable clamp and take the cable off of the terminal",
        "lift the red plastic cover over the positive post",
        "attach the positive clamp to the terminal marked with a plus sign",
        "tighten the red terminal clamp so it cannot wiggle",
        "clean corrosion off the positive battery post with a wire brush",
    ],
    "dipstick": [
        "remove the dipstick",
        "pull the oil dipstick out and wipe it clean with a paper towel",
        "reinsert the dipstick fully and pull it out again to read the oil level",
        "the oil should be between the low and full marks on the dipstick",
        "find the ring shaped handle of the engine oil dipstick",
    ],
    "spark_plugs": [
        "remove the ignition coil on top of each spark plug",
        "use a spark plug socket to unscrew the old plugs from the cylinder head",
        "disconnect the wiring harness from each coil pack",
        "gap the new spark plugs and thread them in by hand",
        "push the coil boots back down over the new spark plugs",
    ],
}


def load_queries(path: Path | str | None) -> dict[str, list[str]]:
    """Object -> queries from a CSV with columns ``object,query`` (default: :data:`DEFAULT_QUERIES`)."""
    if path is None:
        return DEFAULT_QUERIES
    queries: dict[str, list[str]] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames or not {"object", "query"} <= set(reader.fieldnames):
            raise ValueError(f"{path}: expected a CSV with columns object,query")
        for row in reader:
            if row["query"].strip():
                queries.setdefault(row["object"].strip(), []).append(row["query"].strip())
    if not queries:
        raise ValueError(f"{path}: no queries")
    return queries


def pck(errors_cm: Sequence[float], thresholds: np.ndarray = THRESHOLDS_CM) -> np.ndarray:
    """Fraction of errors within each threshold, (T,); NaN when there are no errors."""
    e = np.asarray(errors_cm, float)
    return (e[None, :] <= thresholds[:, None]).mean(axis=1) if len(e) else np.full(len(thresholds), np.nan)


def chance_pck(points_m: np.ndarray, target_m: np.ndarray, thresholds: np.ndarray = THRESHOLDS_CM) -> np.ndarray:
    """Expected PCK of a uniformly random model point: fraction of points within each threshold."""
    d = np.linalg.norm(points_m - target_m, axis=1) * 100.0
    return (d[None, :] <= thresholds[:, None]).mean(axis=1)


def evaluate_car(car: str, data: GroundingData, cloud_m: np.ndarray, to_world: Sim3, objects: Mapping[str, np.ndarray],
                 models: GroundingModels, queries: Mapping[str, Sequence[str]], shown: set[str] | None = None,
                 coverage_of: Callable[[list[str]], list[Coverage]] | None = None) -> dict[str, object]:
    """Per backend: errors (cm) of every (object, query); plus chance and majority baselines.

    ``cloud_m``: ``(N, 3)`` the merged model's points in metres; ``to_world``: reference model -> metres;
    ``objects``: true object points (metres). With ``shown`` (the objects the car's videos are about) and
    ``coverage_of`` (:func:`pipeline.grounding.coverage.coverage` of queries), every query also gets its
    coverage verdict against the truth: a query about an object no video shows must come back not covered.
    """
    centres_m = to_world.apply(data.grid.centres)
    items = [(obj, q) for obj, qs in queries.items() if obj in objects for q in qs]
    result: dict[str, object] = {"car": car, "reference": data.reference, "queries": len(items),
                                 "chance": {o: chance_pck(cloud_m, objects[o]).tolist() for o in queries
                                            if o in objects}, "backends": {}, "majority": {}}
    if shown is not None and coverage_of is not None:
        verdicts = coverage_of([q for _, q in items]) if items else []
        result["coverage"] = [{"object": o, "query": q, "shown": o in shown, "covered": c.covered,
                               "similarity": c.similarity, "closest": c.closest}
                              for (o, q), c in zip(items, verdicts, strict=True)]
    for backend, trained in models.with_combined().items():
        if car not in trained.model.heads:
            continue
        scores = trained.model.scores(car, [q for _, q in items])
        best = centres_m[np.argmax(scores, axis=1)] if len(items) else np.zeros((0, 3))
        errors = [float(np.linalg.norm(p - objects[o]) * 100) for p, (o, _) in zip(best, items, strict=True)]
        result["backends"][backend] = [{"object": o, "query": q, "error_cm": e}  # type: ignore[index]
                                       for (o, q), e in zip(items, errors, strict=True)]
        usable = data.usable(backend)
        if len(usable):
            top = centres_m[int(usable["voxel"].value_counts().idxmax())]
            result["majority"][backend] = {o: float(np.linalg.norm(top - objects[o]) * 100)  # type: ignore[index]
                                           for o in queries if o in objects}
    return result


def training_summary(models: GroundingModels) -> dict[str, dict[str, object]]:
    """Per backend: what its model was trained on (seconds, texts, pairs, config)."""
    return {b: {k: t.manifest.get(k) for k in ("train_seconds", "texts", "pairs", "config", "warm_start")}
            for b, t in models.models.items()}


def _at(curve: np.ndarray, cm: float) -> float:
    return float(curve[int(np.searchsorted(THRESHOLDS_CM, cm))])


def summarise(per_car: Sequence[dict], queries: Mapping[str, Sequence[str]]) -> dict[str, object]:
    """Pooled curves over every (car, query), per-object PCK@30 cm and the JSON summary."""
    backends = sorted({b for r in per_car for b in r["backends"]})
    curves, per_object = {}, {}
    for b in backends:
        rows = [row for r in per_car for row in r["backends"].get(b, [])]
        curves[b] = pck([row["error_cm"] for row in rows])
        per_object[b] = {o: _at(pck([row["error_cm"] for row in rows if row["object"] == o]), 30)
                         for o in queries}
    # chance: each query weighs the same, so a car's per-object chance curve counts once per query
    weights = [(np.array(r["chance"][o]), len(queries[o])) for r in per_car for o in r["chance"]]
    chance = (sum(c * n for c, n in weights) / sum(n for _, n in weights)) if weights else np.full(
        len(THRESHOLDS_CM), np.nan)
    chance_obj = {o: _at(np.mean([r["chance"][o] for r in per_car if o in r["chance"]], axis=0), 30)
                  for o in queries if any(o in r["chance"] for r in per_car)}
    majority = {}
    for b in backends:
        errs = [e for r in per_car for o, e in r["majority"].get(b, {}).items() for _ in queries[o]]
        majority[b] = pck(errs)
    best = max(backends, key=lambda b: (_at(curves[b], 30), -backends.index(b))) if backends else None
    summary = {
        "best_backend": best,
        "pck_30cm": _at(curves[best], 30) if best else float("nan"),
        "chance_pck_30cm": _at(chance, 30),
        "majority_pck_30cm": _at(majority[best], 30) if best else float("nan"),
        "per_object_pck_30cm": per_object.get(best, {}),
        "chance_per_object_pck_30cm": chance_obj,
        "pck_30cm_by_backend": {b: _at(curves[b], 30) for b in backends},
        "cars": len(per_car), "queries": int(sum(r["queries"] for r in per_car)),
        **coverage_summary(per_car, best),
    }
    return {"summary": summary, "thresholds_cm": THRESHOLDS_CM.tolist(),
            "pck": {b: c.tolist() for b, c in curves.items()}, "chance": chance.tolist(),
            "majority": {b: c.tolist() for b, c in majority.items()}, "per_object_pck_30cm": per_object,
            "cars": per_car}


def coverage_summary(per_car: Sequence[dict], best: str | None) -> dict[str, object]:
    """How well "not covered" tells queries about objects no video of the car shows: the fraction of those that
    come back not covered, the fraction of the others wrongly called not covered, and the best backend's
    PCK@30cm over the queries about shown objects. Empty when no car has coverage verdicts."""
    verdicts = [(r["car"], v) for r in per_car for v in r.get("coverage", [])]
    if not verdicts:
        return {}
    unshown = [v for _, v in verdicts if not v["shown"]]
    shown = [v for _, v in verdicts if v["shown"]]
    shown_keys = {(car, v["object"], v["query"]) for car, v in verdicts if v["shown"]}

    def shown_pck(backend: str) -> float:
        rows = [row for r in per_car for row in r["backends"].get(backend, [])
                if (r["car"], row["object"], row["query"]) in shown_keys]
        return _at(pck([row["error_cm"] for row in rows]), 30) if rows else float("nan")

    backends = sorted({b for r in per_car for b in r["backends"]})
    return {"queries_about_unshown_objects": len(unshown),
            "not_covered_recall": float(np.mean([not v["covered"] for v in unshown])) if unshown else float("nan"),
            "covered_false_flag_rate": float(np.mean([not v["covered"] for v in shown])) if shown else float("nan"),
            "pck_30cm_shown_objects": shown_pck(best) if best else float("nan"),
            # per backend, over the queries a video of the car can answer (the others no backend can get right)
            "pck_30cm_shown_by_backend": {b: shown_pck(b) for b in backends}}
