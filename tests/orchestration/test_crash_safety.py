"""Crash safety and concurrency of ``howto3d run`` (issue 13, item 4): a run killed mid-step is marked failed
and its rerun redoes only the missing step; two runs on one store do each partition once; transient I/O
errors are retried, bad input is not; a killed step's temporary folder is removed."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dagster import AssetKey, DagsterInstance, RunsFilter, materialize

import assets.reconstruction as reconstruction_assets
from assets.definitions import build_definitions
from assets.partitions import VIDEOS, partition_key
from howto3d.runner import run_pipeline, store_instance
from pipeline.common.data_root import scan_data_root
from pipeline.common.scratch import owned_prefix, pid_alive, stale_scratch
from pipeline.common.store import Store
from pipeline.evaluation.groundtruth import load_ground_truth
from pipeline.evaluation.sfm import score_model
from pipeline.settings import Settings
from resources.io_managers import InMemoryIOManager
from tests.orchestration.test_assets import _copy_video, _materialisations

ROOT = Path(__file__).resolve().parents[2]
NUM_FRAMES = 16


def _settings(data: Path, store: Path) -> Settings:
    return Settings(str(data), str(store), num_frames=NUM_FRAMES, num_frame_pairs=6)


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> list[str]:
    lines, t0 = [], time.monotonic()
    assert proc.stdout is not None
    while time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if needle in line:
            return lines
    raise AssertionError(f"{needle!r} not printed within {timeout_s} s:\n" + "\n".join(lines[-20:]))


def _wait_for_scratch(store: Path, timeout_s: float) -> None:
    scratch, t0 = Store(store).scratch, time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if scratch.is_dir() and any(p.name.startswith("howto3d-sfm--") for p in scratch.iterdir()):
            return
        time.sleep(0.01)
    raise AssertionError(f"no mapper scratch folder appeared under {scratch} within {timeout_s} s")


def test_killed_run_is_marked_failed_and_a_waiting_run_finishes_only_what_is_missing(
        tiny_data: Path, tmp_path: Path) -> None:
    data, store = tmp_path / "data", tmp_path / "store"
    video = scan_data_root(tiny_data)[0]
    _copy_video(tiny_data, data, video.video_id)
    config = _settings(data, store)
    cmd = [sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store),
           "--num-frames", str(NUM_FRAMES), "--num-frame-pairs", "6", "--stages", "videos"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # the first run gets its own process group, so that it and any worker it started can be frozen and killed
    first = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    try:
        _wait_for_line(first, "sfm_model ...", 240)
        # freeze the first run inside the mapper (its scratch folder exists), so that the kill below lands
        # mid-step however slow the machine is at starting the second run
        _wait_for_scratch(store, 120)
        os.killpg(first.pid, signal.SIGSTOP)
        # a second run on the same store waits for the first instead of doing the same work
        second = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True)
        _wait_for_line(second, "waiting for the other howto3d run on this store", 120)
        assert any(p.name.startswith("howto3d-sfm--") for p in Store(store).scratch.iterdir())
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(30)
        out, _ = second.communicate(timeout=300)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
        if locals().get("second") is not None and second.poll() is None:
            second.kill()
    assert second.returncode == 0, out
    assert out.rstrip().splitlines()[-1].startswith(video.label), out  # the summary's last row came through the pipe
    assert "marked run" in out and "failed: its process" in out
    assert "removed 1 temporary folder(s) left by killed runs" in out
    instance = store_instance(store)
    runs = instance.get_runs(RunsFilter(tags={"howto3d/video": video.label}))
    # the first command split its lone video's run (frames, then its cross-video features in a worker beside the
    # rest of the chain, docs/orchestration.md): each run its kill left STARTED is marked failed, the others finished
    statuses = [r.status.value for r in runs]
    assert set(statuses) == {"FAILURE", "SUCCESS"} and statuses.count("FAILURE") == out.count("marked run"), out
    assert any(r.status.value == "FAILURE" and "sfm_model" in {k.to_user_string() for k in r.asset_selection or ()}
               for r in runs)
    car = video.car_key
    # the waiting run redid only the killed step and what follows it
    for asset, count in {"frames": 1, "local_features": 1, "feature_matches": 1, "sfm_model": 1}.items():
        assert _materialisations(instance, car, asset, video.video_key) == count, asset
    assert "sfm_model out of date" in out
    assert list(Store(store).scratch.iterdir()) == []
    model = Store(store).load(car, "sfm_model", video.video_key)
    row = score_model(video.label, model.reconstruction, model.frame_names, load_ground_truth(video.ground_truth))
    assert row["registered_fraction"] >= 0.95 and row["median_centre_error_cm"] < 1.0
    assert run_pipeline(config, out=lambda _s: None, stages=("videos",)) == []


def test_transient_io_errors_are_retried_and_bad_input_is_not(tiny_data: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    video = scan_data_root(tiny_data)[0]
    car = video.car_key
    memory = InMemoryIOManager()
    defs = build_definitions(_settings(tiny_data, tmp_path), io_manager=memory)
    instance = DagsterInstance.ephemeral()
    partition = partition_key(car, video.video_key)
    instance.add_dynamic_partitions(VIDEOS.name, [partition])
    real, calls = reconstruction_assets.sample_frames, []

    def flaky(*args: object, **kwargs: object) -> object:
        calls.append(1)
        if len(calls) == 1:
            raise OSError(5, "Input/output error (a shared filesystem hiccup)")
        return real(*args, **kwargs)

    monkeypatch.setattr(reconstruction_assets, "sample_frames", flaky)
    frames = [AssetKey("frames")]
    result = materialize(list(defs.assets), selection=frames, partition_key=partition, instance=instance,
                         resources=defs.resources)
    assert result.success and len(calls) == 2
    assert any(e.event_type_value == "STEP_UP_FOR_RETRY" for e in result.all_events)

    def corrupt(*_args: object, **_kwargs: object) -> object:
        calls.append(1)
        raise reconstruction_assets.VideoDecodeError(f"{video.label}: no decodable frames")

    calls.clear()
    monkeypatch.setattr(reconstruction_assets, "sample_frames", corrupt)
    result = materialize(list(defs.assets), selection=frames, partition_key=partition, instance=instance,
                         resources=defs.resources, raise_on_error=False)
    assert not result.success and len(calls) == 1  # bad input: one attempt, the reason names the video
    failure = next(e for e in result.all_events if e.is_step_failure)
    assert failure.step_failure_data.user_failure_data.description == f"{video.label}: no decodable frames"


def test_scratch_of_dead_processes_is_found(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    mine = tmp_path / f"{owned_prefix('howto3d-sfm')}abc"
    theirs = tmp_path / owned_prefix("howto3d-sfm").replace(f"--{os.getpid()}--", f"--{pid}--")
    other_host = tmp_path / f"howto3d-sfm--elsewhere--{pid}--x"
    for p in (mine, theirs, other_host, tmp_path / "unrelated"):
        p.mkdir()
    assert stale_scratch(tmp_path) == [theirs]
    shutil.rmtree(theirs)
    assert stale_scratch(tmp_path) == []


def test_the_store_instance_queues_runs_within_the_configured_limit(tmp_path: Path) -> None:
    from howto3d.runner import MANAGED_HEADER

    settings = Settings(str(tmp_path / "data"), str(tmp_path / "store"), max_concurrent_runs=3)
    queue = store_instance(settings.store_root, settings).get_concurrency_config().run_queue_config
    assert queue.max_concurrent_runs == 3
    assert {(t["value"], t["limit"]) for t in queue.tag_concurrency_limits} == {("car", 1), ("grounding", 1)}
    assert type(store_instance(settings.store_root).run_coordinator).__name__ == "QueuedRunCoordinator"
    # a change of the setting rewrites the managed file; a file the user took over is left alone
    fewer = Settings(settings.data_root, settings.store_root, max_concurrent_runs=1)
    assert store_instance(fewer.store_root, fewer).get_concurrency_config().run_queue_config.max_concurrent_runs == 1
    yaml = Store(fewer.store_root).dagster_home / "dagster.yaml"
    yaml.write_text(yaml.read_text().replace(MANAGED_HEADER, "").replace("max_concurrent_runs: 1",
                                                                         "max_concurrent_runs: 7"))
    assert store_instance(fewer.store_root, fewer).get_concurrency_config().run_queue_config.max_concurrent_runs == 7


def test_a_killed_process_not_yet_reaped_counts_as_gone() -> None:
    """A zombie (killed, its parent not yet waiting for it) runs nothing: the sweep must mark its runs failed."""
    child = subprocess.Popen(["sleep", "30"])
    try:
        assert pid_alive(child.pid)
        child.kill()
        deadline = time.monotonic() + 10
        while pid_alive(child.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not pid_alive(child.pid)
        assert Path(f"/proc/{child.pid}/stat").read_text().rpartition(")")[2].split()[0] == "Z"  # still unreaped
    finally:
        child.kill()
        child.wait()
    assert pid_alive(os.getpid())
