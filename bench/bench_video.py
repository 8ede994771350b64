"""One video's reconstruction before and after the speed-ups of issue 12, item 1, side by side in one run.

    .venv/bin/python bench/bench_video.py --json store/bench_video.json          # demo car + real sequences
    .venv/bin/python bench/bench_video.py --only demo --configs after

*before* is the previous default (``--video-pairing exhaustive --ba-schedule colmap``: every frame pair matched
and verified, COLMAP's bundle-adjustment schedule), *after* the current one (sequential pairs within a window of
5 plus 3 retrieved loop closures per frame, the video BA schedule); ``--configs`` may add ``global`` (after, with
GLOMAP's global mapper) and ``fast`` (``--preset fast``). Each configuration runs ``howto3d run --stages videos
--workers 1`` (one process, so COLMAP has both cores, as a user's single video) into a fresh store, and is scored
with ``howto3d eval sfm --json``. Sets:
  demo        the demo preset's first car model (4 videos, 30 frames each; ``howto3d synth --preset demo``
              builds data/demo when it is missing);
  demo1, demo60
              its first video alone, at 30 and at 60 frames (issue 12: a 60-frame video within 2.5x the
              30-frame time);
  fountain_p11, fox_phone, temple_sparse_ring
              the real sequences of bench/bench_real.py (every frame; fox every 3rd), built from
              ../shared/data/real.
Reported per set and configuration: command wall time, per-video seconds, frame pairs matched, the SfM step's
seconds (verification + mapping + sanity check, from the stored models), registered frames and the median
camera-centre error (eval's units: cm; fox's arbitrary unit x 100) and their ratios to the set's first row.
``--against CHECKOUT`` measures a code change: each configuration also runs with the code of CHECKOUT (a git worktree
of an earlier commit), right before this code's run:

    git worktree add /tmp/base HEAD~1
    .venv/bin/python bench/bench_video.py --only demo1 demo60 --configs after --against /tmp/base

``--repeat K`` runs each configuration K times, alternating with CHECKOUT's runs (rows ``#1`` ... ``#K``): on a shared
machine one pair of runs is not enough to see a 10 % change. ``--configs fast`` is ``--preset fast``; code older
than the preset has no flag for it, so leave it out of ``--against-configs``:

    .venv/bin/python bench/bench_video.py --only demo1 --configs after fast --workers 2 --repeat 3 \\
        --against /tmp/base0 --against-configs after
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd

from howto3d.tables import format_table
from pipeline.common.data_root import link_video
from pipeline.common.store import Store

ROOT = Path(__file__).resolve().parents[1]
HOWTO3D = str(Path(sys.executable).parent / "howto3d")
CONFIGS = {
    "before": ["--video-pairing", "exhaustive", "--ba-schedule", "colmap"],
    "after": [],
    "global": ["--mapper", "global"],
    "fast": ["--preset", "fast"],
}
REAL = ("fountain_p11", "fox_phone", "temple_sparse_ring")
SETS = ("demo", "demo1", "demo60", *REAL)
DEMO_CAR = "honda_civic_8g"


def log(msg: str) -> None:
    print(f"[bench_video {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_bench_real() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_real", ROOT / "bench" / "bench_real.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def demo_root(path: Path) -> Path:
    if not (path / DEMO_CAR).is_dir():
        log(f"building {path} (howto3d synth --preset demo)")
        subprocess.run([HOWTO3D, "synth", "--preset", "demo", "--out", str(path)], check=True, stdout=sys.stderr)
    return path


def one_video_root(demo: Path, out: Path, video: str = "v01_battery") -> Path:
    """A data root of links to one demo video and its side files."""
    shutil.rmtree(out, ignore_errors=True)
    link_video(demo / DEMO_CAR / f"{video}.mp4", out / DEMO_CAR)
    return out


def set_source(name: str, demo: Path, real: Path, scratch: Path) -> tuple[Path, str, list[str]]:
    """(data root, car, extra run flags) of a set."""
    if name == "demo":
        return demo, DEMO_CAR, []
    if name in ("demo1", "demo60"):  # one video in its own command: the 30- and 60-frame times compare
        frames = "60" if name == "demo60" else "30"
        return one_video_root(demo, scratch / f"{name}_data"), DEMO_CAR, ["--num-frames", frames]
    return real, name, ["--num-frames", "1000"]


def checkout_env(code: Path) -> dict[str, str]:
    """This process's environment with the checkout ``code`` first on PYTHONPATH (run it with ``cwd=code`` too)."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(code), os.environ.get("PYTHONPATH")]))}


def run_config(data: Path, store: Path, car: str, flags: list[str], code: Path | None = None,
               workers: int = 1) -> dict[str, object]:
    """One configuration into a fresh ``store``; ``code``: a checkout of other code to run instead (its
    folder first on PYTHONPATH and the working directory, so that ``howto3d`` and the worker processes its fork
    server starts, whose module path begins with the working directory, all import that code's packages)."""
    shutil.rmtree(store, ignore_errors=True)
    # `python -m howto3d.cli` rather than the console script: it runs the checkout's own entry point, whichever
    cmd = [sys.executable, "-m", "howto3d.cli", "run", "--data", str(data), "--store", str(store), "--car", car,
           "--stages", "videos", "--workers", str(workers), "--keep-going", *flags]
    env = checkout_env(code) if code else None
    log(("PYTHONPATH=" + str(code) + " " if code else "") + shlex.join(cmd))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=sys.stderr, stderr=sys.stderr, check=False, env=env, cwd=code)
    wall = time.perf_counter() - t0
    sfm = subprocess.run([HOWTO3D, "eval", "sfm", "--data", str(data), "--store", str(store), "--json"],
                         capture_output=True, text=True, check=False)
    rows = json.loads(sfm.stdout[sfm.stdout.index("{"):])["videos"] if sfm.returncode == 0 else []
    rows = [r for r in rows if r["video"].startswith(f"{car}/")]
    return {"wall_s": wall, "returncode": proc.returncode, "videos": [_video_row(store, r) for r in rows]}


