"""Registration of the data root's videos as partitions, and what each one still needs.

One function plans for all three callers — the new-video sensor, the re-scan schedule and
``howto3d run`` — so they always agree: a video gets a partition of its car's dynamic
partitions definition; its reconstruction chain is (re)requested when ``sfm_model`` has no
materialisation for the video file's current fingerprint, its narration when
``narration`` has none for the subtitle file's fingerprint. Unchanged videos are left
alone, so adding a video runs only that video (and the per-car assets that depend on it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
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
from pipeline.settings import settings_tag

from .partitions import pair_job_name, pair_partitions_name, video_job_name, video_partitions_name
from .versions import VERSIONS

RECONSTRUCTION_CHAIN = (FRAMES, LOCAL_FEATURES, FEATURE_MATCHES, SFM_MODEL, GLOBAL_DESCRIPTORS)
PAIR_CHAIN = (MATCHES_3D, SIMILARITY_EDGE)
GROUNDING_CHAIN = (TRAINING_POINTS,)
FINGERPRINT = "source_fingerprint"
Tags = Mapping[str, str]  # asset name -> the tag of the settings it depends on ('' at the defaults)
NO_TAGS: Tags = {}
# The versions at which the chain's stamps were first recorded: while every step is at them (and the settings
# at their defaults) a model's stamp is the short ``r<version>-<video fingerprint>`` older stores carry.
STAMP_BASELINE = {FRAMES: "1", LOCAL_FEATURES: "1", FEATURE_MATCHES: "1", GLOBAL_DESCRIPTORS: "1"}
CHAIN_STEPS = (FRAMES, LOCAL_FEATURES, FEATURE_MATCHES)  # the per-video steps before sfm_model, in order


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

    @property
    def job_name(self) -> str:
        return video_job_name(self.car_key) if self.kind == "video" else pair_job_name(self.car_key)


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


def _needs(instance: DagsterInstance, video: VideoSource, tags: Tags) -> tuple[tuple[str, ...], str]:
    """The video's assets to (re)materialise and why. When the model is stale, the chain restarts at its first
    step whose stamp differs (a new matcher re-matches and re-maps, but keeps the frames and the features)."""
    seen: dict[str, str | None] = {}

    def recorded(name: str) -> str | None:  # each asset's latest stamp, read from the instance once
        if name not in seen:
            seen[name] = latest_fingerprint(instance, AssetKey([video.car_key, name]), video.video_key)
        return seen[name]

    names: tuple[str, ...] = ()
    reasons = []
    model = recorded(SFM_MODEL)
    if model != model_fingerprint(video, tags):
        stamps = dict(zip(CHAIN_STEPS, chain_stamps(video, tags), strict=True))
        first = next((i for i, n in enumerate(CHAIN_STEPS) if recorded(n) != stamps[n]), len(CHAIN_STEPS))
        names = (*CHAIN_STEPS[first:], SFM_MODEL)
        if model is None and first == 0 and recorded(FRAMES) is None:
            reasons.append("new video")
        else:
            reasons.append(f"{names[0]} out of date or missing (video, settings or step changed, or a run stopped)")
    if FRAMES in names or recorded(GLOBAL_DESCRIPTORS) != descriptors_stamp(video, tags):
        names += (GLOBAL_DESCRIPTORS,)
        if FRAMES not in names:
            reasons.append("global descriptors out of date")
    if recorded(NARRATION) != narration_fingerprint(video):
        names = (NARRATION, *names)
        reasons.append("narration new or changed")
    if SFM_MODEL in names or NARRATION in names:  # training points build on the model and the narration
        names += GROUNDING_CHAIN
    elif recorded(TRAINING_POINTS) != training_fingerprint(video, tags):
        names = GROUNDING_CHAIN  # e.g. a store made before text grounding existed
        reasons.append("training points missing")
    return names, ", ".join(reasons)


def chain_stamps(video: VideoSource, tags: Tags = NO_TAGS) -> tuple[str, str, str]:
    """Stamps of frames, local features and in-video matches: each step's version and settings tag on top
    of its input's stamp (recorded on those assets; they tell which step a stale model restarts at)."""
    frames = f"f{VERSIONS[FRAMES]}{tags.get(FRAMES, '')}-{video.fingerprint('video')}"
    features = f"l{VERSIONS[LOCAL_FEATURES]}{tags.get(LOCAL_FEATURES, '')}-{frames}"
    return frames, features, f"k{VERSIONS[FEATURE_MATCHES]}{tags.get(FEATURE_MATCHES, '')}-{features}"


def _chain_tag(tags: Tags, upstream: tuple[str, ...], own: str) -> str:
    """'' while the upstream steps are at their baseline versions and every settings tag is empty."""
    values = {n: VERSIONS[n] + tags.get(n, "") for n in upstream} | {own: tags.get(own, "")}
    return settings_tag(values, {n: STAMP_BASELINE[n] for n in upstream} | {own: ""})


