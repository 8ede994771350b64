import shutil
from pathlib import Path

import pytest

from pipeline.common import content_hash
from pipeline.common.data_root import sanitise_key, scan_data_root, scan_report


def test_sanitise_keeps_safe_names_and_disambiguates_unsafe_ones() -> None:
    assert sanitise_key("honda_civic_8g") == "honda_civic_8g"
    a, b = sanitise_key("my video, part [1]"), sanitise_key("my video| part 1")
    assert a != b
    for key in (a, b):
        assert not set(key) & set("|[], ")


def _touch(p: Path, data: bytes = b"x") -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


def test_scan_finds_files_folders_and_sidecars(tmp_path: Path) -> None:
    _touch(tmp_path / "Car A" / "v1.mp4")
    _touch(tmp_path / "Car A" / "v1.srt")
    _touch(tmp_path / "Car A" / "v1.gt.json")
    _touch(tmp_path / "Car A" / "shoot 2" / "0001.jpg")
    _touch(tmp_path / "Car A" / "notes.txt")
    _touch(tmp_path / "car_b" / "clip.MOV")
    _touch(tmp_path / "car_b" / "clip.vtt")
    videos = scan_data_root(tmp_path)
    labels = [v.label for v in videos]
    assert labels == ["Car A/shoot 2", "Car A/v1", "car_b/clip"]
    v1 = videos[1]
    assert v1.narration and v1.narration.name == "v1.srt"
    assert v1.ground_truth and v1.ground_truth.name == "v1.gt.json"
    assert videos[0].is_image_folder and videos[0].narration is None
    assert videos[2].narration and videos[2].narration.suffix == ".vtt"
    assert videos[0].car_key.startswith("Car_A_")
    assert [v.label for v in scan_data_root(tmp_path, car="car_b")] == ["car_b/clip"]


def test_fingerprint_changes_with_the_file(tmp_path: Path) -> None:
    p = _touch(tmp_path / "car" / "v.mp4", b"abc")
    (video,) = scan_data_root(tmp_path)
    before = video.fingerprint()
    p.write_bytes(b"abcd")
    assert video.fingerprint() != before
    assert video.fingerprint("narration") == video.fingerprint("narration")


def test_missing_root_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        scan_data_root(tmp_path / "nope")


