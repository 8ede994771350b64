"""Registration of the data root's videos as partitions, and what each one still needs.

One function plans for all three callers — the new-video sensor, the re-scan schedule and
``howto3d run`` — so they always agree: a video gets a partition of its car's dynamic
partitions definition; its reconstruction chain is (re)requested when ``sfm_model`` has no
materialisation for the video file's current fingerprint, its narration when
``narration`` has none for the subtitle file's fingerprint. Unchanged videos are left
alone, so adding a video runs only that video (and the per-car assets that depend on it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from dagster import AssetKey, AssetRecordsFilter, DagsterInstance

from pipeline.common.data_root import VideoSource
from pipeline.common.store import (
    ALIGNMENT_GRAPH,
    FEATURE_MATCHES,
    FRAMES,
    GLOBAL_DESCRIPTORS,
    GROUNDING_DATA,
    LOCAL_FEATURES,
    MATCHES_3D,
    NARRATION,
    SFM_MODEL,
    SIMILARITY_EDGE,
    TRAINING_POINTS,
    pair_key,
)

from .partitions import pair_partitions_name, video_partitions_name
from .versions import VERSIONS

RECONSTRUCTION_CHAIN = (FRAMES, LOCAL_FEATURES, FEATURE_MATCHES, SFM_MODEL, GLOBAL_DESCRIPTORS)
PAIR_CHAIN = (MATCHES_3D, SIMILARITY_EDGE)
GROUNDING_CHAIN = (TRAINING_POINTS,)
FINGERPRINT = "source_fingerprint"


@dataclass(frozen=True)
class PlannedRun:
    car_key: str
    video_key: str
    label: str
    asset_names: tuple[str, ...]
    reason: str
    run_key: str
    kind: str = "video"  # "video": partition is a video key; "pair": an ``a~b`` pair key

    def asset_keys(self) -> list[AssetKey]:
        return [AssetKey([self.car_key, name]) for name in self.asset_names]


@dataclass
class RegistrationPlan:
    new_partitions: dict[str, list[str]] = field(default_factory=dict)  # partitions def name -> keys
    runs: list[PlannedRun] = field(default_factory=list)
    unknown_cars: list[str] = field(default_factory=list)  # car folders the loaded definitions lack

    def merged(self, other: RegistrationPlan) -> RegistrationPlan:
        new = {k: list(v) for k, v in self.new_partitions.items()}
        for k, v in other.new_partitions.items():
            new.setdefault(k, []).extend(v)
        return RegistrationPlan(new, self.runs + other.runs, sorted(set(self.unknown_cars + other.unknown_cars)))

    def apply_partitions(self, instance: DagsterInstance) -> None:
        for name, keys in self.new_partitions.items():
            instance.add_dynamic_partitions(name, keys)


def latest_fingerprint(instance: DagsterInstance, key: AssetKey, partition: str) -> str | None:
    """The source fingerprint recorded by the latest materialisation of ``key[partition]``."""
    result = instance.fetch_materializations(AssetRecordsFilter(asset_key=key, asset_partitions=[partition]),
                                             limit=1)
    if not result.records:
        return None
    meta = result.records[0].asset_materialization.metadata
    value = meta.get(FINGERPRINT)
    return None if value is None else str(value.value)


def _needs(instance: DagsterInstance, video: VideoSource) -> tuple[tuple[str, ...], str]:
    names: tuple[str, ...] = ()
    reasons = []
    recorded = latest_fingerprint(instance, AssetKey([video.car_key, SFM_MODEL]), video.video_key)
    if recorded != model_fingerprint(video):
        names += RECONSTRUCTION_CHAIN
        reasons.append("new video" if recorded is None else "video or model step changed")
    elif latest_fingerprint(instance, AssetKey([video.car_key, GLOBAL_DESCRIPTORS]),
                            video.video_key) != video.fingerprint("video"):
        names += (GLOBAL_DESCRIPTORS,)  # e.g. a store made before cross-video alignment existed
        reasons.append("global descriptors missing")
    recorded = latest_fingerprint(instance, AssetKey([video.car_key, NARRATION]), video.video_key)
    if recorded != narration_fingerprint(video):
        names = (NARRATION, *names)
        reasons.append("narration new or changed")
    if names:
        names += GROUNDING_CHAIN
    elif latest_fingerprint(instance, AssetKey([video.car_key, TRAINING_POINTS]),
                            video.video_key) != training_fingerprint(video):
        names = GROUNDING_CHAIN  # e.g. a store made before text grounding existed
        reasons.append("training points missing")
    return names, ", ".join(reasons)


def model_fingerprint(video: VideoSource) -> str:
    """What a video's model was computed from: the video file and the model step's version (recorded on
    ``sfm_model``; pairs and training points build on it)."""
    return f"r{VERSIONS[SFM_MODEL]}-{video.fingerprint('video')}"


def narration_fingerprint(video: VideoSource) -> str:
    return f"n{VERSIONS[NARRATION]}-{video.fingerprint('narration')}"


def training_fingerprint(video: VideoSource) -> str:
    """Grounding training points depend on the video (its model) and on its narration."""
    return f"t{VERSIONS[TRAINING_POINTS]}-{model_fingerprint(video)}-{narration_fingerprint(video)}"


def plan_registration(instance: DagsterInstance, videos: Iterable[VideoSource],
                      known_cars: set[str] | None = None) -> RegistrationPlan:
    """Partitions to add and runs to request so every video in ``videos`` is up to date.

    ``known_cars`` are the car keys the loaded definitions have assets for; videos of other
    cars are reported in ``unknown_cars`` (a new car model needs a code-location reload).
    """
    plan = RegistrationPlan()
    existing: dict[str, set[str]] = {}
    for video in videos:
        if known_cars is not None and video.car_key not in known_cars:
            if video.car_model not in plan.unknown_cars:
                plan.unknown_cars.append(video.car_model)
            continue
        name = video_partitions_name(video.car_key)
        if name not in existing:
            existing[name] = set(instance.get_dynamic_partitions(name))
        if video.video_key not in existing[name]:
            plan.new_partitions.setdefault(name, []).append(video.video_key)
            existing[name].add(video.video_key)
        assets, reason = _needs(instance, video)
        if assets:
            stamp = training_fingerprint(video)
            plan.runs.append(PlannedRun(video.car_key, video.video_key, video.label, assets, reason,
                                        run_key=f"{video.car_key}/{video.video_key}/{stamp}"))
    return plan


def plan_pairs(instance: DagsterInstance, videos: Iterable[VideoSource], known_cars: set[str] | None = None,
               match_tag: str = "", edge_tag: str = "") -> RegistrationPlan:
    """Pair partitions and runs: a pair ``a~b`` of one car is (re)aligned once both videos have
    an up-to-date model and its edge was not computed from these two models (and these alignment
    settings, ``match_tag`` / ``edge_tag`` from ``AlignmentSettings``) yet."""
    plan = RegistrationPlan()
    by_car: dict[str, list[VideoSource]] = {}
    for video in videos:
        if known_cars is None or video.car_key in known_cars:
            by_car.setdefault(video.car_key, []).append(video)
    for car, car_videos in by_car.items():
        ready = [v for v in car_videos if latest_fingerprint(
            instance, AssetKey([car, SFM_MODEL]), v.video_key) == model_fingerprint(v)]
        name = pair_partitions_name(car)
        existing = set(instance.get_dynamic_partitions(name))
        ready.sort(key=lambda v: v.video_key)
        for i, a in enumerate(ready):
            for b in ready[i + 1:]:
                key = pair_key(a.video_key, b.video_key)
                if key not in existing:
                    plan.new_partitions.setdefault(name, []).append(key)
                run = _pair_run(instance, car, key, a, b, match_tag, edge_tag)
                if run is not None:
                    plan.runs.append(run)
    return plan


def _pair_run(instance: DagsterInstance, car: str, key: str, a: VideoSource, b: VideoSource, match_tag: str,
              edge_tag: str) -> PlannedRun | None:
    """The pair's run: both assets when the models or the matching changed, only the edge when just the
    similarity fit changed (a new acceptance rule re-fits every edge from the stored 3D-3D matches)."""
    edge_stamp = edge_fingerprint(a, b, match_tag, edge_tag)
    recorded_edge = latest_fingerprint(instance, AssetKey([car, SIMILARITY_EDGE]), key)
    if recorded_edge == edge_stamp:
        return None
    if latest_fingerprint(instance, AssetKey([car, MATCHES_3D]), key) == match_fingerprint(a, b, match_tag):
        names, reason = (SIMILARITY_EDGE,), "similarity fit changed"
    else:
        names, reason = PAIR_CHAIN, "new pair" if recorded_edge is None else "model or matching changed"
    return PlannedRun(car, key, f"{a.car_model}/{key}", names, reason, run_key=f"{car}/{key}/{edge_stamp}",
                      kind="pair")


def match_fingerprint(a: VideoSource, b: VideoSource, match_tag: str = "") -> str:
    """What a pair's 3D-3D matches were computed from (recorded on ``matches_3d``)."""
    return f"m{VERSIONS[MATCHES_3D]}{match_tag}-{pair_fingerprint(a, b)}"


