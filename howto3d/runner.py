"""``howto3d run``: register the data root's videos and materialise the asset graph.

Runs go through the same Dagster instance the UI reads (``STORE/.dagster``), one run per
video partition so that a bad video fails only its own run, then the per-car assets. A
progress line is printed for every step.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, wait
from dataclasses import replace
from pathlib import Path
from typing import Protocol

import pandas as pd
from dagster import DagsterInstance, Definitions

from assets.definitions import build_definitions
from assets.migrate import migrate_per_car_keys
from assets.partitions import CAR_JOB, GROUNDING_JOB, GROUNDING_KEY, PHRASE_JOB, STAGE_TAG
from assets.registration import (
    RECONSTRUCTION_CHAIN,
    PlannedRun,
    latest_ids,
    paired_cars,
    plan_pairs,
    plan_registration,
    side_lanes,
    stale_merged_models,
    stored_descriptors,
)
from howto3d.progress import Printer, RunOutcome, progress_logger, run_outcome
from howto3d.safety import launch_tags, store_lock, sweep_dead_runs, sweep_scratch
from howto3d.workers import uses_workers, worker_context
from pipeline.common.artifacts import write_atomic_bytes
from pipeline.common.data_root import VideoSource, car_models, scan_data_root, scan_report
from pipeline.common.store import (
    ALIGNMENT_FEATURES,
    FRAMES,
    GROUNDING_DATA,
    NARRATION,
    SFM_MODEL,
    TRAINING_POINTS,
    Store,
)
from pipeline.grounding.config import TRAINED_BEFORE_OPTION
from pipeline.grounding.supervision import PER_VIDEO_BACKENDS, backend_modules
from pipeline.reconstruction.sanity import IMPORTS as SANITY_IMPORTS
from pipeline.reconstruction.sfm import mapping_begins
from pipeline.settings import DEFAULTS, SETTINGS_FILE, STAGES, Settings, record_settings, stored_settings
from resources.models import stamp_tags

MANAGED_HEADER = "# written by howto3d from STORE/howto3d.toml; remove this line to manage the file yourself\n"


# Dagster's own variable names for a PostgreSQL instance (its Helm chart uses the same): the yaml names them
# with `env:`, so no password is ever written into the store.
POSTGRES_ENV = {"hostname": "DAGSTER_PG_HOST", "port": "DAGSTER_PG_PORT", "username": "DAGSTER_PG_USERNAME",
                "password": "DAGSTER_PG_PASSWORD", "db_name": "DAGSTER_PG_DB"}


def instance_yaml(settings: Settings | None) -> str:
    """``dagster.yaml`` of a store: no telemetry, a run queue sized for the machine (the UI's and the
    sensor's runs are queued: at most ``max_concurrent_runs`` at once, one per-car or grounding run at a
    time, since those fan in over everything and would only contend), and with ``dagster_storage =
    "postgres"`` runs, events and schedules in PostgreSQL (connection from ``DAGSTER_PG_*`` variables)."""
    settings = settings or DEFAULTS
    return MANAGED_HEADER + _storage_yaml(settings) + f"""telemetry:
  enabled: false
concurrency:
  runs:
    max_concurrent_runs: {settings.max_concurrent_runs}
    tag_concurrency_limits:
      - key: "{STAGE_TAG}"
        value: "car"
        limit: 1
      - key: "{STAGE_TAG}"
        value: "grounding"
        limit: 1
