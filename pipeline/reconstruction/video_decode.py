"""Decoding video files with PyAV (FFmpeg's libraries, software decoding on any machine).

- Frame times are presentation timestamps, so a variable-frame-rate phone video gets its true times
  (not ``index / fps``).
- The display matrix is applied: a portrait phone video, stored landscape with a rotation, comes out
  upright, and its stored frames and keypoints are in the upright image.
- Frames are read in one decoding pass when a video is short; a long video (a 20-minute maintenance
  video) is sampled by seeking to each wanted time, so only a few frames per sample are decoded.

Frames are (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np


class VideoOpenError(RuntimeError):
    """The file is not a video FFmpeg can decode (the caller names the video)."""


@dataclass(frozen=True)
class DecodedFrame:
    index: int  # position in decoding order from the start (exact in a full pass, estimated after a seek)
    time: float  # presentation time in seconds from the stream's start
    image: np.ndarray  # (H, W, 3) uint8 RGB, upright


@dataclass(frozen=True)
class VideoInfo:
    frames: int  # video packets in the container (one per frame for every common codec)
    duration_s: float
    fps: float
    start_s: float


@contextlib.contextmanager
def open_stream(path: Path) -> Iterator[tuple[av.container.InputContainer, av.video.stream.VideoStream]]:
    """The container and its first video stream, decoded with FFmpeg's own threads."""
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as exc:
        raise VideoOpenError(f"cannot open {path.name} ({exc.__class__.__name__}: corrupt or unsupported)") from exc
    try:
        if not container.streams.video:
            raise VideoOpenError(f"{path.name} holds no video stream (corrupt, or not a video)")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        yield container, stream
    finally:
        container.close()


def probe(path: Path) -> VideoInfo:
    """Frame count (by demuxing packets, no decoding), duration, rate and start time."""
    with open_stream(path) as (container, stream):
        count = sum(1 for packet in container.demux(stream) if packet.size > 0)
        fps = float(stream.average_rate or stream.guessed_rate or 0.0)
        start = float(stream.start_time * stream.time_base) if stream.start_time is not None else 0.0
        if stream.duration is not None:
            duration = float(stream.duration * stream.time_base)
        elif container.duration is not None:
            duration = container.duration / av.time_base
        else:
            duration = count / fps if fps else 0.0
    return VideoInfo(count, duration, fps, start)


def upright(frame: av.VideoFrame) -> np.ndarray:
    """The frame as RGB with its display rotation applied (``rotation`` is counter-clockwise degrees)."""
    image = frame.to_ndarray(format="rgb24")
    turns = round((frame.rotation or 0) / 90) % 4
    return np.ascontiguousarray(np.rot90(image, turns)) if turns else image


def _seconds(frame: av.VideoFrame, index: int, fps: float, start: float) -> float:
    if frame.time is not None:
        return float(frame.time) - start
    return index / fps if fps else float(index)


def decode_all(path: Path, info: VideoInfo, wanted: set[int] | None = None) -> Iterator[DecodedFrame]:
    """Every frame in presentation order, once (only the ``wanted`` indices converted to RGB and yielded)."""
    with open_stream(path) as (container, stream):
        for index, frame in enumerate(container.decode(stream)):
            if wanted is None or index in wanted:
                yield DecodedFrame(index, _seconds(frame, index, info.fps, info.start_s), upright(frame))


def decode_near(path: Path, info: VideoInfo, times: list[float], count: int) -> list[list[DecodedFrame]]:
    """For each time (seconds from the start, ascending), the ``count`` consecutive frames from the first
    one at or after it: a seek to the keyframe before, then decoding forward."""
    out: list[list[DecodedFrame]] = []
    with open_stream(path) as (container, stream):
        for t in times:
            container.seek(int((t + info.start_s) / stream.time_base), stream=stream, backward=True, any_frame=False)
            group: list[DecodedFrame] = []
            for frame in container.decode(stream):
                seconds = _seconds(frame, 0, info.fps, info.start_s)
                if seconds + 1e-6 < t:
                    continue
                index = round(seconds * info.fps) if info.fps else len(out)
                group.append(DecodedFrame(index, seconds, upright(frame)))
                if len(group) == count:
                    break
            out.append(group)
    return out
