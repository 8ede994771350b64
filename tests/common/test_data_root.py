from pathlib import Path

import pytest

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
