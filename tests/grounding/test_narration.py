from pathlib import Path

import pytest

from pipeline.grounding.narration import NarrationError, load_narration, parse_cues

SRT = """1
00:00:01,000 --> 00:00:03,500
<i>hey guys</i> welcome back

2
00:00:03,000 --> 00:00:05,000
welcome back today we check

3
00:00:05,000 --> 00:00:07,000
the oil dipstick.

4
00:00:09,000 --> 00:00:10,000
[Music] ♪ ♪

5
00:00:12,000 --> 00:00:14,000
{\\an8}Pull the air filter out!
"""

VTT = """WEBVTT
Kind: captions

00:00:01.000 --> 00:00:02.000 align:start position:0%
first<00:00:01.500><c> words</c>

00:01:02.5 --> 00:01:04.000
second line
"""


def test_srt_cues_are_cleaned_deduplicated_and_merged(tmp_path: Path) -> None:
    p = tmp_path / "v.srt"
    p.write_text(SRT)
    n = load_narration("car/v", p)
    texts = [s.text for s in n.segments]
    assert texts == ["hey guys welcome back today we check the oil dipstick.", "Pull the air filter out!"]
    assert n.segments[0].start == 1.0 and n.segments[0].end == 7.0
    assert n.segments[1].start == 12.0


def test_vtt_with_inline_timestamps() -> None:
    cues = parse_cues(VTT)
    assert [c.text for c in cues] == ["first words", "second line"]
    assert cues[1].start == pytest.approx(62.5)


def test_no_narration_gives_no_segments() -> None:
    assert load_narration("car/v", None).segments == []


@pytest.mark.parametrize("content", [b"this is not a subtitle file at all\nreally not", b"\x00\x01\x02garbage" * 10])
def test_unparsable_subtitles_raise_a_named_error(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "bad.srt"
    p.write_bytes(content)
    with pytest.raises(NarrationError, match="car/v"):
        load_narration("car/v", p)


def test_unpunctuated_auto_captions_split_into_instructions(tmp_path: Path) -> None:
    p = tmp_path / "v.srt"
    p.write_text("1\n00:00:00,100 --> 00:00:01,903\nwhat's up everybody\n\n"
                 "2\n00:00:01,600 --> 00:00:04,097\nhey everyone, quick video today\n\n"
                 "3\n00:00:02,531 --> 00:00:04,956\nnow find the ground cable\n\n"
                 "4\n00:00:04,364 --> 00:00:06,580\nnow undo the positive terminal\n\n"
                 "5\n00:00:20,000 --> 00:00:22,000\nthe air filter box clips come off by hand\n\n"
                 "6\n00:00:22,100 --> 00:00:29,000\nlook how dirty this filter is\n")
    texts = [s.text for s in load_narration("car/v", p).segments]
    assert texts == ["what's up everybody hey everyone, quick video today", "now find the ground cable",
                     "now undo the positive terminal", "the air filter box clips come off by hand",
                     "look how dirty this filter is"]