def edge_fingerprint(a: VideoSource, b: VideoSource, match_tag: str = "", edge_tag: str = "") -> str:
    """What a pair's edge was computed from (recorded on ``similarity_edge``)."""
    return f"e{VERSIONS[SIMILARITY_EDGE]}{edge_tag}-{match_fingerprint(a, b, match_tag)}"


def pair_fingerprint(a: VideoSource, b: VideoSource) -> str:
    """The two videos a pair's artifacts are computed from."""
    first, second = sorted((a, b), key=lambda v: v.video_key)
    return f"{model_fingerprint(first)}-{model_fingerprint(second)}"


# --------------------------------------------------------------------------------------------------------------
# fan-in assets: per car model, and the shared phrase localisation / grounding model


@dataclass(frozen=True)
class FanInRun:
    """A run of an unpartitioned (fan-in) job: ``job`` is a car job or the phrase / grounding job."""

    job: str
    label: str
    reason: str
    run_key: str


def _latest_time(instance: DagsterInstance, key: AssetKey) -> float | None:
    """Timestamp of the latest materialisation of ``key`` (any partition), None if never."""
    event = instance.get_latest_materialization_event(key)
    return None if event is None else float(event.timestamp)


def _newest(instance: DagsterInstance, keys: Iterable[AssetKey]) -> float:
    return max((t for k in keys if (t := _latest_time(instance, k)) is not None), default=0.0)


