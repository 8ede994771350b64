"""Real-imagery benchmark: howto3d against plain pycolmap on the same real frames (issue 10, item 1).

    .venv/bin/python bench/bench_real.py                              # default set, both sides
    .venv/bin/python bench/bench_real.py --ours-flags "--features sift" --json results.json
    .venv/bin/python bench/bench_real.py --only fox_phone fox_overlap --sides colmap

Builds a data root (``--out``, default data/bench_real) from ../shared/data/real with
scripts/real_to_gt.py: fountain-P11 and fox-phone as H.264 video files (frames named
``000000``...), templeSparseRing as an image folder, and three two-video car models for
alignment: ``fountain_split`` (images 0-5 / 6-10, image folders), ``fox_overlap`` (fox
frames 0-37 / 30-66) and ``fox_disjoint`` (0-25 / 41-66), both video files. The fox videos
keep every ``--fox-stride``-th frame (default 3: 23 frames at 3.3 fps; with all 67 frames
the fox sequences alone take about 18 min per side pair on the shared 2-core machine).

For every sequence it measures
  ours:   ``howto3d run --car C --num-frames 1000 --keep-going --stages videos pairs cars
          [--ours-flags]`` (every frame sampled; no grounding: there is no narration), scored
          with ``howto3d eval sfm --json`` / ``eval align --json`` and, with the same scorer
          as the anchor, on the stored COLMAP models (per video, and the merged model);
  colmap: what a user would run instead, pycolmap on the same frames (videos decoded with
          PyAV): SIFT at full resolution, exhaustive matching, incremental mapping, one
          camera per video; for a split, one joint reconstruction of both videos' frames.
Scores: registered fraction; after a robust Sim(3) fit (RANSAC + Umeyama) of the camera
centres onto ground truth, median and max camera-centre error; median rotation error after
aligning orientations by their mean relative rotation. Splits: the model is put in ground
truth by a Sim(3) fitted on the reference video's cameras (rotation from the orientations,
scale and shift from the centres, as ``eval align`` does) and the other video's cameras are
scored. Errors are cm for fountain/temple (metres) and % of the camera-path extent (largest
distance between two true centres of the car model) for fox (arbitrary scale). The figure
of merit is ratio = ours / colmap median centre error (below 1: ours is better); for a split,
``ratio`` scores the other video through the graph's Sim(3) (``eval align``), ``ratio (merged)``
its cameras in the stored merged model (refined by one bundle adjustment unless
``--no-refine-merged``), and a second table fits one Sim(3) on both videos' cameras
(``score_split_joint``), which leaves out the reference part's own error as seen metres away.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd

from howto3d.tables import format_table
from pipeline.alignment.similarity import mean_rotation
from pipeline.common.geometry import largest_distance, registered_poses, rotation_angle_deg
from pipeline.common.store import UNPARTITIONED, Store
from pipeline.evaluation.groundtruth import load_ground_truth
from pipeline.evaluation.sfm import fit_model_to_truth

ROOT = Path(__file__).resolve().parents[1]
SINGLE = ("fountain_p11", "temple_sparse_ring", "fox_phone")
SPLITS = ("fountain_split", "fox_overlap", "fox_disjoint")
FOX_SPLITS = {"fox_overlap": "0-37,30-66", "fox_disjoint": "0-25,41-66"}
SPLIT_SEQUENCE = {"fountain_split": "fountain_p11", "fox_overlap": "fox_phone", "fox_disjoint": "fox_phone"}
NUM_FRAMES = 1000  # above every sequence's frame count: the pipeline then keeps every frame
EVAL_CM_PER_UNIT = 100.0  # eval reports cm, reading units other than m/cm/mm as metres
OUTLIER_FACTOR = 10.0
STAGES = ["--stages", "videos", "pairs", "cars"]  # no narration here: grounding has nothing to learn

Poses = dict[str, tuple[np.ndarray, np.ndarray]]  # frame -> (R cam_from_world (3, 3), centre (3,))


def log(msg: str) -> None:
    print(f"[bench_real {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- data root

def load_real_to_gt() -> ModuleType:
    path = ROOT / "scripts" / "real_to_gt.py"
    spec = importlib.util.spec_from_file_location("real_to_gt", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def build_data_root(src: Path, out: Path, names: Iterable[str], fox_stride: int) -> None:
    """Write the cars in ``names`` under ``out`` (each car folder rebuilt from scratch)."""
    rt = load_real_to_gt()
    writers: dict[str, Callable[[], None]] = {
        "fountain_p11": lambda: rt.write_fountain_video(src, out / "fountain_p11"),
        "temple_sparse_ring": lambda: rt.write_temple(src, out / "temple_sparse_ring"),
        "fox_phone": lambda: rt.write_fox(src, out / "fox_phone", fox_stride),
        "fountain_split": lambda: rt.write_split(src, out, 6),
        **{car: (lambda car=car: rt.write_fox_split(src, out, f"{FOX_SPLITS[car]}:{car}", fox_stride))
           for car in FOX_SPLITS},
    }
    for name in names:
        shutil.rmtree(out / name, ignore_errors=True)
        writers[name]()


@dataclass
class Video:
    """One video of a car: its source (video file or image folder) and ground-truth cameras."""

    name: str
    source: Path
    gt: Poses
    units: str


def gt_poses(path: Path) -> tuple[Poses, str]:
    gt = load_ground_truth(path)
    return {name: (f.cam_from_world[:, :3], f.centre) for name, f in gt.frames.items()}, gt.units


def car_videos(car: Path) -> list[Video]:
    videos = []
    for gt_file in sorted(car.glob("*.gt.json")):
        name = gt_file.name.removesuffix(".gt.json")
        source = car / f"{name}.mp4" if (car / f"{name}.mp4").is_file() else car / name
        poses, units = gt_poses(gt_file)
        videos.append(Video(name, source, poses, units))
    return videos


def path_extent(videos: list[Video]) -> float:
    """Largest distance between two true camera centres of the car."""
    return largest_distance(np.array([p[1] for v in videos for p in v.gt.values()]))


# ----------------------------------------------------------------------------- scoring

def rotation_errors(est: Poses, gt: Poses, names: list[str]) -> np.ndarray:
    """Per camera, deg, after aligning the orientations by their mean relative rotation (as ``eval sfm``)."""
    relative = [gt[n][0].T @ est[n][0] for n in names]  # model -> world rotation when exact
    r_align = mean_rotation(relative)
    return np.array([rotation_angle_deg(r_align.T @ r) for r in relative])


@dataclass
class Units:
    """Ground-truth units -> display units: cm for metres, % of the camera-path extent otherwise."""

    units: str
    extent: float

    @property
    def label(self) -> str:
        return "cm" if self.units == "m" else "%ext"

    def show(self, value: float) -> float:
        return value * 100.0 if self.units == "m" else value / self.extent * 100.0

    def from_eval_cm(self, cm: float) -> float:
        return self.show(cm / EVAL_CM_PER_UNIT)


def nan() -> float:
    return float("nan")


def score_single(est: Poses, gt: Poses, units: Units) -> dict[str, object]:
    """Registered fraction, robust-Sim(3) centre errors (display units) and rotation errors of one model."""
    names = sorted(n for n in est if n in gt)
    row: dict[str, object] = {"frames": len(gt), "registered": len(names), "registered_fraction": len(names) / len(gt),
                              "median_err": nan(), "max_err": nan(), "median_rot_deg": nan(), "per_camera": {}}
    if len(names) < 3:
        return row
    est_c, true_c = np.array([est[n][1] for n in names]), np.array([gt[n][1] for n in names])
    sim = fit_model_to_truth(est_c, true_c)  # robust Umeyama on the centres, as `eval sfm`
    err = [units.show(e) for e in np.linalg.norm(sim.apply(est_c) - true_c, axis=1)]
    row.update(median_err=float(np.median(err)), max_err=float(np.max(err)),
               median_rot_deg=float(np.median(rotation_errors(est, gt, names))),
               per_camera=dict(zip(names, err, strict=True)))
    return row


def score_split(est: dict[str, Poses], videos: list[Video], reference: str, units: Units) -> dict[str, object]:
    """One model holding both videos (keys video -> poses): fit on ``reference``, score the other video."""
    ref = next(v for v in videos if v.name == reference)
    other = next(v for v in videos if v.name != reference)
    ref_names = sorted(n for n in est.get(ref.name, {}) if n in ref.gt)
    names = sorted(n for n in est.get(other.name, {}) if n in other.gt)
    row: dict[str, object] = {"reference": reference, "scored": other.name, "frames": sum(len(v.gt) for v in videos),
                              "registered": len(ref_names) + len(names), "scored_registered": len(names),
                              "scored_frames": len(other.gt), "median_err": nan(), "max_err": nan(), "per_camera": {}}
    if len(ref_names) < 3 or not names:
        return row
    sim = fit_model_to_truth(np.array([est[ref.name][n][1] for n in ref_names]),  # rotation from orientations
                             np.array([ref.gt[n][1] for n in ref_names]),
                             [ref.gt[n][0].T @ est[ref.name][n][0] for n in ref_names])
    mapped = sim.apply(np.array([est[other.name][n][1] for n in names]))
    err = [units.show(e) for e in np.linalg.norm(mapped - np.array([other.gt[n][1] for n in names]), axis=1)]
    row.update(median_err=float(np.median(err)), max_err=float(np.max(err)),
               per_camera=dict(zip(names, err, strict=True)))
    return row


def score_split_joint(est: dict[str, Poses], videos: list[Video], reference: str, units: Units) -> dict[str, object]:
    """The other video's cameras after one robust Sim(3) fit on *both* videos' cameras (as ``score_single``).

    Fitted on the reference alone (``score_split``), a tenth of a degree of the reference part's own rotation
    error becomes centimetres at the other part's cameras, metres away; fitted on all cameras, what is left is
    how well the two parts agree with each other, which is what the edge (ours) or the joint model (colmap)
    is responsible for, on the scale of the per-sequence errors."""
    other = next(v for v in videos if v.name != reference)
    est_all = {f"{v}/{n}": pose for v, poses in est.items() for n, pose in poses.items()}
    gt_all = {f"{v.name}/{n}": pose for v in videos for n, pose in v.gt.items()}
    row = score_single(est_all, gt_all, units)
    per = {n.split("/", 1)[1]: e for n, e in row["per_camera"].items()  # type: ignore[union-attr]
           if n.startswith(f"{other.name}/")}
    return {"median_err": float(np.median(list(per.values()))) if per else nan(),
            "max_err": float(np.max(list(per.values()))) if per else nan(), "all_median_err": row["median_err"]}


def outliers(row: dict[str, object]) -> dict[str, float]:
    """Cameras whose centre error exceeds OUTLIER_FACTOR x the median."""
    med = float(row["median_err"])  # type: ignore[arg-type]
    per = row["per_camera"]
    return {n: round(e, 3) for n, e in per.items() if np.isfinite(med) and e > OUTLIER_FACTOR * med}  # type: ignore[union-attr]


def reconstruction_poses(rec: object, name_map: Callable[[str], tuple[str, str]]) -> dict[str, Poses]:
    """video -> frame -> pose of every registered image of a pycolmap Reconstruction."""
    out: dict[str, Poses] = {}
    for name, pose in registered_poses(rec).items():
        video, frame = name_map(name)
        out.setdefault(video, {})[frame] = pose
    return out


# ----------------------------------------------------------------------------- ours (howto3d CLI)

def default_howto3d() -> str:
    local = Path(sys.executable).parent / "howto3d"
    return str(local) if local.is_file() else (shutil.which("howto3d") or "howto3d")


HOWTO3D = [default_howto3d()]  # the CLI command; --howto3d replaces it


def run_ours(data: Path, store: Path, car: str, flags: list[str]) -> dict[str, object]:
    cmd = [*HOWTO3D, "run", "--data", str(data), "--store", str(store), "--car", car,
           "--num-frames", str(NUM_FRAMES), "--keep-going", *STAGES, *flags]
    log(f"ours: {shlex.join(cmd)}")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=sys.stderr, stderr=sys.stderr, check=False)
    wall = time.perf_counter() - t0
    log(f"ours: {car} done in {wall:.0f} s (exit {proc.returncode})")
    return {"wall_s": wall, "returncode": proc.returncode}


def eval_json(kind: str, data: Path, store: Path) -> dict[str, object]:
    cmd = [*HOWTO3D, "eval", kind, "--data", str(data), "--store", str(store), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        log(f"{shlex.join(cmd)} failed: {proc.stderr[-2000:]}")
        return {}
    return json.loads(proc.stdout[proc.stdout.index("{"):])


def ours_model(store: Path, car: str, kind: str, video: str = UNPARTITIONED) -> object | None:
    """The COLMAP model of a stored ``sfm_model`` or ``merged_model`` artifact (None when missing)."""
    artifact = Store(store).load_if_present(car, kind, video)
    return None if artifact is None else artifact.reconstruction


# ----------------------------------------------------------------------------- anchor (pycolmap)

def decode_video(path: Path, folder: Path) -> list[str]:
    """Every frame of ``path`` as ``folder/000000.png``...; returns the frame names."""
    import av
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    names = []
    with av.open(str(path)) as container:
        for i, frame in enumerate(container.decode(video=0)):
            cv2.imwrite(str(folder / f"{i:06d}.png"), frame.to_ndarray(format="bgr24"))
            names.append(f"{i:06d}")
    return names


def stage_images(videos: list[Video], image_dir: Path) -> dict[str, tuple[str, str]]:
    """``image_dir/<video>/...`` for every video (decoded or linked); image name -> (video, gt frame name)."""
    mapping = {}
    for v in videos:
        folder = image_dir / v.name
        if v.source.is_dir():
            folder.mkdir(parents=True, exist_ok=True)
            for name in v.gt:
                (folder / name).symlink_to((v.source / name).resolve())
                mapping[f"{v.name}/{name}"] = (v.name, name)
        else:
            names = decode_video(v.source, folder)
            if sorted(names) != sorted(v.gt):
                raise RuntimeError(f"{v.source}: decoded {len(names)} frames, ground truth has {len(v.gt)}")
            mapping.update({f"{v.name}/{n}.png": (v.name, n) for n in names})
    return mapping


def run_colmap(videos: list[Video], work: Path) -> tuple[dict[str, Poses], dict[str, object]]:
    """SIFT (full resolution) + exhaustive matching + incremental mapping; poses of the largest model."""
    import pycolmap

    pycolmap.logging.minloglevel = 1  # warnings and errors only: COLMAP logs every registration step
    shutil.rmtree(work, ignore_errors=True)
    image_dir, db = work / "images", work / "database.db"
    t0 = time.perf_counter()
    mapping = stage_images(videos, image_dir)  # decoding counts: ours decodes too
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    pycolmap.extract_features(db, image_dir, camera_mode=pycolmap.CameraMode.PER_FOLDER, reader_options=reader)
    t1 = time.perf_counter()
    pycolmap.match_exhaustive(db)
    t2 = time.perf_counter()
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0  # type: ignore[attr-defined]
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options)
    t3 = time.perf_counter()
    info: dict[str, object] = {"wall_s": t3 - t0, "extract_s": t1 - t0, "match_s": t2 - t1, "map_s": t3 - t2,
                               "models": len(models), "images": len(mapping)}
    if not models:
        return {}, info
    best = max(models.values(), key=lambda r: r.num_reg_images())
    info["mean_reprojection_error_px"] = float(best.compute_mean_reprojection_error())
    return reconstruction_poses(best, mapping.__getitem__), info


# ----------------------------------------------------------------------------- per sequence

@dataclass
class Result:
    name: str
    split: bool
    units: Units
    ours: dict[str, object] = field(default_factory=dict)
    colmap: dict[str, object] = field(default_factory=dict)


def eval_sfm_row(sfm: dict[str, object], car: str, video: str) -> dict[str, object]:
    rows = sfm.get("videos", [])
    return next((r for r in rows if r.get("video") == f"{car}/{video}"), {})  # type: ignore[union-attr]


def eval_align_car(align: dict[str, object], car: str) -> dict[str, object]:
    return next((c for c in align.get("cars", []) if c.get("car") == car), {})  # type: ignore[union-attr]


def score_ours_single(res: Result, video: Video, store: Path, sfm: dict[str, object]) -> None:
    rec = ours_model(store, res.name, "sfm_model", video.name)
    poses = reconstruction_poses(rec, lambda n: (video.name, n)).get(video.name, {}) if rec is not None else {}
    res.ours.update(score_single(poses, video.gt, res.units))
    row = eval_sfm_row(sfm, res.name, video.name)
    cm = float(row.get("median_centre_error_cm", nan()))  # type: ignore[arg-type]
    res.ours["eval_registered"] = row.get("registered")
    res.ours["eval_median_err"] = res.units.from_eval_cm(cm)
    res.ours["eval_median_rot_deg"] = row.get("median_rotation_error_deg")
    res.ours["eval_misplaced"] = row.get("misplaced")  # > 10x median off, by eval's own fit
    res.ours["eval_removed_by_sanity"] = row.get("removed_by_sanity")  # de-registered by the model check


def score_ours_split(res: Result, videos: list[Video], store: Path, align: dict[str, object]) -> str:
    """Scores ours on a split; returns the reference video the alignment graph chose."""
    car = eval_align_car(align, res.name)
    reference = str(car.get("reference") or videos[0].name)
    sims = [r for r in car.get("sim3_errors", []) if r.get("video") != reference]  # type: ignore[union-attr]
    cm = float(sims[0]["camera_centre_error_cm"]) if sims else nan()
    res.ours.update(connected=f"{car.get('connected', 0)}/{len(videos)}", eval_median_err=res.units.from_eval_cm(cm))
    rec = ours_model(store, res.name, "merged_model")
    merged = reconstruction_poses(rec, lambda n: tuple(n.split("/", 1))) if rec is not None else {}  # type: ignore[arg-type,return-value]
    res.ours["merged"] = score_split(merged, videos, reference, res.units)
    res.ours["merged_joint_fit"] = score_split_joint(merged, videos, reference, res.units)
    return reference


def bench_sequence(name: str, data: Path, store: Path, sides: list[str],
                   views: tuple[dict[str, object], dict[str, object]] | None = None) -> Result:
    """Ours then colmap for one car; ``views`` = (eval sfm, eval align) JSON when ours ran."""
    videos = car_videos(data / name)
    res = Result(name, name in SPLITS, Units(videos[0].units, path_extent(videos)))
    reference = videos[0].name
    if "ours" in sides and views is not None:
        if res.split:
            reference = score_ours_split(res, videos, store / "ours", views[1])
        else:
            score_ours_single(res, videos[0], store / "ours", views[0])
    if "colmap" in sides:
        log(f"colmap: {name} ({sum(len(v.gt) for v in videos)} images)")
        poses, info = run_colmap(videos, store / "colmap" / name)
        res.colmap.update(info)
        if res.split:
            res.colmap.update(score_split(poses, videos, reference, res.units))
            res.colmap["joint_fit"] = score_split_joint(poses, videos, reference, res.units)
        else:
            res.colmap.update(score_single(poses.get(videos[0].name, {}), videos[0].gt, res.units))
        log(f"colmap: {name} done in {info['wall_s']:.0f} s")
    return res


# ----------------------------------------------------------------------------- report

def table(header: list[str], rows: list[list[object]]) -> str:
    return format_table(pd.DataFrame([[None if v is None else v for v in r] for r in rows], columns=header))


def ratio(a: object, b: object) -> float:
    if not isinstance(a, float | int) or not isinstance(b, float | int):
        return nan()
    return a / b if np.isfinite(a) and np.isfinite(b) and b > 0 else nan()


def reg(side: dict[str, object], key: str = "registered", total: str = "frames") -> str:
    return f"{side.get(key, 0)}/{side.get(total, '?')}" if side else "-"


def single_table(results: list[Result]) -> str:
    header = ["sequence", "unit", "ours reg", "ours rm", "ours med (eval)", "ours med", "ours max", "ours rot",
              "ours s", "colmap reg", "colmap med", "colmap max", "colmap rot", "colmap s", "ratio"]
    rows = [[r.name, r.units.label, reg(r.ours), r.ours.get("eval_removed_by_sanity"), r.ours.get("eval_median_err"),
             r.ours.get("median_err"), r.ours.get("max_err"), r.ours.get("median_rot_deg"), r.ours.get("wall_s"),
             reg(r.colmap),
             r.colmap.get("median_err"), r.colmap.get("max_err"), r.colmap.get("median_rot_deg"),
             r.colmap.get("wall_s"), ratio(r.ours.get("median_err"), r.colmap.get("median_err"))]
            for r in results if not r.split]
    return table(header, rows)


def split_table(results: list[Result]) -> str:
    header = ["split", "unit", "ref", "ours conn", "ours B med (eval align)", "ours B med (merged)", "ours B max",
              "ours s", "colmap reg", "colmap B reg", "colmap B med", "colmap B max", "colmap s", "ratio",
              "ratio (merged)"]
    rows = []
    for r in results:
        if not r.split:
            continue
        merged: dict[str, object] = r.ours.get("merged", {})  # type: ignore[assignment]
        rows.append([r.name, r.units.label, merged.get("reference", r.colmap.get("reference")), r.ours.get("connected"),
                     r.ours.get("eval_median_err"), merged.get("median_err"), merged.get("max_err"),
                     r.ours.get("wall_s"),
                     reg(r.colmap), reg(r.colmap, "scored_registered", "scored_frames"), r.colmap.get("median_err"),
                     r.colmap.get("max_err"), r.colmap.get("wall_s"),
                     ratio(r.ours.get("eval_median_err"), r.colmap.get("median_err")),
                     ratio(merged.get("median_err"), r.colmap.get("median_err"))])
    return table(header, rows)


def joint_fit_table(results: list[Result]) -> str:
    """Splits with one Sim(3) fitted on both parts' cameras (``score_split_joint``), against the joint pycolmap
    model scored the same way and against pycolmap's per-sequence error on the whole sequence."""
    per_sequence = {r.name: r.colmap.get("median_err") for r in results if not r.split}
    header = ["split", "unit", "ours B med", "ours B max", "ours all med", "colmap B med", "colmap all med",
              "ratio (joint)", "colmap per-sequence med", "ratio (per-sequence)"]
    rows = []
    for r in results:
        if not r.split:
            continue
        ours: dict[str, object] = r.ours.get("merged_joint_fit", {})  # type: ignore[assignment]
        colmap: dict[str, object] = r.colmap.get("joint_fit", {})  # type: ignore[assignment]
        sequence = per_sequence.get(SPLIT_SEQUENCE[r.name])
        rows.append([r.name, r.units.label, ours.get("median_err"), ours.get("max_err"), ours.get("all_median_err"),
                     colmap.get("median_err"), colmap.get("all_median_err"),
                     ratio(ours.get("median_err"), colmap.get("median_err")), sequence,
                     ratio(ours.get("median_err"), sequence)])
    return table(header, rows)


