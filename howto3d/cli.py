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
                         max_keypoints=args.max_keypoints, seed=args.seed, global_descriptor=args.global_descriptor,
                         dense_flow=args.dense_flow, match_mode=args.match_mode,
                         num_frame_pairs=args.num_frame_pairs)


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
    outcomes = run_pipeline(config, car=args.car, force=args.force, stages=tuple(args.stages))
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


def cmd_eval_align(args: argparse.Namespace) -> int:
    from pipeline.artifacts import write_png
    from pipeline.evaluate_align import evaluate_store_alignment
    from pipeline.pictures import draw_curves

    result = evaluate_store_alignment(args.data, args.store, car=args.car)
    if args.plot:
        write_png(Path(args.plot), draw_curves(result["thresholds_cm"], {
            "3D alignment graph": result["pck_graph"], "direct matching": result["pck_direct"]},
            "keypoint transfer: mean PCK", "threshold (cm)"))
    if args.json:
        print(json.dumps(result, indent=1, default=float))
        return 0
    t = result["thresholds_cm"]
    rows = [{"method": m, **{f"{int(t[i])}cm": result[k][i] for i in (0, 2, 4, 7, 9, 14, 19, 29)}}
            for m, k in (("direct", "pck_direct"), ("graph", "pck_graph"))]
    print(format_table(pd.DataFrame(rows), ".2f"))
    for car in result["cars"]:
        print(f"\n{car['car']}: reference {car['reference']}, connected {car['connected']}/{car['videos']}"
              + (f", disconnected {car['disconnected']}" if car["disconnected"] else ""))
        if car["sim3_errors"]:
            print(format_table(pd.DataFrame(car["sim3_errors"]), ".3g"))
    print("\nsummary: " + ", ".join(f"{k}={v:.3g}" for k, v in result["summary"].items()))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from pipeline.artifacts import artifact_folder, load_artifact
    from pipeline.data_root import sanitise_key

    folder = artifact_folder(args.store, sanitise_key(args.car), "merged_model")
    if not folder.is_dir():
        raise FileNotFoundError(f"no merged model for car {args.car} in {args.store} (run `howto3d run` first)")
    merged = load_artifact(folder)
    out = Path(args.out)
    (out / "model").mkdir(parents=True, exist_ok=True)
    merged.reconstruction.write(str(out / "model"))
    merged.reconstruction.export_PLY(str(out / "points.ply"))
    merged.sim3.to_parquet(out / "sim3.parquet", index=False)
    print(f"wrote {out}/model ({merged.reconstruction.num_images()} images, "
          f"{merged.reconstruction.num_points3D()} points), points.ply, sim3.parquet")
    print(format_table(merged.sim3[["video", "reference", "scale", "path_length"]]))
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    from pipeline.transfer_cli import run_transfer

    return run_transfer(args.store, args.car, args.source, args.target, Path(args.keypoints), Path(args.out))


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
    p.add_argument("--max-keypoints", type=int, default=2048)
    p.add_argument("--num-frames", type=int, default=30, help="frames sampled per video")
    p.add_argument("--sampling", default="sharpness", choices=["random", "uniform", "sharpness"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--global-descriptor", default="gem_xfeat", help="frame retrieval descriptor D")
    p.add_argument("--dense-flow", default="pixelmap", help="dense flow G: pixelmap, xfeat_star, homography, none")
    p.add_argument("--match-mode", default="combined", choices=["combined", "local", "flow"])
    p.add_argument("--num-frame-pairs", type=int, default=20, help="N_M cross-video frame pairs per video pair")
    p.add_argument("--force", action="store_true", help="re-materialise up-to-date videos too")
    p.add_argument("--keep-going", action="store_true", help="exit 0 even when some partitions failed")
    p.add_argument("--stages", nargs="+", default=["videos", "pairs", "cars"], choices=["videos", "pairs", "cars"],
                   help="limit the work to these stages")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("eval", help="score results against ground truth")
    ev = p.add_subparsers(dest="what", required=True)
    e = ev.add_parser("sfm", help="per-video registration and pose error")
    _add_pipeline_options(e)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval_sfm)

    e = ev.add_parser("align", help="keypoint-transfer PCK (direct vs alignment graph), Sim(3) errors")
    _add_pipeline_options(e)
    e.add_argument("--json", action="store_true")
    e.add_argument("--plot", help="write the PCK curves to this PNG")
    e.set_defaults(func=cmd_eval_align)

    p = sub.add_parser("export", help="write a car model's merged model, PLY and Sim(3) table")
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("transfer", help="transfer 2D keypoint annotations from one video to another")
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--source", required=True, help="video annotated")
    p.add_argument("--target", required=True, help="video to transfer to")
    p.add_argument("--keypoints", required=True, help="JSON list of {frame, keypoint, x, y}")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_transfer)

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
