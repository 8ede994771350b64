from fractions import Fraction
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


def _write_with_pyav(path: Path, frames: list[np.ndarray], pts_ms: list[int], rotation: int = 0) -> None:
    """MPEG-4 in Matroska with the given presentation times (ms) and display rotation."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=30)
        stream.width, stream.height, stream.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        stream.codec_context.time_base = Fraction(1, 1000)
        if rotation:
            stream.set_display_rotation(rotation)
        for image, pts in zip(frames, pts_ms, strict=True):
            frame = av.VideoFrame.from_ndarray(image[..., ::-1].copy(), format="rgb24")
            frame.pts, frame.time_base = pts, Fraction(1, 1000)
            container.mux(stream.encode(frame))
        container.mux(stream.encode())


def test_variable_frame_rate_video_gets_its_presentation_times(tmp_path: Path) -> None:
    (tmp_path / "car").mkdir()
    pts = [0, 33, 66, 200, 233, 600, 633, 666, 1500, 1533]  # a phone pausing, then catching up
    _write_with_pyav(tmp_path / "car" / "vfr.mkv", textured_frames(len(pts)), pts)
    (source,) = scan_data_root(tmp_path)
    fs = sample_frames(source, FrameSamplingConfig(num_frames=20))
    assert fs.names == [f"{i:06d}" for i in range(len(pts))]
    np.testing.assert_allclose(fs.times, np.array(pts) / 1000, atol=2e-3)  # index / fps would be 0.03 * i


def test_rotated_phone_video_comes_out_upright(tmp_path: Path) -> None:
    (tmp_path / "car").mkdir()
    stored = textured_frames(6)
    for f in stored:
        f[:40, :60] = (0, 0, 255)  # a red block in the stored top-left corner (BGR)
    _write_with_pyav(tmp_path / "car" / "portrait.mp4", stored, [i * 33 for i in range(6)], rotation=-90)
    (source,) = scan_data_root(tmp_path)
    fs = sample_frames(source, FrameSamplingConfig(num_frames=6))
    image = fs.images[0]
    assert image.shape[:2] == (320, 240)  # stored 320x240 landscape, shown portrait
    # the display rotation FFmpeg's players apply (OpenCV's automatic orientation is the reference)
    cap = cv2.VideoCapture(str(source.path))
    ok, reference = cap.read()
    assert ok and reference.shape[:2] == (320, 240)
    diff = np.abs(image.astype(int) - reference[..., ::-1].astype(int)).mean()
    assert diff < 4.0, diff
    red = (image[..., 0] > 200) & (image[..., 2] < 60)
    ys, xs = np.nonzero(red)
    assert xs.mean() > 240 - 40 and ys.mean() < 60  # -90 degrees: top-left of the stored frame is top-right


def test_long_video_is_sampled_by_seeking(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline.reconstruction import frames as frames_module

    root = _video(tmp_path, n=60)
    (source,) = scan_data_root(root)
    full = sample_frames(source, FrameSamplingConfig(num_frames=6, strategy="uniform"))
    monkeypatch.setattr(frames_module, "FULL_PASS_FRAMES", 10)  # treat the 60-frame video as long
    decoded = []
    real_near = frames_module.decode_near
    monkeypatch.setattr(frames_module, "decode_near", lambda *a: decoded.append(a) or real_near(*a))
    for strategy in ("uniform", "sharpness", "random"):
        fs = sample_frames(source, FrameSamplingConfig(num_frames=6, strategy=strategy))
        assert len(fs) == 6 and fs.times == sorted(fs.times) and fs.images[0].shape[:2] == full.images[0].shape[:2]
        bins = np.floor(np.array(fs.times) / (60 / 10) * 6).astype(int)  # the video is 6 s long at 10 fps
        if strategy != "random":
            assert sorted(set(bins)) == list(range(6)), (strategy, fs.times)  # one frame per time bin
        for name, t in zip(fs.names, fs.times, strict=True):
            assert abs(int(name) / 10 - t) < 0.051  # names are the frame index the time stands for
    assert len(decoded) == 3
