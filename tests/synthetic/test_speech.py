"""Narrations as auto-captions of real speech (synthetic.speech, issue 14 item 3)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from pipeline.grounding.narration import parse_cues
from synthetic.narration import Cue, to_srt
from synthetic.speech import FILLERS, MAKER_NAMES, MISHEARD, OFF_TOPIC, speak, speak_data_root, speak_text

SENTENCES = ["Hi, today I'm working on my Ford Focus.", "pull out the dipstick", "now undo the negative terminal",
             "twist the cap off the brake fluid reservoir", "okay so the air filter is on the left side",
             "unplug the connectors on the spark plugs", "make sure the engine is cool"]


def test_every_speech_property_shows_at_about_its_rate() -> None:
    rng = np.random.default_rng(0)
    spoken = [(s, speak_text(s, car, rng)) for _ in range(60) for s in SENTENCES
              for car in ("ford_focus_mk3", "toyota_prius_xw20", "honda_civic_8g")]
    texts = [t for _, t in spoken]
    assert all(t == t.lower() and not re.search(r"[,.!?]", t) for t in texts)  # ASR: no case, no punctuation
    fillers = np.mean([any(f" {f} " in f" {t} " for f in FILLERS) for t in texts])
    restarts = np.mean([t.split()[0] == t.split()[1] or t.split()[:2] == t.split()[2:4] for t in texts])
    off_topic = np.mean([any(o.lower() in t for o in OFF_TOPIC) for t in texts])
    misheard = np.mean([any(w in t.split() or w in t for w in MISHEARD.values()) for t in texts])
    makers = np.mean([any(own in t for names in MAKER_NAMES.values() for own in names.values()
                          if own not in s.lower()) for s, t in spoken])
    assert 0.3 < fillers < 0.75 and 0.05 < restarts < 0.35 and 0.03 < off_topic < 0.2, (fillers, restarts, off_topic)
    assert 0.15 < misheard < 0.8 and 0.1 < makers < 0.6, (misheard, makers)
    # deterministic by the random stream
    assert speak_text(SENTENCES[3], "ford_focus_mk3", np.random.default_rng(5)) == speak_text(
        SENTENCES[3], "ford_focus_mk3", np.random.default_rng(5))


def test_speak_keeps_the_cue_times_and_parts() -> None:
    cues = [Cue(0.1, 2.0, "hey guys welcome back to the channel", None),
            Cue(3.0, 5.5, "pull out the dipstick", "dipstick")]
    spoken = speak(cues, "honda_civic_8g", np.random.default_rng(1))
    assert [(c.start, c.end, c.part) for c in spoken] == [(c.start, c.end, c.part) for c in cues]


def test_a_data_root_reworded_keeps_its_videos_and_truth(tmp_path: Path) -> None:
    src, dst = tmp_path / "data", tmp_path / "spoken"
    car = src / "ford_focus_mk3"
    car.mkdir(parents=True)
    (car / "v01_oil_level.mp4").write_bytes(b"not really a video")
    cues = [Cue(0.5, 2.5, "Hi, today I'm working on my Ford Focus.", None),
            Cue(3.0, 6.0, "pull out the dipstick", "dipstick"), Cue(6.5, 9.0, "read the level on the dipstick",
                                                                    "dipstick")]
    (car / "v01_oil_level.srt").write_text(to_srt(cues))
    gt = {"car_model": "ford_focus_mk3", "narration": [
        {"start": c.start, "end": c.end, "text": c.text, "object": c.part, "part": c.part} for c in cues]}
    (car / "v01_oil_level.gt.json").write_text(json.dumps(gt))
    (written,) = speak_data_root(src, dst, seed=3)
    video = dst / "ford_focus_mk3" / "v01_oil_level.mp4"
    assert video.read_bytes() == b"not really a video"
    assert video.stat().st_ino == (car / "v01_oil_level.mp4").stat().st_ino  # a hard link: same fingerprint
    parsed = parse_cues(written.read_text())
    new_gt = json.loads((dst / "ford_focus_mk3" / "v01_oil_level.gt.json").read_text())
    assert [(c.start, c.end) for c in parsed] == [(c.start, c.end) for c in cues]
    assert [n["text"] for n in new_gt["narration"]] == [c.text for c in parsed] != [c.text for c in cues]
    assert [n["object"] for n in new_gt["narration"]] == [c.part for c in cues] and new_gt["speech"] is True
    assert (car / "v01_oil_level.srt").read_text() == to_srt(cues)  # the source is untouched
