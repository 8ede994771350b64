"""Code-location load time against the size of the catalogue (issue 13, item 5).

    .venv/bin/python bench/bench_code_location.py --cars 10 100 1000

For each N it writes a data root of N car models with one (empty) video each, then measures in a fresh
process what ``dagster dev`` / ``dagster definitions validate`` pay when the code location loads:
building the ``Definitions`` (``assets.definitions.build_definitions``: every asset, job, schedule and
sensor) and resolving the repository (``Definitions.get_repository_def()``, which validates the asset
graph and builds the jobs); then where the catalogue's size went instead: the new-video sensor's first
tick on a fresh store (the data-root scan, N car and N video partitions to add, N runs to request), and
one car's ``sfm_report`` run once those N video partitions exist (Dagster maps all N partitions of the
input, the IO manager keeps the car's own). Prints a table; ``--json`` writes it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

from howto3d.tables import format_table, print_rows

ROOT = Path(__file__).resolve().parents[1]
PROBE = """
import json, sys, time
t0 = time.perf_counter()
from assets.definitions import build_definitions
from pipeline.settings import Settings
t_import = time.perf_counter() - t0
t1 = time.perf_counter()
defs = build_definitions(Settings(sys.argv[1], sys.argv[2]))
t_build = time.perf_counter() - t1
t2 = time.perf_counter()
repo = defs.get_repository_def()
t_resolve = time.perf_counter() - t2
from dagster import build_sensor_context
from howto3d.runner import store_instance
instance = store_instance(sys.argv[2])
t3 = time.perf_counter()
tick = defs.get_sensor_def("new_video_sensor")(build_sensor_context(instance=instance))
t_tick = time.perf_counter() - t3
for request in tick.dynamic_partitions_requests:
    instance.add_dynamic_partitions(request.partitions_def_name, list(request.partition_keys))
from dagster import AssetKey, materialize
t4 = time.perf_counter()  # one car's sfm_report: Dagster maps all N video partitions, the IO manager keeps 1
result = materialize(list(defs.assets), selection=[AssetKey("sfm_report")], partition_key="car_00000",
                     instance=instance, resources=defs.resources)
t_fan_in = time.perf_counter() - t4
table = result.output_for_node("sfm_report").table
assert result.success and list(table["video"]) == ["v01"], table
print(json.dumps({"import_s": t_import, "build_s": t_build, "resolve_s": t_resolve,
                  "assets": len(repo.assets_defs_by_key), "jobs": len(repo.get_all_jobs()),
                  "schedules": len(repo.schedule_defs), "sensors": len(repo.sensor_defs),
                  "sensor_tick_s": t_tick, "requested_runs": len(tick.run_requests), "car_fan_in_s": t_fan_in}))
"""


def measure(n_cars: int, timeout_s: float) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        for i in range(n_cars):
            (data / f"car_{i:05d}").mkdir(parents=True)
            (data / f"car_{i:05d}" / "v01.mp4").write_bytes(b"")
        try:
            done = subprocess.run([sys.executable, "-c", PROBE, str(data), str(Path(tmp) / "store")], cwd=ROOT,
                                  capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return {"cars": n_cars, "note": f"not finished after {timeout_s:.0f} s"}
        if done.returncode != 0:
            return {"cars": n_cars, "note": done.stderr.strip().splitlines()[-1]}
        row = json.loads(done.stdout.strip().splitlines()[-1])
        return {"cars": n_cars, **row, "load_s": row["build_s"] + row["resolve_s"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cars", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--timeout", type=float, default=600.0, help="per size, seconds")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows = []
    for n in args.cars:
        rows.append(measure(n, args.timeout))
        print(format_table(pd.DataFrame([rows[-1]])), flush=True)
    print_rows(rows, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