"""


def _storage_yaml(settings: Settings) -> str:
    if settings.dagster_storage != "postgres":
        return ""  # SQLite files under STORE/.dagster, Dagster's default
    lines = "".join(f"      {key}:\n        env: {var}\n" for key, var in POSTGRES_ENV.items())
    # SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3; dagster-postgres ships psycopg2
    return "storage:\n  postgres:\n    postgres_db:\n" + lines + "      scheme: postgresql+psycopg2\n"


def check_postgres_env(environ: dict[str, str] | None = None) -> None:
    """A clear error naming the missing variables, before Dagster fails on the first one."""
    env = os.environ if environ is None else environ
    missing = [var for var in POSTGRES_ENV.values() if not env.get(var)]
    if missing:
        raise ValueError(f"dagster_storage postgres: set {', '.join(missing)} (the PostgreSQL server to use)")


def store_instance(store_root: str | Path, settings: Settings | None = None) -> DagsterInstance:
    """The persistent Dagster instance of a store (``STORE/.dagster``; point DAGSTER_HOME at it
    to see the same runs in ``dagster dev``). Its ``dagster.yaml`` is written from the settings while it
    carries howto3d's header line; a file without it is the user's and left alone."""
    home = Store(store_root).dagster_home
    home.mkdir(parents=True, exist_ok=True)
    yaml = home / "dagster.yaml"
    text = yaml.read_text() if yaml.exists() else None
    if settings is not None or text is None:
        wanted = instance_yaml(settings)
        if text is None or (text.startswith(MANAGED_HEADER) and text != wanted):
            write_atomic_bytes(yaml, wanted.encode())
            text = wanted
    if "env: DAGSTER_PG_" in text:
        check_postgres_env()
    return DagsterInstance.from_config(str(home))


def _execute(defs: Definitions, instance: DagsterInstance, job_name: str, label: str, out: Printer,
             partition_key: str | None = None, asset_selection: list | None = None, stage: str = "car",
             lane: str = "") -> RunOutcome:
    job = defs.resolve_job_def(job_name).with_logger_defs({"progress": progress_logger(label, out)})
    t0 = time.perf_counter()
    result = job.execute_in_process(instance=instance, partition_key=partition_key, asset_selection=asset_selection,
                                    raise_on_error=False, run_config={"loggers": {"progress": {}}},
                                    tags=launch_tags(label, stage, lane))
    return run_outcome(label, job_name, result.success, result.all_events, time.perf_counter() - t0)


def _force_runs(videos: list[VideoSource]) -> list[PlannedRun]:
    """Every video's chain again, with its cross-video features where its car has another video (its pairs read
    them; a car's only video has none, as in a plan)."""
    paired = paired_cars(videos)
    return [PlannedRun(v.car_key, v.video_key, v.label, (NARRATION, *RECONSTRUCTION_CHAIN)
                       + ((ALIGNMENT_FEATURES,) if v.car_key in paired else ()), "forced", "") for v in videos]


def run_pipeline(config: Settings, car: str | None = None, force: bool = False,
                 out: Printer = print, stages: tuple[str, ...] = STAGES) -> list[RunOutcome]:
    """Register and materialise everything under ``config.data_root`` (optionally one car).

    ``stages`` limits the work to per-video reconstruction (``videos``), pairwise alignment
    (``pairs``), the per-car assets (``cars``) and/or the shared grounding model (``grounding``).
    One run at a time per store (a second waits for the first, then finds its work done); runs left
    STARTED by a killed process are marked failed first, and a killed step's temporary files removed.
    """
    videos, report = scan_report(config.data_root, car=car, language=config.subtitle_language)
    for line in report.lines():
        out(line)
    if not videos:
        raise FileNotFoundError(f"no videos found under {config.data_root}" + (f" for car {car}" if car else ""))
    with store_lock(config.store_root, out):
        return _run_locked(config, videos, force, out, stages)


def _run_locked(config: Settings, videos: list[VideoSource], force: bool, out: Printer,
                stages: tuple[str, ...]) -> list[RunOutcome]:
    cars = list(car_models(videos))
    _record(config, out)
    instance = store_instance(config.store_root, config)
    sweep_dead_runs(instance, out)
    sweep_scratch(config.store_root, out)
    migrate_per_car_keys(instance, out)
    with _engine(config, instance, out) as (run_config, engine):
        return _plan_and_run(run_config, videos, cars, instance, engine, force, out, stages)


@contextlib.contextmanager
def _engine(config: Settings, instance: DagsterInstance, out: Printer) -> Iterator[tuple[Settings, Engine]]:
    """Where this command's runs execute (here, or their steps on a Dask cluster), with the settings the
    runs use (for Dask, with the address of the scheduler: the configured one or a local cluster's)."""
    if config.executor == "dask":
        from howto3d.dask_runs import dask_settings

        settings = dask_settings(config, out)
    else:
        settings = contextlib.nullcontext(config)
    with settings as run_config:
        yield run_config, make_engine(run_config, instance, out)


