"""The ``howto3d`` command line: synth, run, eval, ground, guide, export, transfer, ui."""

from __future__ import annotations

import argparse
import atexit
import json
import math
import os
import sys
import threading
from pathlib import Path

import pandas as pd

from howto3d.tables import format_table
from pipeline.alignment.config import INLIER_METRICS
from pipeline.alignment.cross_matching import MATCH_MODES
from pipeline.grounding.supervision import SUPERVISION_BACKENDS
from pipeline.reconstruction.frames import SAMPLING_STRATEGIES
from pipeline.reconstruction.matching import PAIRINGS, available_matchers
from pipeline.reconstruction.sfm import BA_SCHEDULES, MAPPERS
from pipeline.settings import DAGSTER_STORAGES, EXECUTORS, PRESETS, STAGES, Settings, resolve_settings


def _add_pipeline_options(p: argparse.ArgumentParser, data_required: bool = True) -> None:
    p.add_argument("--data", required=data_required, help="data root: DATA/<car_model>/<video>"
                   + ("" if data_required else " (default: the one the store records)"))
    p.add_argument("--store", required=True, help="artifact store root (shared filesystem path)")
    p.add_argument("--car", help="only this car model")


# `howto3d run` flag -> Settings field; a flag not given keeps the store's recorded value (or the default)
_SETTING_FLAGS = {"data": "data_root", "features": "features", "matcher": "matcher", "max_keypoints": "max_keypoints",
                  "alignment_features": "alignment_features", "alignment_matcher": "alignment_matcher",
                  "edge_inliers": "edge_inliers",
                  "video_pairing": "video_pairing", "pair_window": "pair_window", "pair_retrieval": "pair_retrieval",
                  "mapper": "mapper", "ba_schedule": "ba_schedule", "fallback_features": "fallback_features",
                  "num_frames": "num_frames", "sampling": "sampling", "seed": "seed", "max_long_side": "max_long_side",
                  "global_descriptor": "global_descriptor", "dense_flow": "dense_flow", "match_mode": "match_mode",
                  "num_frame_pairs": "num_frame_pairs", "second_chance": "second_chance",
                  "triangulate_untracked": "triangulate_untracked", "refine_merged": "refine_merged",
                  "pair_budget": "pair_budget",
                  "supervision": "grounding_backends",
                  "grounding_epochs": "grounding_epochs", "freeze_encoder": "freeze_encoder", "workers": "workers",
                  "grounding_holdout": "grounding_holdout", "grounding_warm_start": "grounding_warm_start",
                  "grounding_augment": "grounding_augment", "grounding_pooling": "grounding_pooling",
                  "executor": "executor", "dask_scheduler": "dask_scheduler", "dagster_storage": "dagster_storage",
                  "subtitle_language": "subtitle_language"}


def _config(args: argparse.Namespace) -> Settings:
    """Defaults < the store's howto3d.toml < HOWTO3D_* variables < the flags given."""
    overrides = {field: getattr(args, flag, None) for flag, field in _SETTING_FLAGS.items()}
    if overrides["grounding_backends"] is not None:
        overrides["grounding_backends"] = tuple(overrides["grounding_backends"])
    if overrides["dask_scheduler"] and overrides["executor"] is None:
        overrides["executor"] = "dask"  # a scheduler address only makes sense for the Dask executor
    return resolve_settings(args.store, overrides, preset=getattr(args, "preset", None))


