"""Divide and conquer against the baseline a user would pick instead: one joint COLMAP model.

    python bench/bench_joint.py --data data/demo --car honda_civic_8g --work /tmp/joint
    python bench/bench_joint.py --scaling --work /tmp/scaling        # n = 2, 5, 10 videos x N = 30, 60 frames
    python bench/bench_joint.py --scaling --videos 10 --frames 60 --pair-budget 2 --budget-only \
        --joint-max-pairs 200000 --joint-timeout-ratio 11 --work /tmp/s25   # the 10 x 60 joint side measured
    python bench/bench_joint.py --incremental 4 9 --work /tmp/incr   # add one video to n done ones
    python bench/bench_joint.py --incremental 9 --pair-budget 2 --grounding-warm-start 10 --work /tmp/incr_budget

``--scaling`` renders the ``scale`` preset (one car, ten videos) once into ``data/bench_scaling`` and runs
both sides on its first n videos at N sampled frames each; the joint side only where its exhaustive
matching stays under ``--joint-max-pairs`` frame pairs (above, it would take hours on 2 cores), and the
curve is extrapolated from stated cost models fitted on the measured cells (:func:`cost_models`).
``--joint-timeout S`` / ``--joint-timeout-ratio R`` run a cell's joint side in a child process on every core and
stop it after S seconds (or R x the cell's divide-and-conquer time): its time is then measured, or a measured
lower bound where it was stopped.
``--incremental`` times, for each n, a full run of n videos, then the run after one more video arrives
(its own chain, its n pairs, the per-car and shared assets), against a full rebuild of all n + 1;
``--pair-budget K`` runs all of that with ``howto3d run --pair-budget K`` and adds a rebuild that aligns every
pair, the accuracy and time reference; with ``--scaling`` it runs each cell's divide and conquer once more with
the budget (``--budget-only``: with the budget alone).

Both run in this one invocation, one after the other, on the same car model:

1. **divide and conquer** (this project): ``howto3d run`` stages videos + pairs + cars into a fresh
   store under ``--work`` (per-video SfM, retrieval pairs, flow-filtered 3D matches, Sim(3) graph);
2. **joint**: the same sampled frames and the same local features (re-extracted with the same
   backend), exhaustive mutual-nearest-neighbour matching over *all* frames of the car model, one
   pycolmap incremental reconstruction with one camera per video (COLMAP's
   single_camera_per_folder); the largest model is kept (written to ``--work/joint_model``).

Reported for each: registered fraction of all sampled frames, keypoint-transfer PCK (every ordered
pair of videos; for the joint model, source keypoints are triangulated in the joint model and
compared with the target's true keypoints through a Sim(3) of the joint model to the ground truth
fitted on all registered cameras; a video that is not in the joint model scores a miss) and wall time.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from queue import Empty
from typing import Any

import numpy as np
import pandas as pd
import pycolmap

from assets.partitions import GROUNDING_JOB, PAIR_JOB, VIDEO_JOB
from howto3d.evaluate import evaluate_alignment, evaluate_grounding
from howto3d.progress import RunOutcome
from howto3d.runner import run_pipeline
from howto3d.tables import format_table
from pipeline.alignment.matches_3d import Matches3D
from pipeline.alignment.similarity import Sim3
from pipeline.common.data_root import VideoSource, link_video, scan_data_root
from pipeline.common.store import FEATURE_MATCHES, FRAMES, MATCHES_3D, SFM_MODEL, Store, pair_key
from pipeline.evaluation.align import pck_curve, transfer_errors_cm, video_truth
from pipeline.evaluation.groundtruth import GroundTruth, load_ground_truth
from pipeline.reconstruction.local_features import create_extractor
from pipeline.reconstruction.matching import create_matcher, match_exhaustive
from pipeline.reconstruction.sfm import ReconstructionError, SfmConfig, reconstruct_video, verification_trials
from pipeline.settings import STAGES, Settings
from resources.models import limit_torch_threads, torch_threads
from synthetic import generate

ROOT = Path(__file__).resolve().parents[1]
SCALING_DATA = ROOT / "data" / "bench_scaling"


def divide_and_conquer(data: Path, car: str, store: Path, config: Settings) -> tuple[float, dict]:
    t0 = time.perf_counter()
    run_pipeline(config, car=car, stages=("videos", "pairs", "cars"), out=lambda _s: None)
    seconds = time.perf_counter() - t0
    result = next(iter(evaluate_alignment(data, store, car)["cars"]), {})
    return seconds, result


def _prefixed(gt: GroundTruth, video: str) -> GroundTruth:
    return GroundTruth(gt.units, {f"{video}/{n}": f for n, f in gt.frames.items()}, gt.objects, gt.keypoints, gt.extra)


def joint_baseline(data: Path, car: str, store: Path, config: Settings, threads: int = 0,
                   stage: Callable[[str, float], None] | None = None) -> tuple[float, dict]:
    """One model of every sampled frame (frames taken from the divide-and-conquer store); torch on ``threads``
    (0: as set, -1: every core, as a user's own joint run would); ``stage(name, seconds)`` when each of features,
    matching and SfM starts, with the seconds spent so far."""
    say = stage or (lambda _name, _s: None)
    videos = [v for v in scan_data_root(data, car=car) if v.ground_truth is not None]
    names, images, truths = [], [], {}
    for v in videos:
        frames = Store(store).load(v.car_key, FRAMES, v.video_key)
        names += [f"{v.video_key}/{n}" for n in frames.names]
        images += frames.images
        truths[v.video_key] = _prefixed(load_ground_truth(v.ground_truth), v.video_key)
    t0 = time.perf_counter()
    with torch_threads(threads):
        say("features", 0.0)
        extractor = create_extractor(config.features, max_keypoints=config.max_keypoints)
        features = [extractor.extract(im) for im in images]
        t_feat = time.perf_counter() - t0
        say("matching", t_feat)
        pairs = match_exhaustive(features, create_matcher(config.matcher, config.features),
                                 progress=_matching_progress(t0))
    t_match = time.perf_counter() - t0 - t_feat
    say("sfm", t_feat + t_match)
    try:
        model = reconstruct_video(f"{car} (joint)", names, features, pairs, dict(zip(names, images, strict=True)),
                                  SfmConfig(min_registered_fraction=0.0, random_seed=config.seed,
                                            ransac_max_trials=verification_trials(config.features)),
                                  progress=lambda msg: print(f"joint: {msg}", flush=True))
        rec, steps = model.reconstruction, {k: v for k, v in model.stats.items() if k.endswith("_seconds")}
        print(f"joint: SfM steps {({k: round(v) for k, v in steps.items()})}", flush=True)
        (store.parent / "joint_model").mkdir(parents=True, exist_ok=True)
        rec.write(str(store.parent / "joint_model"))  # for inspection (COLMAP binary)
    except ReconstructionError as exc:
        print(f"joint reconstruction failed: {exc}")
        rec, steps = None, {}
    seconds = time.perf_counter() - t0
    result: dict[str, object] = {"frames": len(names), "pairs_matched": len(pairs), "seconds_features": t_feat,
                                 "seconds_matching": t_match, "seconds_sfm": seconds - t_feat - t_match,
                                 "sfm_step_seconds": steps}
    if rec is None:
        result.update(registered_fraction=0.0, pck=np.zeros(30).tolist(), videos_in_model=0)
        return seconds, result
    result.update(registered_fraction=rec.num_reg_images() / len(names), **score_joint(rec, truths))
    return seconds, result


def _matching_progress(t0: float) -> Callable[[int, int], None]:
    """A line at every tenth of the joint side's frame pairs, with the seconds since ``t0``."""
    def report(done: int, total: int) -> None:
        if done % max(1, total // 10) == 0 or done == total:
            print(f"joint: matched {done}/{total} frame pairs at {time.perf_counter() - t0:.0f} s", flush=True)
    return report


def joint_with_timeout(data: Path, car: str, store: Path, config: Settings, timeout_s: float,
                       threads: int = -1) -> tuple[float, dict] | dict:
    """:func:`joint_baseline` in a child process, stopped after ``timeout_s`` seconds: its ``(seconds, result)``,
    or, where it was stopped, what it reached (``stopped_s``, the stage it was in and when each stage started):
    a measured lower bound for a cell whose joint side would take hours."""
    ctx = mp.get_context("spawn")  # a clean process: torch's and COLMAP's threads of this one are not forked
    queue = ctx.Queue()
    child = ctx.Process(target=_joint_child, args=(queue, data, car, store, config, threads), daemon=True)
    child.start()
    deadline, started = time.perf_counter() + timeout_s, None  # the clock starts with its features, as the result's
    stages: dict[str, float] = {}
    while True:
        left = deadline - time.perf_counter()
        try:
            kind, payload = queue.get(timeout=min(max(left, 0.01), 5.0))  # and see to a child that died
        except Empty:
            if left > 0 and child.is_alive():
                continue
            died = None if child.is_alive() else child.exitcode  # before its time: out of memory, a crash
            child.kill()
            child.join()
            stopped = time.perf_counter() - (started or deadline - timeout_s)
            reached = max(stages, key=stages.get) if stages else "starting"
            how = "stopped" if died is None else f"died (exit code {died})"
            print(f"joint: {how} after {stopped:.0f} s in its {reached} stage (started at {stages})", flush=True)
            return {"stopped_s": stopped, "stage": reached, "stage_started_s": stages, "died": died}
        if kind == "stage":
            stages[payload[0]] = payload[1]
            if started is None:
                started = time.perf_counter()
                deadline = started + timeout_s
        else:
            child.join()
            return payload


def _joint_child(queue: Any, data: Path, car: str, store: Path, config: Settings, threads: int) -> None:
    queue.put(("done", joint_baseline(data, car, store, config, threads,
                                      stage=lambda name, s: queue.put(("stage", (name, s))))))


def score_joint(rec: pycolmap.Reconstruction, truths: dict[str, GroundTruth]) -> dict[str, object]:
    """Keypoint-transfer PCK inside one joint model, scored as the divide-and-conquer side is: the
    target's true keypoints enter through a Sim(3) fitted on the target video's own cameras (inside
    the joint model), the transfer itself is the identity. A video missing from the model scores misses."""
    vt = {v: t for v, gt in truths.items() if (t := video_truth(v, rec, gt)) is not None}
    keypoints = next(iter(truths.values())).keypoints
    errors = []
    for s in truths:
        for t in truths:
            if s != t:
                errors.append(transfer_errors_cm(vt[s], vt[t], Sim3.identity()) if s in vt and t in vt
                              else {k: float("inf") for k in keypoints})
    fits = {v: round(float(t.model_to_world.scale), 5) for v, t in vt.items()}
    return {"pck": pck_curve(errors).tolist(), "videos_in_model": len(vt), "per_video_scale": fits}


# ---------------------------------------------------------------------------------------------------------------
# --scaling and --incremental: n videos x N frames of the ``scale`` preset's car


def scaling_videos() -> list[VideoSource]:
    """The ``scale`` preset's ten videos (rendered once into data/bench_scaling), in a fixed order."""
    if not SCALING_DATA.is_dir():
        generate("scale", 0, SCALING_DATA, progress=print)
    return sorted(scan_data_root(SCALING_DATA), key=lambda v: v.video_key)


def subset_root(videos: list[VideoSource], n: int, work: Path) -> Path:
    """A data root of links to the first ``n`` videos."""
    root = work / f"data_{n}"
    shutil.rmtree(root, ignore_errors=True)
    for v in videos[:n]:
        link_video(v.path, root / v.car_model)
    return root


def run_cost(outcomes: list[RunOutcome], wall: float) -> dict[str, float]:
    """Seconds by kind of run: per-video chains, video pairs, the per-car runs, the shared grounding model."""
    by_job: dict[str, list[float]] = {}
    for o in outcomes:
        by_job.setdefault(o.job, []).append(o.seconds)
    videos, pairs, grounding = by_job.pop(VIDEO_JOB, []), by_job.pop(PAIR_JOB, []), by_job.pop(GROUNDING_JOB, [])
    return {"wall_s": wall, "video_runs": len(videos), "video_run_s": sum(videos), "pair_runs": len(pairs),
            "pair_run_s": sum(pairs), "car_run_s": sum(sum(v) for v in by_job.values()),
            "grounding_s": sum(grounding), "failed_runs": sum(not o.success for o in outcomes)}


def timed_run(config: Settings) -> dict[str, float]:
    t0 = time.perf_counter()
    outcomes = run_pipeline(config, stages=STAGES, out=lambda _s: None)
    return run_cost(outcomes, time.perf_counter() - t0)


def dc_pairs_matched(store: Path, videos: list[VideoSource]) -> int:
    """Frame pairs divide and conquer matched and kept: inside each video, and across each video pair."""
    st = Store(store)
    inside = sum(len(st.load(v.car_key, FEATURE_MATCHES, v.video_key).pairs) for v in videos)
    across = 0
    for i, a in enumerate(videos):
        for b in videos[i + 1 :]:
            m3d: Matches3D | None = st.load_if_present(a.car_key, MATCHES_3D, pair_key(a.video_key, b.video_key))
            across += 0 if m3d is None else len(m3d.per_frame_pair)
    return inside + across


def scaling_cell(videos: list[VideoSource], n: int, frames: int, work: Path, joint_max_pairs: int,
                 budgets: tuple[int, ...] = (0,), joint_timeout_s: float = 0.0,
                 joint_timeout_ratio: float = 0.0) -> dict:
    """Both sides on the first ``n`` videos at ``frames`` sampled frames each (the joint side only where its
    exhaustive matching stays under ``joint_max_pairs``); divide and conquer once per pair budget in ``budgets``
    (0: every video pair, the paper's), the first budget's figures the row's ``dc_*``, the others' keyed
    ``budget_K``. With ``joint_timeout_s`` the joint side runs in a child process on every core and is stopped
    after that long (``joint_stopped_s``: a lower bound of its time), or with ``joint_timeout_ratio`` after that
    many times the cell's divide-and-conquer time (the ratio is then at least that)."""
    cell = work / f"{n}x{frames}"
    data, store = subset_root(videos, n, cell), cell / "store"
    row = dc_cell(videos, n, frames, data, store, budgets[0])
    for budget in budgets[1:]:
        other = dc_cell(videos, n, frames, data, cell / f"store_budget{budget}", budget)
        row[f"budget_{budget}"] = {k: v for k, v in other.items() if k not in ("videos", "frames", "total_frames")}
    config = Settings(data_root=str(data), store_root=str(store), num_frames=frames)
    car = videos[0].car_model
    exhaustive = (n * frames) * (n * frames - 1) // 2
    row["joint_pairs_exhaustive"] = exhaustive
    if exhaustive <= joint_max_pairs:
        timeout = joint_timeout_s or joint_timeout_ratio * row["dc_align_s"]
        timed = (joint_with_timeout(data, car, store, config, timeout) if timeout > 0
                 else joint_baseline(data, car, store, config))
        if isinstance(timed, dict):  # stopped: what it reached
            row.update(joint_stopped_s=timed["stopped_s"], joint_stage=timed["stage"],
                       joint_stage_started_s=timed["stage_started_s"], joint_died=timed["died"])
        else:
            joint_s, joint = timed
            row.update(joint_s=joint_s, joint_registered=joint["registered_fraction"], joint_pck8=joint["pck"][7],
                       joint_pairs=joint["pairs_matched"], joint_features_s=joint["seconds_features"],
                       joint_matching_s=joint["seconds_matching"], joint_sfm_s=joint["seconds_sfm"],
                       joint_videos_in_model=joint["videos_in_model"])
    print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    return row


def dc_cell(videos: list[VideoSource], n: int, frames: int, data: Path, store: Path, budget: int) -> dict:
    """Divide and conquer (``howto3d run``, every stage) of one cell into a fresh ``store``, with pair ``budget``."""
    config = Settings(data_root=str(data), store_root=str(store), num_frames=frames, pair_budget=budget)
    car = videos[0].car_model
    cost = timed_run(config)
    align = next(iter(evaluate_alignment(data, store, car)["cars"]), {})
    dc_wall = cost["wall_s"] - cost["grounding_s"]  # the joint side has no grounding model to train
    row = {"videos": n, "frames": frames, "total_frames": n * frames, **cost, "dc_align_s": dc_wall,
           "dc_registered": _registered_fraction(store, data, car, frames),
           "dc_pairs": dc_pairs_matched(store, videos[:n]),
           "dc_pck8": align.get("pck_graph", [0.0] * 30)[7], "dc_connected": align.get("connected", 0),
           "dc_pair_budget": budget}
    return row


def cost_models(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Stated cost models, fitted on the measured cells (least squares), per frame count N.

    divide and conquer: ``T(n) = a n + b P + c``: one chain per video, one alignment per aligned video pair (``P``
    the cell's pair runs: n(n-1)/2, or about ``k n`` with a pair budget, ``pairs_per_video`` of the largest cell),
    a per-car fan-in; fitted on the wall times without the grounding model (the runs' own seconds say which
    term is which). joint: ``T(F) = f F + m P(F)``, ``F = nN`` frames, ``P = F(F-1)/2`` exhaustive pairs:
    features per frame, matching plus two-view verification per pair (mapping, superlinear in F, is folded
    into both); fitted on every measured joint cell."""
    models: dict[str, dict[str, float]] = {}
    for frames in sorted({r["frames"] for r in rows}):
        cells = [r for r in rows if r["frames"] == frames]
        n = np.array([r["videos"] for r in cells], float)
        pairs = np.array([r["pair_runs"] for r in cells], float)
        design = np.stack([n, pairs, np.ones_like(n)], axis=1)
        coef = np.linalg.lstsq(design, np.array([r["dc_align_s"] for r in cells]), rcond=None)[0]
        largest = max(cells, key=lambda r: r["videos"])
        budgeted = bool(largest.get("dc_pair_budget")) and largest["pair_runs"] < largest["videos"] * (
            largest["videos"] - 1) / 2
        models[f"dc_{frames}"] = {"per_video_s": coef[0], "per_pair_s": coef[1], "per_car_s": coef[2],
                                  "pairs_per_video": largest["pair_runs"] / largest["videos"] if budgeted else 0.0}
    joint = [r for r in rows if "joint_s" in r]
    if len(joint) >= 2:
        f = np.array([r["total_frames"] for r in joint], float)
        design = np.stack([f, f * (f - 1) / 2], axis=1)
        coef = np.linalg.lstsq(design, np.array([r["joint_s"] for r in joint]), rcond=None)[0]
        models["joint"] = {"per_frame_s": coef[0], "per_pair_s": coef[1]}
    return models


def predict_dc(model: dict[str, float], n: int) -> float:
    """The fitted time of n videos: every pair aligned, or with a pair budget ``pairs_per_video`` pairs per video."""
    pairs = model.get("pairs_per_video", 0.0) * n or n * (n - 1) / 2
    return model["per_video_s"] * n + model["per_pair_s"] * pairs + model["per_car_s"]


def predict_joint(model: dict[str, float], frames: int) -> float:
    return model["per_frame_s"] * frames + model["per_pair_s"] * frames * (frames - 1) / 2


def scaling(work: Path, counts: list[int], frame_counts: list[int], joint_max_pairs: int,
            budgets: tuple[int, ...] = (0,), joint_timeout_s: float = 0.0, joint_timeout_ratio: float = 0.0) -> dict:
    videos = scaling_videos()
    if max(counts) > len(videos):
        raise SystemExit(f"the scale preset has {len(videos)} videos; asked for {max(counts)}")
    rows = [scaling_cell(videos, n, frames, work, joint_max_pairs, budgets, joint_timeout_s, joint_timeout_ratio)
            for frames in frame_counts
            for n in counts]
    for r in rows:
        for budget in budgets[1:]:
            b = r[f"budget_{budget}"]
            print(f"{r['videos']} x {r['frames']}, --pair-budget {budget}: dc {b['dc_align_s']:.0f} s "
                  f"({b['pair_runs']} pair runs; every pair: {r['dc_align_s']:.0f} s, {r['pair_runs']} pair runs), "
                  f"PCK@8cm {b['dc_pck8']:.2f} (every pair {r['dc_pck8']:.2f}), registered {b['dc_registered']:.2f}")
    models = cost_models(rows)
    table = []
    for r in rows:
        joint_s, stopped = r.get("joint_s"), (None if r.get("joint_died") is not None else r.get("joint_stopped_s"))
        modelled = joint_s is None and stopped is None and "joint" in models
        joint_time = predict_joint(models["joint"], r["total_frames"]) if modelled else (joint_s or stopped)
        table.append({"n x N": f"{r['videos']} x {r['frames']}", "dc s": r["dc_align_s"],
                      "dc pairs": r["dc_pairs"], "dc reg": r["dc_registered"], "dc pck@8": r["dc_pck8"],
                      "joint s": joint_time if joint_time is not None else float("nan"),
                      "joint": _joint_kind(joint_s, stopped, modelled),
                      "joint pairs": r["joint_pairs_exhaustive"], "joint reg": r.get("joint_registered", float("nan")),
                      "joint pck@8": r.get("joint_pck8", float("nan")),
                      "joint / dc": (joint_time / r["dc_align_s"]) if joint_time is not None else float("nan")})
    print(format_table(pd.DataFrame(table), ".3g"))
    extrapolated = extrapolate(models, max(frame_counts))
    for line in extrapolated["lines"]:
        print(line)
    return {"cells": rows, "models": models, "table": table, "extrapolated": extrapolated}


def _joint_kind(joint_s: float | None, stopped_s: float | None, modelled: bool) -> str:
    """How a row's joint time was found: measured, stopped (its time and ratio then lower bounds), or modelled."""
    if joint_s is not None:
        return "measured"
    if stopped_s is not None:
        return "stopped (>=)"
    return "modelled" if modelled else "not run"


def extrapolate(models: dict[str, dict[str, float]], frames: int) -> dict:
    """The fitted curves at 100 videos of one car and at a catalogue of 1000 videos (100 cars x 10)."""
    dc, joint = models.get(f"dc_{frames}"), models.get("joint")
    out: dict[str, object] = {"frames": frames, "lines": []}
    if dc is None or joint is None:
        return out
    one_car = predict_dc(dc, 100), predict_joint(joint, 100 * frames)
    catalogue = 100 * predict_dc(dc, 10), 100 * predict_joint(joint, 10 * frames)
    out.update(car_100={"dc_s": one_car[0], "joint_s": one_car[1]},
               catalogue_1000={"dc_s": catalogue[0], "joint_s": catalogue[1]})
    out["lines"] = [
        f"model dc (N={frames}): {dc['per_video_s']:.1f} s/video + {dc['per_pair_s']:.1f} s/video pair + "
        f"{dc['per_car_s']:.1f} s/car"
        + (f" ({dc['pairs_per_video']:.2f} pairs/video under the pair budget)" if dc.get("pairs_per_video") else "")
        + f"; joint: {joint['per_frame_s']:.2f} s/frame + {1000 * joint['per_pair_s']:.1f} "
        "ms/frame pair",
        f"100 videos x {frames} frames, one car: dc {one_car[0] / 3600:.1f} h, joint {one_car[1] / 3600:.0f} h "
        f"({one_car[1] / one_car[0]:.0f}x)",
        f"1000 videos x {frames} frames as 100 cars x 10: dc {catalogue[0] / 3600:.0f} h, joint "
        f"{catalogue[1] / 3600:.0f} h ({catalogue[1] / catalogue[0]:.0f}x)"]
    return out


def incremental(work: Path, counts: list[int], frames: int, budget: int = 0, warm_start: int = 0) -> list[dict]:
    """For each n: a full run of n videos, the run after video n + 1 arrives, a full rebuild of all n + 1;
    with a pair ``budget``, all three with it, plus a rebuild that aligns every pair (the paper's) for
    reference, and the graph PCK of each store; ``warm_start`` > 0 warm-starts the grounding model (the
    add-one run starts from the n-video model; the rebuilds have none to start from)."""
    videos, rows = scaling_videos(), []
    car = videos[0].car_model
    for n in counts:
        cell = work / f"incremental_{n}"
        data, store = subset_root(videos, n, cell), cell / "store"
        config = Settings(data_root=str(data), store_root=str(store), num_frames=frames, pair_budget=budget,
                          grounding_warm_start=warm_start)
        first = timed_run(config)
        link_video(videos[n].path, data / videos[n].car_model)
        added = timed_run(config)
        full_data = subset_root(videos, n + 1, cell / "full")
        full_config = replace(config, data_root=str(full_data), store_root=str(cell / "full" / "store"))
        full = timed_run(full_config)
        row = {"n": n, "budget": budget, "first_n_s": first["wall_s"], "add_one_s": added["wall_s"],
               "rebuild_s": full["wall_s"], "ratio": added["wall_s"] / full["wall_s"], "target": 1.5 / n,
               "add_video_runs": added["video_runs"], "add_pair_runs": added["pair_runs"],
               "add_video_s": added["video_run_s"], "add_pairs_s": added["pair_run_s"],
               "add_car_s": added["car_run_s"], "add_grounding_s": added["grounding_s"],
               "rebuild_pair_runs": full["pair_runs"], "add_pck8": _graph_pck8(data, store, car),
               "rebuild_pck8": _graph_pck8(full_data, Path(full_config.store_root), car),
               "add_ground_pck30": _ground_pck30(data, store),
               "rebuild_ground_pck30": _ground_pck30(full_data, Path(full_config.store_root))}
        if budget:
            every = replace(full_config, store_root=str(cell / "every_pair" / "store"), pair_budget=0)
            every_cost = timed_run(every)
            row.update(rebuild_every_pair_s=every_cost["wall_s"], rebuild_every_pair_runs=every_cost["pair_runs"],
                       ratio_to_every_pair=added["wall_s"] / every_cost["wall_s"],
                       every_pair_pck8=_graph_pck8(full_data, Path(every.store_root), car),
                       every_pair_ground_pck30=_ground_pck30(full_data, Path(every.store_root)))
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
        rows.append(row)
    print(format_table(pd.DataFrame(rows), ".3g"))
    return rows


def _ground_pck30(data: Path, store: Path) -> float:
    """Grounding PCK at 30 cm of the best backend (built-in queries)."""
    return float(evaluate_grounding(data, store)["summary"]["pck_30cm"])


def _graph_pck8(data: Path, store: Path, car: str) -> float:
    """Keypoint transfer through the alignment graph, PCK at 8 cm (every ordered video pair)."""
    align = next(iter(evaluate_alignment(data, store, car)["cars"]), {})
    return float(align.get("pck_graph", [0.0] * 30)[7])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="data root (one car's two sides)")
    ap.add_argument("--car", help="car model of --data")
    ap.add_argument("--work", required=True, help="scratch folder (the divide-and-conquer store goes here)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--scaling", action="store_true", help="the curve over --videos x --frames of the scale preset")
    ap.add_argument("--videos", type=int, nargs="+", default=[2, 5, 10])
    ap.add_argument("--frames", type=int, nargs="+", default=[30, 60])
    ap.add_argument("--joint-max-pairs", type=int, default=12000,
                    help="run the joint side only up to this many exhaustive frame pairs (above: modelled)")
    ap.add_argument("--joint-timeout", type=float, default=0.0, metavar="S",
                    help="--scaling: run the joint side in a child process on every core and stop it after S seconds "
                         "(its time is then a measured lower bound; 0: in this process, one torch thread, no limit)")
    ap.add_argument("--joint-timeout-ratio", type=float, default=0.0, metavar="R",
                    help="--scaling: as --joint-timeout, with S = R x the cell's divide-and-conquer time")
    ap.add_argument("--incremental", type=int, nargs="+", metavar="N",
                    help="add one video to N done ones, against a full rebuild (scale preset, first --frames)")
    ap.add_argument("--pair-budget", type=int, default=0, metavar="K",
                    help="--incremental with `howto3d run --pair-budget K` (and a rebuild aligning every pair); "
                         "--scaling: each cell's divide and conquer once more with it, beside every pair")
    ap.add_argument("--budget-only", action="store_true",
                    help="--scaling with --pair-budget: run divide and conquer with the budget only, not every pair")
    ap.add_argument("--grounding-warm-start", type=int, default=0, metavar="EPOCHS",
                    help="--incremental with `howto3d run --grounding-warm-start EPOCHS`")
    args = ap.parse_args()
    limit_torch_threads(1)  # as the pipeline's resources do, so both sides run on the same footing
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    if args.scaling or args.incremental:
        result: dict[str, object] = {}
        if args.scaling:
            budgets = (0, args.pair_budget) if args.pair_budget else (0,)
            if args.budget_only:
                if not args.pair_budget:
                    ap.error("--budget-only needs --pair-budget K")
                budgets = (args.pair_budget,)
            result["scaling"] = scaling(work, args.videos, args.frames, args.joint_max_pairs, budgets,
                                        args.joint_timeout, args.joint_timeout_ratio)
        if args.incremental:
            result["incremental"] = incremental(work, args.incremental, args.frames[0], args.pair_budget,
                                                args.grounding_warm_start)
        if args.json:
            Path(args.json).write_text(json.dumps(result, default=float, indent=1))
        return
    if not (args.data and args.car):
        ap.error("--data and --car are required without --scaling / --incremental")
    data = Path(args.data)
    store = work / "store"
    config = Settings(data_root=str(data), store_root=str(store))
    dc_seconds, dc = divide_and_conquer(data, args.car, store, config)
    dc_registered = _registered_fraction(store, data, args.car, config.num_frames)
    print(f"divide and conquer: {dc_seconds:.0f} s")
    joint_seconds, joint = joint_baseline(data, args.car, store, config)
    print(f"joint: {joint_seconds:.0f} s")
    rows = [{"method": "divide and conquer (graph)", "registered": dc_registered, "pck@8cm": dc["pck_graph"][7],
             "pck@10cm": dc["pck_graph"][9], "pck@30cm": dc["pck_graph"][29], "wall_s": dc_seconds},
            {"method": "joint COLMAP", "registered": joint["registered_fraction"], "pck@8cm": joint["pck"][7],
             "pck@10cm": joint["pck"][9], "pck@30cm": joint["pck"][29], "wall_s": joint_seconds}]
    print(format_table(pd.DataFrame(rows), ".3g"))
    print(f"joint: {joint['frames']} frames, {joint['pairs_matched']} matched pairs, features "
          f"{joint['seconds_features']:.0f} s, matching {joint['seconds_matching']:.0f} s, "
          f"SfM {joint['seconds_sfm']:.0f} s; videos in the joint model {joint['videos_in_model']}")
    print(f"joint / divide-and-conquer wall time: {joint_seconds / dc_seconds:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"car": args.car, "divide_and_conquer": {"seconds": dc_seconds, **dc},
                                               "joint": {"seconds": joint_seconds, **joint}}, default=float, indent=1))


def _registered_fraction(store: Path, data: Path, car: str, num_frames: int) -> float:
    total = registered = 0
    for v in scan_data_root(data, car=car):
        model = Store(store).load_if_present(v.car_key, SFM_MODEL, v.video_key)
        total += num_frames
        if model is not None:
            registered += model.reconstruction.num_reg_images()
    return registered / max(total, 1)


if __name__ == "__main__":
    main()
