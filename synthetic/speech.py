"""Narration as speech recognition hears it (issue 14, item 3): the generator's cues, re-worded the way
auto-captions of a real repair video read.

What :func:`speak` adds to a cue's text, each with its own probability:

- **missing punctuation and case**: auto-captions are lower case without commas or full stops;
- **fillers**: "uh", "um", "like", "you know", "basically" between words;
- **restarts**: the speaker starts over ("you want to you want to pull the dipstick");
- **off-topic chat**: a clause about something else appended to a cue ("my neighbor's dog will not stop");
- **ASR errors**: words misheard as their sound-alikes ("brake" -> "break", "dipstick" -> "dip stick",
  "reservoir" -> "reserve wire");
- **the maker's own part names**: a part named the way the car maker's manuals and owners call it
  ("Ford calls it the air cleaner element", Toyota's "brake master cylinder reservoir").

The cue times and the parts they refer to are unchanged: only the words differ, so the ground truth of
every segment holds. Off by default (``generate(..., speech=True)``, ``howto3d generate --speech``);
:func:`speak_data_root` re-words the narrations of an existing data root without re-rendering its videos.
This module has its own vocabulary; the evaluation queries (``howto3d.ground``, ``bench/queries``) are
written apart from it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .narration import Cue, to_srt

FILLERS = ("uh", "um", "like", "you know", "basically", "kind of", "so")
OFF_TOPIC = (
    "my neighbor's dog will not stop barking",
    "it is freezing out here today",
    "sorry my phone is ringing",
    "hang on the camera fell over",
    "I'll do a video on the brakes later",
    "my kid is helping me today",
)
# sound-alikes an ASR system writes for the words of the trade
MISHEARD = {
    "brake": "break", "dipstick": "dip stick", "reservoir": "reserve wire", "plugs": "plug's", "filter": "filler",
    "coolant": "cool and", "terminal": "terminals", "socket": "sock it", "cable": "cabal", "negative": "native",
    "positive": "positives", "battery": "batter", "spark": "sparks", "housing": "hosing", "cylinder": "cylinders",
    "torque": "talk", "antifreeze": "anti freeze",
}
# what each maker's manuals and owners call the parts (replacing the generic name in a cue)
MAKER_NAMES = {
    "honda": {"air filter": "air cleaner element", "battery": "12 volt battery", "dipstick": "engine oil dipstick",
              "spark plugs": "iridium plugs", "brake fluid reservoir": "brake master cylinder reservoir"},
    "ford": {"air filter": "air cleaner element", "negative terminal": "battery negative post",
             "dipstick": "oil level indicator", "brake fluid reservoir": "brake fluid container",
             "spark plugs": "ignition plugs"},
    "toyota": {"air filter": "air cleaner filter element", "dipstick": "oil level gauge",
               "brake fluid reservoir": "brake master cylinder reservoir", "spark plugs": "plugs",
               "negative terminal": "negative battery terminal"},
}


@dataclass(frozen=True)
class SpeechLevel:
    """Probabilities of each speech property per cue (``misheard``: per eligible word)."""

    filler: float = 0.45
    restart: float = 0.2
    off_topic: float = 0.1
    misheard: float = 0.15
    maker_name: float = 0.5


def maker_of(car: str) -> str:
    """``honda_civic_8g`` -> ``honda``."""
    return car.split("_", 1)[0]


def speak(cues: Sequence[Cue], car: str, rng: np.random.Generator, level: SpeechLevel = SpeechLevel()) -> list[Cue]:
    """The cues with their texts as auto-captions of real speech would read (see the module docstring)."""
    return [replace(c, text=speak_text(c.text, car, rng, level)) for c in cues]


def speak_text(text: str, car: str, rng: np.random.Generator, level: SpeechLevel = SpeechLevel()) -> str:
    """One cue's text, re-worded (lower case, no punctuation, fillers, restarts, off-topic, ASR errors)."""
    text = _maker_names(text.lower(), maker_of(car), rng, level.maker_name)
    words = re.sub(r"[^\w\s']", " ", text).split()
    if not words:
        return text
    words = [MISHEARD[w] if w in MISHEARD and rng.random() < level.misheard else w for w in words]
    if len(words) > 3 and rng.random() < level.restart:
        k = int(rng.integers(1, 4))
        words = words[:k] + words
    if rng.random() < level.filler:
        at = int(rng.integers(0, len(words)))
        words = words[:at] + str(rng.choice(FILLERS)).split() + words[at:]
    if rng.random() < level.off_topic:
        words += str(rng.choice(OFF_TOPIC)).lower().split()
    return " ".join(words)


def _maker_names(text: str, maker: str, rng: np.random.Generator, p: float) -> str:
    for generic, own in MAKER_NAMES.get(maker, {}).items():
        if generic in text and rng.random() < p:
            text = text.replace(generic, own)
    return text


def speak_data_root(src: Path | str, dst: Path | str, seed: int) -> list[Path]:
    """A copy of data root ``src`` at ``dst`` whose narrations (``.srt`` and the ground truth's ``narration``
    texts) are re-worded by :func:`speak`; the video files are hard links (copies across file systems), so
    their fingerprints, and every model built from them, stay the same. Returns the written ``.srt`` files."""
    src, dst = Path(src), Path(dst)
    written = []
    for gt_path in sorted(src.glob("*/*.gt.json")):
        car_dir = dst / gt_path.parent.name
        car_dir.mkdir(parents=True, exist_ok=True)
        stem = gt_path.name[: -len(".gt.json")]
        for video in gt_path.parent.glob(f"{stem}.*"):
            if video.name.endswith((".gt.json", ".srt")):
                continue
            _link(video, car_dir / video.name)
        gt = json.loads(gt_path.read_text())
        rng = np.random.default_rng([seed, 7, *stem.encode()])
        cues = speak([Cue(n["start"], n["end"], n["text"], n["part"]) for n in gt["narration"]], gt["car_model"],
                     rng)
        for entry, cue in zip(gt["narration"], cues, strict=True):
            entry["text"] = cue.text
        gt["speech"] = True
        (car_dir / f"{stem}.gt.json").write_text(json.dumps(gt, indent=1), encoding="utf-8")
        srt = car_dir / f"{stem}.srt"
        srt.write_text(to_srt(cues), encoding="utf-8")
        written.append(srt)
    return written


def _link(src: Path, dst: Path) -> None:
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
