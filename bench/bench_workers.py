"""Parallel runs: ``howto3d run --workers 1`` against ``--workers N``, and the Dask executor, on the same data
in the same invocation.

    .venv/bin/python bench/bench_workers.py                       # demo preset, one car, videos stage
    .venv/bin/python bench/bench_workers.py --stages videos pairs --workers 1 2
    .venv/bin/python bench/bench_workers.py --stages videos pairs cars grounding --per-stage  # each stage timed
    .venv/bin/python bench/bench_workers.py --workers 2 --dask 2  # local processes vs a local Dask cluster

Renders (once) the ``demo`` preset's first car into ``data/bench_workers`` and runs the pipeline into a
fresh store per worker count, timing the whole ``howto3d run``; prints wall time and the speed-up over
the first count. Both runs use the same frames and settings, so their results must agree: the table
also gives registered frames and mean reprojection error per run.

``cpu_s`` is the whole machine's busy CPU time (``/proc/stat``: user, nice, system, irq) while the command ran,
so run it on an otherwise idle machine; ``cores_busy`` is that divided by the wall time. On a machine of C
cores no worker count can beat C / cores_busy of one worker: printed as ``ceiling``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from howto3d.evaluate import evaluate_sfm
from howto3d.tables import print_rows
from synthetic import PRESETS, generate

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--car", default=PRESETS["demo"].cars[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--dask", type=int, nargs="*", default=[],
                        help="also run with --executor dask on a local Dask cluster of this many workers")
    parser.add_argument("--stages", nargs="+", default=["videos"])
    parser.add_argument("--per-stage", action="store_true",
                        help="run each of --stages as its own command into the same store, timing each")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    data = ROOT / "data" / "bench_workers"
    if not data.is_dir():
        generate(args.preset, 0, data, progress=print, cars=[args.car])
    rows = []
    for executor, n in [("local", n) for n in args.workers] + [("dask", n) for n in args.dask]:
        store = ROOT / "store" / f"bench_workers_{executor}_{n}"
        shutil.rmtree(store, ignore_errors=True)
        cmd = [sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store),
               "--workers", str(n), "--executor", executor, "--keep-going", "--stages"]
        walls: dict[str, float] = {}
        cpu: dict[str, float] = {}
        for stages in [[s] for s in args.stages] if args.per_stage else [args.stages]:
            label, t0, cpu0 = " + ".join(stages), time.perf_counter(), busy_cpu_seconds()
            subprocess.run(cmd + stages, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            walls[label] = round(time.perf_counter() - t0, 1)
            cpu[label] = busy_cpu_seconds() - cpu0
        _, summary = evaluate_sfm(data, store)
        wall = sum(walls.values())
        rows.append({"executor": executor, "workers": n, "wall_s": round(wall, 1),
                     "cpu_s": round(sum(cpu.values()), 1), "cores_busy": round(sum(cpu.values()) / wall, 2),
                     **({f"{k} s": v for k, v in walls.items()} if args.per_stage else {}),
                     "registered": f"{summary['registered']}/{summary['frames']}",
                     "median_centre_error_cm": round(summary["median_centre_error_cm"], 3)})
        print(rows[-1], flush=True)
    for row in rows:
        row["speed-up"] = round(rows[0]["wall_s"] / row["wall_s"], 2)
        for stage in args.stages if args.per_stage else []:
            row[f"{stage} speed-up"] = round(rows[0][f"{stage} s"] / row[f"{stage} s"], 2)
    print_rows(rows, args.json)
    cores = os.cpu_count() or 1
    print(f"ceiling: {cores} cores / {rows[0]['cores_busy']} cores busy with {rows[0]['workers']} worker(s) "
          f"= {cores / rows[0]['cores_busy']:.2f}x at most over that run")
    return 0


def busy_cpu_seconds() -> float:
    """The machine's busy CPU seconds since boot, all cores (``/proc/stat``; NaN where there is none). Worker
    processes forked by a fork server are not children of the command, so its rusage would miss them."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return float("nan")
    user, nice, system, _idle, _iowait, irq, softirq = (int(v) for v in fields[:7])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


if __name__ == "__main__":
    raise SystemExit(main())