def outlier_lines(results: list[Result]) -> list[str]:
    lines = []
    for r in results:
        ours_row = r.ours.get("merged", r.ours) if r.split else r.ours
        for side, row in (("ours", ours_row), ("colmap", r.colmap)):
            if row and row.get("per_camera"):  # type: ignore[union-attr]
                bad = outliers(row)  # type: ignore[arg-type]
                lines.append(f"{r.name} {side}: {len(bad)} camera(s) > {OUTLIER_FACTOR:g}x median"
                             + (f": {bad}" if bad else ""))
    return lines


def side_wall(results: list[Result], side: str) -> float:
    return float(sum(float(getattr(r, side).get("wall_s", 0.0)) for r in results))  # type: ignore[arg-type]


def report(results: list[Result], flags: list[str], wall: float, fox_stride: int) -> str:
    parts = [f"ours flags: {shlex.join(flags) or '(defaults)'}; colmap: pycolmap SIFT full-res + exhaustive + "
             f"incremental; fox stride {fox_stride}; units: cm (metres GT) or % of camera-path extent (fox); "
             "ratio = ours/colmap median centre error; "
             "ours rm = cameras the model sanity check de-registered (eval sfm)",
             "", single_table(results), "", split_table(results), "",
             "splits, one Sim(3) fitted on both parts' cameras (B = the scored part; per-sequence = pycolmap on the "
             "whole sequence, when it ran):", joint_fit_table(results), "", "outliers (centre error > 10x median):",
             *outlier_lines(results), "",
             f"wall: ours {side_wall(results, 'ours'):.0f} s, colmap {side_wall(results, 'colmap'):.0f} s, "
             f"total {wall:.0f} s (data root, evals included)"]
    return "\n".join(parts)


