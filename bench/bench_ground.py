"""Text-grounding ablation: supervision backend x training variant, on a store's training pairs.

    python bench/bench_ground.py --data data/demo --store store/demo --epochs 30
    python bench/bench_ground.py --data D --store S --backends centre --variants fine-tuned cls augment

Variants: ``fine-tuned`` (the default model), ``frozen`` (heads only), ``cls`` (CLS-token pooling instead of the mean
over the tokens), ``augment`` (training texts perturbed with probability 0.5, pipeline.grounding.augment).

Uses the ``grounding_data`` artifacts already in the store (run ``howto3d run`` first). For every
supervision backend and encoder mode, one shared-encoder model with a head per car model is trained
in-process with the same code as the ``grounding_model`` asset, then scored like ``howto3d eval
ground`` (PCK@30 cm over all queries, chance and majority baselines, per object). Prints one table and
the training time of each variant; ``--json`` writes everything.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from howto3d.evaluate import grounding_per_car
from howto3d.tables import format_table
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import GROUNDING_DATA, Store
from pipeline.evaluation.ground import DEFAULT_QUERIES, load_queries, summarise
from pipeline.grounding.config import TrainConfig
from pipeline.grounding.model import GroundingModels, train_backend
from resources.models import limit_torch_threads

VARIANTS: dict[str, dict[str, object]] = {
    "fine-tuned": {}, "frozen": {"freeze_encoder": True, "head_lr": 1e-2}, "cls": {"pooling": "cls"},
    "augment": {"augment": 0.5},
}


def load_data(data: str, store: str) -> dict:
    out = {}
    for car in sorted({v.car_key for v in scan_data_root(data)}):
        data = Store(store).load_if_present(car, GROUNDING_DATA)
        if data is not None:
            out[car] = data
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--store", required=True)
    ap.add_argument("--backends", nargs="+", default=["centre", "hands", "phrase_mil"])
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=["fine-tuned", "frozen"])
    ap.add_argument("--queries", help="CSV of object,query rows (default: the built-in queries)")
    ap.add_argument("--json")
    args = ap.parse_args()
    queries = load_queries(args.queries) if args.queries else DEFAULT_QUERIES
    limit_torch_threads(1)
    datasets = load_data(args.data, args.store)
    rows, results = [], {}
    for backend in args.backends:
        for variant in args.variants:
            config = TrainConfig(epochs=args.epochs, **VARIANTS[variant])
            trained = train_backend(datasets, backend, config)
            if trained is None:
                continue
            seconds = trained.manifest["train_seconds"]
            models = GroundingModels({backend: trained})
            per_car = grounding_per_car(args.data, Store(args.store), models, queries)
            summary = summarise(per_car, queries)["summary"]
            name = f"{backend} ({variant})"
            results[name] = {"seconds": seconds, **summary}
            rows.append({"variant": name, "pck@30cm": summary["pck_30cm"],
                         "shown": summary.get("pck_30cm_shown_objects", float("nan")),
                         "chance": summary["chance_pck_30cm"],
                         "majority": summary["majority_pck_30cm"], "train_s": seconds,
                         "texts": sum(len(d.usable(backend)["text"].unique()) for d in datasets.values()),
                         **{o[:12]: v for o, v in summary["per_object_pck_30cm"].items()}})
            print(f"{name}: PCK@30cm {summary['pck_30cm']:.3f} in {seconds:.0f} s", flush=True)
    print(format_table(pd.DataFrame(rows), ".2f"))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
