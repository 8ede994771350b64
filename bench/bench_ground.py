"""Text-grounding ablation: supervision backend x (fine-tuned | frozen) encoder, on a store's training pairs.

    python bench/bench_ground.py --data data/demo --store store/demo --epochs 30

Uses the ``grounding_data`` artifacts already in the store (run ``howto3d run`` first). For every
supervision backend and encoder mode, one shared-encoder model with a head per car model is trained
in-process with the same code as the ``grounding_model`` asset, then scored like ``howto3d eval
ground`` (PCK@30 cm over all queries, chance and majority baselines, per object). Prints one table and
the training time of each variant; ``--json`` writes everything.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from howto3d.cli import format_table
from pipeline.artifacts import MANIFEST, artifact_folder, load_artifact
from pipeline.data_root import scan_data_root
from pipeline.evaluate_ground import DEFAULT_QUERIES, evaluate_car, summarise
from pipeline.grounding_model import (
    GroundingModel,
    GroundingModels,
    TextEncoder,
    TrainConfig,
    TrainedGrounding,
    train_grounding,
    training_set,
)
from resources.models import limit_torch_threads


def load_data(data: str, store: str) -> dict:
    out = {}
    for car in sorted({v.car_key for v in scan_data_root(data)}):
        folder = artifact_folder(store, car, "grounding_data")
        if (folder / MANIFEST).is_file():
            out[car] = load_artifact(folder)
    return out


def train_variant(datasets: dict, backend: str, config: TrainConfig) -> tuple[TrainedGrounding | None, float]:
    sets = [training_set(car, list(d.usable(backend)["text"]), list(d.usable(backend)["voxel"]), d.grid.centres,
                         float(np.mean(d.grid.size)), config.label_sigma_voxels) for car, d in datasets.items()]
    sets = [s for s in sets if len(s.texts)]
    if not sets:
        return None, 0.0
    t0 = time.perf_counter()
    model = GroundingModel(TextEncoder(max_length=config.max_length), {s.car: s.targets.shape[1] for s in sets})
    train_grounding(model, sets, config)
    return TrainedGrounding(backend, model, {}), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--store", required=True)
    ap.add_argument("--backends", nargs="+", default=["centre", "hands", "phrase_mil"])
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--json")
    args = ap.parse_args()
    limit_torch_threads(1)
    datasets = load_data(args.data, args.store)
    rows, results = [], {}
    for backend in args.backends:
        for frozen in (False, True):
            config = TrainConfig(epochs=args.epochs, freeze_encoder=frozen, head_lr=1e-2 if frozen else 3e-3)
            trained, seconds = train_variant(datasets, backend, config)
            if trained is None:
                continue
            models = GroundingModels({backend: trained})
            per_car = [r for car in datasets
                       if (r := evaluate_car(args.data, args.store, car, models, DEFAULT_QUERIES)) is not None]
            summary = summarise(per_car, DEFAULT_QUERIES)["summary"]
            name = f"{backend} ({'frozen' if frozen else 'fine-tuned'})"
            results[name] = {"seconds": seconds, **summary}
            rows.append({"variant": name, "pck@30cm": summary["pck_30cm"], "chance": summary["chance_pck_30cm"],
                         "majority": summary["majority_pck_30cm"], "train_s": seconds,
                         "texts": sum(len(d.usable(backend)["text"].unique()) for d in datasets.values()),
                         **{o[:12]: v for o, v in summary["per_object_pck_30cm"].items()}})
            print(f"{name}: PCK@30cm {summary['pck_30cm']:.3f} in {seconds:.0f} s", flush=True)
    print(format_table(pd.DataFrame(rows), ".2f"))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
