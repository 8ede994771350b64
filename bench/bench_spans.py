"""Where a lone video's command spends its time, this code against an earlier checkout, pair by pair.

    git worktree add /tmp/base REV
    .venv/bin/python bench/bench_spans.py --against /tmp/base --pairs 6 --json store/bench_spans.json

Each pair runs ``howto3d run --stages videos --workers 2`` on the demo video ``honda_civic_8g/v01_battery`` (a data
root of links, built as ``bench_video.py``'s ``demo1``) into a fresh store, with the code of CHECKOUT and with this
code (CHECKOUT first in odd pairs, this code first in even ones), reading the command's output through a pipe and
stamping every line with the time since the command started. A change of 0.5 s is below a lone video's run-to-run
spread on a shared machine (10-20 %), but it shows in the span it touches: the table gives, per span, each side's
seconds in every pair and the median of the pair-by-pair ratios (this / CHECKOUT). Spans end at the first line that
marks them (``MARKS``); ``exit`` is the time from the summary to the end of the output (every process holding the
pipe gone), ``process`` the command's own process. A second table gives each span's CPU seconds and the cores it
kept busy. ``cpu`` is the CPU time (user and system) of the command and every process it started (its workers' fork
server and workers), sampled every 0.1 s from ``/proc``: each process counts with its last sample.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd

from howto3d.tables import format_table

ROOT = Path(__file__).resolve().parents[1]
# the first progress line of each moment of the command (in order)
MARKS = {"plan": r"need work", "frames": r"\] frames \.\.\.", "descriptors": r"global_descriptors \.\.\.",
         "features": r"\] local_features \.\.\.", "matches": r"\] feature_matches \.\.\.", "sfm": r"sfm_model \.\.\.",
         "mapping": r", mapping$", "training": r"training_points \.\.\.",
         "trained": r"training_points done", "summary": r"^Reconstruction summary"}
SPANS = {"to the end of its output": ("", "eof"), "to its summary": ("", "summary"),
         "the command's process": ("", "process"), "start to the frames": ("", "frames"),
         "frames to the descriptors": ("frames", "descriptors"), "descriptors, XFeat, matching": ("descriptors", "sfm"),
         "of which the descriptors": ("descriptors", "features"), "of which XFeat": ("features", "matches"),
         "of which the matching": ("matches", "sfm"),
         "verification": ("sfm", "mapping"), "mapping to the training points": ("mapping", "training"),
         "the training points": ("training", "trained"), "exit: summary to the end of its output": ("summary", "eof")}


def _cpu_seconds(pid: int) -> float | None:
    """User and system CPU seconds of process ``pid`` itself (not of its reaped children, whose own samples count
    them); None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        found.append(parent)
        try:
            tasks = os.listdir(f"/proc/{parent}/task")
        except OSError:
            continue
        for task in tasks:
            with_children = Path(f"/proc/{parent}/task/{task}/children")
            with contextlib.suppress(OSError):  # the task ended meanwhile
                todo += [int(child) for child in with_children.read_text().split()]
    return found


def sample_cpu(proc: subprocess.Popen, t0: float, every: float = 0.1) -> list[tuple[float, float]]:
    """``(seconds since t0, CPU seconds so far)`` of ``proc`` and its descendants, every ``every`` s until ``proc``
    ends; a process counts with its last sample once it is gone."""
    last: dict[int, float] = {}
    series = []
    while proc.poll() is None:
        for pid in _descendants(proc.pid):
            seconds = _cpu_seconds(pid)
            if seconds is not None:
                last[pid] = seconds
        series.append((time.perf_counter() - t0, sum(last.values())))
        time.sleep(every)
    return series


def cpu_at(series: list[tuple[float, float]], at: float) -> float:
    """The CPU seconds of the last sample at or before ``at`` (0 before the first)."""
    return max((cpu for t, cpu in series if t <= at), default=0.0)