def test_fingerprint_survives_a_copy_and_caches_the_content_hash(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOWTO3D_HASH_CACHE", str(tmp_path / "cache.sqlite3"))
    src = tmp_path / "data"
    _touch(src / "car" / "v.mp4", b"video bytes" * 1000)
    _touch(src / "car" / "v.srt", b"1\n00:00:00,000 --> 00:00:01,000\nhello\n")
    _touch(src / "car" / "frames" / "0001.jpg", b"jpeg")
    copy = tmp_path / "copy"
    shutil.copytree(src, copy, copy_function=shutil.copyfile)  # like cp -r: new inodes, new mtimes
    for a, b in zip(scan_data_root(src), scan_data_root(copy), strict=True):
        assert a.fingerprint() == b.fingerprint() and a.fingerprint("narration") == b.fingerprint("narration")
    # a scan of unchanged files reads no content: the hashes come from the cache
    calls: list[Path] = []
    real = content_hash.hash_file
    monkeypatch.setattr(content_hash, "hash_file", lambda p: calls.append(p) or real(p))
    video = next(v for v in scan_data_root(copy) if not v.is_image_folder)
    before = video.fingerprint()
    assert calls == []
    (copy / "car" / "v.mp4").write_bytes(b"video bytez" * 1000)  # same size, other content, new mtime
    assert video.fingerprint() != before and len(calls) == 1


def test_fingerprint_without_a_usable_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = _touch(tmp_path / "not_a_folder")
    monkeypatch.setenv("HOWTO3D_HASH_CACHE", str(blocker / "cache.sqlite3"))  # its parent is a file
    _touch(tmp_path / "data" / "car" / "v.mp4", b"abc")
    (video,) = scan_data_root(tmp_path / "data")
    without_cache = video.fingerprint()
    monkeypatch.setenv("HOWTO3D_HASH_CACHE", str(tmp_path / "ok.sqlite3"))
    assert video.fingerprint() == without_cache and (tmp_path / "ok.sqlite3").is_file()


SRT = "1\n00:00:00,500 --> 00:00:02,000\n{text}\n\n2\n00:00:02,500 --> 00:00:04,000\nthen tighten it\n"


def _encode_mov(path: Path, frames: list) -> None:
    """H.264-free MPEG-4 Part 2 in a QuickTime container, as a phone's .MOV would be (PyAV)."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        for f in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(f[..., ::-1].copy(), format="rgb24")))
        container.mux(stream.encode())


def test_downloaded_videos_subtitles_and_odd_names_are_ingested_or_reported(tmp_path: Path) -> None:
    import cv2

    from pipeline.grounding.narration import load_narration
    from pipeline.reconstruction.frames import FrameSamplingConfig, sample_frames
    from tests.conftest import textured_frames, write_video

    car = tmp_path / "site-A"
    car.mkdir()
    frames = textured_frames(12)
    webm = cv2.VideoWriter(str(car / "clip.webm"), cv2.VideoWriter_fourcc(*"VP80"), 10, (320, 240))
    for f in frames:
        webm.write(f)
    webm.release()
    _encode_mov(car / "phone.MOV", frames)
    long_name = "how to replace the cabin air filter " * 7
    long_name = long_name[:250]
    for stem in ("latin", "silent", long_name):
        write_video(car / f"{stem}.avi", frames)
    (car / "clip.en.vtt").write_text("WEBVTT\n\n00:00.500 --> 00:02.000\nremove the cover\n")
    (car / "clip.de.vtt").write_text("WEBVTT\n\n00:00.500 --> 00:02.000\nentfernen Sie die Abdeckung\n")
    (car / "phone.srt").write_bytes(SRT.format(text="unscrew the filter housing").encode("utf-16"))
    (car / "latin.srt").write_bytes(SRT.format(text="dévissez le bouchon").encode("latin-1"))
    (car / "silent.srt").write_bytes(b"")
    (car / f"{long_name}.srt").write_text(SRT.format(text="open the glove box"))
    (car / "notes.txt").write_text("x")
    (car / "thumb.gif").write_bytes(b"GIF89a")
    (car / "orphan.srt").write_text(SRT.format(text="x"))
    (tmp_path / "empty car").mkdir()

    videos, report = scan_report(tmp_path)
    by_id = {v.video_id: v for v in videos}
    assert sorted(by_id) == sorted(["clip", "phone", "latin", "silent", long_name])
    assert by_id["clip"].narration.name == "clip.en.vtt"  # yt-dlp's name, the preferred language
    assert scan_report(tmp_path, language="de")[0][0].narration.name == "clip.de.vtt"
    assert by_id["silent"].narration is None
    lines = report.lines()
    assert any(ln.startswith("ignored: 2 file(s) with unknown extensions")
               and ln.endswith(": site-A/notes.txt, site-A/thumb.gif") for ln in lines), lines
    expected = {"ignored: 1 empty subtitle file(s)": "site-A/silent.srt",
                "ignored: 1 subtitle file(s) not used": "site-A/clip.de.vtt",
                "ignored: 1 subtitle or ground-truth file(s) without a video": "site-A/orphan.srt",
                "ignored: 1 car model folder(s) without any video": "empty car/"}
    for start, name in expected.items():
        assert any(ln.startswith(start) and ln.endswith(name) for ln in lines), (start, lines)
    # every encoding read as text; keys short and unique, the original names kept for people
    assert load_narration("p", by_id["phone"].narration).segments[0].text.startswith("unscrew the filter housing")
    assert load_narration("l", by_id["latin"].narration).segments[0].text.startswith("dévissez le bouchon")
    long_video = by_id[long_name]
    assert len(long_video.video_key) <= 64 and long_video.label == f"site-A/{long_name}"
    assert len({v.video_key for v in videos}) == len(videos)
    config = FrameSamplingConfig(num_frames=4)
    for video in (by_id["clip"], by_id["phone"], long_video):
        sampled = sample_frames(video, config)
        assert len(sampled) == 4 and sampled.images[0].shape[:2] == (240, 320), video.video_id
