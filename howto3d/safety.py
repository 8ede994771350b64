"""Crash safety and concurrency of ``howto3d run`` on one store.

- :func:`store_lock`: one ``howto3d run`` at a time per store (``fcntl.flock`` on ``STORE/.lock``,
  which Linux also honours on NFSv4). A second run waits, then plans against what the first one
  materialised, so no partition's work is done twice.
- :func:`sweep_dead_runs`: runs this host's ``howto3d run`` processes left STARTED when they were
  killed (``kill -9``, power loss) are marked failed, so the UI never shows them running forever.
  Runs launched by the Dagster daemon are watched by Dagster's own run monitoring instead.
- :func:`sweep_scratch`: temporary folders under ``STORE/tmp`` whose owner process died are removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from dagster import DagsterInstance, DagsterRunStatus, RunsFilter

from assets.partitions import STAGE_TAG
from pipeline.common.scratch import host_name, pid_alive, stale_scratch
from pipeline.common.store import Store
from resources.models import LANE_TAG

PID_TAG, HOST_TAG = "howto3d/pid", "howto3d/host"
LOCK_FILE = ".lock"


def run_tags() -> dict[str, str]:
    """Tags that name the process executing a run in process (what :func:`sweep_dead_runs` checks)."""
    return {PID_TAG: str(os.getpid()), HOST_TAG: host_name()}


def launch_tags(label: str, stage: str, lane: str = "") -> dict[str, str]:
    """The tags of every run ``howto3d run`` launches, whichever engine executes it: what it is (the UI lists
    it), its stage (the run queue's limits key on it), its lane where it runs beside the rest of its video's chain,
    and the launching process (:func:`run_tags`)."""
    return {"howto3d/video": label, STAGE_TAG: stage, **({LANE_TAG: lane} if lane else {}), **run_tags()}


@contextlib.contextmanager
def store_lock(store_root: str | Path, out: Callable[[str], None] = print) -> Iterator[None]:
    """Hold the store's run lock for the block; say who holds it when this run has to wait."""
    path = Path(store_root) / LOCK_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            out(f"waiting for the other howto3d run on this store to finish ({holder})")
            t0 = time.perf_counter()
            fcntl.flock(fh, fcntl.LOCK_EX)
            out(f"the other run finished after {time.perf_counter() - t0:.0f} s; planning against its results")
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {host_name()} since {time.strftime('%H:%M:%S')}\n")
        fh.flush()
        try:
            yield
        finally:
            fh.seek(0)
            fh.truncate()
            fcntl.flock(fh, fcntl.LOCK_UN)


def sweep_dead_runs(instance: DagsterInstance, out: Callable[[str], None] = print) -> list[str]:
    """Mark failed every unfinished run whose ``howto3d run`` process on this host is gone; their run ids."""
    unfinished = [DagsterRunStatus.STARTED, DagsterRunStatus.STARTING, DagsterRunStatus.NOT_STARTED]
    swept = []
    for run in instance.get_runs(RunsFilter(statuses=unfinished, tags={HOST_TAG: host_name()})):
        pid = run.tags.get(PID_TAG, "")
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            label = run.tags.get("howto3d/video", run.job_name)
            instance.report_run_failed(run, message=f"the howto3d run process (pid {pid}) died while running "
                                                    f"{label}; marked failed by the next run on this store")
            swept.append(run.run_id)
            out(f"marked run {run.run_id[:8]} ({label}) failed: its process (pid {pid}) is gone")
    return swept


def sweep_scratch(store_root: str | Path, out: Callable[[str], None] = print) -> list[Path]:
    """Remove ``STORE/tmp`` folders left by dead processes of this host."""
    stale = stale_scratch(Store(store_root).scratch)
    for entry in stale:
        shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(missing_ok=True)
    if stale:
        out(f"removed {len(stale)} temporary folder(s) left by killed runs under {Store(store_root).scratch}")
    return stale