def cmd_synth(args: argparse.Namespace) -> int:
    from synthetic import generate

    paths = generate(
        args.preset, args.seed, Path(args.out), progress=print, cars=args.cars or None, realism=args.realism,
        speech=args.speech,
    )
    print(f"wrote {len(paths)} video(s) under {args.out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    config = _config(args)  # bad settings fail here, before Dagster and torch are imported
    from howto3d.workers import start_worker_server

    # the workers' fork server imports on another core while this process does
    start_worker_server(config, _videos_in(config, args.car))
    from howto3d.runner import reconstruction_summary, run_pipeline

    outcomes = run_pipeline(config, car=args.car, force=args.force, stages=tuple(args.stages))
    table = reconstruction_summary(config, car=args.car, outcomes=outcomes)
    print("\nReconstruction summary")
    print(format_table(table))
    failed = [o for o in outcomes if not o.success]
    for o in failed:
        for step, why in o.failures.items():
            print(f"FAILED {o.label} {step}: {why}")
    return 1 if failed and not args.keep_going else 0


def _videos_in(config: Settings, car: str | None) -> int | None:
    """How many videos ``howto3d run`` will see (None where the data root cannot be scanned: the run says why)."""
    from pipeline.common.data_root import scan_data_root

    try:
        return len(scan_data_root(config.data_root, car=car, language=config.subtitle_language))
    except (OSError, ValueError):
        return None


def cmd_eval_sfm(args: argparse.Namespace) -> int:
    from howto3d.evaluate import evaluate_sfm

    rows, summary = evaluate_sfm(args.data, args.store, car=args.car)
    if args.json:
        print(json.dumps({"summary": summary, "videos": rows}, indent=1, default=float))
        return 0
    print(format_table(pd.DataFrame(rows).drop(columns=["note"], errors="ignore")))
    print("\nsummary: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                   for k, v in summary.items()))
    return 0


def cmd_eval_align(args: argparse.Namespace) -> int:
    from howto3d.evaluate import evaluate_alignment
    from pipeline.common.plots import plot_curves

    result = evaluate_alignment(args.data, args.store, car=args.car)
    if args.plot:
        plot_curves(Path(args.plot), result["thresholds_cm"], {
            "3D alignment graph": result["pck_graph"], "direct matching": result["pck_direct"]},
            "keypoint transfer: mean PCK", "threshold (cm)")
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
        for video, o in car.get("disconnected_overlap", {}).items():
            print(f"  {video}: " + (f"shares views with {o['best']} ({o['shared_points']} co-visible true points): "
                                    "an edge the pipeline missed" if o["overlap"] else
                                    f"no true overlap with another video ({o['shared_points']} co-visible points)"))
        if car["sim3_errors"]:
            print(format_table(pd.DataFrame(car["sim3_errors"]), ".3g"))
        if car.get("merged_camera_error_cm") is not None:
            print(f"merged model: {car['merged_cameras']} cameras, median {car['merged_camera_error_cm']:.3g} cm, "
                  f"p90 {car['merged_camera_error_p90_cm']:.3g} cm from the truth after one Sim(3) of all of them")
        if car.get("edges"):
            print(format_table(pd.DataFrame(car["edges"]), ".3g"))
        for check in car.get("checks", []):
            print(f"check {check['check']}: {'passed' if check['passed'] else check['severity']} "
                  f"({check['description']})")
    print("\nsummary: " + ", ".join(f"{k}={v:.3g}" for k, v in result["summary"].items()))
    return 0


def cmd_eval_ground(args: argparse.Namespace) -> int:
    from howto3d.evaluate import evaluate_grounding
    from pipeline.common.plots import plot_curves

    result = evaluate_grounding(args.data, args.store, args.queries, car=args.car)
    curves = {**{f"{b}": c for b, c in result["pck"].items()}, "chance": result["chance"]}
    if args.plot:
        plot_curves(Path(args.plot), result["thresholds_cm"], curves, "text grounding: PCK per supervision backend",
                    "threshold (cm)", ylabel="PCK (fraction of queries within the threshold)")
    if args.json:
        print(json.dumps(result, indent=1, default=float))
        return 0
    t = result["thresholds_cm"]
    majority = result["majority"].get(result["summary"]["best_backend"], [math.nan] * len(t))
    rows = [{"method": m, **{f"{int(t[i])}cm": c[i] for i in (4, 9, 19, 29, 49, 99)}}
            for m, c in [*curves.items(), (f"majority voxel ({result['summary']['best_backend']})", majority)]]
    print(format_table(pd.DataFrame(rows), ".2f"))
    objects = sorted(result["summary"]["chance_per_object_pck_30cm"])
    table = [{"object": o, "chance": result["summary"]["chance_per_object_pck_30cm"][o],
              **{b: result["per_object_pck_30cm"][b].get(o, math.nan) for b in result["per_object_pck_30cm"]}}
             for o in objects]
    print("\nPCK@30cm per object")
    print(format_table(pd.DataFrame(table), ".2f"))
    print("\nsummary: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                   for k, v in result["summary"].items() if not isinstance(v, dict)))
    summary = result["summary"]
    if summary.get("queries_about_unshown_objects"):
        print(f"not covered: {summary['queries_about_unshown_objects']} queries about objects no video of their car "
              f"shows, {summary['not_covered_recall']:.0%} came back not covered; "
              f"{summary['covered_false_flag_rate']:.0%} of the others wrongly called not covered")
    for backend, info in result["training"].items():
        texts = sum((info.get("texts") or {}).values())
        epochs = (info.get("warm_start") or info.get("config") or {}).get("epochs")
        print(f"training {backend}: {texts} texts, {epochs} epochs, {info.get('train_seconds') or 0:.0f} s")
    return 0


def _add_query_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--backend", help="supervision backend of the model to use, or combined: every trained backend's "
                                     "voxel probabilities, averaged with weights by its training pairs for the car "
                                     "(default: centre)")
    p.add_argument("--data", help="data root: with ground truth, answers are also given in metres")


def cmd_ground(args: argparse.Namespace) -> int:
    from howto3d.ground import grounding_json, load_grounder, write_overlays

    grounder = load_grounder(args.store, args.car, args.backend, args.data)
    result = grounder.ground(args.text)
    answer = grounding_json(grounder, result, args.top)
    if args.overlay:
        answer["overlays"] = [str(p) for p in write_overlays(grounder, result, Path(args.overlay), "ground",
                                                             truth_object=args.object)]
    if args.json:
        print(json.dumps(answer, indent=1))
        return 0
    print(f"{answer['car']} ({answer['backend']}): {answer['text']!r}")
    print(f"  point {answer['point']} in the {answer['frame']} frame, confidence {answer['confidence']:.2f}")
    if answer.get("covered") is False:
        print(f"  not covered: probably no video of this car model talks about it (P(covered) "
              f"{answer['covered_probability']:.2f}; closest taught instruction: {answer['closest_instruction']!r})")
    if answer["point_m"] is not None:
        print(f"  point {answer['point_m']} m in the car's ground-truth frame")
    print(format_table(pd.DataFrame(answer["top_voxels"]), ".3g"))
    for p in answer.get("overlays", []):
        print(f"  wrote {p}")
    return 0


def cmd_guide(args: argparse.Namespace) -> int:
    from howto3d.ground import load_grounder, run_guide

    grounder = load_grounder(args.store, args.car, args.backend, args.data)
    guide = run_guide(grounder, Path(args.steps), Path(args.out))
    for step in guide["steps"]:
        where = step.get("error") or f"{step['point']} (confidence {step['confidence']:.2f})"
        if step.get("covered") is False:
            where += f"; not covered (closest taught: {step['closest_instruction']!r})"
        print(f"{step['step']:2d}. {step['text']}: {where}")
    print(f"wrote {Path(args.out) / 'guide.json'}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from howto3d.export import export_model

    out = Path(args.out)
    summary = export_model(args.store, args.car, out, images=args.images, video=args.video)
    parts = ["model/ (COLMAP binary)", "points.ply", "videos.csv"] + ([] if args.video else ["sim3.parquet"])
    if args.images:
        parts += [f"images/ ({summary['image_files']} PNG)", "sparse/0/"]
    print(f"wrote {out}: {', '.join(parts)}; {summary['images']} images of {summary['videos']} video(s), "
          f"{summary['points3D']} points")
    print(format_table(summary["table"]))
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from howto3d.view import build_view

    save = Path(args.save) if args.save else None
    counts = build_view(args.store, args.car, ground=args.ground or (), guide=Path(args.guide) if args.guide else None,
                        save=save, spawn=save is None)
    where = f"saved {save} (open it with: rerun {save})" if save else "sent to the rerun viewer"
    print(f"{where}: {counts['videos']} video(s), {counts['cameras']} cameras, {counts['points']} points, "
          f"{counts['edges']} alignment edge(s), {counts['grounded']} grounded instruction(s)")
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    from howto3d.transfer import run_transfer

    return run_transfer(args.store, args.car, args.source, args.target, Path(args.keypoints), Path(args.out))


def cmd_ui(args: argparse.Namespace) -> int:
    from howto3d.runner import store_instance

    settings = resolve_settings(args.store, {"data_root": args.data})  # fail fast, before the UI starts
    store_instance(args.store, settings)  # its dagster.yaml: the run queue sized by the settings
    env = dict(os.environ, HOWTO3D_DATA=str(Path(settings.data_root).absolute()),
               HOWTO3D_STORE=str(Path(args.store).absolute()),
               DAGSTER_HOME=str(Path(args.store).absolute() / ".dagster"))
    Path(env["DAGSTER_HOME"]).mkdir(parents=True, exist_ok=True)
    workspace = Path(__file__).resolve().parent.parent / "workspace.yaml"
    cmd = [str(Path(sys.executable).parent / "dagster"), "dev", "-w", str(workspace), "-h", args.host,
           "-p", str(args.port)]
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: the UI is reachable from other machines on {args.host}; Dagster's UI has no login "
              "and can launch runs (put an authenticating proxy in front: docs/deployment.md)", file=sys.stderr)
    print("running:", " ".join(cmd))
    from howto3d.ui import serve

    return serve(cmd, env)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="howto3d", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="render a synthetic narrated-video data root with ground truth")
    p.add_argument("--preset", choices=["tiny", "demo", "bench", "scale"], default="demo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--cars", nargs="*", help="restrict to these car models")
    p.add_argument("--realism", choices=["clean", "real"], default=None,
                   help="camera and scene degradations (default: the preset's; bench: real, others: clean)")
    p.add_argument("--speech", action="store_true",
                   help="narrations as auto-captions of real speech: no punctuation, fillers, restarts, off-topic "
                        "chat, misheard words, the maker's own part names (synthetic/speech.py)")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("run", help="register videos as partitions and materialise the asset graph",
                       description="Settings not given as flags keep the value the store records in "
                                   "STORE/howto3d.toml (else HOWTO3D_* variables, else the defaults shown); "
                                   "the store then records what was used.")
    _add_pipeline_options(p, data_required=False)
    d = Settings
    p.add_argument("--preset", choices=list(PRESETS),
                   help="a named set of settings, over what the store records; flags given beside it win. fast: "
                        + ", ".join(f"{k} {v}" for k, v in PRESETS["fast"].items())
                        + " (about 0.7x the time of a lone video, less accurate across short ones); accurate: "
                          "those at their defaults")
    p.add_argument("--features", help=f"local features: sift, xfeat, aliked, disk (default {d.features})")
    p.add_argument("--matcher", help=f"in-video matcher: mnn or lightglue (default {d.matcher})")
    p.add_argument("--max-keypoints", type=int, help=f"keypoints per frame (default {d.max_keypoints})")
    p.add_argument("--alignment-features",
                   help="local features of the cross-video 2D matches: sift, xfeat, aliked, disk, extracted for "
                        "the retrieved frames and tied to each model through its tracks; the --features backend (or "
                        f"'') matches with the SfM features themselves, the paper's (default {d.alignment_features})")
    p.add_argument("--alignment-matcher", choices=available_matchers(),
                   help="matcher of the cross-video 2D matches: mnn (mutual nearest neighbours, the paper's) or "
                        "lightglue (LightGlue for aliked / disk, LighterGlue for xfeat; not sift) "
                        f"(default {d.alignment_matcher})")
    p.add_argument("--edge-inliers", choices=list(INLIER_METRICS),
                   help="RANSAC's inlier test of a video pair's Sim(3): 3d (the mapped points within 2%% of the "
                        "target model's extent, the paper's), reprojection (each side's point reprojects into the "
                        "other video's frame within 8 px), or 3d-then-reprojection (a second, reprojection-scored "
                        f"RANSAC where the 3D one finds no edge) (default {d.edge_inliers})")
    p.add_argument("--video-pairing", choices=list(PAIRINGS),
                   help="in-video frame pairs matched: sequential (each frame with its --pair-window next frames, "
                        "the frames 2^k further on and its --pair-retrieval most similar ones) or exhaustive, the "
                        "paper's "
                        f"(default {d.video_pairing})")
    p.add_argument("--pair-window", type=int, help=f"sequential pairing's temporal window (default {d.pair_window})")
    p.add_argument("--pair-retrieval", type=int,
                   help=f"sequential pairing's loop closures per frame (default {d.pair_retrieval})")
    p.add_argument("--mapper", choices=list(MAPPERS),
                   help=f"per-video SfM: COLMAP incremental (the paper's) or global, GLOMAP (default {d.mapper})")
    p.add_argument("--ba-schedule", choices=list(BA_SCHEDULES),
                   help="incremental mapping's bundle adjustments: video (fewer global BAs) or colmap (COLMAP's "
                        f"defaults) (default {d.ba_schedule})")
    p.add_argument("--fallback-features", metavar="BACKEND",
                   help="a video whose model keeps under 75%% of its frames is reconstructed again from these "
                        "features and the model keeping more frames is kept; '' none (off when --alignment-features "
                        f"is the SfM features) (default {d.fallback_features})")
    p.add_argument("--num-frames", type=int, help=f"frames sampled per video (default {d.num_frames})")
    p.add_argument("--sampling", choices=list(SAMPLING_STRATEGIES), help=f"default {d.sampling}")
    p.add_argument("--max-long-side", type=int, metavar="PX",
                   help=f"stored frames are shrunk to this long side, features are extracted at it (default "
                        f"{d.max_long_side})")
    p.add_argument("--seed", type=int, help=f"default {d.seed}")
    p.add_argument("--global-descriptor", help=f"frame retrieval descriptor D (default {d.global_descriptor})")
    p.add_argument("--dense-flow", help=f"dense flow G: pixelmap, xfeat_star, homography, none ({d.dense_flow})")
    p.add_argument("--match-mode", choices=list(MATCH_MODES), help=f"default {d.match_mode}")
    p.add_argument("--num-frame-pairs", type=int,
                   help=f"N_M cross-video frame pairs per video pair (default {d.num_frame_pairs})")
    p.add_argument("--second-chance", action=argparse.BooleanOptionalAction, default=None,
                   help="a video pair whose N_M frame pairs give no accepted Sim(3) gets N_M more, re-ranked by "
                        f"verified local matches over a wide shortlist (default {'on' if d.second_chance else 'off'})")
    p.add_argument("--triangulate-untracked", action=argparse.BooleanOptionalAction, default=None,
                   help="a matched keypoint without a 3D track in its model is triangulated in the nearest frames of "
                        "its own video, so more 2D matches lift to 3D "
                        f"(default {'on' if d.triangulate_untracked else 'off'})")
    p.add_argument("--refine-merged", action=argparse.BooleanOptionalAction, default=None,
                   help="bundle-adjust each car's merged model once with the accepted edges' confirmed matches as "
                        "cross-video tracks; off: the videos' models placed by their Sim(3)s only (the paper's) "
                        f"(default {'on' if d.refine_merged else 'off'})")
    p.add_argument("--pair-budget", type=int, metavar="K",
                   help="video pairs aligned per car: 0 aligns every pair (the paper's), K each video with its K "
                        "most similar videos, so adding a video aligns about 2K pairs, not n "
                        f"(default {d.pair_budget})")
    p.add_argument("--subtitle-language", metavar="LANG",
                   help="preferred language among yt-dlp's <video>.<lang>.srt|vtt subtitles, then the plain "
                        f"<video>.srt, then any (default {d.subtitle_language})")
    p.add_argument("--workers", type=int, help="video / pair partitions run at once, each in its own process "
                   f"(default: the number of cores, {d.workers} here; 1 runs everything in this process)")
    p.add_argument("--executor", choices=list(EXECUTORS),
                   help=f"where steps execute: local processes or a Dask cluster (default {d.executor})")
    p.add_argument("--dask-scheduler", metavar="tcp://HOST:PORT",
                   help="the Dask scheduler to run on (implies --executor dask; without it a local cluster of "
                        "--workers processes is started for the command)")
    p.add_argument("--dagster-storage", choices=list(DAGSTER_STORAGES),
                   help="where the Dagster instance keeps runs and events: SQLite in the store, or PostgreSQL "
                        f"from DAGSTER_PG_HOST/PORT/USERNAME/PASSWORD/DB (default {d.dagster_storage})")
    p.add_argument("--force", action="store_true", help="re-materialise up-to-date videos too")
    p.add_argument("--keep-going", action="store_true", help="exit 0 even when some partitions failed")
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES),
                   help="limit the work to these stages")
    p.add_argument("--supervision", nargs="+", choices=list(SUPERVISION_BACKENDS),
                   help=f"2D supervision backends to train grounding on (default {' '.join(d.grounding_backends)})")
    p.add_argument("--grounding-epochs", type=int, help=f"default {d.grounding_epochs}")
    p.add_argument("--freeze-encoder", action="store_true", default=None,
                   help="train only the per-car heads, not the encoder")
    p.add_argument("--grounding-holdout", type=float, help="fraction of each car model's narration texts held out "
                   f"of training for the grounding model's held_out check (0: none; default {d.grounding_holdout})")
    p.add_argument("--grounding-augment", type=float, metavar="P",
                   help="perturb each training text with probability P per batch (lower case, no punctuation, dropped, "
                        f"repeated and swapped words: spoken narration's noise; default {d.grounding_augment})")
    p.add_argument("--grounding-pooling", choices=["cls", "mean"],
                   help="the text encoder's pooling for grounding: the CLS token's, or the mean over the tokens "
                        f"(default {d.grounding_pooling})")
    p.add_argument("--grounding-warm-start", type=int, metavar="EPOCHS",
                   help="start the grounding model from the store's previous one (its encoder, and each head row of a "
                        "voxel at the same place) and train EPOCHS epochs (--grounding-epochs when a car's head "
                        "carried under half its voxels); 0 trains from scratch "
                        f"(default {d.grounding_warm_start})")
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
    e.add_argument("--plot", help="write the PCK curves to this .png or .svg (matplotlib)")
    e.set_defaults(func=cmd_eval_align)

    e = ev.add_parser("ground", help="text-grounding PCK per supervision backend against chance and majority")
    _add_pipeline_options(e)
    e.add_argument("--queries", help="CSV with columns object,query (default: the built-in instruction set)")
    e.add_argument("--json", action="store_true")
    e.add_argument("--plot", help="write the PCK curves to this .png or .svg (matplotlib)")
    e.set_defaults(func=cmd_eval_ground)

    p = sub.add_parser("ground", help="ground one instruction in a car model's 3D reference frame")
    _add_query_options(p)
    p.add_argument("text", help="the instruction, e.g. 'remove the dipstick'")
    p.add_argument("--json", action="store_true")
    p.add_argument("--overlay", help="write overlay PNGs of a few frames into this folder")
    p.add_argument("--object", help="with --data: draw this target object's true point in green")
    p.add_argument("--top", type=int, default=5, help="voxels listed")
    p.set_defaults(func=cmd_ground)

    p = sub.add_parser("guide", help="ground a list of instruction steps into one JSON for an AR viewer")
    _add_query_options(p)
    p.add_argument("--steps", required=True, help="text file, one step per line (or a JSON list of strings)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_guide)

    p = sub.add_parser("export", help="write a car model's merged model (or one video's), PLY and Sim(3) table")
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--images", action="store_true",
                   help="also write the frames: OUT becomes a COLMAP project (images/, sparse/0/)")
    p.add_argument("--video", help="export this video's own model (in its own frame) instead of the merged one")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("view", help="show a car model's cameras, points, alignment graph and grounded steps in 3D")
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--ground", action="append", metavar="TEXT", help="ground this instruction and show it (repeatable)")
    p.add_argument("--guide", help="a guide.json from 'howto3d guide': show its grounded steps")
    p.add_argument("--save", metavar="FILE.rrd", help="write a rerun recording instead of opening the viewer")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("transfer", help="transfer 2D keypoint annotations from one video to another")
    p.add_argument("--store", required=True)
    p.add_argument("--car", required=True)
    p.add_argument("--source", required=True, help="video annotated")
    p.add_argument("--target", required=True, help="video to transfer to")
    p.add_argument("--keypoints", required=True, help="JSON list of {frame, keypoint, x, y}")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_transfer)

    p = sub.add_parser("ui", help="open the Dagster UI on a data root and store (with the store's settings)")
    p.add_argument("--data", help="data root (default: the one the store records)")
    p.add_argument("--store", required=True)
    p.add_argument("--port", type=int, default=3000)
    p.add_argument("--host", default="127.0.0.1",
                   help="address the UI binds (default 127.0.0.1: this machine only; the UI has no login)")
    p.set_defaults(func=cmd_ui)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if hasattr(sys.stdout, "reconfigure"):  # progress lines appear at once even through a pipe or tee
        sys.stdout.reconfigure(line_buffering=True)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"howto3d: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a read-only or unreachable store, a full disk: one line, not a traceback
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"howto3d: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


def entry() -> None:
    """The ``howto3d`` program: :func:`main`, then a prompt exit.

    A command that ran the pipeline holds torch, COLMAP, MediaPipe and Dagster, and Python's own teardown of them
    (collecting every object, then the native libraries' destructors) took 1.6-1.9 s after the work was done. Nothing
    there is ours to finish: every artifact is written atomically and closed, and the exit handlers (logging,
    multiprocessing, Dagster's) still run; so the process leaves without the teardown."""
    code = main()
    for thread in threading.enumerate():  # what Python's exit would wait for
        if thread is not threading.current_thread() and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
