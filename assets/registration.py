"""Registration of the data root's videos as partitions, and what each one still needs.

One function plans for all three callers — the new-video sensor, the re-scan schedule and
``howto3d run`` — so they always agree: a video gets a ``<car>/<video>`` partition (and its car a
``<car>`` partition); its reconstruction chain is (re)requested when ``sfm_model`` has no
materialisation for the video file's current fingerprint, its narration when
``narration`` has none for the subtitle file's fingerprint. Unchanged videos are left
alone, so adding a video runs only that video (and the per-car assets that depend on it).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np
from dagster import (
    AssetKey,
    AssetMaterialization,
    AssetRecordsFilter,
    DagsterEventType,
    DagsterInstance,
    EventLogRecord,
)

from pipeline.alignment.pair_budget import budgeted_pairs
from pipeline.common.data_root import VideoSource
from pipeline.common.store import (
    ALIGNMENT_FEATURES,
    ALIGNMENT_GRAPH,
    FEATURE_MATCHES,
    FRAMES,
    GLOBAL_DESCRIPTORS,
    GROUNDING_DATA,
    LOCAL_FEATURES,
    MATCHES_3D,
    MERGED_MODEL,
    NARRATION,
    SFM_MODEL,
    SIMILARITY_EDGE,
    TRAINING_POINTS,
    Store,
    pair_key,
)
from pipeline.settings import settings_tag
from resources.models import SIDE_LANE

from .partitions import (
    CAR_JOB,
    CARS,
    GROUNDING_JOB,
    GROUNDING_KEY,
    PAIR_JOB,
    PAIRS,
    PHRASE_JOB,
    PHRASE_KEY,
    VIDEO_JOB,
    VIDEOS,
    partition_key,
    split_partition,
)
from .versions import VERSIONS

RECONSTRUCTION_CHAIN = (FRAMES, LOCAL_FEATURES, GLOBAL_DESCRIPTORS, FEATURE_MATCHES, SFM_MODEL)
PAIR_CHAIN = (MATCHES_3D, SIMILARITY_EDGE)
GROUNDING_CHAIN = (TRAINING_POINTS,)
FINGERPRINT = "source_fingerprint"
Tags = Mapping[str, str]  # asset name -> the tag of the settings it depends on ('' at the defaults)
NO_TAGS: Tags = {}
# The versions at which the chain's stamps were first recorded: while every step is at them (and the settings
# at their defaults) a model's stamp is the short ``r<version>-<video fingerprint>`` older stores carry.
STAMP_BASELINE = {FRAMES: "1", LOCAL_FEATURES: "1", FEATURE_MATCHES: "1", GLOBAL_DESCRIPTORS: "1",
                  ALIGNMENT_FEATURES: "1"}
CHAIN_STEPS = (FRAMES, LOCAL_FEATURES, FEATURE_MATCHES)  # the per-video steps before sfm_model, in order
# A video's assets that only the pairs read: a run with a worker to spare materialises them in a second process,
# beside the rest of its chain (side_lanes, howto3d.runner)
SIDE_ASSETS = (ALIGNMENT_FEATURES,)


@dataclass(frozen=True)
class PlannedRun:
    car_key: str
    video_key: str
    label: str
    asset_names: tuple[str, ...]
    reason: str
    run_key: str
    kind: str = "video"  # "video": video_key is a video key; "pair": an ``a~b`` pair key
    lane: str = ""  # SIDE_LANE: a part of a video's run materialised beside the rest of it (side_lanes)

    def asset_keys(self) -> list[AssetKey]:
        return [AssetKey(name) for name in self.asset_names]

    @property
    def job_name(self) -> str:
        return VIDEO_JOB if self.kind == "video" else PAIR_JOB

    @property
    def partition_key(self) -> str:
        return partition_key(self.car_key, self.video_key)


def side_lanes(run: PlannedRun) -> tuple[PlannedRun | None, PlannedRun, PlannedRun] | None:
    """A video's run as its frames (None when they are up to date), the :data:`SIDE_ASSETS` that read only the
    frames, and the rest of its chain, to run as: the frames, then the other two at once; None where the run has
    no side assets or nothing beside them."""
    side = tuple(name for name in run.asset_names if name in SIDE_ASSETS)
    rest = tuple(name for name in run.asset_names if name not in side and name != FRAMES)
    if run.kind != "video" or not side or not rest:
        return None
    frames = replace(run, asset_names=(FRAMES,)) if FRAMES in run.asset_names else None
    return frames, replace(run, asset_names=side, lane=SIDE_LANE), replace(run, asset_names=rest)


@dataclass
class RegistrationPlan:
    new_partitions: dict[str, list[str]] = field(default_factory=dict)  # partitions def name -> keys
    runs: list[PlannedRun] = field(default_factory=list)
    # partitions to delete: pairs left out by a pair budget whose edges are out of date
    removed_partitions: dict[str, list[str]] = field(default_factory=dict)

    def merged(self, other: RegistrationPlan) -> RegistrationPlan:
        new, removed = _union(self.new_partitions, other.new_partitions), _union(self.removed_partitions,
                                                                                 other.removed_partitions)
        return RegistrationPlan(new, self.runs + other.runs, removed)

    def apply_partitions(self, instance: DagsterInstance) -> None:
        for name, keys in self.new_partitions.items():
            instance.add_dynamic_partitions(name, keys)
        for name, keys in self.removed_partitions.items():
            for key in keys:
                instance.delete_dynamic_partition(name, key)


def _union(first: dict[str, list[str]], second: dict[str, list[str]]) -> dict[str, list[str]]:
    both = {k: list(v) for k, v in first.items()}
    for k, v in second.items():
        both.setdefault(k, []).extend(v)
    return both


RECORDS_PER_QUERY = 500


def latest_records(instance: DagsterInstance, key: AssetKey) -> list[EventLogRecord]:
    """The latest materialisation record of every partition of ``key`` (of ``key`` itself when unpartitioned), in
    a few queries for the whole catalogue: the latest storage id of each partition, then those records in
    batches, instead of one query per partition."""
    ids = sorted(instance.get_latest_storage_id_by_partition(key, DagsterEventType.ASSET_MATERIALIZATION).values())
    if not ids:
        return list(instance.fetch_materializations(AssetRecordsFilter(asset_key=key), limit=1).records)
    return [record for i in range(0, len(ids), RECORDS_PER_QUERY)
            for record in instance.fetch_materializations(AssetRecordsFilter(
                asset_key=key, storage_ids=ids[i:i + RECORDS_PER_QUERY]), limit=RECORDS_PER_QUERY).records]


class RecordedStamps:
    """The stamp (``FINGERPRINT`` metadata) of the latest materialisation of each asset partition, read with
    ``latest_records`` once per asset: a sensor tick over thousands of videos stays a few seconds. One plan's
    snapshot: make a new one to see later materialisations."""

    def __init__(self, instance: DagsterInstance) -> None:
        self.instance = instance
        self._by_asset: dict[str, dict[str, str | None]] = {}

    def get(self, name: str, car: str, key: str) -> str | None:
        """The stamp of asset ``name`` at partition ``<car>/<key>``; None when never materialised."""
        if name not in self._by_asset:
            self._by_asset[name] = recorded_stamps(self.instance, name)
        return self._by_asset[name].get(partition_key(car, key))


def recorded_stamps(instance: DagsterInstance, name: str) -> dict[str, str | None]:
    """Partition -> the stamp of the latest materialisation of asset ``name`` (None where it recorded none)."""
    return {r.asset_materialization.partition: _stamp(r.asset_materialization)
            for r in latest_records(instance, AssetKey(name))
            if r.asset_materialization is not None and r.asset_materialization.partition}


def _stamp(materialization: AssetMaterialization) -> str | None:
    value = materialization.metadata.get(FINGERPRINT)
    return None if value is None else str(value.value)


def _needs(records: RecordedStamps, video: VideoSource, tags: Tags,
           paired: bool = True) -> tuple[tuple[str, ...], str]:
    """The video's assets to (re)materialise and why. When the model is stale, the chain restarts at its first
    step whose stamp differs (a new matcher re-matches and re-maps, but keeps the frames and the features).
    The cross-video features only where the video is ``paired`` (its car has another video): only the pairs
    read them, so a car's only video gets them when a second one arrives."""

    def recorded(name: str) -> str | None:
        return records.get(name, video.car_key, video.video_key)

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
    if paired and (FRAMES in names or recorded(ALIGNMENT_FEATURES) != alignment_features_stamp(video, tags)):
        names += (ALIGNMENT_FEATURES,)
        if FRAMES not in names:
            reasons.append("cross-video features out of date or missing")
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
    # the matched pairs include retrieved loop closures: the descriptors' settings reach the matches too
    retrieval = _chain_tag(tags, (GLOBAL_DESCRIPTORS,), "")
    return frames, features, f"k{VERSIONS[FEATURE_MATCHES]}{tags.get(FEATURE_MATCHES, '')}{retrieval}-{features}"