def _plan_and_run(config: Settings, videos: list[VideoSource], cars: list[str], instance: DagsterInstance,
                  engine: Engine, force: bool, out: Printer, stages: tuple[str, ...]) -> list[RunOutcome]:
    tags = stamp_tags(config)
    plan = plan_registration(instance, videos, tags=tags)
    plan.apply_partitions(instance)
    runs = _force_runs(videos) if force else plan.runs
    out(f"{len(videos)} video(s) of {len(cars)} car model(s); {len(runs)} need work "
        f"({len(videos) - len(runs)} up to date)")
    outcomes = _run_many(engine, config, runs, out) if "videos" in stages else []
    if "pairs" in stages:  # pairs become ready once both of their videos have an up-to-date model
        pairs = plan_pairs(instance, videos, tags=tags, budget=config.pair_budget,
                           descriptors=stored_descriptors(config.store_root))
        pairs.apply_partitions(instance)
        _report_blocked_pairs(videos, outcomes, out)
        dropped = sum(len(keys) for keys in pairs.removed_partitions.values())
        if dropped:
            out(f"[pairs] pair budget {config.pair_budget}: removed {dropped} out-of-date pair(s) outside the budget")
        if pairs.runs:
            out(f"{len(pairs.runs)} video pair(s) to align")
        outcomes += _run_many(engine, config, pairs.runs, out)
    # The per-car and shared assets are re-derived only when a video or pair changed (or they are missing).
    changed = force or bool(outcomes)
    with_data = latest_ids(instance, GROUNDING_DATA)  # one query for the catalogue, not one per car
    todo_cars = [c for c in cars if changed or c not in with_data]
    if "cars" in stages and todo_cars:  # phrase localisation reads the videos' training points, not the cars
        out("[grounding] phrase_mil: localising narrated phrases across all videos")
        outcomes.append(engine.one(PHRASE_JOB, "phrase_mil", stage="grounding"))
    stale = [] if changed or "cars" not in stages else stale_merged_models(
        instance, [c for c in cars if c not in todo_cars], tags)
    if stale:
        out(f"[car] {len(stale)} car model(s) with a merged model of another code version or refinement setting")
    todo_cars += stale
    for car_key in todo_cars if "cars" in stages else []:
        out(f"[car] {car_key}: per-car assets")
        outcomes.append(engine.one(CAR_JOB, car_key, partition_key=car_key))
    if "grounding" in stages and (changed or todo_cars or not _grounding_current(instance, config)):
        out(f"[grounding] training the shared grounding model over {len(cars)} car model(s)")
        outcomes.append(engine.one(GROUNDING_JOB, "grounding", stage="grounding"))
    if not outcomes:
        out("everything is up to date")
    return outcomes


def _report_blocked_pairs(videos: list[VideoSource], outcomes: list[RunOutcome], out: Printer) -> None:
    """One line per video whose model failed in this run: its pairs are skipped, and why (not new failures).
    A failed narration alone blocks nothing: the pairs need only the models."""
    blocked = {o.label: (step, why) for o in outcomes for step, why in o.failures.items()
               if step in RECONSTRUCTION_CHAIN}
    for video in videos:
        if video.label in blocked:
            step, why = blocked[video.label]
            others = sum(v.car_key == video.car_key and v is not video for v in videos)
            out(f"[pairs] skipped the {others} pair(s) of {video.label}: its {step} failed ({why})")


def _record(config: Settings, out: Printer) -> None:
    """Say what changed against the store's recorded settings, then record the ones this run uses."""
    before = stored_settings(config.store_root)
    changes = config.changes(before) if before is not None else []
    if changes:
        out(f"settings changed since the last run on this store: {'; '.join(changes)} "
            "(what depends on them is re-materialised)")
    record_settings(config)
    if before is None:
        out(f"settings recorded in {Path(config.store_root) / SETTINGS_FILE}")


def _grounding_current(instance: DagsterInstance, config: Settings) -> bool:
    """The latest grounding model was trained with the configured backends, epochs, encoder mode, held-out
    fraction and warm start."""
    event = instance.get_latest_materialization_event(GROUNDING_KEY)
    if event is None or event.asset_materialization is None:
        return False
    meta = {k: v.value for k, v in event.asset_materialization.metadata.items()}
    return (meta.get("requested_backends") == ", ".join(config.grounding_backends)
            and meta.get("epochs") == config.grounding_epochs and meta.get("freeze_encoder") == config.freeze_encoder
            and meta.get("holdout", 0.0) == config.grounding_holdout
            and meta.get("warm_start_epochs", 0) == config.grounding_warm_start
            and meta.get("augment", TRAINED_BEFORE_OPTION["augment"]) == config.grounding_augment
            and meta.get("pooling", TRAINED_BEFORE_OPTION["pooling"]) == config.grounding_pooling)


