"""tcjax.streams.crops: the box from a world point, image → crop, joints → crop pixels,
visibility."""

from __future__ import annotations

import numpy as np

from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import crops


def _camera(width=200, height=202):
    R, t = cameras_lib.look_at(np.array([0.0, 1.5, -5.0]), np.array([0.0, 1.0, 0.0]))
    return cameras_lib.Camera(
        fx=np.float64(230.0), fy=np.float64(229.0), cx=np.float64(99.0), cy=np.float64(101.0),
        dist=np.array([-0.2, 0.24, -0.001, -0.001, 0.0]), R=np.asarray(R, np.float64),
        t=np.asarray(t, np.float64), width=width, height=height)


def test_project_points_is_the_camera_model():
    cam = _camera()
    X = np.random.default_rng(0).uniform([-1, 0, -1], [1, 2, 1], (50, 3))
    uv, depth = crops.project_points(cam, X)
    ref_uv, ref_depth = cameras_lib.project(cam, X.astype(np.float32))
    np.testing.assert_allclose(uv, np.asarray(ref_uv), atol=2e-3)
    np.testing.assert_allclose(depth, np.asarray(ref_depth), atol=1e-5)


def test_box_is_centred_on_the_projection_and_sized_by_depth():
    cam = _camera()
    centre = np.array([0.2, 1.0, 0.3])
    box = crops.crop_box(cam, centre, 2.0)
    (uv,), (depth,) = crops.project_points(cam, centre[None])
    assert box.dtype == np.float32 and box[2] == round(229.5 * 2.0 / depth)
    np.testing.assert_allclose(crops.to_crop(uv[None], box, 64)[0], [31.5, 31.5], atol=64 / box[2])
    behind = crops.crop_box(cam, np.array([0.0, 1.5, -8.0]), 2.0)
    np.testing.assert_array_equal(behind, [0, 0, 202])


def test_crop_pixels_follow_to_crop():
    image = np.zeros((202, 200, 3), np.uint8)
    image[60:62, 80:82] = 255  # a 2×2 spot centred on (u, v) = (80.5, 60.5)
    box = np.array([40, 30, 128], np.float32)  # shrinks by 2: the spot becomes one pixel
    crop = crops.crop_image(image, box, 64)
    assert crop.shape == (64, 64, 3)
    u, v = crops.to_crop(np.array([[80.5, 60.5]]), box, 64)[0]
    assert (u, v) == (20.0, 15.0)
    assert crop[15, 20, 0] == 255 and crop.sum() == 255 * 3
    np.testing.assert_allclose(crops.from_crop([[u, v]], box, 64), [[80.5, 60.5]])


def test_crop_outside_the_image_is_zero_padded():
    image = np.full((10, 10, 3), 7, np.uint8)
    crop = crops.crop_image(image, np.array([-5, -5, 10], np.float32), 10)
    assert (crop[:5, :] == 0).all() and (crop[:, :5] == 0).all() and (crop[5:, 5:] == 7).all()


def test_inside_crop_uses_pixel_edges_and_depth():
    uv = np.array([[-0.5, 0.0], [-0.51, 3.0], [63.49, 63.49], [63.5, 1.0], [np.nan, 1.0]])
    np.testing.assert_array_equal(crops.inside_crop(uv, 64), [True, False, True, False, False])
    np.testing.assert_array_equal(crops.inside_crop(uv[:1], 64, np.array([-1.0])), [False])
