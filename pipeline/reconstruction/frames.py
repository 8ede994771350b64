"""Decoding and sampling of video frames (paper section 3.1: N frames per video).

Sampling strategies: ``random`` (the paper's choice; seeded per video), ``uniform`` (evenly
spaced in time) and ``sharpness`` (the sharpest frame of each of N equal time bins, by the
variance of the Laplacian; avoids motion-blurred frames). A video is a file FFmpeg decodes
(through PyAV, :mod:`pipeline.reconstruction.video_decode`: presentation times, display rotation,
seeking in long videos) or a folder of ordered images. Every frame keeps its *source name*: the
zero-padded decoded index (``000123``) for video files, the file name for image folders.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd

from pipeline.common.artifacts import read_png, write_parquet, write_png
from pipeline.common.data_root import IMAGE_EXTENSIONS, VideoSource
from pipeline.common.parallel import map_frames
from pipeline.reconstruction.video_decode import DecodedFrame, VideoInfo, VideoOpenError, decode_all, decode_near, probe

SAMPLING_STRATEGIES = ("random", "uniform", "sharpness")


class VideoDecodeError(RuntimeError):
    """A video (or image folder) that cannot be read; the message names it and says why."""


@dataclass(frozen=True)
class FrameSamplingConfig:
    num_frames: int = 30
    strategy: str = "sharpness"
    max_long_side: int = 1024
    seed: int = 0
    min_frames: int = 3

    def __post_init__(self) -> None:
        if self.strategy not in SAMPLING_STRATEGIES:
            raise ValueError(f"unknown sampling strategy {self.strategy!r}; use one of {SAMPLING_STRATEGIES}")
        if self.num_frames < 2:
            raise ValueError("num_frames must be at least 2")


@dataclass
class FrameSet:
    """Sampled frames of one video.

    ``images[i]`` is (H, W, 3) uint8 RGB, possibly downscaled by ``scales[i]`` relative to the
    source (a pixel (u, v) of the stored image is (u / s, v / s) in the source frame, with the
    pixel-centre-at-0.5 convention).
    """

    video: str
    names: list[str]
    times: list[float]
    images: list[np.ndarray]
    scales: list[float]
    sharpness: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.names)

    def by_name(self) -> dict[str, np.ndarray]:
        """Source frame name -> stored image."""
        return dict(zip(self.names, self.images, strict=True))

    def table(self) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "name": self.names,
                "time": self.times,
                "width": [im.shape[1] for im in self.images],
                "height": [im.shape[0] for im in self.images],
                "scale": self.scales,
                "sharpness": self.sharpness or [float("nan")] * len(self),
                "file": [f"{i:04d}_{_safe_file(n)}.png" for i, n in enumerate(self.names)],
            }
        )

    def save(self, folder: Path) -> None:
        table = self.table()
        # the PNG codec releases the GIL: every core encodes (0.45 -> 0.25 s for 30 frames of 960 x 540 on two)
        map_frames(lambda item: write_png(folder / "images" / item[1], item[0]),
                   list(zip(self.images, table["file"], strict=True)), threads=-1)
        write_parquet(folder / "frames.parquet", table)
        (folder / "video.txt").write_text(self.video)

    @staticmethod
    def stored_scales(folder: Path) -> dict[str, float]:
        """Frame name -> stored / source size of the frames saved in ``folder``, without reading the images
        ({} where there are none): source pixels (a ground truth's) times the scale are stored-frame pixels."""
        path = folder / "frames.parquet"
        if not path.is_file():
            return {}
        table = pd.read_parquet(path, columns=["name", "scale"])
        return {str(n): float(s) for n, s in zip(table["name"], table["scale"], strict=True)}

    @classmethod
    def load(cls, folder: Path) -> FrameSet:
        table = pd.read_parquet(folder / "frames.parquet")
        return cls(
            video=(folder / "video.txt").read_text(),
            names=[str(n) for n in table["name"]],
            times=[float(t) for t in table["time"]],
            images=map_frames(lambda f: read_png(folder / "images" / f), list(table["file"]), threads=-1),
            scales=[float(s) for s in table["scale"]],
            sharpness=[float(s) for s in table["sharpness"]],
        )


def _safe_file(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", Path(name).stem)


def sharpness_of(image_rgb: np.ndarray, long_side: int = 320) -> float:
    """Variance of the Laplacian of a downscaled grey copy (higher is sharper)."""
    grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY) if image_rgb.ndim == 3 else image_rgb
    s = long_side / max(grey.shape)
    if s < 1:
        grey = cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(grey, cv2.CV_32F).var())


def choose_indices(num_available: int, config: FrameSamplingConfig, key: str,
                   sharpness: np.ndarray | None = None) -> list[int]:
    """Indices (sorted) of the frames to keep out of ``num_available``.

    ``key`` seeds the random strategy so each video gets its own but repeatable sample.
    ``sharpness`` (num_available,) is required by the ``sharpness`` strategy.
    """
    n = min(config.num_frames, num_available)
    if n == num_available:
        return list(range(num_available))
    if config.strategy == "uniform":
        return sorted({int(round(x)) for x in np.linspace(0, num_available - 1, n)})
    if config.strategy == "random":
        seed = int(hashlib.sha1(f"{config.seed}:{key}".encode()).hexdigest()[:8], 16)
        return sorted(np.random.default_rng(seed).choice(num_available, size=n, replace=False).tolist())
    if sharpness is None:
        raise ValueError("the sharpness strategy needs per-frame sharpness values")
    return [int(b[np.argmax(sharpness[b])]) for b in time_bins(num_available, n) if len(b)]


def time_bins(num_available: int, n: int) -> list[np.ndarray]:
    """The ``n`` equal bins of consecutive frame indices the sharpness strategy keeps one frame of."""
    return np.array_split(np.arange(num_available), n)


