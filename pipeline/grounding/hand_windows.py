"""The ``hands`` supervision inside each narration segment's time window (paper section 4.1, issue 14).

The sampled SfM frames are too few for a hand detector: a 30-frame sample of a 12 s video gives each
narration segment about three frames, and a hand is visible (and detected) on a small share of frames. So the
detector runs on the video's own frames inside each segment's window [start, end], decoded once for all
segments; each detection is carried to the registered frame nearest in time (at most ``max_gap_s`` away) and
back-projected through that frame's camera (its pixel scaled to the stored frame). The camera moves little in
that gap; the error this adds is measured in docs/benchmarks.md.
"""

from __future__ import annotations

import queue
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.grounding.narration import Cue
from pipeline.reconstruction.frames import FrameSet
from pipeline.reconstruction.video_decode import DecodedFrame, VideoInfo, decode_all, decode_near, probe


@dataclass(frozen=True)
class HandWindowConfig:
    per_segment: int = 3  # most confident detections kept per segment
    max_gap_s: float = 1.0  # a detection farther than this from every registered frame is dropped
    stride: int = 1  # detect on every stride-th frame of a window
    # at most this many window frames per video, evenly spread (a 20-minute narrated video would otherwise
    # send tens of thousands of frames through the detector, about 50 ms each)
    max_frames: int = 240


@dataclass(frozen=True)
class HandDetection:
    """One detection carried to a registered frame: its name, the pixel there (stored resolution), the
    detector's confidence and the time of the decoded frame it came from."""

    frame: str
    xy: np.ndarray  # (2,)
    confidence: float
    time: float


Detector = Callable[[np.ndarray], list[tuple[float, np.ndarray]]]  # HandLocator.detect


def window_frame_indices(segments: Sequence[Cue], fps: float, frames: int, stride: int = 1,
                         max_frames: int | None = None) -> list[int]:
    """Frame indices (from the stream's start, at ``fps``) inside any segment's window, every ``stride``-th,
    ascending; at most ``max_frames`` of them, evenly spread."""
    wanted: set[int] = set()
    for seg in segments:
        first, last = int(np.ceil(seg.start * fps)), int(np.floor(seg.end * fps))
        wanted.update(range(max(first, 0), min(last, frames - 1) + 1, max(stride, 1)))
    ordered = sorted(wanted)
    if max_frames is not None and len(ordered) > max_frames > 0:
        ordered = [ordered[i] for i in np.unique(np.linspace(0, len(ordered) - 1, max_frames).round().astype(int))]
    return ordered


def _decoded(path: Path, info: VideoInfo, indices: list[int]) -> Iterator[DecodedFrame]:
    """The frames at ``indices``: one decoding pass when they are a good share of the video, else a seek to
    each (a long video with a few narrated stretches)."""
    if len(indices) * 4 >= info.frames or not info.fps:
        yield from decode_all(path, info, set(indices))
        return
    for group in decode_near(path, info, [i / info.fps for i in indices], 1):
        yield from group


def nearest_registered(time: float, frames: FrameSet, registered: set[str]) -> tuple[str, float] | None:
    """The registered sampled frame nearest to ``time``: (name, gap in seconds), or None without one."""
    cands = [(abs(t - time), n) for n, t in zip(frames.names, frames.times, strict=True) if n in registered]
    if not cands:
        return None
    gap, name = min(cands)
    return name, gap


def _detected(decoded: Iterator[DecodedFrame],
              detectors: Sequence[Detector]) -> Iterator[tuple[DecodedFrame, list[tuple[float, np.ndarray]]]]:
    """Each decoded frame with its detections, in order. With several detectors (independent instances: one is not
    safe to call from two threads) each frame is detected by one of them on a thread of its own while the next
    frames decode; a few frames per thread are in flight, so a long video's windows are never all in memory."""
    if len(detectors) <= 1:
        yield from ((frame, detectors[0](frame.image)) for frame in decoded)
        return
    idle: queue.SimpleQueue[Detector] = queue.SimpleQueue()
    for detector in detectors:
        idle.put(detector)

    def detect(frame: DecodedFrame) -> tuple[DecodedFrame, list[tuple[float, np.ndarray]]]:
        detector = idle.get()
        try:
            return frame, detector(frame.image)
        finally:
            idle.put(detector)

    with ThreadPoolExecutor(len(detectors), thread_name_prefix="howto3d-hands") as pool:
        pending: deque[Future] = deque()
        for frame in decoded:
            pending.append(pool.submit(detect, frame))
            if len(pending) >= 2 * len(detectors):
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def hand_window_detections(path: Path, segments: Sequence[Cue], frames: FrameSet, registered: set[str],
                           detect: Detector | Sequence[Detector], tip_index: Sequence[int],
                           config: HandWindowConfig | None = None) -> dict[int, list[HandDetection]]:
    """Segment index -> its kept detections (most confident first; empty when none).

    ``detect`` is the detector's per-image call (``HandLocator.detect``: (confidence, (21, 2) landmarks)
    per hand, most confident first), or several such calls of independent detectors to share the frames
    between threads (the same detections: each frame is detected as it would be alone); ``tip_index`` picks the
    landmarks whose mean is the point.
    """
    config = config or HandWindowConfig()
    detectors = [detect] if callable(detect) else list(detect)
    info = probe(path)
    wanted = window_frame_indices(segments, info.fps or 1.0, info.frames, config.stride, config.max_frames)
    scales = dict(zip(frames.names, frames.scales, strict=True))
    found: dict[int, list[HandDetection]] = {i: [] for i in range(len(segments))}
    for decoded, hands in _detected(_decoded(path, info, wanted), detectors):
        target = nearest_registered(decoded.time, frames, registered) if hands else None
        if target is None or target[1] > config.max_gap_s:
            continue
        confidence, landmarks = hands[0]
        h, w = decoded.image.shape[:2]
        tip = np.clip(landmarks[list(tip_index)].mean(axis=0), 0, [w - 1, h - 1])
        scale = scales[target[0]]
        detection = HandDetection(target[0], (tip + 0.5) * scale - 0.5, float(confidence), decoded.time)
        for i, seg in enumerate(segments):
            if seg.start <= decoded.time <= seg.end:
                found[i].append(detection)
    return {i: sorted(d, key=lambda x: (-x.confidence, x.time))[: config.per_segment] for i, d in found.items()}
