from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.common.data_root import scan_data_root
from pipeline.reconstruction.frames import (
    FrameSamplingConfig,
    FrameSet,
    VideoDecodeError,
    choose_indices,
    sample_frames,
)
from tests.conftest import textured_frames, write_video


def _video(tmp_path: Path, n: int = 30) -> Path:
    (tmp_path / "car").mkdir()
    frames = textured_frames(n)
    frames[7] = cv2.GaussianBlur(frames[7], (31, 31), 0)  # one blurred frame
    write_video(tmp_path / "car" / "v.avi", frames)
    return tmp_path


@pytest.mark.parametrize("strategy", ["random", "uniform", "sharpness"])
def test_sampling_keeps_source_names_and_times(tmp_path: Path, strategy: str) -> None:
    (source,) = scan_data_root(_video(tmp_path))
    fs = sample_frames(source, FrameSamplingConfig(num_frames=10, strategy=strategy))
    assert len(fs) == 10
    idx = [int(n) for n in fs.names]
    assert idx == sorted(idx) and len(set(idx)) == 10 and all(len(n) == 6 for n in fs.names)
    np.testing.assert_allclose(fs.times, np.array(idx) / 10.0, atol=1e-6)
    if strategy == "sharpness":
        assert 7 not in idx
    assert fs.images[0].shape == (240, 320, 3)


def test_random_sampling_is_repeatable_per_video_and_differs_between_videos() -> None:
    cfg = FrameSamplingConfig(num_frames=10, strategy="random")
    assert choose_indices(100, cfg, "a") == choose_indices(100, cfg, "a")
    assert choose_indices(100, cfg, "a") != choose_indices(100, cfg, "b")


def test_frame_set_round_trip(tmp_path: Path) -> None:
    (source,) = scan_data_root(_video(tmp_path))
    fs = sample_frames(source, FrameSamplingConfig(num_frames=5, max_long_side=160))
    assert fs.images[0].shape == (120, 160, 3) and fs.scales[0] == pytest.approx(0.5)
    out = tmp_path / "artifact"
    out.mkdir()
    fs.save(out)
    back = FrameSet.load(out)
    assert back.names == fs.names and back.times == fs.times
    np.testing.assert_array_equal(back.images[2], fs.images[2])


def test_image_folder_uses_file_names_in_natural_order(tmp_path: Path) -> None:
    folder = tmp_path / "car" / "photos"
    folder.mkdir(parents=True)
    for i, f in enumerate(textured_frames(12)):
        cv2.imwrite(str(folder / f"img{i}.png"), f)
    (source,) = scan_data_root(tmp_path)
    fs = sample_frames(source, FrameSamplingConfig(num_frames=20))
    assert fs.names == [f"img{i}.png" for i in range(12)]


def test_empty_file_is_named_in_the_error(tmp_path: Path) -> None:
    (tmp_path / "car").mkdir()
    (tmp_path / "car" / "blank.mp4").write_bytes(b"")
    (source,) = scan_data_root(tmp_path)
    with pytest.raises(VideoDecodeError, match=r"car/blank.*empty"):
        sample_frames(source)


def test_corrupt_file_is_named_in_the_error(tmp_path: Path) -> None:
    (tmp_path / "car").mkdir()
    (tmp_path / "car" / "junk.mp4").write_bytes(np.random.default_rng(0).bytes(50_000))
    (source,) = scan_data_root(tmp_path)
    with pytest.raises(VideoDecodeError, match="car/junk"):
        sample_frames(source)


def test_truncated_video_keeps_what_decodes_or_fails_clearly(tmp_path: Path) -> None:
    root = _video(tmp_path, n=40)
    path = root / "car" / "v.avi"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    (source,) = scan_data_root(root)
    fs = sample_frames(source, FrameSamplingConfig(num_frames=10))
    assert 3 <= max(int(n) for n in fs.names) < 40  # only the decodable prefix is sampled
    path.write_bytes(data[:2000])
    with pytest.raises(VideoDecodeError, match="car/v"):
        sample_frames(source)


def test_folder_with_one_image_fails_clearly(tmp_path: Path) -> None:
    folder = tmp_path / "car" / "single"
    folder.mkdir(parents=True)
    cv2.imwrite(str(folder / "a.png"), textured_frames(1)[0])
    (source,) = scan_data_root(tmp_path)
    with pytest.raises(VideoDecodeError, match=r"car/single.*1 image"):
        sample_frames(source)