def _video_row(store: Path, row: dict[str, object]) -> dict[str, object]:
    car, video = str(row["video"]).split("/", 1)
    artifacts = Store(store)
    model = artifacts.load_if_present(car, "sfm_model", video)
    matches = artifacts.load_if_present(car, "feature_matches", video)
    return {**row, "sfm_seconds": model.stats.get("sfm_seconds") if model else None,
            "pairs": len(matches.pairs) if matches else None}


def summary(result: dict[str, object]) -> dict[str, float]:
    videos = result["videos"]
    assert isinstance(videos, list)
    def med(key: str) -> float:
        values = [float(v[key]) for v in videos if v.get(key) is not None and np.isfinite(float(v[key]))]
        return float(np.median(values)) if values else float("nan")
    return {"wall_s": float(result["wall_s"]), "per_video_s": float(result["wall_s"]) / max(len(videos), 1),
            "pairs": med("pairs"), "sfm_s": med("sfm_seconds"),
            "registered": sum(int(v["registered"]) for v in videos), "frames": sum(int(v["frames"]) for v in videos),
            "median_cm": med("median_centre_error_cm"), "max_cm": med("max_centre_error_cm")}


def report(results: dict[str, dict[str, dict[str, object]]]) -> str:
    header = ["set", "config", "wall s", "s / video", "pairs / video", "SfM step s", "registered",
              "median err", "max err", "time ratio", "error ratio"]
    rows = []
    for name, by_config in results.items():
        base = summary(next(iter(by_config.values()))) if len(by_config) > 1 else None  # the first row
        for config, result in by_config.items():
            s = summary(result)
            rows.append([name, config, f"{s['wall_s']:.0f}", f"{s['per_video_s']:.1f}", f"{s['pairs']:.0f}",
                         f"{s['sfm_s']:.1f}", f"{s['registered']}/{s['frames']}", f"{s['median_cm']:.3g}",
                         f"{s['max_cm']:.3g}",
                         f"{s['per_video_s'] / base['per_video_s']:.2f}" if base else "-",
                         f"{s['median_cm'] / base['median_cm']:.2f}" if base else "-"])
    return format_table(pd.DataFrame(rows, columns=header))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=SETS, default=list(SETS))
    ap.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=["before", "after"])
    ap.add_argument("--demo", type=Path, default=ROOT / "data" / "demo", help="demo data root (built if missing)")
    ap.add_argument("--real", type=Path, default=ROOT / "data" / "bench_real", help="real data root to build")
    ap.add_argument("--src", type=Path, default=ROOT.parent / "shared" / "data" / "real")
    ap.add_argument("--store", type=Path, default=ROOT / "store" / "bench_video", help="stores go here (wiped)")
    ap.add_argument("--against", type=Path, metavar="CHECKOUT",
                    help="a checkout of earlier code (git worktree add CHECKOUT REV): every configuration runs with "
                         "it first ('<config> @ base'), then with this code, one after the other")
    ap.add_argument("--against-configs", nargs="+", choices=list(CONFIGS), metavar="CONFIG",
                    help="the configurations CHECKOUT runs (default: every one of --configs; leave out those its "
                         "code has no flags for)")
    ap.add_argument("--workers", type=int, default=1,
                    help="howto3d run --workers (default 1: one process, COLMAP on every core)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run each configuration this many times, interleaved with --against's (default 1)")
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args()
    t0 = time.perf_counter()
    demo = demo_root(args.demo.resolve()) if {"demo", "demo1", "demo60"} & set(args.only) else args.demo
    real_sets = [n for n in args.only if n in REAL]
    if real_sets:
        load_bench_real().build_data_root(args.src, args.real.resolve(), real_sets, 3)
    results: dict[str, dict[str, dict[str, object]]] = {}
    for name in args.only:
        data, car, flags = set_source(name, demo, args.real.resolve(), args.store.resolve())
        results[name] = {}
        for k in range(1, args.repeat + 1):  # interleaved: base, this, base, this, ...
            for c in args.configs:
                run = f" #{k}" if args.repeat > 1 else ""
                if args.against and c in (args.against_configs or args.configs):
                    results[name][f"{c} @ base{run}"] = run_config(
                        data, args.store.resolve() / f"{name}_{c}_base", car, flags + CONFIGS[c],
                        args.against.resolve(), args.workers)
                results[name][f"{c}{run}"] = run_config(data, args.store.resolve() / f"{name}_{c}", car,
                                                        flags + CONFIGS[c], workers=args.workers)
    table = report(results)
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "wall_s": time.perf_counter() - t0}, indent=1,
                                              default=float))
    print(table)
    print(f"\n(whole benchmark {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
