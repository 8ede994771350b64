"""The ``howto3d`` command line: synth, run, eval, ui."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import pandas as pd


def _add_pipeline_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="data root: DATA/<car_model>/<video>")
    p.add_argument("--store", required=True, help="artifact store root (shared filesystem path)")
    p.add_argument("--car", help="only this car model")


def _config(args: argparse.Namespace):  # noqa: ANN202 - Howto3dConfig, imported lazily (Dagster start-up)
    from assets.definitions import Howto3dConfig

    return Howto3dConfig(data_root=args.data, store_root=args.store, features=args.features,
                         matcher=args.matcher, num_frames=args.num_frames, sampling=args.sampling,
                         max_keypoints=args.max_keypoints, seed=args.seed)


def cmd_synth(args: argparse.Namespace) -> int:
    from pipeline.synthetic import generate

    paths = generate(args.preset, args.seed, Path(args.out), progress=print, cars=args.cars or None)
    print(f"wrote {len(paths)} video(s) under {args.out}")
    return 0


def format_table(df: pd.DataFrame, floatfmt: str = ".3g") -> str:
    """Plain-text table for terminals."""
    if df.empty:
        return "(no rows)"

    def fmt(v: object) -> str:
        if isinstance(v, float):
            return "-" if math.isnan(v) else format(v, floatfmt)
        return str(v)

    cells = [[str(c) for c in df.columns]] + [[fmt(v) for v in row] for row in df.itertuples(index=False)]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def cmd_run(args: argparse.Namespace) -> int:
    from assets.runner import reconstruction_summary, run_pipeline

    config = _config(args)
    outcomes = run_pipeline(config, car=args.car, force=args.force)
    table = reconstruction_summary(config, car=args.car, outcomes=outcomes)
    print("\nReconstruction summary")
    print(format_table(table))
    failed = [o for o in outcomes if not o.success]
    for o in failed:
        for step, why in o.failures.items():
            print(f"FAILED {o.label} {step}: {why}")
    return 1 if failed and not args.keep_going else 0


def cmd_eval_sfm(args: argparse.Namespace) -> int:
    from pipeline.evaluate_sfm import evaluate_store

    rows, summary = evaluate_store(args.data, args.store, car=args.car)
    if args.json:
        print(json.dumps({"summary": summary, "videos": rows}, indent=1, default=float))
        return 0
    print(format_table(pd.DataFrame(rows).drop(columns=["note"], errors="ignore")))
    print("\nsummary: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                   for k, v in summary.items()))
    return 0


def cmd_ui(args: argparse.Namespace) -> int:
    env = dict(os.environ, HOWTO3D_DATA=str(Path(args.data).absolute()),
               HOWTO3D_STORE=str(Path(args.store).absolute()),
               DAGSTER_HOME=str(Path(args.store).absolute() / ".dagster"))
    Path(env["DAGSTER_HOME"]).mkdir(parents=True, exist_ok=True)
    workspace = Path(__file__).resolve().parent.parent / "workspace.yaml"
    cmd = [str(Path(sys.executable).parent / "dagster"), "dev", "-w", str(workspace), "-p", str(args.port)]
    print("running:", " ".join(cmd))
    os.execve(cmd[0], cmd, env)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="howto3d", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="render a synthetic narrated-video data root with ground truth")
    p.add_argument("--preset", choices=["tiny", "demo", "bench"], default="demo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--cars", nargs="*", help="restrict to these car models")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("run", help="register videos as partitions and materialise the asset graph")
    _add_pipeline_options(p)
    p.add_argument("--features", default="xfeat", help="local features: sift, xfeat, aliked, disk")
    p.add_argument("--matcher", default="mnn", help="in-video matcher: mnn or lightglue")
    p.add_argument("--max-keypoints", type=int, default=4096)
    p.add_argument("--num-frames", type=int, default=40, help="frames sampled per video")
    p.add_argument("--sampling", default="sharpness", choices=["random", "uniform", "sharpness"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="re-materialise up-to-date videos too")
    p.add_argument("--keep-going", action="store_true", help="exit 0 even when some partitions failed")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("eval", help="score results against ground truth")
    ev = p.add_subparsers(dest="what", required=True)
    e = ev.add_parser("sfm", help="per-video registration and pose error")
    _add_pipeline_options(e)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval_sfm)

    p = sub.add_parser("ui", help="open the Dagster UI on a data root and store")
    p.add_argument("--data", required=True)
    p.add_argument("--store", required=True)
    p.add_argument("--port", type=int, default=3000)
    p.set_defaults(func=cmd_ui)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"howto3d: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
