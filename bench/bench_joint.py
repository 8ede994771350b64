"""Divide and conquer against the baseline a user would pick instead: one joint COLMAP model.

    python bench/bench_joint.py --data data/demo --car honda_civic_8g --work /tmp/joint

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
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from howto3d.evaluate import evaluate_alignment
from howto3d.runner import run_pipeline
from howto3d.tables import format_table
from pipeline.alignment.similarity import Sim3
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import FRAMES, SFM_MODEL, Store
from pipeline.evaluation.align import pck_curve, transfer_errors_cm, video_truth
from pipeline.evaluation.groundtruth import GroundTruth, load_ground_truth
from pipeline.reconstruction.local_features import create_extractor
from pipeline.reconstruction.matching import create_matcher, match_exhaustive
from pipeline.reconstruction.sfm import ReconstructionError, SfmConfig, reconstruct_video
from pipeline.settings import Settings
from resources.models import limit_torch_threads


def divide_and_conquer(data: Path, car: str, store: Path, config: Settings) -> tuple[float, dict]:
    t0 = time.perf_counter()
    run_pipeline(config, car=car, stages=("videos", "pairs", "cars"), out=lambda _s: None)
    seconds = time.perf_counter() - t0
    result = next(iter(evaluate_alignment(data, store, car)["cars"]), {})
    return seconds, result


def _prefixed(gt: GroundTruth, video: str) -> GroundTruth:
    return GroundTruth(gt.units, {f"{video}/{n}": f for n, f in gt.frames.items()}, gt.objects, gt.keypoints, gt.extra)


def joint_baseline(data: Path, car: str, store: Path, config: Settings) -> tuple[float, dict]:
    """One model of every sampled frame (frames taken from the divide-and-conquer store)."""
    videos = [v for v in scan_data_root(data, car=car) if v.ground_truth is not None]
    names, images, truths = [], [], {}
    for v in videos:
        frames = Store(store).load(v.car_key, FRAMES, v.video_key)
        names += [f"{v.video_key}/{n}" for n in frames.names]
        images += frames.images
        truths[v.video_key] = _prefixed(load_ground_truth(v.ground_truth), v.video_key)
    t0 = time.perf_counter()
    extractor = create_extractor(config.features, max_keypoints=config.max_keypoints)
    features = [extractor.extract(im) for im in images]
    t_feat = time.perf_counter() - t0
    pairs = match_exhaustive(features, create_matcher(config.matcher, config.features))
    t_match = time.perf_counter() - t0 - t_feat
    try:
        model = reconstruct_video(f"{car} (joint)", names, features, pairs, dict(zip(names, images, strict=True)),
                                  SfmConfig(min_registered_fraction=0.0, random_seed=config.seed))
        rec = model.reconstruction
        (store.parent / "joint_model").mkdir(parents=True, exist_ok=True)
        rec.write(str(store.parent / "joint_model"))  # for inspection (COLMAP binary)
    except ReconstructionError as exc:
        print(f"joint reconstruction failed: {exc}")
        rec = None
    seconds = time.perf_counter() - t0
    result: dict[str, object] = {"frames": len(names), "pairs_matched": len(pairs), "seconds_features": t_feat,
                                 "seconds_matching": t_match, "seconds_sfm": seconds - t_feat - t_match}
    if rec is None:
        result.update(registered_fraction=0.0, pck=np.zeros(30).tolist(), videos_in_model=0)
        return seconds, result
    result.update(registered_fraction=rec.num_reg_images() / len(names), **score_joint(rec, truths))
    return seconds, result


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--car", required=True)
    ap.add_argument("--work", required=True, help="scratch folder (the divide-and-conquer store goes here)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    limit_torch_threads(1)  # as the pipeline's resources do, so both sides run on the same footing
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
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