def _chain_tag(tags: Tags, upstream: tuple[str, ...], own: str) -> str:
    """'' while the upstream steps are at their baseline versions and every settings tag is empty."""
    values = {n: VERSIONS[n] + tags.get(n, "") for n in upstream} | {own: tags.get(own, "")}
    return settings_tag(values, {n: STAMP_BASELINE[n] for n in upstream} | {own: ""})


def model_fingerprint(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a video's model was computed from: the video file, the model step's version and, folded into one
    tag, the versions and settings of the steps before it (recorded on ``sfm_model``; pairs and training
    points build on it)."""
    chain = _chain_tag(tags, (*CHAIN_STEPS, GLOBAL_DESCRIPTORS), SFM_MODEL)
    return f"r{VERSIONS[SFM_MODEL]}{chain}-{video.fingerprint('video')}"


def descriptors_stamp(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a video's global descriptors were computed from (its frames and the descriptor backend)."""
    tag = _chain_tag(tags, (FRAMES, GLOBAL_DESCRIPTORS), "")
    return video.fingerprint("video") if not tag else f"g{tag}-{video.fingerprint('video')}"


def _alignment_features_tag(tags: Tags) -> str:
    """The ``alignment_features`` step's version and settings tag. Cross-video features at other than the default
    settings may be a local-features preset (``--alignment-features xfeat``), so they carry its version too."""
    own = tags.get(ALIGNMENT_FEATURES, "")
    preset = VERSIONS[LOCAL_FEATURES]
    suffix = f"l{preset}" if own and preset != STAMP_BASELINE[LOCAL_FEATURES] else ""
    return f"a{VERSIONS[ALIGNMENT_FEATURES]}{own}{suffix}"


def alignment_features_stamp(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a video's cross-video features were computed from (its frames and the alignment features' backend)."""
    return f"{_alignment_features_tag(tags)}-{chain_stamps(video, tags)[0]}"


def narration_fingerprint(video: VideoSource) -> str:
    return f"n{VERSIONS[NARRATION]}-{video.fingerprint('narration')}"


def training_fingerprint(video: VideoSource, tags: Tags = NO_TAGS) -> str:
    """Grounding training points depend on the video (its model) and on its narration."""
    return f"t{VERSIONS[TRAINING_POINTS]}-{model_fingerprint(video, tags)}-{narration_fingerprint(video)}"


def _add_new(plan: RegistrationPlan, existing: dict[str, set[str]], instance: DagsterInstance, name: str,
             key: str) -> None:
    """Request partition ``key`` of the dynamic partitions definition ``name`` unless it exists."""
    known = _known(existing, instance, name)
    if key not in known:
        plan.new_partitions.setdefault(name, []).append(key)
        known.add(key)


def _drop_existing(plan: RegistrationPlan, existing: dict[str, set[str]], instance: DagsterInstance, name: str,
                   key: str) -> None:
    """Remove partition ``key`` of the dynamic partitions definition ``name`` if it exists."""
    known = _known(existing, instance, name)
    if key in known:
        plan.removed_partitions.setdefault(name, []).append(key)
        known.discard(key)


def _known(existing: dict[str, set[str]], instance: DagsterInstance, name: str) -> set[str]:
    """The partitions of ``name`` as this plan has them so far (read from the instance once per plan)."""
    if name not in existing:
        existing[name] = set(instance.get_dynamic_partitions(name))
    return existing[name]


def plan_registration(instance: DagsterInstance, videos: Iterable[VideoSource],
                      tags: Tags = NO_TAGS, stamps: RecordedStamps | None = None) -> RegistrationPlan:
    """Partitions to add and runs to request so every video in ``videos`` is up to date under the settings
    whose ``tags`` are given (``resources.models.stamp_tags``); ``stamps`` when the caller has read them."""
    plan = RegistrationPlan()
    existing: dict[str, set[str]] = {}
    stamps = stamps or RecordedStamps(instance)
    videos = list(videos)
    paired = paired_cars(videos)
    for video in videos:
        _add_new(plan, existing, instance, CARS.name, video.car_key)
        _add_new(plan, existing, instance, VIDEOS.name, partition_key(video.car_key, video.video_key))
        assets, reason = _needs(stamps, video, tags, paired=video.car_key in paired)
        if assets:
            plan.runs.append(PlannedRun(video.car_key, video.video_key, video.label, assets, reason,
                                        run_key=f"{video.car_key}/{video.video_key}/{_run_stamp(video, assets, tags)}"))
    return plan


def paired_cars(videos: Iterable[VideoSource]) -> set[str]:
    """The car keys with more than one of ``videos``: theirs have pairs, which read their cross-video features."""
    return {car for car, count in Counter(video.car_key for video in videos).items() if count > 1}


def _run_stamp(video: VideoSource, assets: tuple[str, ...], tags: Tags) -> str:
    """A video run's target state: the model, narration, descriptor and cross-video feature stamps it records, the
    same whether or not the video is paired (a second video arriving while a car's only video is queued or running
    plans the same key, which the sensor does not request again); a run of the side assets alone (a car's first
    video's cross-video features once a second video arrives) is keyed by their own stamp."""
    if all(name in SIDE_ASSETS for name in assets):
        return alignment_features_stamp(video, tags)
    return (training_fingerprint(video, tags) + _chain_tag(tags, (FRAMES, GLOBAL_DESCRIPTORS), "")
            + f"-{_alignment_features_tag(tags)}")


def plan_pairs(instance: DagsterInstance, videos: Iterable[VideoSource], tags: Tags = NO_TAGS,
               stamps: RecordedStamps | None = None, budget: int = 0,
               descriptors: DescriptorLoader | None = None) -> RegistrationPlan:
    """Pair partitions and runs: a pair ``a~b`` of one car is (re)aligned once both videos have
    an up-to-date model and its edge was not computed from these two models (and these settings) yet.

    With a pair ``budget`` k > 0 (``descriptors`` then loads a video's global descriptors), only the pairs of
    :func:`~pipeline.alignment.pair_budget.budgeted_pairs` are aligned. A pair outside the budget whose edge is
    current stays (a valid edge, free), and so does one whose 3D matches are current (its edge is re-fitted,
    cheaply); one aligned before from other models loses its partition, so that no per-car asset reads a stale
    edge (a pair never aligned yet, perhaps queued by an earlier sensor tick, is left alone)."""
    plan = RegistrationPlan()
    by_car: dict[str, list[VideoSource]] = {}
    for video in videos:
        by_car.setdefault(video.car_key, []).append(video)
    existing: dict[str, set[str]] = {}
    stamps = stamps or RecordedStamps(instance)
    for car, car_videos in by_car.items():
        ready = [v for v in car_videos if stamps.get(SFM_MODEL, car, v.video_key) == model_fingerprint(v, tags)
                 and stamps.get(GLOBAL_DESCRIPTORS, car, v.video_key) == descriptors_stamp(v, tags)
                 and stamps.get(ALIGNMENT_FEATURES, car, v.video_key) == alignment_features_stamp(v, tags)]
        ready.sort(key=lambda v: v.video_key)
        wanted = _wanted_pairs(ready, budget, descriptors)
        for i, a in enumerate(ready):
            for b in ready[i + 1:]:
                key = pair_key(a.video_key, b.video_key)
                run = _pair_run(stamps, car, key, a, b, tags)
                if (a.video_key, b.video_key) in wanted or (run is not None and run.asset_names == (SIMILARITY_EDGE,)):
                    # in the budget; or outside it with current 3D matches, where re-fitting the edge is cheap
                    _add_new(plan, existing, instance, PAIRS.name, partition_key(car, key))
                    plan.runs += [run] if run is not None else []
                elif run is not None and stamps.get(SIMILARITY_EDGE, car, key) is not None:
                    # outside the budget, aligned before from other models: not re-aligned, and not read
                    _drop_existing(plan, existing, instance, PAIRS.name, partition_key(car, key))
    return plan


DescriptorLoader = Callable[[VideoSource], np.ndarray]  # a video's (N, D) global descriptors, from the store


def stored_descriptors(store_root: str) -> DescriptorLoader:
    """Reads a video's global descriptors from the store at ``store_root`` (for a pair budget's choice)."""
    store = Store(store_root)
    return lambda video: store.load(video.car_key, GLOBAL_DESCRIPTORS, video.video_key).descriptors


def _wanted_pairs(ready: list[VideoSource], budget: int,
                  descriptors: DescriptorLoader | None) -> set[tuple[str, str]]:
    """The ``(a, b)`` video keys (``a < b``) to align among ``ready``: every pair, or the budget's."""
    keys = [v.video_key for v in ready]
    if budget <= 0 or budget >= len(ready) - 1:
        return set(combinations(keys, 2))
    if descriptors is None:
        raise ValueError("a pair budget needs the videos' global descriptors (descriptors=...)")
    try:
        loaded = {v.video_key: descriptors(v) for v in ready}
    except FileNotFoundError:  # a descriptor artifact gone from the store: this car aligns every pair
        return set(combinations(keys, 2))
    return budgeted_pairs(loaded, budget)


def _pair_run(stamps: RecordedStamps, car: str, key: str, a: VideoSource, b: VideoSource,
              tags: Tags) -> PlannedRun | None:
    """The pair's run: both assets when the models or the matching changed, only the edge when just the
    similarity fit changed (a new acceptance rule re-fits every edge from the stored 3D-3D matches)."""
    edge_stamp = edge_fingerprint(a, b, tags)
    recorded_edge = stamps.get(SIMILARITY_EDGE, car, key)
    if recorded_edge == edge_stamp:
        return None
    if stamps.get(MATCHES_3D, car, key) == match_fingerprint(a, b, tags):
        names, reason = (SIMILARITY_EDGE,), "similarity fit changed"
    else:
        names, reason = PAIR_CHAIN, "new pair" if recorded_edge is None else "model or matching changed"
    return PlannedRun(car, key, f"{a.car_model}/{key}", names, reason, run_key=f"{car}/{key}/{edge_stamp}",
                      kind="pair")


def match_fingerprint(a: VideoSource, b: VideoSource, tags: Tags = NO_TAGS) -> str:
    """What a pair's 3D-3D matches were computed from (recorded on ``matches_3d``): the two models, the
    descriptors that retrieved the frame pairs and the matching settings."""
    tag = tags.get(MATCHES_3D, "") + _chain_tag(tags, (GLOBAL_DESCRIPTORS,), "") + \
        _chain_tag(tags, (ALIGNMENT_FEATURES,), "")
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
    """A run of a fan-in job: the car job at one car's partition, or the phrase / grounding job."""

    job: str
    label: str
    reason: str
    run_key: str
    stage: str = "grounding"  # the run's howto3d/stage tag: "car" for a car job
    partition_key: str | None = None  # the car, for a car job


def latest_ids(instance: DagsterInstance, name: str) -> dict[str, int]:
    """Storage id (which grows with time) of the latest materialisation of each partition of asset ``name``."""
    return dict(instance.get_latest_storage_id_by_partition(AssetKey(name), DagsterEventType.ASSET_MATERIALIZATION))


def _latest_id(instance: DagsterInstance, key: AssetKey) -> int | None:
    """Storage id of the latest materialisation of an unpartitioned asset; None if never."""
    result = instance.fetch_materializations(AssetRecordsFilter(asset_key=key), limit=1)
    return result.records[0].storage_id if result.records else None


def _newest_by_car(*latest: dict[str, int]) -> dict[str, int]:
    """The newest of ``<car>/<key>`` partitions' storage ids, per car."""
    newest: dict[str, int] = {}
    for ids in latest:
        for partition, storage_id in ids.items():
            car = split_partition(partition)[0]
            newest[car] = max(newest.get(car, 0), storage_id)
    return newest


def merged_fingerprint(tags: Tags) -> str:
    """The merged model's stamp: the asset's code version and the settings it depends on (``refine_merged``).
    Its inputs' changes reach the per-car assets through the storage ids (:func:`plan_fan_in`); this covers
    what the storage ids cannot see: a new refinement, or the setting changed with nothing else."""
    return f"c{VERSIONS[MERGED_MODEL]}{tags.get(MERGED_MODEL, '')}"


def stale_merged_models(instance: DagsterInstance, cars: Iterable[str], tags: Tags) -> list[str]:
    """The cars whose latest merged model carries another stamp than :func:`merged_fingerprint` (one made before
    the stamp existed carries none); cars without a merged model are not listed. A few queries in all."""
    recorded = recorded_stamps(instance, MERGED_MODEL)
    expected = merged_fingerprint(tags)
    return [car for car in cars if car in recorded and recorded[car] != expected]


def plan_fan_in(instance: DagsterInstance, cars: Iterable[str], tags: Tags = NO_TAGS) -> list[FanInRun]:
    """The fan-in runs a sensor should request once the per-video and pair runs are done, in dependency
    order one level at a time: phrase localisation when any video's training points are newer than it;
    then each car whose graph, report or grounding data is older than its newest video, pair or the phrase
    locations, or whose merged model carries another stamp (:func:`stale_merged_models`); then the grounding
    model when any car's grounding data is newer than it. The caller requests
    these only when no video or pair run is pending; the run key holds the newest input's storage id (ids
    grow with time), so an evaluation that sees the same inputs requests nothing new. A few queries for the
    whole catalogue, not per car."""
    points = latest_ids(instance, TRAINING_POINTS)
    newest_points = max(points.values(), default=0)
    phrase = _latest_id(instance, PHRASE_KEY)
    if newest_points and (phrase is None or phrase < newest_points):
        return [FanInRun(PHRASE_JOB, "phrase_mil", "training points changed", f"phrase/{newest_points}")]
    newest = _newest_by_car(latest_ids(instance, SFM_MODEL), latest_ids(instance, SIMILARITY_EDGE), points)
    graphs, data = latest_ids(instance, ALIGNMENT_GRAPH), latest_ids(instance, GROUNDING_DATA)
    runs = []
    stale = set(stale_merged_models(instance, cars, tags))
    for car in sorted(cars):
        inputs = max(newest.get(car, 0), phrase or 0)
        if inputs and any(outputs.get(car, 0) < inputs for outputs in (graphs, data)):
            runs.append(FanInRun(CAR_JOB, car, "videos or pairs changed", f"{car}/car/{inputs}", "car", car))
        elif car in stale:  # the run key names the stamp: a later change of setting asks again
            runs.append(FanInRun(CAR_JOB, car, "merged model of another version or refinement setting",
                                 f"{car}/car/{inputs}/{merged_fingerprint(tags)}", "car", car))
    if runs:
        return runs
    newest_data = max(data.values(), default=0)
    model = _latest_id(instance, GROUNDING_KEY)
    if newest_data and (model is None or model < newest_data):
        return [FanInRun(GROUNDING_JOB, "grounding", "grounding data changed", f"grounding/{newest_data}")]
    return []
