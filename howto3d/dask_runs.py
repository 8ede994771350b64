"""``howto3d run --executor dask``: the same runs, their steps executed as tasks on a Dask cluster.

Each planned run (a video, a pair, a car, the grounding model) is still its own Dagster run in the
store's instance, launched here with ``execute_job`` on a job that Dask workers rebuild from the
settings (:mod:`assets.remote`); dagster-dask's executor submits every step as one task. ``workers``
runs are in flight at once (each launched from its own process: Dagster is not thread-safe), so the cluster
sees that many partitions' steps. Progress lines come from
the instance's event log, which the workers write to, so they look the same as a local run's.

Without ``--dask-scheduler`` a local cluster (``workers`` single-threaded worker processes) is started
for the duration of the command.
"""

from __future__ import annotations

import contextlib
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

from dagster import DagsterInstance, RunsFilter, execute_job

from assets.remote import reconstructable_job
from howto3d.progress import RunOutcome, progress_line, run_outcome
from howto3d.safety import launch_tags
from pipeline.settings import Settings

TOKEN_TAG = "howto3d/launch"  # finds the run execute_job creates, to follow its events
POLL_S = 0.5
# Dagster's console logger would print every event again (the progress lines come from the event log)
QUIET = {"loggers": {"console": {"config": {"log_level": "ERROR"}}}}

Printer = Callable[[str], None]


@contextlib.contextmanager
def dask_settings(config: Settings, out: Printer) -> Iterator[Settings]:
    """``config`` with a scheduler address: the configured one, or a local cluster's while the block runs."""
    if config.dask_scheduler:
        _check_reachable(config.dask_scheduler)
        yield config
        return
    from resources.dask_executor import local_cluster

    with local_cluster(config.workers) as cluster:
        out(f"started a local Dask cluster of {config.workers} worker process(es) at {cluster.scheduler_address}")
        yield replace(config, dask_scheduler=cluster.scheduler_address)


def _check_reachable(address: str) -> None:
    """One clear error instead of every run failing on its own when the scheduler is not there."""
    from dask.distributed import Client

    try:
        Client(address, timeout=5).close()
    except OSError as exc:
        raise OSError(f"cannot reach the Dask scheduler at {address} ({exc})") from exc


class DaskRuns:
    """Executes runs through the Dask executor; the same interface as the local engine in the runner."""

    def __init__(self, config: Settings, instance: DagsterInstance, out: Printer) -> None:
        self.config, self.instance, self.out = config, instance, out

    def one(self, job_name: str, label: str, partition_key: str | None = None, asset_selection: list | None = None,
            stage: str = "car", lane: str = "", out: Printer | None = None) -> RunOutcome:
        token = uuid.uuid4().hex
        tags = {**launch_tags(label, stage, lane), TOKEN_TAG: token}
        if partition_key is not None:
            tags["dagster/partition"] = partition_key
        recon = reconstructable_job(self.config, job_name)
        t0 = time.perf_counter()
        with ThreadPoolExecutor(1) as pool:
            future = pool.submit(execute_job, recon, self.instance, tags=tags, asset_selection=asset_selection,
                                 raise_on_error=False, run_config=QUIET)
            self._follow(token, label, future, out or self.out)
            result = future.result()
        return run_outcome(label, job_name, result.success, result.all_events, time.perf_counter() - t0)

    def _follow(self, token: str, label: str, future: Future, out: Printer) -> None:
        """Print the run's progress lines from the event log until the run has finished."""
        run_id, cursor = None, None
        while True:
            finished = future.done()
            if run_id is None:
                ids = self.instance.get_run_ids(RunsFilter(tags={TOKEN_TAG: token}), limit=1)
                run_id = ids[0] if ids else None
            if run_id is not None:
                page = self.instance.get_records_for_run(run_id, cursor=cursor)
                for record in page.records:
                    entry = record.event_log_entry
                    line = progress_line(label, entry.step_key or "", entry.dagster_event, entry.user_message,
                                         entry.level)
                    if line is not None:
                        out(line)
                cursor = page.cursor
            if finished:
                return
            time.sleep(POLL_S)
