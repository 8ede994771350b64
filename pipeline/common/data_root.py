"""Discovery of videos in a data root and their Dagster-safe keys.

Layout (see README): ``DATA/<car_model>/<video_id>.<ext>`` for any container FFmpeg reads
(:data:`VIDEO_EXTENSIONS`, any case) with an optional narration beside it, ``<video_id>.srt``/``.vtt``
or yt-dlp's ``<video_id>.<lang>.srt``/``.vtt`` (the preferred language first, then the plain name,
then any language), and ground truth ``<video_id>.gt.json``; or ``DATA/<car_model>/<video_id>/``
holding ordered images (jpg/png). Whatever is found but not used is listed by :func:`scan_report`.

Partition keys must avoid Dagster's reserved characters (``| [ ] ,``) and dynamic partition
definition names must match ``[A-Za-z0-9_]+``; ids are therefore sanitised (and shortened: store
paths must fit any filesystem's 255-byte names), and the original names stay available on
:class:`VideoSource` so results can be joined back.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

from .content_hash import content_hashes

VIDEO_EXTENSIONS = (".mp4", ".mov", ".m4v", ".mkv", ".webm", ".avi", ".ts", ".mts", ".m2ts", ".mpg", ".mpeg",
                    ".wmv", ".flv", ".3gp", ".ogv")
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
NARRATION_EXTENSIONS = (".srt", ".vtt")
GROUND_TRUTH_SUFFIX = ".gt.json"
DEFAULT_LANGUAGE = "en"
MAX_KEY_LENGTH = 64  # keys name store folders and scratch paths: far below any filesystem's limit

_UNSAFE = re.compile(r"[^A-Za-z0-9_]+")
LANGUAGE_CODE = re.compile(r"^[A-Za-z]{2,3}([-_][A-Za-z0-9]+)*$")  # yt-dlp's en, en-US, pt-BR, en-orig


def sanitise_key(raw: str) -> str:
    """A Dagster-safe key for ``raw``: runs of other characters become ``_``.

    When sanitising changed the name, a short hash of the original is appended so that two
    different raw names (``a b`` and ``a,b``) can never collide.
    """
    cleaned = _UNSAFE.sub("_", raw).strip("_") or "x"
    if cleaned == raw and len(raw) <= MAX_KEY_LENGTH:
        return raw
    digest = hashlib.sha1(raw.encode("utf-8")).hexdigest()[:6]
    return f"{cleaned[:MAX_KEY_LENGTH - 7]}_{digest}"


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


def _subtitle_language(name: str, stem: str) -> str | None:
    """'' for ``<stem>.srt``, the language of yt-dlp's ``<stem>.<lang>.srt``, None for other files."""
    lower = name.lower()
    if not name.startswith(stem) or not lower.endswith(NARRATION_EXTENSIONS):
        return None
    middle = name[len(stem):-4]
    if middle == "":
        return ""
    if middle.startswith(".") and LANGUAGE_CODE.match(middle[1:]):
        return middle[1:]
    return None


def _narration(stem: str, files: list[Path], language: str) -> list[Path]:
    """The subtitle files of video ``stem``, best first: the preferred language (``en`` also takes
    ``en-US``), the plain name, then any language alphabetically; ties prefer ``.srt``."""
    found = [(lang, f) for f in files if (lang := _subtitle_language(f.name, stem)) is not None]

    def rank(item: tuple[str, Path]) -> tuple[int, str, str]:
        lang, f = item
        base = lang.lower().replace("_", "-").split("-")[0]
        order = 0 if base == language.lower() else 1 if lang == "" else 2
        return order, lang, "1" if f.suffix.lower() != ".srt" else "0"

    return [f for _, f in sorted(found, key=rank)]


@dataclass
class ScanReport:
    """Everything a data-root scan found but did not use, by reason (file names, relative to the root)."""

    ignored: dict[str, list[str]] = field(default_factory=dict)

    def add(self, reason: str, name: str) -> None:
        self.ignored.setdefault(reason, []).append(name)

    def lines(self, shown: int = 5) -> list[str]:
        """One line per reason: ``ignored: 2 files with unknown extensions: a.txt, b.gif``."""
        out = []
        for reason, names in self.ignored.items():
            listed = ", ".join(names[:shown]) + (f", ... ({len(names) - shown} more)" if len(names) > shown else "")
            out.append(f"ignored: {len(names)} {reason}: {listed}")
        return out


