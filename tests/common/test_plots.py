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


def test_top_view_draws_points_and_one_labelled_path_per_video() -> None:
    from pipeline.common.plots import top_view_image

    rng = np.random.default_rng(0)
    points = rng.normal(size=(3000, 3)) * [1.0, 1.0, 0.05]  # a flat scene: the view looks down its normal
    colours = np.tile(np.array([[0, 0, 0]], np.uint8), (3000, 1))
    paths = {"v01": np.c_[np.linspace(-2, 2, 10), np.full(10, 1.5), np.zeros(10)],
             "v02": np.c_[np.linspace(-2, 2, 10), np.full(10, -1.5), np.zeros(10)]}
    image = top_view_image(points, colours, paths, "merged model", size_px=500)
    assert image.shape == (500, 500, 3) and image.dtype == np.uint8
    # both videos' palette colours are drawn (their paths and legend entries), the points in black
    for colour in ([230, 25, 75], [60, 180, 75]):
        assert (np.abs(image.astype(int) - colour).sum(axis=2) < 30).sum() > 200, colour
    assert (image.sum(axis=2) < 60).sum() > 500