def to_json(results: list[Result], flags: list[str], wall: float, fox_stride: int) -> dict[str, object]:
    return {"ours_flags": flags, "wall_s": wall, "fox_stride": fox_stride,
            "sequences": [{"name": r.name, "split": r.split, "units": r.units.label, "extent": r.units.extent,
                           "ours": r.ours, "colmap": r.colmap} for r in results]}


# ----------------------------------------------------------------------------- main

def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", default=str(ROOT.parent / "shared" / "data" / "real"))
    ap.add_argument("--out", default=str(ROOT / "data" / "bench_real"), help="data root to build")
    ap.add_argument("--store", default=str(ROOT / "store" / "bench_real"), help="ours/ and colmap/ go here (wiped)")
    ap.add_argument("--only", nargs="+", choices=SINGLE + SPLITS, default=list(SINGLE + SPLITS))
    ap.add_argument("--fox-stride", type=int, default=3,
                    help="keep every n-th fox-phone frame (1: all 67, at 10 fps; default 3 keeps the run under 20 min)")
    ap.add_argument("--ours-flags", default="", help='extra flags for "howto3d run", e.g. "--features sift"')
    ap.add_argument("--sides", nargs="+", choices=["ours", "colmap"], default=["ours", "colmap"])
    ap.add_argument("--howto3d", default=HOWTO3D[0], help="the howto3d CLI command (default: the venv's)")
    ap.add_argument("--json", help="also write the results to this file ('-' prints them instead of the tables)")
    return ap.parse_args()


def main() -> None:
    args = parse_args()
    data, store, flags = Path(args.out).resolve(), Path(args.store).resolve(), shlex.split(args.ours_flags)
    HOWTO3D[:] = shlex.split(args.howto3d)
    t0 = time.perf_counter()
    build_data_root(Path(args.src), data, args.only, args.fox_stride)
    log(f"data root {data} built in {time.perf_counter() - t0:.0f} s")
    for side in args.sides:
        shutil.rmtree(store / side, ignore_errors=True)  # timings must include every step
    ours_runs = {car: run_ours(data, store / "ours", car, flags) for car in args.only} if "ours" in args.sides else {}
    views = (eval_json("sfm", data, store / "ours"), eval_json("align", data, store / "ours")) if ours_runs else None
    results = []
    for name in args.only:
        res = bench_sequence(name, data, store, args.sides, views)
        res.ours.update(ours_runs.get(name, {}))
        results.append(res)
    wall = time.perf_counter() - t0
    if args.json:
        text = json.dumps(to_json(results, flags, wall, args.fox_stride), indent=1, default=float)
        if args.json == "-":
            print(text)
            return
        Path(args.json).write_text(text)
    print(report(results, flags, wall, args.fox_stride))


if __name__ == "__main__":
    main()
