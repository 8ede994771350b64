"""Scale-out end to end on the tiny preset: the same runs on a real Dask cluster (scheduler and two
worker processes on loopback) and with a real PostgreSQL server as the Dagster instance, each
compared with an in-process run of the same settings."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import pytest
from dagster import AssetKey, AssetRecordsFilter, DagsterEventType, DagsterInstance

import resources
from assets.partitions import VIDEOS
from assets.registration import PlannedRun, side_lanes
from howto3d import workers
from howto3d.runner import run_pipeline, store_instance
from pipeline.common.data_root import VideoSource, link_video, scan_data_root
from pipeline.common.store import SFM_MODEL, VIDEO_ASSETS, Store
from pipeline.evaluation.groundtruth import load_ground_truth
from pipeline.evaluation.sfm import score_model
from pipeline.reconstruction.sfm import mapping_begins
from pipeline.settings import PRELOADED_MODULES, Settings, record_settings
from resources.models import LANE_TAG, runs_in_progress
from tests.conftest import tiny_run_settings
from tests.services import dask_cluster, postgres_server

# Byte-identical whatever executes them (SfM's bundle adjustment is multi-threaded: compared by pose error).
DETERMINISTIC = ("frames", "narration", "local_features", "feature_matches", "global_descriptors", "matches_3d")


def _digests(store: str, assets: tuple[str, ...]) -> dict[str, str]:
    root = Store(store).artifacts
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for asset in assets for p in sorted(root.glob(f"*/{asset}/**/*")) if p.is_file()}


def _materialisation_counts(instance: DagsterInstance) -> dict[str, int]:
    return {key.to_user_string(): len(instance.fetch_materializations(AssetRecordsFilter(asset_key=key),
                                                                       limit=1000).records)
            for key in instance.get_asset_keys()}


def _assert_same_results(reference: Settings, other: Settings) -> None:
    """Same assets materialised as often, deterministic artifacts byte-identical, every model as good."""
    assert _materialisation_counts(store_instance(other.store_root)) == \
        _materialisation_counts(store_instance(reference.store_root))
    ref, got = _digests(reference.store_root, DETERMINISTIC), _digests(other.store_root, DETERMINISTIC)
    assert len(ref) > 20 and got == ref
    for video in scan_data_root(reference.data_root):
        _assert_model_as_good(reference, other, video)


def _assert_model_as_good(reference: Settings, other: Settings, video: VideoSource) -> None:
    """The video's model in ``other`` registers as many frames as in ``reference``, with poses as good."""
    gt = load_ground_truth(video.ground_truth)
    rows = []
    for config in (reference, other):
        model = Store(config.store_root).load(video.car_key, SFM_MODEL, video.video_key)
        rows.append(score_model(video.label, model.reconstruction, model.frame_names, gt))
    assert rows[1]["registered"] == rows[0]["registered"] >= 7, rows
    assert rows[1]["median_rotation_error_deg"] < max(0.5, 2 * rows[0]["median_rotation_error_deg"]), rows
    assert rows[1]["median_centre_error_cm"] < max(1.0, 2 * rows[0]["median_centre_error_cm"]), rows


def test_a_dask_cluster_runs_every_step_with_the_in_process_results(tiny_run: Settings, tmp_path: Path) -> None:
    with dask_cluster(workers=2, log_dir=tmp_path) as (address, workers):
        config = tiny_run_settings(Path(tiny_run.data_root), tmp_path / "store", executor="dask",
                                   dask_scheduler=address, workers=2)
        lines: list[str] = []
        outcomes = run_pipeline(config, out=lines.append)
        assert outcomes and all(o.success for o in outcomes), [o.failures for o in outcomes]
        instance = store_instance(config.store_root)
        starts = [instance.get_records_for_run(run.run_id, of_type=DagsterEventType.STEP_START).records
                  for run in instance.get_runs()]
        step_pids = {record.event_log_entry.dagster_event.pid for records in starts for record in records}
        # every step ran in a Dask worker process, and both workers took steps
        assert step_pids == {w.pid for w in workers}, (step_pids, [w.pid for w in workers])
    # the progress lines look like a local run's, read back from the event log the workers wrote
    assert any(line.endswith("sfm_model ...") for line in lines) and any("sfm_model done in" in ln for ln in lines)
    _assert_same_results(tiny_run, config)