def plan_fan_in(instance: DagsterInstance, cars: Iterable[str], phrase_key: AssetKey, grounding_key: AssetKey,
                car_job: Callable[[str], str], phrase_job: str, grounding_job: str) -> list[FanInRun]:
    """The fan-in runs a sensor should request once the per-video and pair runs are done, in dependency
    order one level at a time: phrase localisation when any video's training points are newer than it;
    then each car whose graph, report or grounding data is older than its newest video, pair or the phrase
    locations; then the grounding model when any car's grounding data is newer than it. The caller requests
    these only when no video or pair run is pending; the run key holds the newest input's time, so an
    evaluation that sees the same inputs requests nothing new."""
    cars = sorted(cars)
    points = _newest(instance, [AssetKey([c, TRAINING_POINTS]) for c in cars])
    phrase = _latest_time(instance, phrase_key)
    if points and (phrase is None or phrase < points):
        return [FanInRun(phrase_job, "phrase_mil", "training points changed", f"phrase/{points:.6f}")]
    runs = []
    for car in cars:
        inputs = _newest(instance, [AssetKey([car, n]) for n in (SFM_MODEL, SIMILARITY_EDGE, TRAINING_POINTS)]
                         + [phrase_key])
        outputs = [_latest_time(instance, AssetKey([car, n])) for n in (ALIGNMENT_GRAPH, GROUNDING_DATA)]
        if inputs and any(t is None or t < inputs for t in outputs):
            runs.append(FanInRun(car_job(car), car, "videos or pairs changed", f"{car}/car/{inputs:.6f}"))
    if runs:
        return runs
    data = _newest(instance, [AssetKey([c, GROUNDING_DATA]) for c in cars])
    model = _latest_time(instance, grounding_key)
    if data and (model is None or model < data):
        return [FanInRun(grounding_job, "grounding", "grounding data changed", f"grounding/{data:.6f}")]
    return []
