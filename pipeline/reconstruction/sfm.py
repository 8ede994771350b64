"""Per-video structure from motion (paper section 3.1) with pycolmap.

Our own local features and mutual-nearest-neighbour matches are written into a COLMAP
database, verified geometrically, and passed to COLMAP's incremental mapper (``mapper``
``"incremental"``, the paper's) or its global mapper (``"global"``, GLOMAP). Videos can
contain edits that produce several models: the largest one is kept and the smaller ones
are recorded as discarded (the paper's footnote).

The incremental mapper runs with a bundle-adjustment schedule for video (``BA_SCHEDULES``):
a video's frames arrive in small, well-connected steps, so global adjustments every 50 %
of growth instead of COLMAP's 10 %, fewer refinement rounds and no redundant points in the
global adjustment cut the mapping time at unchanged accuracy (docs/benchmarks.md, issue 12).

The kept model, after the sanity check, gets one last bundle adjustment of every camera and point with a
robust (Cauchy, 0.5 px) loss (:func:`refine_model`): the mapper's global adjustments use a squared loss and
leave redundant points out, so a few wrong observations (matches COLMAP's 4 px filter lets through) bend
the model. Measured on the real sequences and the synthetic demo (docs/benchmarks.md, "A final robust
bundle adjustment").
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pycolmap

from pipeline.common.artifacts import write_json, write_parquet, write_png
from pipeline.common.pictures import draw_top_view
from pipeline.common.scratch import scratch_dir
from pipeline.reconstruction.local_features import Features
from pipeline.reconstruction.sanity import SanityConfig, apply_check, check_model

pycolmap.logging.minloglevel = 2  # COLMAP's INFO lines would drown the pipeline's own progress

MAPPERS = ("incremental", "global")
# Incremental mapping's bundle-adjustment schedule: "colmap" keeps COLMAP's defaults; "video" runs a global BA when
# the model grew by 50 % (COLMAP: 10 %), 2 global and 1 local refinement rounds (COLMAP: 5 and 2) and leaves the
# points that add no constraint out of the global BA (COLMAP: all points).
BA_SCHEDULES: dict[str, dict[str, float | int | bool]] = {
    "video": {"ba_global_frames_ratio": 1.5, "ba_global_points_ratio": 1.5, "ba_global_max_refinements": 2,
              "ba_local_max_refinements": 1, "mapper.ba_global_ignore_redundant_points3D": True},
    "colmap": {},
}


# the last words of the progress line said as the mapper starts: COLMAP's incremental mapping runs on one thread,
# so a lone video's runner starts its side lane then (howto3d.runner)
MAPPING_BEGINS = "mapping"


def mapping_begins(line: str) -> bool:
    """Whether a progress line is the one :func:`reconstruct_video` says as its mapper starts."""
    return line.endswith(f" s, {MAPPING_BEGINS}")


# Two-view verification's most RANSAC trials per pair, by feature backend. The cap binds only on pairs whose inlier
# ratio keeps LO-RANSAC from stopping early. XFeat's mutual nearest neighbours: 500 (half the verification time of
# a video, at the same accuracy on the demo and the real sequences: docs/benchmarks.md, session 31); SIFT on weakly
# textured objects needs 2000 (templeSparseRing's SIFT model kept 4-5 of its 13 cameras at 500 or 1000, session 14)
VERIFICATION_TRIALS = {"xfeat": 500}


def verification_trials(backend: str) -> int:
    """RANSAC's most trials per pair in two-view verification of ``backend``'s matches."""
    return VERIFICATION_TRIALS.get(backend, SfmConfig.ransac_max_trials)


class ReconstructionError(RuntimeError):
    """A video that yields no usable model; the message names the video and the reason."""


@dataclass(frozen=True)
class SfmConfig:
    camera_model: str = "SIMPLE_RADIAL"
    focal_prior: float = 1.2  # initial focal length in units of the image's long side
    min_model_size: int = 6
    min_num_matches: int = 15
    ransac_max_error: float = 4.0  # pixels, two-view geometric verification
    ransac_max_trials: int = 2000
    num_threads: int = -1
    random_seed: int = 0
    min_registered_fraction: float = 0.2
    mapper: str = "incremental"  # incremental (COLMAP's, the paper's) or global (GLOMAP)
    ba_schedule: str = "video"  # incremental mapper's bundle adjustments: video (BA_SCHEDULES) or colmap's defaults
    sanity_check: bool = True  # de-register cameras the model sanity check rejects (pipeline.reconstruction.sanity)
    scratch_root: str | None = None  # where the COLMAP database and models are built (None: the system temp folder)
    # A short video whose parts are weakly linked can give a wrong initial pair at one seed and a right model at the
    # next (the RANSAC of verification and the mapper's initial-pair trials both vary; docs/benchmarks.md, "A failed
    # mapping retried at other seeds"): a video that gives no usable model is verified and mapped again at the next
    # seeds, up to this many times in all
    mapper_attempts: int = 3
    # the last bundle adjustment of the kept model (refine_model): Cauchy loss scale in pixels (0: none), its
    # iterations, and the reprojection error / triangulation angle above / below which points are dropped after it
    # (COLMAP's mapper's own filter values). 25 iterations reach what 50 did (median camera error within 3 % on six
    # demo, real and realistic videos at two seeds each) in half the time: 12 % of a 60-frame video's chain
    # (docs/benchmarks.md, "The final adjustment at 25 iterations")
    final_ba_loss_px: float = 0.5
    final_ba_iterations: int = 25
    # Ceres' relative cost decrease below which the final adjustment stops before its iterations are spent (0: never,
    # COLMAP's setting for its own adjustments)
    final_ba_function_tolerance: float = 0.0
    # the camera model the final adjustment refines ('': the mapper's camera_model; upgraded_camera). Mapping with
    # OPENCV made the sanity check de-register real fox-phone cameras; upgrading only in this adjustment, after the
    # check, gives better per-video models (0.78x fox-phone's, 0.86x fountain-P11's error) but, in the real splits'
    # 5-6-frame parts, worse cross-video edges; from final_ba_upgrade_min_frames frames on it is the default since
    # session 21 (docs/benchmarks.md, "An OPENCV camera in the final adjustment" and "... from 10 frames on")
    final_ba_camera_model: str = "OPENCV"
    # the upgraded adjustment is kept only where its two focal lengths agree to this fraction: pixels are square, so
    # a larger spread says the extra intrinsics are unconstrained (a video of 5 frames, a weakly textured ring)
    final_ba_max_focal_spread: float = 0.01
    # the upgrade is tried only in models of at least this many registered frames: the four extra intrinsics of a
    # short video are weakly constrained (fountain_split's 5- and 6-frame parts aligned 1.36x -> 3.34x the joint
    # model's error with them); from 10 frames every real per-video model is below pycolmap's error and every split
    # within issue 10's 2x (fox_overlap's 13-frame parts pay 1.35x -> 1.63x)
    final_ba_upgrade_min_frames: int = 10
    filter_max_reprojection_px: float = 4.0
    filter_min_triangulation_deg: float = 1.5


@dataclass
class SfmModel:
    """The kept model of one video plus its statistics and the discarded small models."""

    video: str
    reconstruction: pycolmap.Reconstruction
    frame_names: list[str]
    stats: dict[str, float] = field(default_factory=dict)
    discarded: list[dict[str, float]] = field(default_factory=list)
    removed: dict[str, str] = field(default_factory=dict)  # frame -> why the sanity check de-registered it
    # the backend of the keypoints the model was built from where they are not the video's local features ('':
    # they are; pipeline.reconstruction.fallback); each registered image's points2D hold them all either way
    keypoints: str = ""

    # the last top_view(): (the reconstruction it was drawn from, the picture)
    _top_view: tuple[pycolmap.Reconstruction, np.ndarray] | None = field(default=None, init=False, repr=False,
                                                                          compare=False)

    @property
    def registered_names(self) -> list[str]:
        return sorted(im.name for im in self.reconstruction.images.values() if im.has_pose)

    def top_view(self) -> np.ndarray:
        """:func:`draw_top_view` of the model, (H, W, 3) uint8, drawn once per reconstruction object: the stored
        ``top_view.png`` and the asset's metadata show the same picture (each drawing took 0.15-0.2 s of a 30-frame
        video's chain). Draw it once the model is final: a reconstruction changed in place is not drawn again."""
        if self._top_view is None or self._top_view[0] is not self.reconstruction:
            self._top_view = (self.reconstruction, draw_top_view(self.reconstruction))
        return self._top_view[1]

    def save(self, folder: Path) -> None:
        (folder / "model").mkdir()
        self.reconstruction.write(str(folder / "model"))
        self.reconstruction.export_PLY(str(folder / "points.ply"))
        write_json(folder / "stats.json", {"video": self.video, "frame_names": self.frame_names,
                                           "stats": self.stats, "removed": self.removed,
                                           "keypoints": self.keypoints})
        write_parquet(folder / "discarded_models.parquet",
                      pd.DataFrame(self.discarded, columns=["images", "points3D"]))
        write_png(folder / "top_view.png", self.top_view())

    @classmethod
    def load(cls, folder: Path) -> SfmModel:
        meta = json.loads((folder / "stats.json").read_text())
        return cls(
            video=meta["video"],
            reconstruction=pycolmap.Reconstruction(str(folder / "model")),
            frame_names=list(meta["frame_names"]),
            stats=dict(meta["stats"]),
            discarded=pd.read_parquet(folder / "discarded_models.parquet").to_dict("records"),
            removed=dict(meta.get("removed", {})),  # stores written before the sanity check have none
            keypoints=str(meta.get("keypoints", "")),
        )


