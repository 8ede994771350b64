"""The new-video sensor and the re-scan schedule (both use assets.registration)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from dagster import (
    AddDynamicPartitionsRequest,
    DagsterInstance,
    DagsterRunStatus,
    DefaultSensorStatus,
    DeleteDynamicPartitionsRequest,
    JobDefinition,
    RunRequest,
    RunsFilter,
    ScheduleDefinition,
    ScheduleEvaluationContext,
    SensorDefinition,
    SensorEvaluationContext,
    SensorResult,
    SkipReason,
    schedule,
    sensor,
)

from pipeline.common.data_root import DEFAULT_LANGUAGE, car_models, scan_data_root

from .migrate import migrate_per_car_keys
from .partitions import STAGE_TAG
from .registration import (
    NO_TAGS,
    DescriptorLoader,
    PlannedRun,
    RecordedStamps,
    RegistrationPlan,
    Tags,
    plan_fan_in,
    plan_pairs,
    plan_registration,
)


def _run_requests(plan: RegistrationPlan) -> list[RunRequest]:
    return [
        RunRequest(
            run_key=run.run_key,
            job_name=run.job_name,
            partition_key=run.partition_key,
            asset_selection=run.asset_keys(),
            tags={"howto3d/video": run.label, "howto3d/reason": run.reason, STAGE_TAG: run.kind},
        )
        for run in plan.runs
    ]


def _pending(instance: DagsterInstance, run: PlannedRun) -> bool:
    """Still to come: not yet requested, or requested and not failed. A failed video (a corrupt file) must
    not hold back its car's graph and the grounding model forever; it reruns when its file changes."""
    failed = instance.get_runs(RunsFilter(tags={"dagster/run_key": run.run_key},
                                          statuses=[DagsterRunStatus.FAILURE, DagsterRunStatus.CANCELED]), limit=1)
    return not failed


def _plan(instance: DagsterInstance, data_root: str, tags: Tags, language: str, pair_budget: int,
          descriptors: DescriptorLoader | None) -> tuple[RegistrationPlan, list[str]]:
    """New/changed videos, plus the video pairs whose two models are both up to date; and the car models."""
    videos = scan_data_root(data_root, language=language)
    stamps = RecordedStamps(instance)  # one read of the recorded stamps serves both plans
    pairs = plan_pairs(instance, videos, tags=tags, stamps=stamps, budget=pair_budget, descriptors=descriptors)
    return plan_registration(instance, videos, tags=tags, stamps=stamps).merged(pairs), list(car_models(videos))


def build_new_video_sensor(data_root: str, jobs: Sequence[JobDefinition], tags: Tags = NO_TAGS,
                           minimum_interval_seconds: int = 60, language: str = DEFAULT_LANGUAGE,
                           pair_budget: int = 0, descriptors: DescriptorLoader | None = None) -> SensorDefinition:
    """Adds partitions for videos dropped into the data root and requests their runs (``tags``: the
    code location's settings tags, ``resources.models.stamp_tags``, the same the assets record; a
    ``pair_budget`` aligns each video with its most similar, chosen from the ``descriptors``)."""

    @sensor(name="new_video_sensor", jobs=list(jobs), minimum_interval_seconds=minimum_interval_seconds,
            default_status=DefaultSensorStatus.RUNNING,
            description="Registers new or changed videos of the data root and reconstructs them; once their "
                        "runs are done, re-derives the per-car assets and the shared grounding model.")
    def new_video_sensor(context: SensorEvaluationContext) -> SensorResult | SkipReason:
        migrate_per_car_keys(context.instance, context.log.info)  # a store made before the shared asset graph
        try:
            plan, cars = _plan(context.instance, data_root, tags, language, pair_budget, descriptors)
        except FileNotFoundError as exc:
            return SkipReason(str(exc))
        requests = _run_requests(plan)
        if not any(_pending(context.instance, run) for run in plan.runs):
            # Per-video and pair work is done (or failed for good): re-derive what fans in over it.
            requests += [RunRequest(run_key=r.run_key, job_name=r.job, partition_key=r.partition_key, tags={
                "howto3d/video": r.label, "howto3d/reason": r.reason, STAGE_TAG: r.stage})
                         for r in plan_fan_in(context.instance, cars, tags)]
        if not requests and not plan.new_partitions and not plan.removed_partitions:
            return SkipReason("no new or changed videos, and every per-car and grounding asset is current")
        return SensorResult(
            run_requests=requests,
            dynamic_partitions_requests=[AddDynamicPartitionsRequest(name, keys)
                                         for name, keys in plan.new_partitions.items()]
            + [DeleteDynamicPartitionsRequest(name, keys) for name, keys in plan.removed_partitions.items()],
        )

    return new_video_sensor


def build_rescan_schedule(data_root: str, job: JobDefinition, tags: Tags = NO_TAGS,
                          cron: str = "0 3 * * *", language: str = DEFAULT_LANGUAGE) -> ScheduleDefinition:
    """Nightly full re-scan of the data root: catches anything the sensor missed (e.g. while it was
    stopped) and re-ingests new or changed videos of every car model."""

    @schedule(name="rescan", cron_schedule=cron, job=job,
              description="Re-scans the data root and re-ingests new or changed videos.")
    def rescan(context: ScheduleEvaluationContext) -> Iterator[RunRequest]:
        try:
            videos = scan_data_root(data_root, language=language)
        except FileNotFoundError:
            return
        plan = plan_registration(context.instance, videos, tags=tags)
        plan.runs = [r for r in plan.runs if r.kind == "video"]  # pairs follow through the sensor
        plan.apply_partitions(context.instance)  # schedules cannot return partition requests
        yield from _run_requests(plan)

    return rescan
