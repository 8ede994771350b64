"""Throughput a user can plan with (issue 12, item 4): the whole pipeline at the default settings, end to end.

    .venv/bin/python bench/bench_throughput.py                                   # the demo, as the README runs it
    .venv/bin/python bench/bench_throughput.py --car honda_civic_8g --num-frames 60 --json store/throughput.json

Runs ``howto3d run`` (every stage, the default workers: one per core) into a fresh store, as a user would, and
reports from that one run:
- the run: wall seconds, videos per hour and sampled frames per second end to end, the machine's busy cores, and
  the peak resident memory of the largest process (the command, the fork server or a worker: each process's own
  high-water mark, ``VmHWM`` in ``/proc/PID/status``, sampled every 0.2 s over the command's process tree);
- each step: how many partitions it ran, its seconds in all and per partition (Dagster's step durations, which
  include reading the inputs and writing the artifact), and for the per-frame steps frames per second of one
  worker;
- the store: megabytes per partition of each asset (``du`` of its folders) and per video in all;
- the result it is: registered frames and the median camera-centre error of ``eval sfm``, so the figures are those of
  a normal run.

The data root defaults to ``data/demo`` (``howto3d synth --preset demo`` builds it when missing). Run it on an
otherwise idle machine: the busy cores are the whole machine's.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
from bench_workers import busy_cpu_seconds  # this folder: the script's own

from howto3d.evaluate import evaluate_sfm
from howto3d.tables import format_table
from pipeline.common.data_root import scan_data_root
from pipeline.common.store import VIDEO_ASSETS, Store
from synthetic import generate

ROOT = Path(__file__).resolve().parents[1]
PER_FRAME_STEPS = ("frames", "global_descriptors", "local_features", "alignment_features")
MB = 1024 * 1024


class PeakMemory:
    """The largest ``VmHWM`` (peak resident set of one process) over a process and its descendants, sampled on a
    thread; processes that come and go between two samples are seen if they live longer than the interval."""

    def __init__(self, pid: int, interval_s: float = 0.2) -> None:
        self.pid, self.interval_s = pid, interval_s
        self.peak_kb: dict[int, tuple[int, str]] = {}  # pid -> (VmHWM kB, name)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        while not self._stop.wait(self.interval_s):
            processes = _processes()
            for pid in _descendants(self.pid, processes):
                kb = processes[pid][1]
                if kb > self.peak_kb.get(pid, (0, ""))[0]:
                    self.peak_kb[pid] = (kb, _command_line(pid))

    def stop(self) -> tuple[float, str]:
        """(GB, what) of the largest process seen."""
        self._stop.set()
        self._thread.join()
        if not self.peak_kb:
            return float("nan"), "-"
        kb, name = max(self.peak_kb.values())
        return kb / MB, name


def _processes() -> dict[int, tuple[int, int]]:
    """pid -> (parent pid, VmHWM kB) of every process, from one read of each ``/proc/PID/status``."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = dict(line.split(":", 1) for line in (entry / "status").read_text().splitlines() if ":" in line)
            found[int(entry.name)] = (int(fields["PPid"]), int(fields.get("VmHWM", "0 kB").split()[0]))
        except (OSError, KeyError, ValueError):
            continue
    return found


def _descendants(root: int, processes: dict[int, tuple[int, int]]) -> list[int]:
    """``root`` and every process below it that is still alive."""
    children: dict[int, list[int]] = collections.defaultdict(list)
    for pid, (ppid, _kb) in processes.items():
        children[ppid].append(pid)
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        if pid in processes:
            found.append(pid)
            todo += children.get(pid, [])
    return found


def _command_line(pid: int) -> str:
    try:
        parts = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return ""
    return " ".join(part.decode(errors="replace") for part in parts[:3])[:80]


def run_pipeline_command(data: Path, store: Path, car: str | None, num_frames: int,
                         workers: int | None) -> dict[str, object]:
    cmd = [sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store),
           "--num-frames", str(num_frames), *(["--car", car] if car else []),
           *(["--workers", str(workers)] if workers else [])]
    cpu0, t0 = busy_cpu_seconds(), time.perf_counter()
    process = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    memory = PeakMemory(process.pid)
    code = process.wait()
    wall = time.perf_counter() - t0
    peak_gb, peak_what = memory.stop()
    if code != 0:
        raise SystemExit(f"howto3d run failed with exit code {code}: {' '.join(cmd)}")
    return {"wall_s": wall, "cores_busy": (busy_cpu_seconds() - cpu0) / wall, "peak_gb": peak_gb,
            "peak_process": peak_what}


