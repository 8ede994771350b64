"""A Dagster executor that runs each step of a run as one task on a Dask cluster.

The model is dagster-dask's (one task per step, dependencies as Dask futures, every worker writes its
step's events to the run's instance), written here because dagster-dask 0.29.27 cannot run this
project's runs (checked beside Dagster 1.13.27 and distributed 2026.11):

- every partitioned run fails before its first step: ``Client.submit`` hands the run record to
  distributed's task-spec parser, which walks tuple arguments looking for tasks, and Dagster's run
  record holds a partitions subset that refuses iteration ("Iteration is not allowed on `@record`");
- its task keys are ``<job>.<step>``, so two partition runs of one job in flight on one cluster get
  the same key and Dask hands the second the first one's result.

Here a step's arguments travel as one opaque :class:`StepTask`, results as one :class:`StepEvents`
(no iteration, no size warnings), and keys carry the run id. A step whose upstream step did not
succeed is not run (its inputs do not exist); the run then fails on the upstream step's failure.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
from collections.abc import Iterator
from dataclasses import dataclass

from dagster import (
    DagsterInstance,
    Executor,
    Field,
    IntSource,
    StringSource,
    executor,
    multiple_process_executor_requirements,
)
from dagster import _check as check
from dagster._core.definitions.reconstruct import ReconstructableJob
from dagster._core.events import DagsterEvent
from dagster._core.execution.api import create_execution_plan, execute_plan
from dagster._core.execution.context.system import PlanOrchestrationContext
from dagster._core.execution.plan.plan import ExecutionPlan
from dagster._core.execution.plan.state import KnownExecutionState
from dagster._core.execution.retries import RetryMode
from dagster._core.instance.ref import InstanceRef
from dagster._core.storage.dagster_run import DagsterRun


@dataclass(frozen=True)
class StepTask:
    """Everything a worker needs to execute one step (pickled as one object, never walked by Dask)."""

    job: ReconstructableJob
    run: DagsterRun
    run_config: dict
    step_key: str
    instance_ref: InstanceRef
    known_state: KnownExecutionState | None


@dataclass(frozen=True)
class StepEvents:
    """The events one step produced on its worker."""

    step_key: str
    events: list[DagsterEvent]

    @property
    def succeeded(self) -> bool:
        return any(e.is_step_success for e in self.events)


# the preload module of the workers (howto3d.dask_worker): the libraries imported and the allocator set as they start
WORKER_PRELOAD = "howto3d.dask_worker"


def local_cluster(workers: int, preload: bool = True):  # noqa: ANN201 (a dask.distributed.LocalCluster, lazily)
    """A cluster of ``workers`` single-threaded worker processes on this machine (Dagster is not thread-safe), each
    preloaded with :data:`WORKER_PRELOAD` (``preload=False``: as Dask's nanny starts them, for measurements)."""
    import dask.distributed as dd

    return dd.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           preload=[WORKER_PRELOAD] if preload else [])


# glibc's mallopt parameters (malloc.h), and the values its own dynamic thresholds grow to on a 64-bit machine
# (DEFAULT_MMAP_THRESHOLD_MAX, and twice that for the trim threshold)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD, _TRIM_THRESHOLD = 32 * 1024 * 1024, 64 * 1024 * 1024


def undo_dask_malloc_trim() -> bool:
    """Give this process glibc's usual handling of large allocations back where Dask took it away; True if it did.

    Dask's nanny starts every worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``) so
    that freed memory goes back to the OS. Setting that variable also turns off glibc's dynamic mmap threshold: every
    allocation above 128 KiB becomes a fresh mapping, faulted in page by page and unmapped again when freed. torch's
    intermediate tensors then cost about 3x: the descriptor network's pass over 30 frames took 4.9 s on such a worker
    against 1.5 s in a plain process (``bench/bench_dask_worker.py``). The thresholds are set where glibc's own
    adjustment takes them, so the step runs as it runs in a local process. Nothing changes where the variable is not
    set (a ``--no-nanny`` worker, a local run) or the C library is not glibc.
    """
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not _glibc():
        return False
    # glibc's own name: ctypes.util.find_library would run ldconfig in a subprocess on every step
    libc = ctypes.CDLL("libc.so.6")
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(libc.mallopt(_M_TRIM_THRESHOLD,
                                                                                         _TRIM_THRESHOLD))


def _glibc() -> bool:
    try:
        return (os.confstr("CS_GNU_LIBC_VERSION") or "").startswith("glibc")
    except (ValueError, OSError):  # not a GNU C library
        return False


def run_step(task: StepTask, upstream: list[StepEvents]) -> StepEvents:
    """On a Dask worker: execute one step of the run against the run's instance."""
    if not all(u.succeeded for u in upstream):
        return StepEvents(task.step_key, [])
    undo_dask_malloc_trim()
    with DagsterInstance.from_ref(task.instance_ref) as instance:
        job = task.job.get_subset(op_selection=task.run.resolved_op_selection,
                                  asset_selection=task.run.asset_selection)
        plan = create_execution_plan(job, run_config=task.run_config, step_keys_to_execute=[task.step_key],
                                     known_state=task.known_state, instance_ref=task.instance_ref,
                                     tags=task.run.tags)
        return StepEvents(task.step_key, list(execute_plan(plan, job, instance, task.run, run_config=task.run_config)))


class DaskStepExecutor(Executor):
    """Submits a run's steps to the scheduler at ``address`` (or to a local cluster started for the run)."""

    def __init__(self, address: str | None, local_workers: int) -> None:
        self.address, self.local_workers = address, local_workers

    @property
    def retries(self) -> RetryMode:
        return RetryMode.DISABLED

    def execute(self, plan_context: PlanOrchestrationContext, execution_plan: ExecutionPlan) -> Iterator[DagsterEvent]:
        import dask.distributed as dd

        check.invariant(plan_context.instance.is_persistent, "the Dask executor needs a persistent Dagster instance")
        cluster = contextlib.nullcontext(self.address) if self.address else local_cluster(self.local_workers)
        run, run_config = plan_context.dagster_run, dict(plan_context.run_config)
        instance_ref = plan_context.instance.get_ref()  # the same for every step: taken once
        with cluster as scheduler, dd.Client(scheduler) as client:
            futures: dict[str, dd.Future] = {}
            for level in execution_plan.get_steps_to_execute_by_level():
                for step in level:
                    upstream = [futures[key] for step_input in step.step_inputs for key in step_input.dependency_keys]
                    task = StepTask(plan_context.reconstructable_job, run, run_config, step.key, instance_ref,
                                    execution_plan.known_state)
                    futures[step.key] = client.submit(run_step, task, upstream, key=f"{run.run_id}.{step.key}",
                                                      pure=False)
            for _future, result in dd.as_completed(list(futures.values()), with_results=True):
                yield from result.events


@executor(
    name="howto3d_dask",
    requirements=multiple_process_executor_requirements(),  # a reconstructable job and a persistent instance
    config_schema={
        "address": Field(StringSource, is_required=False,
                         description="the Dask scheduler, tcp://HOST:PORT; without it a local cluster per run"),
        "local_workers": Field(IntSource, default_value=2, description="worker processes of that local cluster"),
    },
)
def dask_step_executor(init_context) -> DaskStepExecutor:  # noqa: ANN001 (Dagster's InitExecutorContext)
    config = init_context.executor_config
    return DaskStepExecutor(config.get("address"), config["local_workers"])