def _write_cameras(db: pycolmap.Database, names: Sequence[str], sizes: Sequence[tuple[int, int]],
                   config: SfmConfig) -> list[int]:
    """One shared camera per folder of the image names and image size (a video has one camera, like
    COLMAP's single_camera_per_folder: ``video/000123`` names give one camera per video); id per frame."""
    by_key: dict[tuple[str, int, int], int] = {}
    keys = [(name.rpartition("/")[0], w, h) for name, (w, h) in zip(names, sizes, strict=True)]
    for key in keys:
        if key not in by_key:
            f = config.focal_prior * max(key[1], key[2])
            cam = pycolmap.Camera.create_from_model_name(0, config.camera_model, f, key[1], key[2])
            by_key[key] = db.write_camera(cam)
    return [by_key[k] for k in keys]


def build_database(path: Path, names: Sequence[str], features: Sequence[Features],
                   matches: Mapping[tuple[int, int], np.ndarray], config: SfmConfig) -> Path:
    """Write cameras, images, keypoints and raw matches; return the pairs file for verification."""
    with pycolmap.Database.open(str(path)) as db:
        camera_ids = _write_cameras(db, names, [f.image_size for f in features], config)
        image_ids = []
        for name, feats, cam_id in zip(names, features, camera_ids, strict=True):
            image_id = db.write_image(pycolmap.Image(name=name, camera_id=cam_id))
            db.write_keypoints(image_id, np.ascontiguousarray(feats.keypoints, dtype=np.float32))
            image_ids.append(image_id)
        for (i, j), m in matches.items():
            if len(m) >= config.min_num_matches:
                db.write_matches(image_ids[i], image_ids[j], np.ascontiguousarray(m, dtype=np.uint32))
    pairs = path.parent / "pairs.txt"
    pairs.write_text("\n".join(f"{names[i]} {names[j]}" for (i, j), m in matches.items()
                               if len(m) >= config.min_num_matches))
    return pairs


