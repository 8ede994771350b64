"""The run queue with a live daemon: the sensor requests a run per new video, and the store's
``dagster.yaml`` (written from ``max_concurrent_runs``) lets at most that many run at once."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from dagster import DagsterRunStatus

from howto3d.runner import store_instance
from howto3d.ui import stop_tree
from pipeline.settings import Settings, record_settings

ROOT = Path(__file__).resolve().parents[2]
IN_PROGRESS = {DagsterRunStatus.STARTING, DagsterRunStatus.STARTED}
VIDEOS = ("a", "b", "c")


def test_the_daemon_runs_the_sensors_requests_within_the_queue_limit(tmp_path: Path) -> None:
    data, store = tmp_path / "data", tmp_path / "store"
    (data / "some_car").mkdir(parents=True)
    for name in VIDEOS:  # empty files: each run fails fast in `frames`, which is all the queue needs
        (data / "some_car" / f"{name}.mp4").write_bytes(b"")
    settings = Settings(str(data), str(store), max_concurrent_runs=2, workers=1)  # each run in one process
    record_settings(settings)
    instance = store_instance(store, settings)
    env = {**os.environ, "DAGSTER_HOME": str(store / ".dagster"), "HOWTO3D_STORE": str(store),
           "HOWTO3D_DATA": str(data), "HF_HUB_OFFLINE": "1"}
    log = (tmp_path / "daemon.log").open("w")
    cmd = [str(Path(sys.executable).parent / "dagster-daemon"), "run", "-w", str(ROOT / "workspace.yaml")]
    daemon = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    most, held_back, runs = 0, False, []
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            runs = instance.get_runs()
            running = sum(r.status in IN_PROGRESS for r in runs)
            most = max(most, running)
            held_back |= running == 2 and any(r.status == DagsterRunStatus.QUEUED for r in runs)
            if len(runs) == len(VIDEOS) and all(r.is_finished for r in runs):
                break
            assert daemon.poll() is None, (tmp_path / "daemon.log").read_text()[-3000:]
            time.sleep(0.25)
    finally:
        stop_tree(daemon.pid)
    assert sorted(r.tags.get("dagster/partition") for r in runs) == [f"some_car/{v}" for v in VIDEOS], runs
    assert all(r.tags.get("howto3d/stage") == "video" for r in runs)
    assert all(r.status == DagsterRunStatus.FAILURE for r in runs)  # empty videos: each fails on its own
    assert most == 2 and held_back, (most, held_back)  # two at once, the third waited in the queue
