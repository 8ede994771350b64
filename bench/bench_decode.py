"""Frame sampling of a long video: seeking (howto3d's default beyond FULL_PASS_FRAMES) against one full
decoding pass, on a generated 20-minute 1080p H.264 video (the usual maintenance video).

    .venv/bin/python bench/bench_decode.py                 # 20 min, 1920x1080, 30 fps, 30 frames sampled
    .venv/bin/python bench/bench_decode.py --minutes 2     # quicker

The video (a textured scene panning, x264 ultrafast) is written once to data/bench_decode/. Rows: the
sampling strategies through ``sample_frames`` (seek path), and a plain decoding of every frame with
PyAV (the least any full-pass sampler costs: the one-pass path and the previous OpenCV sampler, which
decoded twice, both pay at least this).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import av
import cv2
import numpy as np

from howto3d.tables import print_rows
from pipeline.common.data_root import scan_data_root
from pipeline.reconstruction.frames import FrameSamplingConfig, sample_frames
from pipeline.reconstruction.video_decode import decode_all, probe

ROOT = Path(__file__).resolve().parents[1]


def write_long_video(path: Path, minutes: float, size: tuple[int, int] = (1920, 1080), fps: int = 30) -> None:
    """Encode one minute (at most) of a panning texture with x264, then repeat its packets (stream copy,
    shifted timestamps) up to ``minutes``: a valid long H.264 file without encoding every frame."""
    w, h = size
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((h, w * 3)) * 255).astype(np.uint8), (9, 9), 0)
    texture = cv2.cvtColor(texture, cv2.COLOR_GRAY2RGB)
    clip_minutes = min(minutes, 1.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    clip = path.with_name("clip.part.mp4")
    with av.open(str(clip), "w") as container:
        stream = container.add_stream("libx264", rate=fps, options={"preset": "ultrafast", "g": str(2 * fps)})
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for i in range(int(clip_minutes * 60 * fps)):
            x = int((i * 3) % (2 * w))
            container.mux(stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(texture[:, x:x + w]),
                                                                   format="rgb24")))
        container.mux(stream.encode())
    tmp = path.with_suffix(".part.mp4")
    repeats = int(np.ceil(minutes / clip_minutes))
    with av.open(str(clip)) as source, av.open(str(tmp), "w") as target:
        src = source.streams.video[0]
        out = target.add_stream_from_template(src)
        packets = [p for p in source.demux(src) if p.size > 0]
        step = max(p.pts for p in packets) + packets[1].pts - packets[0].pts
        for r in range(repeats):
            for p in packets:
                p.pts, p.dts, p.stream = p.pts + (step if r else 0), p.dts + (step if r else 0), out
                target.mux(p)
            print(f"  wrote minute {(r + 1) * clip_minutes:g}/{minutes:g}", flush=True)
    clip.unlink()
    tmp.rename(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=20.0)
    parser.add_argument("--num-frames", type=int, default=30)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    data = ROOT / "data" / f"bench_decode_{args.minutes:g}min"
    video = data / "car" / "long.mp4"
    if not video.is_file():
        write_long_video(video, args.minutes)
    (source,) = scan_data_root(data)
    t0 = time.perf_counter()
    info = probe(video)
    rows = [{"method": "probe (demux packets, no decoding)", "frames_kept": 0, "seconds": time.perf_counter() - t0}]
    for strategy in ("sharpness", "uniform", "random"):
        t0 = time.perf_counter()
        fs = sample_frames(source, FrameSamplingConfig(num_frames=args.num_frames, strategy=strategy))
        rows.append({"method": f"sample_frames {strategy} (seeking)", "frames_kept": len(fs),
                     "seconds": time.perf_counter() - t0})
        print(rows[-1], flush=True)
    t0 = time.perf_counter()
    decoded = sum(1 for _ in decode_all(video, info))
    rows.append({"method": f"decode every frame once ({decoded} frames)", "frames_kept": 0,
                 "seconds": time.perf_counter() - t0})
    for row in rows:
        row["seconds"] = round(row["seconds"], 2)
        row["vs_full_pass"] = round(rows[-1]["seconds"] / max(row["seconds"], 1e-9), 1)
    print(f"{video}: {info.frames} frames, {info.duration_s:.0f} s, {info.fps:g} fps")
    print_rows(rows, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