class Engine(Protocol):
    """Executes one Dagster run of a job (optionally one partition and a subset of its assets)."""

    def one(self, job_name: str, label: str, partition_key: str | None = None, asset_selection: list | None = None,
            stage: str = "car", lane: str = "", out: Printer | None = None) -> RunOutcome:
        """The run's outcome; its progress lines go to ``out`` (default: the engine's printer)."""
        ...


class LocalRuns:
    """Runs in this process (the job's own executor runs its steps)."""

    def __init__(self, config: Settings, instance: DagsterInstance, out: Printer) -> None:
        self.instance, self.out = instance, out
        self.defs = build_definitions(config)

    def one(self, job_name: str, label: str, partition_key: str | None = None, asset_selection: list | None = None,
            stage: str = "car", lane: str = "", out: Printer | None = None) -> RunOutcome:
        return _execute(self.defs, self.instance, job_name, label, out or self.out, partition_key, asset_selection,
                        stage, lane)


def make_engine(config: Settings, instance: DagsterInstance, out: Printer) -> Engine:
    """The engine for ``config.executor`` (for ``dask``, ``config`` names a running scheduler)."""
    if config.executor == "dask":
        from howto3d.dask_runs import DaskRuns

        return DaskRuns(config, instance, out)
    return LocalRuns(config, instance, out)


def _run_many(engine: Engine, config: Settings, runs: list[PlannedRun], out: Printer) -> list[RunOutcome]:
    """The planned partition runs: one after another, or ``config.workers`` at a time from worker processes
    (each stays its own Dagster run, so a bad video still fails only its own)."""
    workers = min(config.workers, len(runs))
    if workers > 1:
        return _run_parallel(config, runs, out, workers)
    lanes = side_lanes(runs[0]) if len(runs) == 1 and uses_workers(config) else None
    if lanes is not None:
        return [_run_beside(engine, config, runs[0], lanes, out)]
    if len(runs) == 1 and config.executor == "local":  # its steps run here (e.g. a car's only video)
        later = _later_modules(runs[0])
        steps_out = _at_mapping(out, lambda: _import_beside(later)) if later else None
        return [_run_one(engine, runs[0], "[1/1]", out, steps_out)]
    return [_run_one(engine, run, f"[{i}/{len(runs)}]", out) for i, run in enumerate(runs, 1)]


def _later_modules(run: PlannedRun) -> tuple[str, ...]:
    """The modules that a run's SfM step imports after its mapping (the sanity check's) and the steps after it: the
    training points run every per-video supervision backend, whatever is trained (resources.build_resources)."""
    sanity = SANITY_IMPORTS if SFM_MODEL in run.asset_names else ()
    return sanity + (backend_modules(PER_VIDEO_BACKENDS) if TRAINING_POINTS in run.asset_names else ())


def _at_mapping(out: Printer, action: Callable[[], object]) -> Printer:
    """``out``, which also calls ``action`` once, on the line in which the SfM step says that its mapping begins."""
    called: list[bool] = []

    def watch(line: str) -> None:
        out(line)
        if not called and mapping_begins(line):
            called.append(True)
            action()

    return watch


def _run_beside(engine: Engine, config: Settings, run: PlannedRun,
                lanes: tuple[PlannedRun | None, PlannedRun, PlannedRun], out: Printer) -> RunOutcome:
    """A lone video's run with a worker to spare: its chain here and its side lane (the cross-video features, which
    only the pairs read) in a worker process; one outcome for the parts. The frames run with the rest of the chain
    where the side lane waits for its mapping (one Dagster run's start and end fewer: 0.2-0.5 s), else first on their
    own. A failure of the frames stops it there, as it stops the single run."""
    frames, side, rest = lanes
    if frames is not None and SFM_MODEL in rest.asset_names:
        frames, rest = None, replace(rest, asset_names=(FRAMES, *rest.asset_names))
    out(f"[1/1] {run.label}: {run.reason}")
    t0 = time.perf_counter()
    with _side_worker(config, out) as submit:  # its fork server imports on the idle core while the frames decode
        outcomes = [_run_part(engine, frames)] if frames is not None else []
        if all(o.success for o in outcomes):
            done, beside = _rest_and_side(engine, rest, side, submit, out, _later_modules(rest))
            outcomes += [done] if beside is None else [done, _outcome(beside, side)]
    failures = {step: why for outcome in outcomes for step, why in outcome.failures.items()}
    return RunOutcome(run.label, run.job_name, all(o.success for o in outcomes), time.perf_counter() - t0, failures)