def step_seconds(store: Path, run_ids: list[str] | None = None) -> dict[str, list[float]]:
    """Step key -> the durations of its successful runs (those of ``run_ids``, default every run), from the store's
    Dagster instance."""
    from dagster import DagsterEventType

    from howto3d.runner import store_instance

    instance = store_instance(store)
    seconds: dict[str, list[float]] = collections.defaultdict(list)
    for run in instance.get_runs():
        if run_ids is not None and run.run_id not in run_ids:
            continue
        for record in instance.get_records_for_run(run.run_id, of_type=DagsterEventType.STEP_SUCCESS).records:
            event = record.event_log_entry.dagster_event
            seconds[event.step_key].append(event.event_specific_data.duration_ms / 1000)
    return seconds


def store_megabytes(store: Path) -> dict[str, tuple[int, float]]:
    """Asset -> (partitions, MB in all) over every car model's folders of the store."""
    sizes: dict[str, list[float]] = collections.defaultdict(list)
    for car in sorted(p for p in Store(store).artifacts.iterdir() if p.is_dir()):
        for asset in sorted(p for p in car.iterdir() if p.is_dir()):
            for part in asset.iterdir():
                sizes[asset.name].append(sum(f.stat().st_size for f in part.rglob("*") if f.is_file()) / MB)
    return {asset: (len(v), sum(v)) for asset, v in sizes.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT / "data" / "demo", help="data root (demo built if missing)")
    parser.add_argument("--car", help="one car model of the data root (default: all)")
    parser.add_argument("--num-frames", type=int, default=30, help="frames sampled per video (the default 30)")
    parser.add_argument("--workers", type=int, help="howto3d run --workers (default: its own, one per core)")
    parser.add_argument("--store", type=Path, default=ROOT / "store" / "bench_throughput", help="wiped first")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if not args.data.is_dir():
        generate("demo", 0, args.data, progress=print)
    videos = [v for v in scan_data_root(args.data) if args.car in (None, v.car_model)]
    if not videos:
        raise SystemExit(f"no videos of {args.car or 'any car model'} in {args.data}")
    shutil.rmtree(args.store, ignore_errors=True)
    print(f"howto3d run: {len(videos)} videos, {args.num_frames} frames each, into {args.store}", flush=True)
    run = run_pipeline_command(args.data, args.store, args.car, args.num_frames, args.workers)
    _, summary = evaluate_sfm(args.data, args.store)
    frames = len(videos) * args.num_frames
    run_row = {"videos": len(videos), "frames": frames, "wall_s": round(run["wall_s"], 1),
               "videos_per_hour": round(3600 * len(videos) / run["wall_s"], 1),
               "frames_per_s": round(frames / run["wall_s"], 2), "cores_busy": round(run["cores_busy"], 2),
               "peak_gb_one_process": round(run["peak_gb"], 2), "peak_process": run["peak_process"],
               "registered": f"{summary['registered']}/{summary['frames']}",
               "median_centre_error_cm": round(summary["median_centre_error_cm"], 4), "cores": os.cpu_count()}
    steps = [{"step": step, "partitions": len(v), "s": round(sum(v), 1), "s_per_partition": round(sum(v) / len(v), 2),
              "frames_per_s_one_worker": (round(args.num_frames * len(v) / sum(v), 1)
                                          if step in PER_FRAME_STEPS else "")}
             for step, v in sorted(step_seconds(args.store).items(), key=lambda kv: -sum(kv[1]))]
    sizes = store_megabytes(args.store)
    per_video = sum(mb for asset, (_n, mb) in sizes.items() if asset in VIDEO_ASSETS) / len(videos)
    store_rows = [{"asset": a, "partitions": n, "mb": round(mb, 1), "mb_per_partition": round(mb / n, 2)}
                  for a, (n, mb) in sorted(sizes.items(), key=lambda kv: -kv[1][1])]
    store_rows.append({"asset": "(per video: its own assets)", "partitions": len(videos), "mb": "",
                       "mb_per_partition": round(per_video, 1)})
    print(format_table(pd.DataFrame(steps)))
    print(format_table(pd.DataFrame(store_rows)))
    print(format_table(pd.DataFrame([run_row])))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"run": run_row, "steps": steps, "store": store_rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