def _downscale(image: np.ndarray, max_long_side: int) -> tuple[np.ndarray, float]:
    s = max_long_side / max(image.shape[:2])
    if s >= 1:
        return image, 1.0
    h, w = image.shape[:2]
    new_w, new_h = round(w * s), round(h * s)
    small = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
    return small, new_w / w


def _natural_key(path: Path) -> list[object]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def _image_files(source: VideoSource) -> list[Path]:
    return sorted(
        (p for p in source.path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
        key=_natural_key,
    )


def _read_image(source: VideoSource, path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise VideoDecodeError(f"{source.label}: cannot read image {path.name}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _sample_image_folder(source: VideoSource, config: FrameSamplingConfig) -> FrameSet:
    files = _image_files(source)
    if len(files) < config.min_frames:
        raise VideoDecodeError(
            f"{source.label}: image folder holds {len(files)} image(s); at least {config.min_frames} "
            "are needed to reconstruct it"
        )
    sharp = None
    if config.strategy == "sharpness" and len(files) > config.num_frames:
        sharp = np.array([sharpness_of(_read_image(source, f)) for f in files])
    indices = choose_indices(len(files), config, source.video_key, sharp)
    return _frame_set(source, [files[i].name for i in indices], [float(i) for i in indices],
                      [_read_image(source, files[i]) for i in indices], config)


# Up to this many frames a video is decoded once in full (exact sharpness bins); beyond, it is sampled by
# seeking: a 20-minute 1080p video then decodes a few frames per sample, not 36000 (docs/benchmarks.md).
FULL_PASS_FRAMES = 3000
SEEK_CANDIDATES = 6  # consecutive frames compared for sharpness at each seek


def _sample_video_file(source: VideoSource, config: FrameSamplingConfig) -> FrameSet:
    if source.path.stat().st_size == 0:
        raise VideoDecodeError(f"{source.label}: video file {source.path.name} is empty (0 bytes)")
    try:
        info = probe(source.path)
        if info.frames < config.min_frames:
            picked = []
        elif info.frames <= FULL_PASS_FRAMES:
            picked = _one_pass(source, info, config)
        else:
            picked = _by_seeking(source, info, config)
    except (VideoOpenError, av.FFmpegError) as exc:
        raise VideoDecodeError(f"{source.label}: {exc}") from exc
    if len(picked) < min(config.min_frames, config.num_frames):
        raise VideoDecodeError(
            f"{source.label}: only {len(picked)} decodable frame(s) in {source.path.name} "
            f"(corrupt, truncated or empty video; at least {config.min_frames} needed)"
        )
    return _frame_set(source, [f"{f.index:06d}" for f in picked], [f.time for f in picked],
                      [f.image for f in picked], config)


def _one_pass(source: VideoSource, info: VideoInfo, config: FrameSamplingConfig) -> list[DecodedFrame]:
    """Decode every frame once; keep the chosen indices (random, uniform) or each bin's sharpest."""
    n = min(config.num_frames, info.frames)
    if config.strategy != "sharpness" or n == info.frames:
        return list(decode_all(source.path, info, set(choose_indices(info.frames, config, source.video_key))))
    bin_of = np.zeros(info.frames, np.int64)
    for b, members in enumerate(time_bins(info.frames, n)):
        bin_of[members] = b
    best: dict[int, tuple[float, DecodedFrame]] = {}
    for frame in decode_all(source.path, info):
        if frame.index >= info.frames:
            break
        b, sharp = int(bin_of[frame.index]), sharpness_of(frame.image)
        if b not in best or sharp > best[b][0]:
            best[b] = (sharp, frame)
    return [best[b][1] for b in sorted(best)]


def _by_seeking(source: VideoSource, info: VideoInfo, config: FrameSamplingConfig) -> list[DecodedFrame]:
    """Sample a long video by time: the bins' centres (sharpness: the sharpest of a few frames from there;
    uniform: the frame there), or the seeded random frames' times."""
    n, fps = config.num_frames, info.fps or info.frames / max(info.duration_s, 1e-3)
    if config.strategy == "random":  # the same seeded indices as a full pass would pick
        times = [i / fps for i in choose_indices(info.frames, config, source.video_key)]
    else:  # bin centres, never past the last frame
        last = (info.frames - 1) / fps
        times = [min(t, last) for t in ((np.arange(n) + 0.5) * info.frames / n / fps).tolist()]
    candidates = SEEK_CANDIDATES if config.strategy == "sharpness" else 1
    picked: dict[int, DecodedFrame] = {}
    for group in decode_near(source.path, info, times, candidates):
        if group:
            frame = max(group, key=lambda f: sharpness_of(f.image))
            picked.setdefault(frame.index, frame)  # two random times may land on one frame
    return [picked[i] for i in sorted(picked)]


def _frame_set(source: VideoSource, names: list[str], times: list[float], images: list[np.ndarray],
               config: FrameSamplingConfig) -> FrameSet:
    scaled = [_downscale(im, config.max_long_side) for im in images]
    return FrameSet(
        video=source.label,
        names=names,
        times=times,
        images=[im for im, _ in scaled],
        scales=[s for _, s in scaled],
        sharpness=[sharpness_of(im) for im, _ in scaled],
    )


def sample_frames(source: VideoSource, config: FrameSamplingConfig | None = None) -> FrameSet:
    """Decode ``source`` and keep ``config.num_frames`` frames chosen by ``config.strategy``.

    Raises :class:`VideoDecodeError` (naming the video) for empty, corrupt or truncated
    files and folders with too few images.
    """
    config = config or FrameSamplingConfig()
    if source.is_image_folder:
        return _sample_image_folder(source, config)
    return _sample_video_file(source, config)