def _rest_and_side(engine: Engine, rest: PlannedRun, side: PlannedRun, submit: Callable[[PlannedRun], Future],
                   out: Printer, later_modules: tuple[str, ...] = ()) -> tuple[RunOutcome, Future | None]:
    """The rest of a lone video's chain here, and its side lane submitted as the SfM step starts mapping (or at
    once where the rest has no SfM step). Until then the chain's steps take both cores (its extractors take whole
    frames on each, its matching and verification run on both), and COLMAP's incremental mapping runs on one
    thread: the side lane's features fill the other. A rest that fails before it maps submits the side lane
    after it, unless its frames failed (the side lane reads them): then there is no side lane (None). The
    ``later_modules`` that the steps after the SfM import are imported during the mapping (:func:`_import_beside`)."""
    if SFM_MODEL not in rest.asset_names:
        beside = submit(side)
        return _run_part(engine, rest), beside
    submitted: list[Future] = []

    def at_mapping() -> None:
        submitted.append(submit(side))
        if later_modules:
            _import_beside(later_modules)

    done = _run_part(engine, rest, _at_mapping(out, at_mapping))
    if not submitted and FRAMES in done.failures:
        return done, None
    return done, submitted[0] if submitted else submit(side)


def _import_beside(modules: tuple[str, ...]) -> threading.Thread:
    """Import ``modules`` on a thread of their own: started as COLMAP maps, which holds no GIL (a Python thread kept
    78 % of its speed beside it), so the training points' detector (0.8 s of imports) is ready when they start. A
    module that fails to import is left for its step to import again and report."""

    def run() -> None:
        for module in modules:
            with contextlib.suppress(Exception):
                importlib.import_module(module)

    thread = threading.Thread(target=run, name="howto3d-imports", daemon=True)
    thread.start()
    return thread


@contextlib.contextmanager
def _side_worker(config: Settings, out: Printer) -> Iterator[Callable[[PlannedRun], Future]]:
    """``submit(part)``: the part's future outcome from one worker process. The process is started in a thread,
    because the first fork waits for the fork server's imports (3 s), and the parts run here meanwhile; the
    thread only forwards parts, outcomes and progress lines (Dagster runs in this thread alone)."""
    ctx = worker_context()
    parts: queue.SimpleQueue[tuple[PlannedRun, Future] | None] = queue.SimpleQueue()
    environ, cwd = dict(os.environ), os.getcwd()  # the worker's, as this thread's now

    def serve() -> None:
        in_hand: Future | None = None  # the outcome of the part the worker has
        ended = False  # the end of the parts was taken: nothing more is waiting
        try:
            with ctx.Manager() as manager:
                lines = manager.Queue()
                with ProcessPoolExecutor(1, mp_context=ctx, initializer=_worker_init,
                                         initargs=(config, lines, environ, cwd)) as pool:
                    pool.submit(int)  # the pool forks its worker on a first task: now, while the frames decode
                    while (item := parts.get()) is not None:
                        in_hand = item[1]
                        future = pool.submit(_worker_part, item[0])  # raises at once if the worker failed to start
                        while wait([future], timeout=0.2).not_done:
                            _drain(lines, out)
                        _drain(lines, out)
                        _settle(item[1], future)
                        in_hand = None
                    ended = True
        except Exception as exc:  # no worker: the part in hand and every part submitted after it fail with the reason
            if in_hand is not None:
                in_hand.set_exception(exc)
            while not ended and (item := parts.get()) is not None:
                item[1].set_exception(exc)

    thread = threading.Thread(target=serve, name="howto3d-side-lane", daemon=True)
    thread.start()

    def submit(part: PlannedRun) -> Future:
        result: Future = Future()
        parts.put((part, result))
        return result

    try:
        yield submit
    finally:
        parts.put(None)
        thread.join()


