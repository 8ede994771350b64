"""The new-video sensor and the re-scan schedule (both use assets.registration)."""

from __future__ import annotations

from collections.abc import Sequence

from dagster import (
    AddDynamicPartitionsRequest,
    DagsterInstance,
    DefaultSensorStatus,
    JobDefinition,
    RunRequest,
    ScheduleDefinition,
    ScheduleEvaluationContext,
    SensorDefinition,
    SensorEvaluationContext,
    SensorResult,
    SkipReason,
    schedule,
    sensor,
)

from pipeline.data_root import scan_data_root

from .partitions import pair_job_name, video_job_name
from .registration import RegistrationPlan, plan_pairs, plan_registration


def _run_requests(plan: RegistrationPlan) -> list[RunRequest]:
    return [
        RunRequest(
            run_key=run.run_key,
            job_name=video_job_name(run.car_key) if run.kind == "video" else pair_job_name(run.car_key),
            partition_key=run.video_key,
            asset_selection=run.asset_keys(),
            tags={"howto3d/video": run.label, "howto3d/reason": run.reason},
        )
        for run in plan.runs
    ]


def _plan(instance: DagsterInstance, data_root: str, cars: set[str]) -> RegistrationPlan:
    """New/changed videos, plus the video pairs whose two models are both up to date."""
    videos = scan_data_root(data_root)
    return plan_registration(instance, videos, known_cars=cars).merged(plan_pairs(instance, videos, known_cars=cars))


def build_new_video_sensor(data_root: str, cars: Sequence[str], jobs: Sequence[JobDefinition],
                           minimum_interval_seconds: int = 60) -> SensorDefinition:
    """Adds partitions for videos dropped into the data root and requests their runs."""

    @sensor(name="new_video_sensor", jobs=list(jobs), minimum_interval_seconds=minimum_interval_seconds,
            default_status=DefaultSensorStatus.RUNNING,
            description="Registers new or changed videos of the data root and reconstructs them.")
    def new_video_sensor(context: SensorEvaluationContext) -> SensorResult | SkipReason:
        try:
            plan = _plan(context.instance, data_root, set(cars))
        except FileNotFoundError as exc:
            return SkipReason(str(exc))
        if plan.unknown_cars:
            context.log.warning(f"new car model folder(s) {plan.unknown_cars}: reload the code location to add "
                                "their assets")
        if not plan.runs and not plan.new_partitions:
            return SkipReason("no new or changed videos")
        return SensorResult(
            run_requests=_run_requests(plan),
            dynamic_partitions_requests=[AddDynamicPartitionsRequest(name, keys)
                                         for name, keys in plan.new_partitions.items()],
        )

    return new_video_sensor


def build_rescan_schedule(data_root: str, car_key: str, job: JobDefinition,
                          cron: str = "0 3 * * *") -> ScheduleDefinition:
    """Nightly full re-scan of one car model's folder: catches anything the sensor missed
    (e.g. while it was stopped). One schedule per car because a schedule targets one job."""

    @schedule(name=f"{car_key}__rescan", cron_schedule=cron, job=job,
              description=f"Re-scans {car_key} in the data root and re-ingests new or changed videos.")
    def rescan(context: ScheduleEvaluationContext):  # noqa: ANN202 - generator of RunRequests
        plan = plan_registration(context.instance, scan_data_root(data_root, car=car_key), known_cars={car_key})
        plan.runs = [r for r in plan.runs if r.kind == "video"]  # pairs follow through the sensor
        plan.apply_partitions(context.instance)  # schedules cannot return partition requests
        yield from _run_requests(plan)

    return rescan
