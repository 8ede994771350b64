"""The settings of one howto3d store: every user-facing option, its default and its valid values.

One object used by the CLI (``howto3d run`` flags), the Dagster code location (``dagster dev``,
from ``HOWTO3D_*`` environment variables), the sensor and schedules (through the code location)
and the benchmarks. Algorithm defaults live in each stage's own config dataclass
(``FrameSamplingConfig``, ``AlignmentConfig``, ``TrainConfig``); the fields here take theirs from
there, so each default is written once.

Construction validates every field and raises one ``ValueError`` naming the bad value and the
valid ones.

A store records the settings it was built with in ``STORE/howto3d.toml`` (:func:`record_settings`);
:func:`resolve_settings` layers, lowest first: the defaults, that file, ``HOWTO3D_*`` environment
variables, then explicit overrides (``howto3d run`` flags). Every setting that changes an artifact is
part of that artifact's stamp (:data:`ARTIFACT_FIELDS`, :meth:`Settings.tag`), so a store never calls an
artifact built differently up to date.
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from pipeline.alignment.config import INLIER_METRICS, AlignmentConfig
from pipeline.alignment.cross_matching import MATCH_MODES
from pipeline.alignment.dense_flow import available_dense_flows
from pipeline.alignment.global_descriptors import available_global_descriptors
from pipeline.common import store as names
from pipeline.common.artifacts import write_atomic_bytes
from pipeline.common.data_root import DEFAULT_LANGUAGE, LANGUAGE_CODE
from pipeline.grounding.config import POOLINGS, TrainConfig
from pipeline.grounding.supervision import SUPERVISION_BACKENDS
from pipeline.reconstruction.fallback import FallbackConfig
from pipeline.reconstruction.frames import SAMPLING_STRATEGIES, FrameSamplingConfig
from pipeline.reconstruction.local_features import available_backends
from pipeline.reconstruction.matching import PAIRINGS, available_matchers
from pipeline.reconstruction.sfm import BA_SCHEDULES, MAPPERS

STAGES = ("videos", "pairs", "cars", "grounding")  # what `howto3d run --stages` can limit the work to
EXECUTORS = ("local", "dask")
# What every worker process imports, once, in the fork server it is forked from (howto3d run's workers, and the steps
# of a UI run on the multiprocess executor): torch alone takes about 1.3 s, the whole set about 3 s a process
PRELOADED_MODULES = ("torch", "pycolmap", "cv2", "dagster", "assets.definitions",
                     # the graph and geometry modules the steps import where they use them (0.45 s)
                     "networkx", "scipy.sparse", "scipy.spatial",
                     # the instance's SQLite storages (SQLAlchemy, Alembic: 0.9 s of each process's first instance);
                     # a fork server leaves out a module it cannot import, so a renamed one costs time, not a failure
                     "dagster._core.storage.sqlite_storage")
DAGSTER_STORAGES = ("sqlite", "postgres")
SETTINGS_FILE = "howto3d.toml"  # in the store root: the settings the store was built with

# The settings each artifact depends on directly (its inputs' settings reach it through their stamps).
# data_root, store_root, workers, the executor and the Dagster storage change where and how fast, never what:
# no artifact depends on them (nor on pair_budget, which decides which pair partitions exist).
ARTIFACT_FIELDS: dict[str, tuple[str, ...]] = {
    names.FRAMES: ("num_frames", "sampling", "max_long_side", "seed"),
    names.LOCAL_FEATURES: ("features", "max_keypoints"),
    names.FEATURE_MATCHES: ("matcher", "video_pairing", "pair_window", "pair_retrieval"),
    names.SFM_MODEL: ("seed", "mapper", "ba_schedule", "fallback_features"),
    names.GLOBAL_DESCRIPTORS: ("global_descriptor",),
    # the backend of its own, or none where it equals the SfM features (resources.models.alignment_features_tag)
    names.ALIGNMENT_FEATURES: ("alignment_features", "features", "max_keypoints"),
    names.MERGED_MODEL: ("refine_merged",),
    names.SIMILARITY_EDGE: ("edge_inliers",),
    names.MATCHES_3D: ("dense_flow", "match_mode", "num_frame_pairs", "second_chance", "alignment_features",
                      "triangulate_untracked", "alignment_matcher"),
    names.GROUNDING_MODEL: ("grounding_backends", "grounding_epochs", "freeze_encoder", "grounding_holdout",
                            "grounding_warm_start", "grounding_augment", "grounding_pooling"),
}


@dataclass(frozen=True)
class Settings:
    """Where the data and the store are, and how every stage runs (README "Commands" documents each)."""

    data_root: str  # DATA/<car_model>/<video>
    store_root: str  # the artifact store (any path all workers share)
    features: str = "xfeat"  # local features L: sift, xfeat, aliked, disk
    max_keypoints: int = 2048  # keypoints per frame
    # cross-video 2D matches: another backend than the SfM features, extracted for the retrieved frames and tied to
    # the model through its tracks (pipeline.alignment.alignment_features; SIFT's scale invariance connects videos
    # filmed at different zoom), or '' for the SfM features themselves (the paper's single L)
    alignment_features: str = "sift"
    matcher: str = "mnn"  # in-video matcher: mnn (the paper's) or lightglue
    # cross-video matcher: mnn (the paper's) or lightglue (needs LightGlue weights for the cross-video features:
    # xfeat, aliked, disk; not sift)
    alignment_matcher: str = "mnn"
    # RANSAC's inlier test of a video pair's Sim(3): 3d (the paper's 3D distance), reprojection (pixels), or
    # 3d-then-reprojection (the 3D test, and the reprojection test where it finds no edge: verification.fit_edge)
    edge_inliers: str = AlignmentConfig.inlier_metric
    video_pairing: str = "sequential"  # in-video frame pairs: sequential (+ retrieval loop closures) or exhaustive
    pair_window: int = 5  # sequential: each frame is matched with its next pair_window frames ...
    pair_retrieval: int = 3  # ... and with its pair_retrieval most similar frames further away (global descriptor)
    mapper: str = "incremental"  # per-video SfM: incremental (COLMAP's, the paper's) or global (GLOMAP)
    ba_schedule: str = "video"  # incremental mapping's bundle adjustments: video or colmap (COLMAP's defaults)
    # a video whose model keeps too few frames is reconstructed again from these features, the model keeping more
    # frames kept (pipeline.reconstruction.fallback); '' none. Off where cross-video matching uses the SfM features
    fallback_features: str = FallbackConfig.features
    num_frames: int = FrameSamplingConfig.num_frames  # frames sampled per video
    sampling: str = FrameSamplingConfig.strategy  # random (the paper's), uniform, sharpness
    max_long_side: int = FrameSamplingConfig.max_long_side  # stored frames are resized to this long side
    seed: int = 0  # frame sampling and SfM seed
    global_descriptor: str = "gem_xfeat"  # retrieval descriptor D
    dense_flow: str = "pixelmap"  # dense flow G: pixelmap, xfeat_star, homography, none
    match_mode: str = AlignmentConfig.match_mode  # cross-video 2D matches: combined, local, flow, verified
    num_frame_pairs: int = AlignmentConfig.num_frame_pairs  # N_M frame pairs per video pair
    # a video pair whose N_M frame pairs give no accepted Sim(3) gets a second, verified retrieval pass
    second_chance: bool = AlignmentConfig.second_chance
    # matched keypoints without a 3D track are triangulated in neighbouring frames of their own video
    triangulate_untracked: bool = AlignmentConfig.triangulate_untracked
    # the merged model bundle-adjusted once with the accepted edges' confirmed matches as cross-video tracks
    # (pipeline.alignment.joint_refinement); off: the per-video models placed by their Sim(3)s only (the paper's)
    refine_merged: bool = True
    # video pairs aligned per car: 0 every pair (the paper's), k each video with its k most similar videos
    # (pipeline.alignment.pair_budget); which pairs exist, never what one pair's artifacts hold
    pair_budget: int = 0
    grounding_backends: tuple[str, ...] = SUPERVISION_BACKENDS  # supervision backends trained, one model each
    grounding_epochs: int = TrainConfig.epochs
    freeze_encoder: bool = TrainConfig.freeze_encoder  # train only the per-car heads
    # fraction of each car model's narration texts held out of training for the model's `held_out` check
    grounding_holdout: float = TrainConfig.holdout
    # > 0: the grounding model starts from the store's previous one and trains this many epochs (0: from scratch)
    grounding_warm_start: int = TrainConfig.warm_start_epochs
    # probability that a training text is perturbed in a batch (pipeline.grounding.augment); 0: none
    grounding_augment: float = TrainConfig.augment
    grounding_pooling: str = TrainConfig.pooling  # the text encoder's pooling for grounding: cls or mean
    workers: int = min(os.cpu_count() or 1, 8)  # partitions `howto3d run` runs at once; the executor's steps
    max_concurrent_runs: int = 2  # runs the Dagster daemon starts at once (UI and sensor runs are queued)
    executor: str = "local"  # where a run's steps execute: local (worker processes here) or dask
    dask_scheduler: str = ""  # executor dask: the scheduler's address (tcp://HOST:PORT); '' starts a local cluster
    subtitle_language: str = DEFAULT_LANGUAGE  # preferred subtitle language: <video>.<lang>.srt|vtt (yt-dlp)
    dagster_storage: str = "sqlite"  # the Dagster instance's runs and events: sqlite (in the store) or postgres

    def __post_init__(self) -> None:
        object.__setattr__(self, "grounding_backends", tuple(self.grounding_backends))
        _choice("features", self.features, available_backends())
        if self.alignment_features:
            _choice("alignment_features", self.alignment_features, available_backends())
        _choice("matcher", self.matcher, available_matchers())
        _choice("alignment_matcher", self.alignment_matcher, available_matchers())
        _choice("edge_inliers", self.edge_inliers, INLIER_METRICS)
        _choice("video_pairing", self.video_pairing, PAIRINGS)
        _choice("mapper", self.mapper, MAPPERS)
        _choice("ba_schedule", self.ba_schedule, list(BA_SCHEDULES))
        if self.fallback_features:
            _choice("fallback_features", self.fallback_features, available_backends())
        _choice("sampling", self.sampling, SAMPLING_STRATEGIES)
        _choice("global_descriptor", self.global_descriptor, available_global_descriptors())
        _choice("dense_flow", self.dense_flow, available_dense_flows())
        _choice("match_mode", self.match_mode, MATCH_MODES)
        for backend in self.grounding_backends:
            _choice("grounding_backends", backend, SUPERVISION_BACKENDS)
        _choice("executor", self.executor, EXECUTORS)
        _choice("dagster_storage", self.dagster_storage, DAGSTER_STORAGES)
        if not LANGUAGE_CODE.match(self.subtitle_language):
            raise ValueError(f"subtitle_language: {self.subtitle_language!r} is not a language code like en or pt-BR")
        if self.dask_scheduler and "://" not in self.dask_scheduler:
            raise ValueError(f"dask_scheduler: {self.dask_scheduler!r} is not an address like tcp://HOST:PORT")
        _at_least("num_frames", self.num_frames, 2)
        _choice("grounding_pooling", self.grounding_pooling, POOLINGS)
        if not 0 <= self.grounding_augment <= 1:
            raise ValueError(f"grounding_augment: {self.grounding_augment} is not a probability between 0 and 1")
        if not 0 <= self.grounding_holdout <= 0.5:
            raise ValueError(f"grounding_holdout: {self.grounding_holdout} is not a fraction between 0 and 0.5")
        _at_least("pair_retrieval", self.pair_retrieval, 0)
        _at_least("pair_budget", self.pair_budget, 0)
        _at_least("grounding_warm_start", self.grounding_warm_start, 0)
        for name in ("max_keypoints", "num_frame_pairs", "pair_window", "grounding_epochs", "workers",
                     "max_concurrent_runs"):
            _at_least(name, getattr(self, name), 1)
        _at_least("max_long_side", self.max_long_side, 32)  # XFeat's grid; every detector needs a few cells

    def tag(self, asset: str) -> str:
        """What ``asset`` depends on among these settings: '' at the defaults (stores made before settings
        were stamped stay current), else ``s`` and 8 hex digits of a hash of the values."""
        return settings_tag({n: getattr(self, n) for n in ARTIFACT_FIELDS.get(asset, ())},
                            {n: getattr(DEFAULTS, n) for n in ARTIFACT_FIELDS.get(asset, ())})

    def changes(self, before: Settings) -> list[str]:
        """``field: old -> new`` for every artifact-relevant field that differs from ``before``."""
        relevant = sorted({n for fs in ARTIFACT_FIELDS.values() for n in fs})
        return [f"{n}: {_show(getattr(before, n))} -> {_show(getattr(self, n))}" for n in relevant
                if getattr(before, n) != getattr(self, n)]

    def to_toml(self) -> str:
        """The settings as TOML (``store_root`` is implied by where the file lies)."""
        lines = ["# howto3d: the settings this store was built with (howto3d run records them; edit with care:",
                 "# a changed value re-materialises what depends on it on the next run)"]
        for key, value in asdict(self).items():
            if key != "store_root":
                lines.append(f"{key} = {_toml_value(value)}")
        return "\n".join(lines) + "\n"

    @staticmethod
    def from_env(environ: Mapping[str, str] | None = None) -> Settings:
        """The settings of the store ``HOWTO3D_STORE`` names (default ``store``): its recorded ones under
        ``HOWTO3D_<FIELD>`` variables (``HOWTO3D_DATA`` for the data root, default ``data``). For
        ``dagster dev -w workspace.yaml``: the UI, the sensor and the schedules use what the CLI recorded."""
        env = os.environ if environ is None else environ
        return resolve_settings(env.get("HOWTO3D_STORE", "store"), environ=env, data_default="data")


def settings_tag(values: Mapping[str, object], defaults: Mapping[str, object]) -> str:
    """'' when every value equals its default, else ``s`` and 8 hex digits of a hash of the values."""
    if dict(values) == dict(defaults):
        return ""
    return "s" + hashlib.sha1(json.dumps(dict(values), sort_keys=True, default=list).encode()).hexdigest()[:8]


def recorded_settings(store_root: str | Path) -> dict[str, Any]:
    """The values ``STORE/howto3d.toml`` records (empty for a new store); a clear error if it is unreadable."""
    path = Path(store_root) / SETTINGS_FILE
    if not path.is_file():
        return {}
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from exc
    known = {f.name for f in fields(Settings)} - {"store_root"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"{path}: unknown setting(s) {', '.join(unknown)}; valid: {', '.join(sorted(known))}")
    return raw


def resolve_settings(store_root: str | Path, overrides: Mapping[str, Any] | None = None,
                     environ: Mapping[str, str] | None = None, data_default: str | None = None,
                     preset: str | None = None) -> Settings:
    """Defaults < ``STORE/howto3d.toml`` < ``HOWTO3D_*`` variables < the values of ``preset`` (else of the
    ``HOWTO3D_PRESET`` variable; :data:`PRESETS`) < ``overrides`` (values that are None are not given);
    ``data_default`` is the data root when none of them names one. Raises ``ValueError`` naming a bad value and
    the valid ones."""
    env = os.environ if environ is None else environ
    values: dict[str, Any] = recorded_settings(store_root)
    if env.get("HOWTO3D_DATA"):
        values["data_root"] = env["HOWTO3D_DATA"]
    for f in fields(Settings):
        raw = env.get(f"HOWTO3D_{f.name.upper()}")
        if raw is not None and f.name not in ("data_root", "store_root"):
            values[f.name] = _parse(raw, getattr(DEFAULTS, f.name))
    values.update(preset_values(preset or env.get("HOWTO3D_PRESET") or ""))
    values.update({k: v for k, v in (overrides or {}).items() if v is not None})
    values["store_root"] = str(store_root)
    if "data_root" not in values and data_default is not None:
        values["data_root"] = data_default
    if "data_root" not in values:
        raise ValueError(f"no data root: pass --data (the store {store_root} records none yet)")
    return Settings(**values)


def record_settings(settings: Settings) -> None:
    """Write ``STORE/howto3d.toml`` atomically (creating the store folder)."""
    write_atomic_bytes(Path(settings.store_root) / SETTINGS_FILE, settings.to_toml().encode())


def stored_settings(store_root: str | Path) -> Settings | None:
    """The settings the store was last built with, or None for a store without a record."""
    raw = recorded_settings(store_root)
    return replace(DEFAULTS, **raw, store_root=str(store_root)) if raw else None


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return str(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))  # a TOML basic string is a JSON string for these values


def _show(value: object) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _parse(raw: str, default: object) -> object:
    if isinstance(default, bool):
        return raw.strip().lower() in ("1", "true", "yes", "on")
    if isinstance(default, int):
        return int(raw)
    if isinstance(default, tuple):
        return tuple(p for p in raw.replace(",", " ").split() if p)
    return raw


def _choice(name: str, value: str, valid: tuple[str, ...] | list[str]) -> None:
    if value not in valid:
        raise ValueError(f"{name}: unknown value {value!r}; valid: {', '.join(valid)}")


def _at_least(name: str, value: int, low: int) -> None:
    if value < low:
        raise ValueError(f"{name}: {value} is too small; must be at least {low}")


DEFAULTS = Settings(data_root="data", store_root="store")  # the default of every field, for stamps and diffs

# Named sets of settings, ``howto3d run --preset NAME``: each sets its fields over what the store records, and a
# flag given beside it still wins. ``fast`` trades some camera accuracy for time on one video's chain (frames
# shrunk to 640 pixels, half the keypoints, fewer in-video pairs; about 0.7x the time of a lone video, and the
# short fox splits 2-3x less accurate: docs/benchmarks.md, "Session 30"); ``accurate`` sets the same fields back
# to the defaults.
_FAST = {"max_long_side": 640, "max_keypoints": 1024, "pair_window": 3, "pair_retrieval": 2}
PRESETS: dict[str, dict[str, Any]] = {"accurate": {name: getattr(DEFAULTS, name) for name in _FAST},
                                      "fast": _FAST}


def preset_values(name: str) -> dict[str, Any]:
    """The settings the preset ``name`` sets ({} for ''); ``ValueError`` for an unknown name."""
    if not name:
        return {}
    if name not in PRESETS:
        raise ValueError(f"preset: unknown value {name!r}; valid: {', '.join(PRESETS)}")
    return dict(PRESETS[name])
