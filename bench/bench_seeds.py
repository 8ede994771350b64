"""Seed sweep (issue 14): the ``demo`` preset rendered from seeds never used for tuning, the whole pipeline at
its defaults on each, scored against ground truth; mean and worst seed per figure.

    .venv/bin/python bench/bench_seeds.py                         # seeds 11 12 13 14 15, default settings
    .venv/bin/python bench/bench_seeds.py --run-flag=--second-chance --tag second_chance --from-tag defaults
    .venv/bin/python bench/bench_seeds.py --speech --tag speech --from-tag defaults   # narrations as ASR hears them

The defaults were tuned on seed 0 (and the ``bench`` preset's seed 0), so seeds 11-15 are unseen. Each seed
renders into ``data/bench_seeds/seed_S`` once and runs ``howto3d run`` into a fresh store
(``store/bench_seeds/<tag>/seed_S``); ``--run-flag`` passes extra ``howto3d run`` flags, so a candidate
default is compared with the current one on the same renders. Per seed: registered fraction and median
camera-centre error (``eval sfm``), graph PCK@8cm, direct PCK@10cm, connected fraction and connected
fraction of the videos that truly overlap another (``eval align``), grounding PCK@30cm of the best backend
and per backend, and the training texts per backend (``eval ground``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from howto3d.evaluate import evaluate_alignment, evaluate_grounding, evaluate_sfm
from howto3d.tables import print_rows
from synthetic import generate
from synthetic.speech import speak_data_root

ROOT = Path(__file__).resolve().parents[1]
UNSEEN_SEEDS = (11, 12, 13, 14, 15)
FIGURES = ("registered", "centre_error_cm", "graph_pck_8cm", "direct_pck_10cm", "connected", "connectable",
           "ground_pck_30cm", "ground_shown_pck_30cm", "not_covered_recall", "covered_false_flags",
           "manual_shown_pck_30cm", "manual_not_covered_recall", "manual_false_flags")
LOWER_IS_BETTER = ("centre_error_cm", "covered_false_flags", "manual_false_flags")
MANUAL_QUERIES = ROOT / "bench" / "queries" / "manual_wording.csv"


def run_seed(seed: int, tag: str, flags: list[str], from_tag: str | None = None,
             eval_only: bool = False, speech: bool = False) -> dict[str, object]:
    data = ROOT / "data" / "bench_seeds" / f"seed_{seed}"
    if not data.is_dir():
        generate("demo", seed, data, progress=print)
    if speech:  # the same videos, narrations re-worded as auto-captions of real speech
        spoken = data.with_name(f"seed_{seed}_speech")
        if not spoken.is_dir():
            speak_data_root(data, spoken, seed)
        data = spoken
    store = ROOT / "store" / "bench_seeds" / tag / f"seed_{seed}"
    seconds: float | None = None
    if not eval_only:
        shutil.rmtree(store, ignore_errors=True)
        if from_tag:  # start from another configuration's finished store: only what the flags change re-runs
            shutil.copytree(ROOT / "store" / "bench_seeds" / from_tag / f"seed_{seed}", store)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store),
                        "--keep-going", *flags], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        seconds = time.perf_counter() - t0
    _, sfm = evaluate_sfm(data, store)
    align = evaluate_alignment(data, store)["summary"]
    ground = evaluate_grounding(data, store)
    manual = evaluate_grounding(data, store, MANUAL_QUERIES)  # written from repair manuals, never trained on
    texts = {b: t.get("texts") for b, t in ground["training"].items()}
    return {"seed": seed, "seconds": None if seconds is None else round(seconds),
            "registered": sfm["registered"] / max(sfm["frames"], 1),
            "centre_error_cm": sfm["median_centre_error_cm"], "graph_pck_8cm": align["pck_graph_8cm"],
            "direct_pck_10cm": align["pck_direct_10cm"], "connected": align["connected_fraction"],
            "connectable": align["connected_of_connectable"], "ground_pck_30cm": ground["summary"]["pck_30cm"],
            "ground_shown_pck_30cm": ground["summary"].get("pck_30cm_shown_objects", float("nan")),
            "not_covered_recall": ground["summary"].get("not_covered_recall", float("nan")),
            "covered_false_flags": ground["summary"].get("covered_false_flag_rate", float("nan")),
            "manual_shown_pck_30cm": manual["summary"].get("pck_30cm_shown_objects", float("nan")),
            "manual_not_covered_recall": manual["summary"].get("not_covered_recall", float("nan")),
            "manual_false_flags": manual["summary"].get("covered_false_flag_rate", float("nan")),
            "best_backend": ground["summary"]["best_backend"],
            "pck_30cm_by_backend": ground["summary"]["pck_30cm_by_backend"],
            "pck_30cm_shown_by_backend": ground["summary"].get("pck_30cm_shown_by_backend", {}),
            "texts_by_backend": texts}


def backend_rows(rows: list[dict]) -> list[dict]:
    """Grounding PCK@30cm of every backend (``combined`` included) over the queries about shown objects, per seed
    and the mean: is the combined vote at least as good as the best single backend (issue 14, item 4)?"""
    backends = sorted({b for r in rows for b in r.get("pck_30cm_shown_by_backend", {})})
    table = [{"seed": r["seed"], **{b: r["pck_30cm_shown_by_backend"].get(b, float("nan")) for b in backends}}
             for r in rows]
    if table:
        table.append({"seed": "mean", **{b: float(np.nanmean([t[b] for t in table])) for b in backends}})
    return table


def summary_rows(rows: list[dict]) -> list[dict]:
    """Mean and worst seed of every figure (worst: the highest error, the lowest of the others)."""
    values = {key: np.array([r[key] for r in rows], float) for key in FIGURES}
    worst = {key: np.nanmax(v) if key in LOWER_IS_BETTER else np.nanmin(v) for key, v in values.items()}
    return [{"seed": "mean", **{key: float(np.nanmean(v)) for key, v in values.items()}},
            {"seed": "worst", **{key: float(w) for key, w in worst.items()}}]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(UNSEEN_SEEDS))
    parser.add_argument("--run-flag", action="append", default=[], help="extra `howto3d run` flag (repeatable)")
    parser.add_argument("--tag", default="defaults", help="names the stores of this configuration")
    parser.add_argument("--from-tag", help="copy this tag's finished stores first, so that only the assets the "
                        "--run-flag settings change re-materialise")
    parser.add_argument("--speech", action="store_true",
                        help="the seeds' narrations re-worded as auto-captions of real speech (synthetic.speech); "
                             "with --from-tag only the narrations and the grounding re-run")
    parser.add_argument("--eval-only", action="store_true", help="score the tag's finished stores again, no runs")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows = []
    for seed in args.seeds:
        rows.append(run_seed(seed, args.tag, args.run_flag, args.from_tag, args.eval_only, args.speech))
        print(json.dumps(rows[-1], default=float), flush=True)
    summary = summary_rows(rows)
    print_rows([{k: r[k] for k in ("seed", *FIGURES, "best_backend")} for r in rows] + summary)
    print_rows(backend_rows(rows))
    if args.json:
        args.json.write_text(json.dumps({"seeds": rows, "summary": summary}, default=float, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