def _settle(result: Future, done: Future) -> None:
    exc = done.exception()
    if exc is None:
        result.set_result(done.result())
    else:
        result.set_exception(exc)


def _run_one(engine: Engine, run: PlannedRun, counter: str, out: Printer,
             steps_out: Printer | None = None) -> RunOutcome:
    """The run after its line; its steps' lines go to ``steps_out`` (default: the engine's printer)."""
    out(f"{counter} {run.label}: {run.reason}")
    return _run_part(engine, run, steps_out)


def _run_part(engine: Engine, run: PlannedRun, out: Printer | None = None) -> RunOutcome:
    return engine.one(run.job_name, run.label, run.partition_key, run.asset_keys(), run.kind, run.lane, out=out)


# Worker processes of a parallel ``howto3d run``: each builds its own engine and instance once (models load
# through resources per process, as in any Dagster executor; Dagster is not thread-safe, so no threads) and
# sends its progress lines to the parent.
_WORKER: dict[str, object] = {}


def _worker_init(config: Settings, lines: object, environ: dict[str, str], cwd: str) -> None:
    # the fork server started with this command's environment and folder, which may have changed since
    os.environ.clear()
    os.environ.update(environ)
    os.chdir(cwd)
    out = lines.put  # type: ignore[attr-defined]
    _WORKER.update(engine=make_engine(config, store_instance(config.store_root), out), out=out)


def _worker_run(counter: str, run: PlannedRun) -> RunOutcome:
    return _run_one(_WORKER["engine"], run, counter, _WORKER["out"])  # type: ignore[arg-type]


def _worker_part(run: PlannedRun) -> RunOutcome:
    return _run_part(_WORKER["engine"], run)  # type: ignore[arg-type]


def _run_parallel(config: Settings, runs: list[PlannedRun], out: Printer, workers: int) -> list[RunOutcome]:
    ctx = worker_context()
    with ctx.Manager() as manager:  # a manager's queue: a worker dying mid-write cannot wedge the others
        lines = manager.Queue()
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                                 initargs=(config, lines, dict(os.environ), os.getcwd())) as pool:
            futures = [pool.submit(_worker_run, f"[{i}/{len(runs)}]", run) for i, run in enumerate(runs, 1)]
            pending = set(futures)
            while pending:
                _, pending = wait(pending, timeout=0.2)
                _drain(lines, out)
            _drain(lines, out)
        return [_outcome(future, run) for future, run in zip(futures, runs, strict=True)]


def _drain(lines: object, out: Printer) -> None:
    while True:
        try:
            out(lines.get_nowait())  # type: ignore[attr-defined]
        except queue.Empty:
            return


def _outcome(future: Future, run: PlannedRun) -> RunOutcome:
    """The run's outcome; a worker process that died (a crash in native code) fails only the runs it held."""
    try:
        return future.result()
    except Exception as exc:  # BrokenProcessPool and whatever a dead worker leaves behind
        return RunOutcome(run.label, run.job_name, False, 0.0, {"run": f"worker process died: {exc!r}"})


def reconstruction_summary(config: Settings, outcomes: list[RunOutcome], car: str | None = None) -> pd.DataFrame:
    """One row per video: status (ok / FAILED step) and its model statistics from the store."""
    failures = {o.label: o.failures for o in outcomes if o.failures}
    rows = []
    store = Store(config.store_root)
    for video in scan_data_root(config.data_root, car=car, language=config.subtitle_language):
        model = store.load_if_present(video.car_key, SFM_MODEL, video.video_key)
        row: dict[str, object] = {"video": video.label}
        if model is not None:
            stats = model.stats
            row.update(status="ok", registered=f"{int(stats['registered'])}/{int(stats['frames'])}",
                       points3D=int(stats["points3D"]), reproj_px=float(stats["mean_reprojection_error_px"]),
                       sfm_s=float(stats["sfm_seconds"]))
        else:
            row.update(status="no model")
        failed = failures.get(video.label)
        if failed:
            row["status"] = "FAILED " + ",".join(failed)
        rows.append(row)
    return pd.DataFrame(rows)
