"""Synthetic-video renderer benchmark: frames per second per output resolution.

Usage: ``python bench/bench_render.py [--frames 40] [--car honda_civic_8g] [--generate tiny]``

For each resolution it renders a real task path of one car at 2x supersampling and reports render-only fps
(GPU-less llvmpipe rasterisation, read-back and INTER_AREA shrink) and full-pipeline fps (render, camera
effects, H.264 encoding, ground-truth bookkeeping), plus the implied seconds for a 100-frame video.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from synthetic import dataroot as gen
from synthetic import textures as tx
from synthetic.layout import build_layout, car_rng
from synthetic.presets import PRESETS
from synthetic.render import Renderer
from synthetic.video import H264Writer

RESOLUTIONS = ((640, 360), (800, 450), (960, 540))


def bench_resolution(
    renderer: Renderer, layout, width: int, height: int, n: int, out: Path
) -> tuple[float, float]:
    """(render-only fps, full-pipeline fps) over n frames of a battery-task path at width x height."""
    plan = gen.VideoPlan(0, "bench", "battery", False, n, width, height, 10.0)
    shoot = gen.prepare_shoot(layout, 0, plan)
    gen.load_shoot(renderer, layout, shoot)
    poses, times = shoot.path.cam_from_world, shoot.path.times
    renderer.render(shoot.K, poses[0], width, height, shoot.light, 2)
    t0 = time.perf_counter()
    for i in range(n):
        renderer.render(shoot.K, poses[i], width, height, shoot.light, 2, shoot.hand_pose(float(times[i])))
    render_fps = n / (time.perf_counter() - t0)
    writer = H264Writer(out / f"bench_{width}.mp4", width, height, 10.0)
    t0 = time.perf_counter()
    for i in range(n):
        fr = renderer.render(
            shoot.K, poses[i], width, height, shoot.light, 2, shoot.hand_pose(float(times[i]))
        )
        writer.write(shoot.fx.apply(fr.rgb, float(times[i]), np.array([1.0, 0.5])))
        gen._hand_box(fr.ids, 2)
        gen._visible(fr.ids, shoot.K, poses[i], layout.objects, 2, width, height)
    writer.close()
    return render_fps, n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--car", default="honda_civic_8g")
    ap.add_argument("--generate", choices=sorted(PRESETS), help="also time generate() of this preset")
    args = ap.parse_args()
    t0 = time.perf_counter()
    layout = build_layout(args.car, 0)
    layers = tx.generate_textures(car_rng(0, args.car, 1), layout.labels).layers
    setup = time.perf_counter() - t0
    renderer = Renderer()
    renderer.set_textures(layers)
    tris = sum(p.mesh.n_tris for p in layout.parts)
    print(f"scene: {args.car}, {len(layout.parts)} parts, {tris} triangles; layout+textures {setup:.1f} s")
    print("| resolution | render fps (2x SSAA) | full pipeline fps | s per 100-frame video |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for w, h in RESOLUTIONS:
            rfps, ffps = bench_resolution(renderer, layout, w, h, args.frames, Path(tmp))
            print(f"| {w}x{h} | {rfps:.1f} | {ffps:.1f} | {100 / ffps:.1f} |")
        renderer.release()
        if args.generate:
            t0 = time.perf_counter()
            vids = gen.generate(args.generate, 0, Path(tmp) / "root", progress=print)
            print(f"generate('{args.generate}'): {len(vids)} videos in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
