"""Narration parsing: SRT/WebVTT subtitles into timed, sentence-like segments.

Real auto-captions are messy: overlapping cues, "rolling" cues that repeat the previous
line, styling tags (``<c>``, ``<00:00:01.000>``, ``{\\an8}``), music notes and ``[Music]``
annotations. Cues are cleaned, de-duplicated, then merged into segments that end at
sentence punctuation, a pause, or a length cap.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pipeline.common.artifacts import write_parquet


class NarrationError(ValueError):
    """An unreadable or unparsable subtitle file; the message names the file and the reason."""


@dataclass(frozen=True)
class Cue:
    start: float
    end: float
    text: str


_TIME = r"(?:(\d+):)?(\d{1,2}):(\d{2})[.,](\d{1,3})"
_TIMING = re.compile(rf"{_TIME}\s*-->\s*{_TIME}")
_TAGS = re.compile(r"<[^>]*>|\{\\[^}]*\}")
_NOISE = re.compile(r"\[(?:music|applause|laughter|inaudible|noise)[^\]]*\]|[♪♫#]+", re.IGNORECASE)


def _seconds(h: str | None, m: str, s: str, ms: str) -> float:
    return int(h or 0) * 3600 + int(m) * 60 + int(s) + int(ms.ljust(3, "0")) / 1000.0


def clean_text(text: str) -> str:
    text = _NOISE.sub(" ", _TAGS.sub("", text))
    return re.sub(r"\s+", " ", text).strip()


_BOMS = ((b"\xef\xbb\xbf", "utf-8-sig"), (b"\xff\xfe\x00\x00", "utf-32"), (b"\x00\x00\xfe\xff", "utf-32"),
         (b"\xff\xfe", "utf-16"), (b"\xfe\xff", "utf-16"))


def _guess_encoding(raw: bytes) -> list[str]:
    """Encodings to try, most likely first: a byte-order mark's, UTF-16 without one (every other byte
    zero), else UTF-8, Windows-1252 and finally latin-1 (which decodes any byte)."""
    for bom, encoding in _BOMS:
        if raw.startswith(bom):
            return [encoding]
    head = raw[:4096]
    if len(head) >= 4 and head[1::2].count(0) > 0.4 * len(head[1::2]):
        return ["utf-16-le"]
    if len(head) >= 4 and head[0::2].count(0) > 0.4 * len(head[0::2]):
        return ["utf-16-be"]
    return ["utf-8", "cp1252", "latin-1"]


def _read_text(path: Path) -> str:
    """The subtitle file's text in whatever encoding it was saved (UTF-8/16/32, with or without BOM,
    Windows-1252, latin-1); :class:`NarrationError` for binary data."""
    raw = path.read_bytes()
    for encoding in _guess_encoding(raw):
        try:
            text = raw.decode(encoding)
        except UnicodeDecodeError:
            continue
        if "\x00" in text[:4096]:
            break
        return text
    raise NarrationError(f"{path.name}: binary data, not a subtitle file")


def parse_cues(text: str, name: str = "subtitles") -> list[Cue]:
    """Cues of an SRT or WebVTT document, in time order; raises :class:`NarrationError`."""
    cues: list[Cue] = []
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    i = 0
    while i < len(lines):
        m = _TIMING.search(lines[i])
        i += 1
        if not m:
            continue
        start, end = _seconds(*m.groups()[:4]), _seconds(*m.groups()[4:])
        body: list[str] = []
        while i < len(lines) and lines[i].strip() and not _TIMING.search(lines[i]):
            body.append(lines[i])
            i += 1
        cleaned = clean_text(" ".join(body))
        if cleaned and end >= start:
            cues.append(Cue(start, end, cleaned))
    if not cues and text.strip() and not text.lstrip().startswith("WEBVTT"):
        raise NarrationError(f"{name}: no subtitle cue found (expected 'HH:MM:SS,mmm --> HH:MM:SS,mmm' lines)")
    return sorted(cues, key=lambda c: (c.start, c.end))


def _strip_rolling_prefix(previous: str, current: str) -> str:
    """Auto-captions repeat the tail of the previous cue at the start of the next one."""
    prev_words, cur_words = previous.split(), current.split()
    for k in range(min(len(prev_words), len(cur_words)), 0, -1):
        if [w.lower() for w in prev_words[-k:]] == [w.lower() for w in cur_words[:k]]:
            return " ".join(cur_words[k:])
    return current


def deduplicate(cues: list[Cue]) -> list[Cue]:
    out: list[Cue] = []
    for cue in cues:
        text = _strip_rolling_prefix(out[-1].text, cue.text) if out else cue.text
        if text:
            out.append(Cue(cue.start, cue.end, text))
        elif out:  # a pure repeat only extends the previous cue
            out[-1] = Cue(out[-1].start, max(out[-1].end, cue.end), out[-1].text)
    return out


# Words that open a new instruction when a cue starts with them (auto-captions have no punctuation).
_OPENERS = frozenset(str.split("now okay ok so next then alright first hey finally also let's don't make"))


def _opens_segment(current: Cue, cue: Cue, min_words: int) -> bool:
    first = cue.text.split()[0].lower().strip(",.!?") if cue.text.split() else ""
    return first in _OPENERS and len(current.text.split()) >= min_words


def merge_segments(cues: list[Cue], max_gap: float = 1.5, max_words: int = 15, max_duration: float = 6.0,
                   min_words: int = 4) -> list[Cue]:
    """Join cues into sentence-like segments.

    A segment ends at . ! ?, before a pause > ``max_gap`` s, before a cue that starts with an opener
    ("now", "okay", "next", ...; once the segment has ``min_words``), or when joining would exceed
    ``max_words`` words or ``max_duration`` seconds (unpunctuated auto-captions would otherwise merge
    a whole video into one segment).
    """
    segments: list[Cue] = []
    current: Cue | None = None
    for cue in cues:
        if current is None:
            current = cue
        elif (cue.start - current.end > max_gap or _opens_segment(current, cue, min_words)
              or len(current.text.split()) + len(cue.text.split()) > max_words
              or max(current.end, cue.end) - current.start > max_duration):
            segments.append(current)
            current = cue
        else:
            current = Cue(current.start, max(current.end, cue.end), f"{current.text} {cue.text}")
        if current.text.rstrip().endswith((".", "!", "?")):
            segments.append(current)
            current = None
    if current is not None:
        segments.append(current)
    return segments


@dataclass
class Narration:
    """Timed narration segments of one video (possibly empty: a video without subtitles)."""

    video: str
    segments: list[Cue]
    source: str | None

    def table(self) -> pd.DataFrame:
        return pd.DataFrame({"start": [s.start for s in self.segments], "end": [s.end for s in self.segments],
                             "text": [s.text for s in self.segments]})

    def save(self, folder: Path) -> None:
        write_parquet(folder / "segments.parquet", self.table())
        (folder / "source.txt").write_text(self.source or "")

    @classmethod
    def load(cls, folder: Path) -> Narration:
        t = pd.read_parquet(folder / "segments.parquet")
        source = (folder / "source.txt").read_text() or None
        return cls(video=folder.name, segments=[Cue(float(a), float(b), str(c))
                                                for a, b, c in zip(t["start"], t["end"], t["text"], strict=True)],
                   source=source)


def load_narration(video: str, path: Path | None) -> Narration:
    """Parse ``path`` (``.srt``/``.vtt``) into segments; ``None`` gives an empty narration."""
    if path is None:
        return Narration(video=video, segments=[], source=None)
    try:
        text = _read_text(path)
    except OSError as exc:
        raise NarrationError(f"{video}: cannot read narration {path.name}: {exc}") from exc
    except NarrationError as exc:
        raise NarrationError(f"{video}: {exc}") from exc
    try:
        cues = parse_cues(text, path.name)
    except NarrationError as exc:
        raise NarrationError(f"{video}: {exc}") from exc
    return Narration(video=video, segments=merge_segments(deduplicate(cues)), source=path.name)
