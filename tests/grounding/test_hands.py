"""The ``hands`` supervision backend: MediaPipe's hand landmarker on a real photograph of a hand
(OpenCV's sample ``messi5.jpg`` from the Debian package opencv-doc, when installed) and on the
synthetic videos' rendered hands, whose true boxes are in the ground truth."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("mediapipe")
from pipeline.grounding.supervision import HandLocator  # noqa: E402

REAL_HAND_PHOTOS = [Path(os.environ.get("HOWTO3D_HAND_PHOTO", "/nonexistent")),
                    Path(__file__).resolve().parents[2] / ".venv/share/howto3d-test-data/messi5.jpg",
                    Path("/usr/share/doc/opencv-doc/examples/data/messi5.jpg")]


@pytest.fixture(scope="module")
def locator() -> Iterator[HandLocator]:
    with HandLocator() as hands:
        yield hands


def test_finds_the_hand_in_a_real_photograph(locator: HandLocator) -> None:
    photo = next((p for p in REAL_HAND_PHOTOS if p.is_file()), None)
    if photo is None:
        pytest.skip("no real hand photograph (install opencv-doc or set HOWTO3D_HAND_PHOTO)")
    image = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
    hands = locator.detect(image)
    assert hands and hands[0][0] > 0.5
    point = locator.locate(image)
    assert point is not None
    if photo.name == "messi5.jpg":  # the raised hand, upper middle of the 548x342 photo
        assert 330 < point[0] < 420 and 120 < point[1] < 210, point
    assert locator.locate(np.full((240, 320, 3), 128, np.uint8)) is None  # a blank frame has no hand


def test_detections_on_rendered_hands_lie_on_the_hand(locator: HandLocator, tiny_data: Path) -> None:
    hits = total = 0
    for gt_file in sorted(tiny_data.glob("*/*.gt.json")):
        frames = json.loads(gt_file.read_text())["frames"]
        cap = cv2.VideoCapture(str(gt_file.with_name(gt_file.name.replace(".gt.json", ".mp4"))))
        for f in frames:
            ok, bgr = cap.read()
            if not ok or f["hand_box"] is None or f["hand_fraction"] < 0.03:
                continue
            total += 1
            point = locator.locate(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            if point is not None:
                x0, y0, x1, y1 = f["hand_box"]
                assert x0 - 20 <= point[0] <= x1 + 20 and y0 - 20 <= point[1] <= y1 + 20, (point, f["hand_box"])
                hits += 1
    assert total > 0 and hits > 0, (hits, total)



def _hand_runs(truth: list[dict], min_fraction: float = 0.03) -> list[tuple[float, float]]:
    """[start, end] seconds of each run of consecutive frames that show the rendered hand."""
    runs, start, last = [], None, None
    for f in truth:
        shown = f["hand_box"] is not None and f["hand_fraction"] >= min_fraction
        if shown and start is None:
            start = f["time"]
        if not shown and start is not None:
            runs.append((start, last))
            start = None
        last = f["time"]
    return runs + ([(start, last)] if start is not None else [])


def test_hand_windows_detect_on_every_window_frame_and_find_the_rendered_hand(locator: HandLocator,
                                                                                tiny_data: Path) -> None:
    """Issue 14: the detector runs on every frame of the video inside a narration segment's window (not only
    on the few sampled frames), each detection is carried to the nearest registered frame, and what it finds
    on the synthetic renders lies on the true hand."""
    from pipeline.common.data_root import scan_data_root
    from pipeline.grounding.hand_windows import HandWindowConfig, hand_window_detections
    from pipeline.grounding.narration import Cue
    from pipeline.grounding.supervision import FINGERTIPS
    from pipeline.reconstruction.frames import FrameSamplingConfig, sample_frames

    found = 0
    for video in scan_data_root(tiny_data):
        truth = json.loads(video.ground_truth.read_text())["frames"]
        # one narration segment over each stretch that shows the hand (where a narrator says what they touch)
        segments = [Cue(a, b, "remove the part") for a, b in _hand_runs(truth)]
        frames = sample_frames(video, FrameSamplingConfig(num_frames=8))
        registered = set(frames.names[::2])  # half the sampled frames "registered"
        seen: list[np.ndarray] = []

        def counting(image: np.ndarray, seen: list = seen) -> list:
            seen.append(image)
            return locator.detect(image)

        windows = hand_window_detections(video.path, segments, frames, registered, counting, FINGERTIPS,
                                         HandWindowConfig(per_segment=50, max_gap_s=10.0))
        in_windows = [f for f in truth if any(c.start - 1e-6 <= f["time"] <= c.end + 1e-6 for c in segments)]
        assert len(seen) == len(in_windows) > len(segments)  # every frame of every window, decoded once
        for i, detections in windows.items():
            for d in detections:
                assert d.frame in registered
                gap = abs(d.time - frames.times[frames.names.index(d.frame)])
                others = [abs(d.time - t) for n, t in zip(frames.names, frames.times, strict=True) if n in registered]
                assert gap == min(others) and segments[i].start - 1e-6 <= d.time <= segments[i].end + 1e-6
                f = min(truth, key=lambda f: abs(f["time"] - d.time))  # the decoded frame it was found on
                x0, y0, x1, y1 = f["hand_box"]
                s = frames.scales[frames.names.index(d.frame)]
                x, y = (d.xy + 0.5) / s - 0.5
                assert x0 - 20 <= x <= x1 + 20 and y0 - 20 <= y <= y1 + 20, (video.label, d, f["hand_box"])
                found += 1
    assert found > 0


def test_hand_windows_on_two_detectors_give_the_one_detectors_detections(locator: HandLocator,
                                                                         tiny_data: Path) -> None:
    """A lone run shares the windows' frames between two detectors on two threads: every frame is detected once,
    by one of them, and the kept detections are those of one detector to the last digit."""
    from pipeline.common.data_root import scan_data_root
    from pipeline.grounding.hand_windows import HandWindowConfig, hand_window_detections
    from pipeline.grounding.narration import Cue
    from pipeline.grounding.supervision import FINGERTIPS
    from pipeline.reconstruction.frames import FrameSamplingConfig, sample_frames

    video = scan_data_root(tiny_data)[0]
    truth = json.loads(video.ground_truth.read_text())["frames"]
    segments = [Cue(a, b, "remove the part") for a, b in _hand_runs(truth)]
    frames = sample_frames(video, FrameSamplingConfig(num_frames=8))
    config = HandWindowConfig(per_segment=50, max_gap_s=10.0)
    alone = hand_window_detections(video.path, segments, frames, set(frames.names), locator.detect, FINGERTIPS, config)
    calls = {"first": 0, "second": 0}
    with HandLocator() as second:
        def counted(name: str, detector: HandLocator):  # noqa: ANN202
            def detect(image: np.ndarray) -> list:
                calls[name] += 1
                return detector.detect(image)
            return detect

        shared = hand_window_detections(video.path, segments, frames, set(frames.names),
                                        [counted("first", locator), counted("second", second)], FINGERTIPS, config)
    window_frames = [f for f in truth if any(c.start - 1e-6 <= f["time"] <= c.end + 1e-6 for c in segments)]
    assert calls["first"] + calls["second"] == len(window_frames) and min(calls.values()) > 0
    assert sum(map(len, alone.values())) > 0
    assert shared.keys() == alone.keys()
    for i, detections in alone.items():
        assert [(d.frame, d.time, d.confidence) for d in shared[i]] == [(d.frame, d.time, d.confidence)
                                                                        for d in detections]
        for a, b in zip(detections, shared[i], strict=True):
            np.testing.assert_array_equal(a.xy, b.xy)


def test_the_detectors_own_log_lines_are_held_back(capfd: pytest.CaptureFixture[str]) -> None:
    """MediaPipe prints a dozen INFO and W lines per detector (creation, first image, close) straight to descriptor
    2; inside quiet_native_logs none reaches standard error."""
    from pipeline.common.native_logs import quiet_native_logs

    def one_detector() -> None:
        with HandLocator() as hands:
            hands.detect(np.zeros((240, 320, 3), np.uint8))

    one_detector()
    assert "INFO: " in capfd.readouterr().err  # what it prints without the filter
    with quiet_native_logs() as dropped:
        one_detector()
    assert capfd.readouterr().err == "" and dropped
