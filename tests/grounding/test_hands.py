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
