"""Discovery of videos in a data root and their Dagster-safe keys.

Layout (see README): ``DATA/<car_model>/<video_id>.<mp4|mov|mkv|avi>`` with an optional
narration ``<video_id>.srt``/``.vtt`` and ground truth ``<video_id>.gt.json`` beside it, or
``DATA/<car_model>/<video_id>/`` holding ordered images (jpg/png).

Partition keys must avoid Dagster's reserved characters (``| [ ] ,``) and dynamic partition
definition names must match ``[A-Za-z0-9_]+``; ids are therefore sanitised, and the original
names stay available on :class:`VideoSource` so results can be joined back.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

from .content_hash import content_hashes

VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".avi")
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
NARRATION_EXTENSIONS = (".srt", ".vtt")
GROUND_TRUTH_SUFFIX = ".gt.json"

_UNSAFE = re.compile(r"[^A-Za-z0-9_]+")


def sanitise_key(raw: str) -> str:
    """A Dagster-safe key for ``raw``: runs of other characters become ``_``.

    When sanitising changed the name, a short hash of the original is appended so that two
    different raw names (``a b`` and ``a,b``) can never collide.
    """
    cleaned = _UNSAFE.sub("_", raw).strip("_") or "x"
    if cleaned == raw:
        return raw
    digest = hashlib.sha1(raw.encode("utf-8")).hexdigest()[:6]
    return f"{cleaned}_{digest}"


@dataclass(frozen=True)
class VideoSource:
    """One video of a data root: a video file or a folder of ordered images."""

    car_model: str
    video_id: str
    path: Path
    narration: Path | None
    ground_truth: Path | None

    @property
    def car_key(self) -> str:
        return sanitise_key(self.car_model)

    @property
    def video_key(self) -> str:
        return sanitise_key(self.video_id)

    @property
    def is_image_folder(self) -> bool:
        return self.path.is_dir()

    @property
    def label(self) -> str:
        """Human-readable name used in messages: ``car/video``."""
        return f"{self.car_model}/{self.video_id}"

    def fingerprint(self, part: str = "video") -> str:
        """Changes whenever the content of the ``video`` (file or folder) or of its ``narration`` changes.

        Names, sizes and content hashes: a copy of the data root (new paths, new modification times)
        keeps every fingerprint. Hashes are cached by inode and mtime (``content_hash``), so a sensor
        scanning thousands of unchanged videos only ``stat``s them.
        """
        if part == "narration":
            files = [self.narration] if self.narration is not None else []
        else:
            files = sorted(self.path.iterdir()) if self.is_image_folder else [self.path]
        parts = [f"{name}:{size}:{digest}" for name, size, digest in content_hashes(files)]
        return hashlib.sha1("|".join(parts).encode()).hexdigest()[:16]


def _sidecar(folder: Path, stem: str, extensions: tuple[str, ...]) -> Path | None:
    for ext in extensions:
        candidate = folder / f"{stem}{ext}"
        if candidate.is_file():
            return candidate
    return None


def _videos_of_car(car_dir: Path) -> list[VideoSource]:
    videos: list[VideoSource] = []
    for entry in sorted(car_dir.iterdir()):
        if entry.name.startswith("."):
            continue
        if entry.is_dir():
            stem = entry.name
        elif entry.suffix.lower() in VIDEO_EXTENSIONS:
            stem = entry.stem
        else:
            continue
        videos.append(
            VideoSource(
                car_model=car_dir.name,
                video_id=stem,
                path=entry,
                narration=_sidecar(car_dir, stem, NARRATION_EXTENSIONS),
                ground_truth=_sidecar(car_dir, stem, (GROUND_TRUTH_SUFFIX,)),
            )
        )
    return videos


def scan_data_root(root: Path | str, car: str | None = None) -> list[VideoSource]:
    """All videos under ``root``, sorted by car model then video id.

    ``car`` restricts the scan to one car model (raw name or key). Raises
    ``FileNotFoundError`` for a missing root and ``ValueError`` for key collisions.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} does not exist or is not a folder")
    videos: list[VideoSource] = []
    for car_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if car is not None and car not in (car_dir.name, sanitise_key(car_dir.name)):
            continue
        videos.extend(_videos_of_car(car_dir))
    _check_unique(videos)
    return videos


def _check_unique(videos: list[VideoSource]) -> None:
    seen: dict[tuple[str, str], VideoSource] = {}
    for v in videos:
        key = (v.car_key, v.video_key)
        if key in seen:
            other = seen[key]
            raise ValueError(
                f"videos {other.path} and {v.path} map to the same key {key}; rename one of them"
            )
        seen[key] = v


def car_models(videos: list[VideoSource]) -> dict[str, str]:
    """Car key -> raw car model name, in scan order."""
    return {v.car_key: v.car_model for v in videos}


def find_video(root: Path | str, car_key: str, video_key: str) -> VideoSource:
    """The video with these keys, or ``KeyError`` naming what was looked for."""
    for v in scan_data_root(root, car=car_key):
        if v.video_key == video_key:
            return v
    raise KeyError(f"video {car_key}/{video_key} is no longer in data root {root}")