def _with_common_options(opts: Any, config: SfmConfig, num_frames: int) -> Any:
    """The options both mappers share: model size, matches, seed, threads."""
    opts.min_model_size = max(3, min(config.min_model_size, num_frames // 2))
    opts.min_num_matches = config.min_num_matches
    opts.random_seed = config.random_seed
    opts.num_threads = config.num_threads
    return opts


def _mapper_options(config: SfmConfig, num_frames: int) -> pycolmap.IncrementalPipelineOptions:
    opts = _with_common_options(pycolmap.IncrementalPipelineOptions(), config, num_frames)
    opts.extract_colors = False  # colours come from our own frames, see colour_points()
    if config.ba_schedule not in BA_SCHEDULES:
        raise ValueError(f"ba_schedule must be one of {', '.join(BA_SCHEDULES)}, got {config.ba_schedule!r}")
    for name, value in BA_SCHEDULES[config.ba_schedule].items():
        owner, _, field_name = name.rpartition(".")
        setattr(opts.mapper if owner else opts, field_name, value)
    return opts


def _global_options(config: SfmConfig, num_frames: int) -> pycolmap.GlobalPipelineOptions:
    return _with_common_options(pycolmap.GlobalPipelineOptions(), config, num_frames)



def run_mapper(db_path: Path, image_dir: Path, out_dir: Path, config: SfmConfig,
               num_frames: int) -> dict[int, pycolmap.Reconstruction]:
    """COLMAP's incremental or global (GLOMAP) mapper over a verified database; the models it built."""
    if config.mapper == "incremental":
        return pycolmap.incremental_mapping(str(db_path), str(image_dir), str(out_dir),
                                            _mapper_options(config, num_frames))
    if config.mapper == "global":
        return pycolmap.global_mapping(str(db_path), str(image_dir), str(out_dir), _global_options(config, num_frames))
    raise ValueError(f"mapper must be one of {', '.join(MAPPERS)}, got {config.mapper!r}")


def _verification_options(config: SfmConfig) -> pycolmap.TwoViewGeometryOptions:
    opts = pycolmap.TwoViewGeometryOptions()
    opts.min_num_inliers = config.min_num_matches
    opts.ransac.max_error = config.ransac_max_error
    # Mutual-NN matches carry many outliers; COLMAP's default of 10k trials per pair made verification dominate
    # SfM time (55 s for 120 temple pairs) for no registration gain. The trials per feature backend: see
    # VERIFICATION_TRIALS (XFeat 500, SIFT 2000).
    opts.ransac.max_num_trials = config.ransac_max_trials
    opts.ransac.random_seed = config.random_seed
    return opts


def colour_points(rec: pycolmap.Reconstruction, images: Mapping[str, np.ndarray]) -> None:
    """Give each 3D point the RGB of its first observation in the sampled frames."""
    by_id = {im.image_id: im for im in rec.images.values()}
    for point in rec.points3D.values():
        el = point.track.elements[0]
        image = by_id[el.image_id]
        pixels = images.get(image.name)
        if pixels is None:
            continue
        x, y = image.points2D[el.point2D_idx].xy
        u = int(np.clip(x, 0, pixels.shape[1] - 1))
        v = int(np.clip(y, 0, pixels.shape[0] - 1))
        point.color = pixels[v, u].astype(np.uint8)


def model_stats(rec: pycolmap.Reconstruction, num_frames: int) -> dict[str, float]:
    return {"frames": num_frames, "registered": rec.num_reg_images(),
            "registered_fraction": rec.num_reg_images() / max(num_frames, 1), **_point_stats(rec)}


def reconstruct_video(video: str, names: Sequence[str], features: Sequence[Features],
                      matches: Mapping[tuple[int, int], np.ndarray], images: Mapping[str, np.ndarray] | None = None,
                      config: SfmConfig | None = None,
                      progress: Callable[[str], None] | None = None) -> SfmModel:
    """Reconstruct one video from its frames' features and pairwise matches.

    ``names`` (N,) are the frames' source names, ``features[i]`` their keypoints in COLMAP
    pixel convention and ``matches[(i, j)]`` (M, 2) keypoint index pairs. A video that gives no usable
    model is verified and mapped again at the next seeds (``config.mapper_attempts`` in all; the attempts
    taken are ``stats["mapper_attempts"]``). Raises :class:`ReconstructionError` naming ``video`` when no
    attempt builds a model whose largest part registers enough frames, before and after the sanity check.
    """
    config = config or SfmConfig()
    say = progress or (lambda _msg: None)
    usable = sum(len(m) >= config.min_num_matches for m in matches.values())
    if usable == 0:
        counts = [len(f) for f in features]
        raise ReconstructionError(
            f"{video}: no frame pair has {config.min_num_matches}+ matches "
            f"(median {int(np.median(counts)) if counts else 0} keypoints per frame: featureless or unrelated frames)"
        )
    t0 = time.perf_counter()
    attempts = max(1, config.mapper_attempts)
    failure: ReconstructionError | None = None
    for attempt in range(attempts):
        seeded = replace(config, random_seed=config.random_seed + attempt)
        try:
            model = _reconstruct_once(video, names, features, matches, images, seeded, usable, say)
        except ReconstructionError as error:
            failure = error
            if attempt + 1 < attempts:
                say(f"{error}; verifying and mapping again at seed {seeded.random_seed + 1}")
            continue
        model.stats["mapper_attempts"] = attempt + 1
        model.stats["sfm_seconds"] = time.perf_counter() - t0
        return model
    assert failure is not None  # every attempt that did not return failed
    if attempts > 1:
        seeds = f"{config.random_seed}-{config.random_seed + attempts - 1}"
        failure = ReconstructionError(f"{failure} (the last of {attempts} attempts, COLMAP seeds {seeds})")
    raise failure


def _reconstruct_once(video: str, names: Sequence[str], features: Sequence[Features],
                      matches: Mapping[tuple[int, int], np.ndarray], images: Mapping[str, np.ndarray] | None,
                      config: SfmConfig, usable: int, say: Callable[[str], None]) -> SfmModel:
    """Verification and mapping at ``config.random_seed``: the largest model, sanity-checked, then bundle-adjusted
    once more with a robust loss (:func:`refine_model`)."""
    t0 = time.perf_counter()
    with scratch_dir("howto3d-sfm", config.scratch_root) as tmp:
        tmp_path = Path(tmp)
        db_path = tmp_path / "database.db"
        pairs = build_database(db_path, names, features, matches, config)
        pycolmap.verify_matches(str(db_path), str(pairs), _verification_options(config))
        verified = time.perf_counter() - t0
        say(f"{video}: verified {usable} pairs in {verified:.1f} s, {MAPPING_BEGINS}")
        (tmp_path / "images").mkdir()
        models = run_mapper(db_path, tmp_path / "images", tmp_path / "sparse", config, len(names))
    model = _keep_largest(video, list(models.values()), names, images, config)
    mapped = time.perf_counter() - t0
    # where the step's time goes, for profiles (the database build counts with the verification); _sane keeps no
    # earlier stats, so they are recorded after it
    steps = {"verify_seconds": verified, "mapping_seconds": mapped - verified}
    if config.sanity_check:
        model = _sane(model, features, matches, config, say)
        steps["sanity_check_seconds"] = time.perf_counter() - t0 - mapped
    model.stats.update(steps)
    if config.final_ba_loss_px > 0:
        t1 = time.perf_counter()
        model.reconstruction, figures = refine_model(model.reconstruction, config)
        model.stats.update(figures, final_ba_seconds=time.perf_counter() - t1)
    return model


def refine_model(rec: pycolmap.Reconstruction, config: SfmConfig) -> tuple[pycolmap.Reconstruction, dict[str, float]]:
    """A copy of ``rec`` after one bundle adjustment of every registered camera's pose, every point and the focal
    lengths and distortion (the principal point stays) with a Cauchy loss of scale ``config.final_ba_loss_px``, then
    COLMAP's point filter; and its figures for the stats (``final_ba_*``). With ``config.final_ba_camera_model`` the
    cameras are first upgraded to that model; where that adjustment is not usable, the cameras' own model is adjusted
    instead (``final_ba_upgraded`` 0), as it is in a model of fewer than ``config.final_ba_upgrade_min_frames``
    registered frames (``final_ba_upgraded`` -1). ``rec`` itself, with ``final_ba_applied`` 0, when Ceres fails or
    finds no usable solution, when a camera's intrinsics end implausible or when the filter leaves no point. Only
    ``rec``'s cached point errors are updated (its "before" figure)."""
    rec.update_point_3d_errors()  # the sanity check's de-registrations leave the cached errors stale
    before = float(rec.compute_mean_reprojection_error())
    stats: dict[str, float] = {}
    refined, filtered = None, 0
    if config.final_ba_camera_model and rec.num_reg_images() < config.final_ba_upgrade_min_frames:
        stats["final_ba_upgraded"] = -1  # too few frames to try
    elif config.final_ba_camera_model:
        refined, filtered = _adjusted(rec, config, config.final_ba_camera_model)
        stats["final_ba_upgraded"] = int(refined is not None)
    if refined is None:  # no upgrade asked for, or the upgraded adjustment was not usable
        refined, filtered = _adjusted(rec, config, "")
    kept = refined if refined is not None else rec
    return kept, {"final_ba_applied": int(refined is not None), "final_ba_reprojection_before_px": before,
                  "final_ba_filtered_observations": filtered, **stats, **_point_stats(kept)}


def _adjusted(rec: pycolmap.Reconstruction, config: SfmConfig,
              camera_model: str) -> tuple[pycolmap.Reconstruction | None, int]:
    """refine_model's adjustment and filter of a copy of ``rec`` whose cameras are upgraded to ``camera_model`` (''
    none), and the observations filtered; None, 0 where the result is not usable."""
    refined = pycolmap.Reconstruction(rec)
    for camera_id, camera in list(refined.cameras.items()) if camera_model else []:
        refined.cameras[camera_id] = upgraded_camera(camera, camera_model)  # not nesting: the caller's error, raised
    try:
        usable = robust_bundle_adjustment(refined, config.final_ba_loss_px, config.final_ba_iterations,
                                          config.num_threads, config.final_ba_function_tolerance)
        if not usable or any(_implausible(camera, config) for camera in refined.cameras.values()):
            return None, 0
        filtered = pycolmap.ObservationManager(refined).filter_all_points3D(config.filter_max_reprojection_px,
                                                                            config.filter_min_triangulation_deg)
    except (RuntimeError, ValueError):  # COLMAP's failed checks surface as either
        return None, 0
    return (refined, int(filtered)) if refined.num_points3D() > 0 else (None, 0)


# COLMAP's camera models whose extra parameters extend each other's (k1, k2, p1, p2, k3, ...; one focal length in the
# first family, two in the second), so that a camera upgrades by copying its focal length(s), principal point and
# extra parameters and zeroing the new terms
_NESTED_CAMERA_MODELS = (("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"), ("PINHOLE", "OPENCV", "FULL_OPENCV"))
_CAMERA_FAMILY = {name: i for i, names in enumerate(_NESTED_CAMERA_MODELS) for name in names}


def upgraded_camera(camera: pycolmap.Camera, model_name: str) -> pycolmap.Camera:
    """``camera`` as a ``model_name`` camera with the same projection: its focal length(s), principal point and
    distortion terms carried over, the new terms zero. Raises ValueError for a model that does not extend it."""
    old = camera.model.name
    if old == model_name:
        return camera
    family = _CAMERA_FAMILY
    new = pycolmap.Camera.create_from_model_name(camera.camera_id, model_name, 1.0, camera.width, camera.height) \
        if model_name in family else None
    if new is None or old not in family or family[old] > family[model_name] \
            or len(new.extra_params_idxs()) < len(camera.extra_params_idxs()):
        raise ValueError(f"cannot upgrade camera model {old} to {model_name}: their parameters do not nest")
    params = np.zeros(len(new.params))
    focal = camera.params[list(camera.focal_length_idxs())]
    params[list(new.focal_length_idxs())] = focal if len(focal) == len(new.focal_length_idxs()) else focal[0]
    params[list(new.principal_point_idxs())] = camera.params[list(camera.principal_point_idxs())]
    extra = camera.params[list(camera.extra_params_idxs())]
    params[list(new.extra_params_idxs())[:len(extra)]] = extra
    new.params = params
    return new


def _implausible(camera: pycolmap.Camera, config: SfmConfig) -> bool:
    """The focal-length ratio or distortion the mapper's own image filter rejects (COLMAP's defaults), or two focal
    lengths further apart than ``config.final_ba_max_focal_spread``."""
    focal = camera.params[list(camera.focal_length_idxs())]
    spread = float(abs(focal[0] / focal[-1] - 1.0))
    return bool(camera.has_bogus_params(0.1, 10.0, 1.0)) or spread > config.final_ba_max_focal_spread


def _point_stats(rec: pycolmap.Reconstruction) -> dict[str, float]:
    return {"points3D": rec.num_points3D(), "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0}


def robust_bundle_adjustment(rec: pycolmap.Reconstruction, loss_scale_px: float, max_iterations: int,
                             num_threads: int = -1, function_tolerance: float = 0.0) -> bool:
    """One bundle adjustment of every registered image's pose, every point, the focal lengths and distortion, with a
    Cauchy loss of scale ``loss_scale_px`` (two cameras fix the gauge); in place. Whether Ceres' solution is usable."""
    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    options.ceres.loss_function_scale = loss_scale_px
    options.ceres.solver_options.max_num_iterations = max_iterations
    options.ceres.solver_options.num_threads = num_threads
    options.ceres.solver_options.function_tolerance = function_tolerance
    ba_config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        ba_config.add_image(image_id)
    ba_config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    return bool(pycolmap.create_default_bundle_adjuster(options, ba_config, rec).solve().is_solution_usable())


def _sane(model: SfmModel, features: Sequence[Features], matches: Mapping[tuple[int, int], np.ndarray],
          config: SfmConfig, say: Callable[[str], None]) -> SfmModel:
    """Run the model sanity check, de-register what it rejects, and record its figures in the stats."""
    # the check's threads are the partition's share of the cores, as COLMAP's (resources.models.sfm_threads)
    check = check_model(model.reconstruction, model.frame_names, features, matches,
                        SanityConfig(num_threads=config.num_threads))
    apply_check(model.reconstruction, check)
    removed = {**check.suspects, **{name: f"split off: its block shares only {check.weakest_cut_ratio:.1%} of "
                                          "its co-visibility with the rest of the model" for name in check.split_off}}
    stats = {**model_stats(model.reconstruction, len(model.frame_names)),
             **{f"sanity_{k}": v for k, v in check.summary().items()}}
    if removed:
        say(f"{model.video}: sanity check de-registered {len(removed)} frame(s): {', '.join(sorted(removed))}")
    if stats["registered_fraction"] < config.min_registered_fraction:
        raise ReconstructionError(
            f"{model.video}: after the sanity check only {stats['registered']}/{stats['frames']} frames remain "
            f"registered (below {config.min_registered_fraction:.0%}; {len(removed)} rejected)")
    return SfmModel(model.video, model.reconstruction, model.frame_names, stats, model.discarded, removed)


def _keep_largest(video: str, models: list[pycolmap.Reconstruction], names: Sequence[str],
                  images: Mapping[str, np.ndarray] | None, config: SfmConfig) -> SfmModel:
    if not models:
        raise ReconstructionError(f"{video}: COLMAP could not initialise a model from {len(names)} frames "
                                  "(too little parallax or too few verified matches)")
    models.sort(key=lambda r: (r.num_reg_images(), r.num_points3D()), reverse=True)
    best = models[0]
    stats = model_stats(best, len(names))  # reconstruct_video adds the attempts and sfm_seconds
    if stats["registered_fraction"] < config.min_registered_fraction:
        raise ReconstructionError(
            f"{video}: largest model registers only {best.num_reg_images()}/{len(names)} frames "
            f"(below {config.min_registered_fraction:.0%})"
        )
    if images:
        colour_points(best, images)
    discarded = [{"images": r.num_reg_images(), "points3D": r.num_points3D()} for r in models[1:]]
    return SfmModel(video=video, reconstruction=best, frame_names=list(names), stats=stats, discarded=discarded)