def model_fingerprint(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a video's model was computed from: the video file, the model step's version and, folded into one
    tag, the versions and settings of the steps before it (recorded on ``sfm_model``; pairs and training
    points build on it)."""
    return f"r{VERSIONS[SFM_MODEL]}{_chain_tag(tags, CHAIN_STEPS, SFM_MODEL)}-{video.fingerprint('video')}"


def descriptors_stamp(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a video's global descriptors were computed from (its frames and the descriptor backend)."""
    tag = _chain_tag(tags, (FRAMES, GLOBAL_DESCRIPTORS), "")
    return video.fingerprint("video") if not tag else f"g{tag}-{video.fingerprint('video')}"


def narration_fingerprint(video: VideoSource) -> str:
    return f"n{VERSIONS[NARRATION]}-{video.fingerprint('narration')}"


def training_fingerprint(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """Grounding training points depend on the video (its model) and on its narration."""
    return f"t{VERSIONS[TRAINING_POINTS]}-{model_fingerprint(video, tags)}-{narration_fingerprint(video)}"


def plan_registration(instance: DagsterInstance, videos: Iterable[VideoSource],
                      known_cars: set[str] | None = None, tags: Tags = NO_TAGS) -> RegistrationPlan:
    """Partitions to add and runs to request so every video in ``videos`` is up to date under the settings
    whose ``tags`` are given (``resources.models.stamp_tags``).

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
        assets, reason = _needs(instance, video, tags)
        if assets:
            # the run's target state: the model, narration and descriptor stamps it will record
            stamp = training_fingerprint(video, tags) + _chain_tag(tags, (FRAMES, GLOBAL_DESCRIPTORS), "")
            plan.runs.append(PlannedRun(video.car_key, video.video_key, video.label, assets, reason,
                                        run_key=f"{video.car_key}/{video.video_key}/{stamp}"))
    return plan


def plan_pairs(instance: DagsterInstance, videos: Iterable[VideoSource], known_cars: set[str] | None = None,
               tags: Tags = NO_TAGS) -> RegistrationPlan:
    """Pair partitions and runs: a pair ``a~b`` of one car is (re)aligned once both videos have
    an up-to-date model and its edge was not computed from these two models (and these settings) yet."""
    plan = RegistrationPlan()
    by_car: dict[str, list[VideoSource]] = {}
    for video in videos:
        if known_cars is None or video.car_key in known_cars:
            by_car.setdefault(video.car_key, []).append(video)
    for car, car_videos in by_car.items():
        ready = [v for v in car_videos if latest_fingerprint(
            instance, AssetKey([car, SFM_MODEL]), v.video_key) == model_fingerprint(v, tags)
            and latest_fingerprint(instance, AssetKey([car, GLOBAL_DESCRIPTORS]), v.video_key)
            == descriptors_stamp(v, tags)]
        name = pair_partitions_name(car)
        existing = set(instance.get_dynamic_partitions(name))
        ready.sort(key=lambda v: v.video_key)
        for i, a in enumerate(ready):
            for b in ready[i + 1:]:
                key = pair_key(a.video_key, b.video_key)
                if key not in existing:
                    plan.new_partitions.setdefault(name, []).append(key)
                run = _pair_run(instance, car, key, a, b, tags)
                if run is not None:
                    plan.runs.append(run)
    return plan


def _pair_run(instance: DagsterInstance, car: str, key: str, a: VideoSource, b: VideoSource,
              tags: Tags) -> PlannedRun | None:
    """The pair's run: both assets when the models or the matching changed, only the edge when just the
    similarity fit changed (a new acceptance rule re-fits every edge from the stored 3D-3D matches)."""
    edge_stamp = edge_fingerprint(a, b, tags)
    recorded_edge = latest_fingerprint(instance, AssetKey([car, SIMILARITY_EDGE]), key)
    if recorded_edge == edge_stamp:
        return None
    if latest_fingerprint(instance, AssetKey([car, MATCHES_3D]), key) == match_fingerprint(a, b, tags):
        names, reason = (SIMILARITY_EDGE,), "similarity fit changed"
    else:
        names, reason = PAIR_CHAIN, "new pair" if recorded_edge is None else "model or matching changed"
    return PlannedRun(car, key, f"{a.car_model}/{key}", names, reason, run_key=f"{car}/{key}/{edge_stamp}",
                      kind="pair")


def match_fingerprint(a: VideoSource, b: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a pair's 3D-3D matches were computed from (recorded on ``matches_3d``): the two models, the
    descriptors that retrieved the frame pairs and the matching settings."""
    tag = tags.get(MATCHES_3D, "") + _chain_tag(tags, (GLOBAL_DESCRIPTORS,), "")
    return f"m{VERSIONS[MATCHES_3D]}{tag}-{pair_fingerprint(a, b, tags)}"


def edge_fingerprint(a: VideoSource, b: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a pair's edge was computed from (recorded on ``similarity_edge``)."""
    return f"e{VERSIONS[SIMILARITY_EDGE]}{tags.get(SIMILARITY_EDGE, '')}-{match_fingerprint(a, b, tags)}"


def pair_fingerprint(a: VideoSource, b: VideoSource, tags: Tags = NO_TAGS) -> str:
    """The two videos' models a pair's artifacts are computed from."""
    first, second = sorted((a, b), key=lambda v: v.video_key)
    return f"{model_fingerprint(first, tags)}-{model_fingerprint(second, tags)}"


# --------------------------------------------------------------------------------------------------------------
# fan-in assets: per car model, and the shared phrase localisation / grounding model


@dataclass(frozen=True)
class FanInRun:
    """A run of an unpartitioned (fan-in) job: ``job`` is a car job or the phrase / grounding job."""

    job: str
    label: str
    reason: str
    run_key: str
    stage: str = "grounding"  # the run's howto3d/stage tag: "car" for a car job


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
            runs.append(FanInRun(car_job(car), car, "videos or pairs changed", f"{car}/car/{inputs:.6f}", "car"))
    if runs:
        return runs
    data = _newest(instance, [AssetKey([c, GROUNDING_DATA]) for c in cars])
    model = _latest_time(instance, grounding_key)
    if data and (model is None or model < data):
        return [FanInRun(grounding_job, "grounding", "grounding data changed", f"grounding/{data:.6f}")]
    return []
