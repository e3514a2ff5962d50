"""The Tri-CPM pictures of tcjax.evaluation.figures: detections per view, and the rejection's
curve."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tcjax.evaluation import figures


def test_kept_detections_are_green_and_rejected_ones_red_where_they_were_detected(tmp_path):
    images = np.zeros((2, 100, 120, 3), np.uint8)
    uv = np.array([[[30.0, 40.0], [90.0, 60.0]], [[20.0, 20.0], [60.0, 70.0]]])
    conf = np.ones((2, 2))
    inliers = np.array([[True, False], [False, False]])
    path = figures.draw_detections_on_frames(images, uv, conf, inliers, tmp_path / "d.png",
                                             tile_width=120)
    grid = cv2.imread(str(path))
    assert grid.shape == (100, 240, 3)

    def patch(c, j):  # the 13×13 pixels around detection j of view c
        u, v = np.round(uv[c, j]).astype(int) + [120 * c, 0]
        return grid[v - 6:v + 7, u - 6:u + 7].reshape(-1, 3)

    green, red = figures.INLIER_BGR, figures.REJECTED_BGR
    assert (patch(0, 0) == green).all(axis=1).any() and not (patch(0, 0) == red).all(axis=1).any()
    for c, j in ((0, 1), (1, 0), (1, 1)):
        assert (patch(c, j) == red).all(axis=1).any()
        assert not (patch(c, j) == green).all(axis=1).any()
    with pytest.raises(ValueError, match="inliers_CxJ"):
        figures.draw_detections_on_frames(images, uv, conf, inliers[:1], tmp_path / "x.png")


def test_the_rejection_curve_is_the_papers_sigmoid_with_its_half_at_minus_b_over_a(tmp_path):
    a, b = 0.5, -5.0
    fig, ax = figures.rejection_figure(np.array([1.0, 10.0, np.inf]), np.array([0.9, 0.5, 0.0]),
                                       a, b)
    curve = ax.get_lines()[0]
    x, y = curve.get_xdata(), curve.get_ydata()
    np.testing.assert_allclose(y, 1 / (1 + np.exp(a * x + b)))
    assert ax.get_lines()[1].get_xdata()[0] == pytest.approx(10.0)
    assert len(ax.collections[0].get_offsets()) == 2  # the infinite error left out
    assert figures.plot_rejection([1.0], [0.9], a, b, tmp_path / "r.png").stat().st_size > 0