def stamped_run(data: Path, store: Path, car: str, workers: int, code: Path | None, env: dict | None) -> dict:
    """One command into a fresh ``store``: the seconds of each mark, of the output's end and of the process."""
    shutil.rmtree(store, ignore_errors=True)
    cmd = [sys.executable, "-u", "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store), "--car",
           car, "--stages", "videos", "--workers", str(workers)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=code, text=True)
    marks: dict[str, float] = {}
    waiter = threading.Thread(target=lambda: (proc.wait(), marks.__setitem__("process", time.perf_counter() - t0)))
    waiter.start()
    series: list[tuple[float, float]] = []
    sampler = threading.Thread(target=lambda: series.extend(sample_cpu(proc, t0)))
    sampler.start()
    assert proc.stdout is not None
    for line in proc.stdout:
        now = time.perf_counter() - t0
        for name, pattern in MARKS.items():
            if name not in marks and re.search(pattern, line.rstrip()):
                marks[name] = now
    marks["eof"] = time.perf_counter() - t0
    waiter.join()
    sampler.join()
    marks["cpu"] = series[-1][1] if series else float("nan")
    marks["cpu_of"] = {name: cpu_at(series, marks[end]) - (cpu_at(series, marks[start]) if start else 0.0)
                       for name, (start, end) in SPANS.items() if end in marks and (not start or start in marks)}
    marks["returncode"] = proc.returncode
    return marks


def span(marks: dict, start: str, end: str) -> float:
    if end not in marks or (start and start not in marks):
        return float("nan")
    return marks[end] - (marks[start] if start else 0.0)


def report(pairs: list[tuple[dict, dict]]) -> pd.DataFrame:
    rows = []
    for name, (start, end) in SPANS.items():
        base = [span(b, start, end) for b, _ in pairs]
        this = [span(t, start, end) for _, t in pairs]
        ratios = [t / b for b, t in zip(base, this, strict=True) if b > 0]
        rows.append([name, " / ".join(f"{x:.2f}" for x in base), f"{statistics.median(base):.2f}",
                     " / ".join(f"{x:.2f}" for x in this), f"{statistics.median(this):.2f}",
                     f"{statistics.median(ratios):.2f}" if ratios else "-"])
    base, this = [b.get("cpu", float("nan")) for b, _ in pairs], [t.get("cpu", float("nan")) for _, t in pairs]
    ratio = statistics.median(t / b for b, t in zip(base, this, strict=True))
    rows.append(["CPU seconds, the command and its processes", " / ".join(f"{x:.2f}" for x in base),
                 f"{statistics.median(base):.2f}", " / ".join(f"{x:.2f}" for x in this),
                 f"{statistics.median(this):.2f}", f"{ratio:.2f}"])
    return pd.DataFrame(rows, columns=["span", "checkout s", "median", "this code s", "median", "median ratio"])


def cpu_report(pairs: list[tuple[dict, dict]]) -> pd.DataFrame:
    """Per span, each side's median seconds, median CPU seconds and the cores they used on average."""
    rows = []
    for name, (start, end) in SPANS.items():
        row = [name]
        for side in (0, 1):
            wall = statistics.median(span(pair[side], start, end) for pair in pairs)
            cpu = statistics.median(pair[side].get("cpu_of", {}).get(name, float("nan")) for pair in pairs)
            row += [f"{wall:.2f}", f"{cpu:.2f}", f"{cpu / wall:.2f}" if wall > 0 else "-"]
        rows.append(row)
    return pd.DataFrame(rows, columns=["span", "checkout s", "CPU s", "cores", "this code s", "CPU s", "cores"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", type=Path, required=True, metavar="CHECKOUT", help="a checkout of earlier code")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--demo", type=Path, default=ROOT / "data" / "demo", help="demo data root (built if missing)")
    ap.add_argument("--store", type=Path, default=ROOT / "store" / "bench_spans", help="stores go here (wiped)")
    ap.add_argument("--json", help="also write every run's marks to this file")
    args = ap.parse_args()
    import bench_video as video  # this folder: the script's own
    data = video.one_video_root(video.demo_root(args.demo.resolve()), args.store.resolve() / "data")
    checkout = args.against.resolve()
    pairs = []
    for k in range(1, args.pairs + 1):
        def run_base() -> dict:
            return stamped_run(data, args.store.resolve() / "base", video.DEMO_CAR, args.workers, checkout,
                               video.checkout_env(checkout))

        def run_this() -> dict:
            return stamped_run(data, args.store.resolve() / "this", video.DEMO_CAR, args.workers, None, None)

        # the side that runs first alternates: a drift of the machine within a pair favours neither
        if k % 2:
            base, this = run_base(), run_this()
        else:
            this, base = run_this(), run_base()
        video.log(f"pair {k}: {base['eof']:.1f} s against {this['eof']:.1f} s (exit {base['returncode']}, "
                  f"{this['returncode']})")
        pairs.append((base, this))
    if args.json:
        Path(args.json).write_text(json.dumps({"pairs": pairs}, indent=1))
    print(format_table(report(pairs)))
    print("\nCPU seconds per span (medians over the pairs; cores: CPU seconds per second)")
    print(format_table(cpu_report(pairs)))


if __name__ == "__main__":
    main()
