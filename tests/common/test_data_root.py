import shutil
from pathlib import Path

import pytest

from pipeline.common import content_hash
from pipeline.common.data_root import sanitise_key, scan_data_root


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