def _videos_of_car(car_dir: Path, language: str, report: ScanReport) -> list[VideoSource]:
    entries = [e for e in sorted(car_dir.iterdir()) if not e.name.startswith(".")]
    files = [e for e in entries if e.is_file()]
    videos: list[VideoSource] = []
    used: set[Path] = set()
    for entry in entries:
        if entry.is_dir():
            stem = entry.name
        elif entry.suffix.lower() in VIDEO_EXTENSIONS:
            stem = entry.stem
        else:
            continue
        subtitles = _narration(stem, files, language)
        empty = [f for f in subtitles if f.stat().st_size == 0]
        usable = [f for f in subtitles if f not in empty]
        for f in empty:
            report.add("empty subtitle file(s) (their video has no narration from them)", _rel(car_dir, f))
        for f in usable[1:]:
            report.add(f"subtitle file(s) not used (another language or format was preferred for {language})",
                       _rel(car_dir, f))
        # looked up among the listed files: probing `<stem>.gt.json` of a 250-character stem is ENAMETOOLONG
        gt = next((f for f in files if f.name == stem + GROUND_TRUTH_SUFFIX), None)
        used.update([entry, *subtitles, *([gt] if gt else [])])
        videos.append(VideoSource(car_model=car_dir.name, video_id=stem, path=entry,
                                  narration=usable[0] if usable else None, ground_truth=gt))
    for f in files:
        if f in used:
            continue
        if f.name.lower().endswith(NARRATION_EXTENSIONS + (GROUND_TRUTH_SUFFIX,)):
            report.add("subtitle or ground-truth file(s) without a video of the same name", _rel(car_dir, f))
        else:
            report.add("file(s) with unknown extensions (videos: " + ", ".join(VIDEO_EXTENSIONS) + ")",
                       _rel(car_dir, f))
    if not videos:
        report.add("car model folder(s) without any video", car_dir.name + "/")
    return videos


def _rel(car_dir: Path, f: Path) -> str:
    return f"{car_dir.name}/{f.name}"


def scan_data_root(root: Path | str, car: str | None = None, language: str = DEFAULT_LANGUAGE) -> list[VideoSource]:
    """All videos under ``root``, sorted by car model then video id.

    ``car`` restricts the scan to one car model (raw name or key); ``language`` is the preferred
    subtitle language. Raises ``FileNotFoundError`` for a missing root and ``ValueError`` for key
    collisions.
    """
    return scan_report(root, car, language)[0]


def scan_report(root: Path | str, car: str | None = None,
                language: str = DEFAULT_LANGUAGE) -> tuple[list[VideoSource], ScanReport]:
    """:func:`scan_data_root` and what it found but did not use."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} does not exist or is not a folder")
    videos: list[VideoSource] = []
    report = ScanReport()
    for entry in sorted(p for p in root.iterdir() if not p.name.startswith(".")):
        if not entry.is_dir():
            if car is None:
                report.add("file(s) directly in the data root (videos go in DATA/<car_model>/)", entry.name)
            continue
        if car is not None and car not in (entry.name, sanitise_key(entry.name)):
            continue
        videos.extend(_videos_of_car(entry, language, report))
    _check_unique(videos)
    return videos, report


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


def find_video(root: Path | str, car_key: str, video_key: str, language: str = DEFAULT_LANGUAGE) -> VideoSource:
    """The video with these keys, or ``KeyError`` naming what was looked for."""
    for v in scan_data_root(root, car=car_key, language=language):
        if v.video_key == video_key:
            return v
    raise KeyError(f"video {car_key}/{video_key} is no longer in data root {root}")


def link_video(video_file: Path, car_dir: Path) -> None:
    """Symlink a video file and its side files (``<stem>.*``: ground truth, subtitles) into ``car_dir`` of another
    data root, e.g. to run one video of a data root on its own."""
    car_dir.mkdir(parents=True, exist_ok=True)
    for f in video_file.parent.glob(video_file.stem + ".*"):
        (car_dir / f.name).symlink_to(f.resolve())