def _allocation_state(undo: bool) -> dict[str, bool]:
    """On a Dask worker (pickled by reference: the workers import the tests too): whether Dask's nanny set
    MALLOC_TRIM_THRESHOLD_, whether a 1 MiB block is a mapping of its own (mallinfo2's hblkhd) before and after
    ``undo_dask_malloc_trim`` (with ``undo``), and whether torch was imported before the task."""
    import ctypes
    import ctypes.util

    from resources.dask_executor import undo_dask_malloc_trim

    fields = ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")
    info = type("MallInfo2", (ctypes.Structure,), {"_fields_": [(f, ctypes.c_size_t) for f in fields]})
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.mallinfo2.restype = info
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]

    def megabyte_mapped() -> bool:
        before = libc.mallinfo2().hblkhd
        block = libc.malloc(1 << 20)
        mapped = libc.mallinfo2().hblkhd - before >= 1 << 20
        libc.free(block)
        return mapped

    state = {"variable": "MALLOC_TRIM_THRESHOLD_" in os.environ, "torch": "torch" in sys.modules,
             "mapped_before": megabyte_mapped()}
    if undo:
        state["undone"] = undo_dask_malloc_trim()
        state["mapped_after"] = megabyte_mapped()
    return state


def test_dask_workers_get_glibc_large_allocations_back_and_import_the_libraries_as_they_start() -> None:
    """Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_, which turns every allocation above 128 KiB into a
    fresh mapping (torch 2.7x slower, docs/benchmarks.md). The local cluster's workers start with the preload, which
    undoes that and imports torch; on a worker without it, a step's first act undoes it."""
    from dask.distributed import Client

    from resources.dask_executor import local_cluster

    with local_cluster(1) as cluster, Client(cluster) as client:
        preloaded = client.submit(_allocation_state, False, pure=False).result()
    assert preloaded == {"variable": True, "torch": True, "mapped_before": False}
    with local_cluster(1, preload=False) as cluster, Client(cluster) as client:
        plain = client.submit(_allocation_state, True, pure=False).result()
    assert plain == {"variable": True, "torch": False, "mapped_before": True, "undone": True, "mapped_after": False}


