from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.common.plots import plot_curves


def test_curves_are_plotted_with_axes_legend_and_units_as_png_and_svg(tmp_path: Path) -> None:
    x = np.arange(1, 31)
    curves = {"3D alignment graph": np.minimum(1, x / 10), "direct matching": np.minimum(1, x / 30),
              "chance": np.full(30, 0.2)}
    png = plot_curves(tmp_path / "pck.png", x, curves, "keypoint transfer: mean PCK", "threshold (cm)")
    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > 600 and image.shape[0] > 400
    assert (image < 128).any() and len(np.unique(image.reshape(-1, 3), axis=0)) > 20  # drawn, in colour
    svg = plot_curves(tmp_path / "pck.svg", x, curves, "keypoint transfer: mean PCK", "threshold (cm)").read_text()
    for text in ("threshold (cm)", "PCK (fraction within the threshold)", "3D alignment graph", "direct matching",
                 "chance", "keypoint transfer: mean PCK"):
        assert text in svg, text
    with pytest.raises(ValueError, match="plots are written as .png or .svg"):
        plot_curves(tmp_path / "pck.jpg", x, curves, "t", "x")