def test_a_postgres_instance_holds_runs_partitions_and_materialisations(tiny_run: Settings, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import psycopg2

    with postgres_server() as env:
        for name, value in env.items():
            monkeypatch.setenv(name, value)
        config = tiny_run_settings(Path(tiny_run.data_root), tmp_path / "store", dagster_storage="postgres")
        outcomes = run_pipeline(config, out=lambda _s: None)
        assert outcomes and all(o.success for o in outcomes), [o.failures for o in outcomes]
        _assert_same_results(tiny_run, config)
        # the records are in PostgreSQL, not in SQLite files under the store, and the password is nowhere in it
        yaml = (Store(config.store_root).dagster_home / "dagster.yaml").read_text()
        assert "env: DAGSTER_PG_PASSWORD" in yaml and env["DAGSTER_PG_PASSWORD"] not in yaml
        assert not list(Store(config.store_root).dagster_home.rglob("*.db"))
        videos = scan_data_root(config.data_root)
        with psycopg2.connect(host=env["DAGSTER_PG_HOST"], port=env["DAGSTER_PG_PORT"], user="howto3d",
                              password=env["DAGSTER_PG_PASSWORD"], dbname="howto3d") as conn, conn.cursor() as cur:
            cur.execute("SELECT count(*) FROM runs WHERE status = 'SUCCESS'")
            assert cur.fetchone()[0] == len(outcomes)
            cur.execute("SELECT partition FROM dynamic_partitions")
            partitions = {row[0] for row in cur.fetchall()}
            car = videos[0].car_key
            pair = f"{car}/" + "~".join(sorted(v.video_key for v in videos))
            assert {f"{car}/{v.video_key}" for v in videos} | {pair, car} <= partitions
            cur.execute("SELECT count(*) FROM event_logs WHERE dagster_event_type = 'ASSET_MATERIALIZATION'")
            assert cur.fetchone()[0] == sum(_materialisation_counts(store_instance(tiny_run.store_root)).values())
        # a second run plans against the records in PostgreSQL: nothing to do
        assert run_pipeline(config, out=lambda _s: None) == []
        assert store_instance(config.store_root).get_latest_materialization_event(
            AssetKey(["grounding", "grounding_model"])) is not None


def test_missing_postgres_variables_and_an_unreachable_scheduler_are_one_clear_error(tmp_path: Path) -> None:
    from howto3d.dask_runs import dask_settings
    from howto3d.runner import check_postgres_env
    from tests.services import free_port

    with pytest.raises(ValueError, match="dagster_storage postgres: set DAGSTER_PG_PORT, DAGSTER_PG_PASSWORD "):
        check_postgres_env({"DAGSTER_PG_HOST": "db", "DAGSTER_PG_USERNAME": "u", "DAGSTER_PG_DB": "d"})
    address = f"tcp://127.0.0.1:{free_port()}"
    config = tiny_run_settings(tmp_path, tmp_path / "store", executor="dask", dask_scheduler=address)
    with pytest.raises(OSError, match=f"cannot reach the Dask scheduler at {address}"), \
            dask_settings(config, print):
        pass


def test_the_code_location_runs_ui_runs_on_the_configured_executor(tiny_data: Path, tmp_path: Path) -> None:
    from assets.definitions import build_definitions
    from assets.partitions import CAR_JOB

    remote = tiny_run_settings(tiny_data, tmp_path, executor="dask", dask_scheduler="tcp://10.1.2.3:8786", workers=3)
    executor = build_definitions(remote).resolve_job_def(CAR_JOB).executor_def
    assert executor.name == "howto3d_dask"
    assert executor.apply_config_mapping({}).value == {"config": {"address": "tcp://10.1.2.3:8786",
                                                                  "local_workers": 3}}
    local = build_definitions(tiny_run_settings(tiny_data, tmp_path, workers=3))
    executor = local.resolve_job_def(CAR_JOB).executor_def
    config = executor.apply_config_mapping({}).value["config"]
    assert executor.name == "multiprocess" and config["max_concurrent"] == 3
    assert config["start_method"] == {"forkserver": {"preload_modules": list(PRELOADED_MODULES)}}


def test_a_ui_run_on_the_multiprocess_executor_gives_the_in_process_results(tiny_run: Settings,
                                                                          tmp_path: Path) -> None:
    """What the UI launches with two workers: Dagster's multiprocess executor, each step in a process of its own
    forked from the run's preloaded fork server; the artifacts are the in-process run's."""
    config = tiny_run_settings(Path(tiny_run.data_root), tmp_path / "store", workers=2)
    record_settings(config)
    video = scan_data_root(config.data_root)[0]
    partition = f"{video.car_key}/{video.video_key}"
    instance = store_instance(config.store_root, config)
    instance.add_dynamic_partitions(VIDEOS.name, [partition])
    env = {**os.environ, "DAGSTER_HOME": str(Store(config.store_root).dagster_home),
           "HOWTO3D_STORE": config.store_root}
    dagster = Path(sys.executable).parent / "dagster"
    done = subprocess.run([str(dagster), "asset", "materialize", "-m", "assets.location", "--select",
                           ",".join(VIDEO_ASSETS), "--partition", partition], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    [run] = instance.get_runs()
    assert run.is_success
    events = [r.event_log_entry.dagster_event for r in instance.get_records_for_run(run.run_id).records]
    step_pids = {e.step_key: e.pid for e in events if e and e.event_type == DagsterEventType.STEP_START}
    run_events = (DagsterEventType.RUN_START, DagsterEventType.RUN_SUCCESS)
    run_pids = {e.pid for e in events if e and e.event_type in run_events}
    assert set(step_pids) == set(VIDEO_ASSETS) and len(set(step_pids.values())) == len(VIDEO_ASSETS), step_pids
    assert run_pids and not run_pids & set(step_pids.values()), (run_pids, step_pids)
    ref, got = (_digests(c.store_root, DETERMINISTIC) for c in (tiny_run, config))
    ref = {k: v for k, v in ref.items() if f"/{video.video_key}/" in k}
    assert len(ref) > 5 and got == ref
    _assert_model_as_good(tiny_run, config, video)


WORKER_IMPORTS = """
from concurrent.futures import ProcessPoolExecutor
from howto3d import workers

if __name__ == "__main__":
    with ProcessPoolExecutor(1, mp_context=workers.worker_context()) as pool:  # the workers' context, as a run's
        print(pool.submit(eval, "__import__('resources').__file__").result())
"""


def test_worker_processes_import_the_parents_code_from_any_working_directory(tmp_path: Path) -> None:
    """A command run from a folder holding a package named like one of ours (another checkout, a user's
    ``resources/``) runs its workers with its own code: the fork server would otherwise import the folder's."""
    decoy = tmp_path / "elsewhere"
    (decoy / "resources").mkdir(parents=True)
    (decoy / "resources" / "__init__.py").write_text("")
    script = tmp_path / "command.py"  # run as a console script is: its own folder first on the path, not the cwd
    script.write_text(WORKER_IMPORTS)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    result = subprocess.run([sys.executable, str(script)], cwd=decoy, env=env, capture_output=True, text=True,
                            timeout=300, check=True)
    imported = Path(result.stdout.strip().splitlines()[-1])
    assert imported.resolve() == (Path(resources.__file__)).resolve(), result.stderr[-2000:]


def test_the_fork_server_alone_leaves_without_teardown() -> None:
    """The workers' fork server skips Python's teardown at its exit (it held the command's output open 1.5 s after
    the command ended); the command, and any process that merely imports the module, exits as usual."""
    assert workers.LEAVES_WITHOUT_TEARDOWN is False
    with ProcessPoolExecutor(1, mp_context=workers.worker_context()) as pool:
        assert pool.submit(eval, "__import__('howto3d.workers').workers.LEAVES_WITHOUT_TEARDOWN").result() is True


def _link_as(video_file: Path, car_dir: Path, stem: str) -> None:
    """Link a video and its side files into ``car_dir`` under another stem: another video of the same content."""
    car_dir.mkdir(parents=True, exist_ok=True)
    for f in video_file.parent.glob(video_file.stem + ".*"):
        (car_dir / (stem + f.name[len(video_file.stem):])).symlink_to(f.resolve())


def _runs_by_selection(instance: DagsterInstance, after: set[str] = frozenset()) -> dict[tuple[str, ...], object]:
    return {tuple(sorted(key.to_user_string() for key in run.asset_selection or ())): run
            for run in instance.get_runs() if run.run_id not in after}


def _step_pids(instance: DagsterInstance, run_id: str) -> set[int]:
    return {record.event_log_entry.dagster_event.pid for record in instance.get_records_for_run(
        run_id, of_type=DagsterEventType.STEP_START).records}


def test_a_video_added_to_a_car_runs_its_cross_video_features_beside_its_chain(tiny_run: Settings,
                                                                                 tmp_path: Path) -> None:
    """With a worker to spare, the one video to reconstruct of a car whose other videos are done is its chain here
    (the frames in the same Dagster run) and its cross-video features in a worker process from the SfM's mapping on:
    the artifacts of the same video in one process."""
    import shutil

    videos = scan_data_root(tiny_run.data_root)
    first = videos[0]
    data = tmp_path / "data"
    for video in videos:
        link_video(video.path, data / video.car_model)
    _link_as(first.path, data / first.car_model, "again")  # the first video's content as a third video
    beside = tiny_run_settings(data, tmp_path / "beside", workers=2)
    shutil.copytree(tiny_run.store_root, beside.store_root)  # the two videos done (a store copies as a folder)
    before = {run.run_id for run in store_instance(beside.store_root).get_runs()}
    outcomes = run_pipeline(beside, out=lambda _s: None, stages=("videos",))
    assert [(o.label, o.success) for o in outcomes] == [(f"{first.car_model}/again", True)], outcomes
    instance = store_instance(beside.store_root)
    selected = _runs_by_selection(instance, before)
    chain = ("feature_matches", "frames", "global_descriptors", "local_features", "narration", "sfm_model",
             "training_points")
    assert set(selected) == {("alignment_features",), chain}
    side, rest = selected[("alignment_features",)], selected[chain]
    assert side.tags[LANE_TAG] == "side" and LANE_TAG not in rest.tags
    assert _step_pids(instance, side.run_id) != {os.getpid()} and _step_pids(instance, rest.run_id) == {os.getpid()}
    # the side lane waits for the SfM step's mapping (one thread) so that it does not take a core from the rest
    mapping_at = [r.event_log_entry.timestamp for r in instance.get_records_for_run(rest.run_id, limit=10_000).records
                  if r.event_log_entry.dagster_event is None and mapping_begins(r.event_log_entry.user_message)]
    side_started = [r.event_log_entry.timestamp for r in instance.get_records_for_run(
        side.run_id, of_type=DagsterEventType.STEP_START).records]
    assert mapping_at and side_started and min(side_started) >= mapping_at[0]
    same = (*DETERMINISTIC[:-1], "alignment_features")  # the video's own: no pair was aligned
    ref = _digests(tiny_run.store_root, same)
    named = ("meta.json", "source.txt", "video.txt")  # these name the video, which is another here
    got = {path.replace("/again/", f"/{first.video_key}/"): digest
           for path, digest in _digests(beside.store_root, same).items()
           if "/again/" in path and not path.endswith(named)}
    assert len(got) > 10 and got == {path: ref[path] for path in got}
    again = next(v for v in scan_data_root(data) if v.video_key == "again")
    gt = load_ground_truth(first.ground_truth)
    rows = [score_model(v.label, Store(c.store_root).load(v.car_key, SFM_MODEL, v.video_key).reconstruction,
                        Store(c.store_root).load(v.car_key, SFM_MODEL, v.video_key).frame_names, gt)
            for c, v in ((tiny_run, first), (beside, again))]
    assert rows[1]["registered"] == rows[0]["registered"] >= 7, rows
    assert rows[1]["median_centre_error_cm"] < max(1.0, 2 * rows[0]["median_centre_error_cm"]), rows


def test_a_cars_only_video_gets_its_cross_video_features_when_a_second_arrives(tiny_data: Path,
                                                                               tmp_path: Path) -> None:
    """Only the pairs read the cross-video features, so a car's only video is reconstructed without them, in one
    run in this process (no worker, even with two to spare); a second video of its car brings them, in a run of
    their own, and the pair aligns."""
    first, second = scan_data_root(tiny_data)[:2]
    data = tmp_path / "data"
    link_video(first.path, data / first.car_model)
    config = tiny_run_settings(data, tmp_path / "store", workers=2)
    (outcome,) = run_pipeline(config, out=lambda _s: None, stages=("videos", "pairs"))
    assert outcome.success, outcome.failures
    instance = store_instance(config.store_root)
    (run,) = instance.get_runs()
    assert "alignment_features" not in {k.to_user_string() for k in run.asset_selection or ()}
    assert _step_pids(instance, run.run_id) == {os.getpid()}
    assert Store(config.store_root).has(first.car_key, SFM_MODEL, first.video_key)
    assert run_pipeline(config, out=lambda _s: None, stages=("videos", "pairs")) == []  # up to date without them
    link_video(second.path, data / second.car_model)
    lines: list[str] = []
    outcomes = run_pipeline(config, out=lines.append, stages=("videos", "pairs"))
    assert all(o.success for o in outcomes) and len(outcomes) == 3, [o.failures for o in outcomes]
    selected = _runs_by_selection(instance, {run.run_id})
    assert ("alignment_features",) in selected, list(selected)
    assert any(f"{first.label}: cross-video features out of date or missing" in line for line in lines), lines
    assert any(key == ("matches_3d", "similarity_edge") for key in selected), list(selected)
    assert run_pipeline(config, out=lambda _s: None, stages=("videos", "pairs")) == []


def test_a_cars_first_video_keeps_its_run_key_when_a_second_arrives(tmp_path: Path) -> None:
    """A second video arriving while a car's only video is queued or running plans the same run for the first (the
    sensor does not request it again), with the features only a paired video gets; once the first one's chain is
    done without them, they are a run of their own under a new key, and a lone video is then up to date."""
    from assets.registration import (
        CHAIN_STEPS,
        chain_stamps,
        descriptors_stamp,
        model_fingerprint,
        narration_fingerprint,
        plan_registration,
        training_fingerprint,
    )
    from pipeline.common.store import GLOBAL_DESCRIPTORS, NARRATION, TRAINING_POINTS

    videos = {}
    for name in ("a", "b"):
        path = tmp_path / "car" / f"{name}.mp4"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(name.encode())
        videos[name] = VideoSource("car", name, path, None, None)
    a = videos["a"]

    class Recorded:
        def __init__(self, stamps: dict[str, str]) -> None:
            self.stamps = stamps

        def get(self, name: str, car: str, key: str) -> str | None:
            return self.stamps.get(name) if key == "a" else None

    instance = DagsterInstance.ephemeral()
    (alone,) = plan_registration(instance, [a], stamps=Recorded({})).runs
    paired = {r.video_key: r for r in plan_registration(instance, list(videos.values()), stamps=Recorded({})).runs}
    assert "alignment_features" not in alone.asset_names and "alignment_features" in paired["a"].asset_names
    assert paired["a"].run_key == alone.run_key
    chain_done = Recorded({**dict(zip(CHAIN_STEPS, chain_stamps(a), strict=True)), SFM_MODEL: model_fingerprint(a),
                           GLOBAL_DESCRIPTORS: descriptors_stamp(a), NARRATION: narration_fingerprint(a),
                           TRAINING_POINTS: training_fingerprint(a)})
    assert plan_registration(instance, [a], stamps=chain_done).runs == []
    features = next(r for r in plan_registration(instance, list(videos.values()), stamps=chain_done).runs
                    if r.video_key == "a")
    assert features.asset_names == ("alignment_features",) and features.run_key != alone.run_key


def test_forced_runs_redo_the_cross_video_features_of_paired_videos_only(tmp_path: Path) -> None:
    """``--force`` redoes every video's chain, and the cross-video features where its pairs read them: the
    pairs after it need both videos' features (a car's only video has none, as in a plan)."""
    from howto3d.runner import _force_runs

    videos = [VideoSource(car, name, tmp_path / car / f"{name}.mp4", None, None)
              for car, name in (("car_a", "v1"), ("car_a", "v2"), ("car_b", "v1"))]
    runs = {(r.car_key, r.video_key): r.asset_names for r in _force_runs(videos)}
    assert all("sfm_model" in names and "frames" in names for names in runs.values())
    assert {key for key, names in runs.items() if "alignment_features" in names} == {("car_a", "v1"), ("car_a", "v2")}


def test_a_command_counts_the_videos_it_will_see(tiny_data: Path, tmp_path: Path) -> None:
    """What decides whether ``howto3d run`` starts its fork server: the videos of its ``--car``, of every car
    without one, None where the data root cannot be scanned."""
    from howto3d.cli import _videos_in

    car = scan_data_root(tiny_data)[0].car_model
    config = tiny_run_settings(tiny_data, tmp_path / "store", workers=2)
    assert _videos_in(config, None) == _videos_in(config, car) == len(scan_data_root(tiny_data)) == 2
    assert _videos_in(config, "no_such_car") == 0
    assert _videos_in(replace(config, data_root=str(tmp_path / "missing")), None) is None


def test_the_fork_server_starts_only_for_a_command_that_can_fork(monkeypatch: pytest.MonkeyPatch) -> None:
    """A command over one video never forks (one run, no cross-video features beside it): its fork server would
    only take the idle core's time while the command imports."""
    started: list[bool] = []
    monkeypatch.setattr(workers, "worker_context", lambda: started.append(True))
    config = tiny_run_settings(Path("data"), Path("store"), workers=2)
    workers.start_worker_server(config, videos=1)
    workers.start_worker_server(replace(config, workers=1), videos=3)
    assert started == []
    workers.start_worker_server(config, videos=2)
    workers.start_worker_server(config, videos=None)  # a data root it could not scan: as before
    assert started == [True, True]


def test_a_lone_corrupt_video_with_a_worker_to_spare_fails_on_its_frames_alone(tmp_path: Path) -> None:
    """A lone video with a worker to spare reports a bad file as the single run does: its frames fail with the
    video named, in its one run (a car's only video has no cross-video features to run beside it)."""
    car = tmp_path / "data" / "car_a"
    car.mkdir(parents=True)
    (car / "corrupt.mp4").write_bytes(b"\x00not a video" * 4000)
    config = tiny_run_settings(tmp_path / "data", tmp_path / "store", workers=2)
    (outcome,) = run_pipeline(config, out=lambda _s: None, stages=("videos",))
    (step, reason), = outcome.failures.items()
    assert not outcome.success and step == "frames" and "car_a/corrupt" in reason, outcome.failures
    runs = store_instance(config.store_root).get_runs()
    assert len(runs) == 1 and "alignment_features" not in {k.to_user_string() for k in runs[0].asset_selection}


def test_a_lone_videos_side_lane_is_submitted_as_its_sfm_starts_mapping() -> None:
    """Before the mapping the chain's steps use both cores; the side lane is handed over on the SfM step's
    line, at once where the rest has no SfM step, and after the rest where the rest never maps (not at all where
    the frames it reads failed)."""
    from howto3d.progress import RunOutcome
    from howto3d.runner import _rest_and_side

    events: list[str] = []

    class Lines:
        def __init__(self, lines: list[str], failures: dict[str, str] | None = None) -> None:
            self.lines, self.failures = lines, failures or {}

        def one(self, *args: object, out=None, **kwargs: object) -> RunOutcome:  # noqa: ANN001
            for line in self.lines:
                (out or events.append)(line)  # the engine's own printer where none is given
            return RunOutcome("car/v", "job", not self.failures, 0.0, self.failures)

    def submit(part: PlannedRun) -> Future:
        events.append(f"submit {part.asset_names[0]}")
        future: Future = Future()
        future.set_result(None)
        return future

    run = PlannedRun("car", "v", "car/v", ("local_features", "sfm_model"), "new video", "")
    side = replace(run, asset_names=("alignment_features",), lane="side")
    mapping = "    car/v: verified 12 pairs in 0.4 s, mapping"
    _rest_and_side(Lines(["local_features done", mapping, "sfm_model done"]), run, side, submit, events.append)
    assert events == ["local_features done", mapping, "submit alignment_features", "sfm_model done"]
    events.clear()
    _rest_and_side(Lines(["sfm_model failed"]), run, side, submit, events.append)
    assert events == ["sfm_model failed", "submit alignment_features"]
    events.clear()
    with_frames = replace(run, asset_names=("frames", *run.asset_names))
    done, beside = _rest_and_side(Lines(["frames failed"], {"frames": "unreadable video"}), with_frames, side, submit,
                                  events.append)
    assert events == ["frames failed"] and beside is None and not done.success  # the side lane reads the frames
    events.clear()
    _rest_and_side(Lines(["local_features done"]), replace(run, asset_names=("local_features",)), side, submit,
                   events.append)
    assert events == ["submit alignment_features", "local_features done"]
    assert not mapping_begins("    car/v: sfm_model done in 3.1 s") and mapping_begins(mapping)


def test_the_later_steps_modules_import_beside_the_mapping_and_a_missing_one_is_left_to_its_step(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from howto3d.runner import _import_beside
    from pipeline.grounding.supervision import backend_modules

    assert backend_modules(("centre", "hands", "phrase_mil")) == ("mediapipe.tasks.python.vision",)
    (tmp_path / "howto3d_later_module.py").write_text("VALUE = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    _import_beside(("howto3d_no_such_module", "howto3d_later_module")).join(timeout=60)
    assert sys.modules["howto3d_later_module"].VALUE == 3 and "howto3d_no_such_module" not in sys.modules
    monkeypatch.delitem(sys.modules, "howto3d_later_module")


def test_the_runs_in_progress_leave_out_side_lanes() -> None:
    from dagster import DagsterRunStatus
    from dagster._core.test_utils import create_run_for_test

    with DagsterInstance.ephemeral() as instance:
        create_run_for_test(instance, status=DagsterRunStatus.STARTED, tags={"howto3d/video": "car/a"})
        assert runs_in_progress(instance) == 1
        create_run_for_test(instance, status=DagsterRunStatus.STARTED, tags={LANE_TAG: "side"})
        create_run_for_test(instance, status=DagsterRunStatus.SUCCESS, tags={"howto3d/video": "car/b"})
        assert runs_in_progress(instance) == 1  # the chain's SfM still gets every core
        assert runs_in_progress(instance, lanes=True) == 2  # the matching does not while the lane runs
        create_run_for_test(instance, status=DagsterRunStatus.STARTED, tags={"howto3d/video": "car/c"})
        assert runs_in_progress(instance) == 2


def test_a_video_run_splits_into_its_frames_its_side_lane_and_the_rest() -> None:
    run = PlannedRun("car", "v", "car/v", ("frames", "narration", "local_features", "alignment_features",
                                           "sfm_model"), "new video", "")
    frames, side, rest = side_lanes(run)  # type: ignore[misc]
    assert frames is not None and frames.asset_names == ("frames",) and frames.lane == ""
    assert side.asset_names == ("alignment_features",) and side.lane == "side"
    assert rest.asset_names == ("narration", "local_features", "sfm_model") and rest.lane == ""
    up_to_date_frames = side_lanes(replace(run, asset_names=("alignment_features", "sfm_model")))
    assert up_to_date_frames is not None and up_to_date_frames[0] is None
    assert side_lanes(replace(run, asset_names=("frames", "alignment_features"))) is None  # nothing beside it
    assert side_lanes(replace(run, asset_names=("frames", "sfm_model"))) is None  # no side lane
    assert side_lanes(replace(run, kind="pair", asset_names=("matches_3d", "similarity_edge"))) is None


def test_a_side_lane_whose_worker_cannot_start_fails_its_parts_instead_of_waiting(tmp_path: Path) -> None:
    """The side lane's worker is forked before any part is handed to it; where it cannot start (here its store
    cannot be opened), each part's outcome is that error, and the lane closes."""
    from howto3d.runner import _side_worker

    unopenable = tmp_path / "a_file"
    unopenable.write_text("not a store")
    config = tiny_run_settings(tmp_path / "data", unopenable, workers=2)
    part = PlannedRun("car", "video", "car/video", ("alignment_features",), "test", "")
    with _side_worker(config, print) as submit:
        first, second = submit(part), submit(part)
        for outcome in (first, second):
            with pytest.raises(Exception) as failure:
                outcome.result(timeout=240)
            assert not isinstance(failure.value, TimeoutError)
