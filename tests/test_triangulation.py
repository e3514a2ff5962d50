"""tcjax.streams.triangulation: DLT from any views, the paper's sigmoid rejection, and its edge
cases."""

from __future__ import annotations

import cv2
import jax
import numpy as np
import pytest

from tcjax.evaluation import figures
from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import triangulation as tri

A, B = 0.5, -5.0  # half an inlier at 10 px


def _ring(n=8, radius=5.0, dist=(-0.15, 0.02, 0.001, -0.001, 0.0), focal=(1000.0, 1000.0)):
    """n cameras on a ring at 2 m height looking at (0, 1, 0), TotalCapture-like distortion."""
    cams = []
    for i in range(n):
        angle = 2 * np.pi * i / n
        position = [radius * np.cos(angle), 2.0, radius * np.sin(angle)]
        R, t = cameras_lib.look_at(position, [0.0, 1.0, 0.0])
        f = focal[i % len(focal)]
        cams.append(cameras_lib.make_camera(f, f, 960.0, 540.0, R, t, dist))
    return cameras_lib.stack_cameras(cams)


def _camera(cams, c):
    return figures.camera_at(cams, c)


def _points(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], size=(n, 3))


def _project(cams, X_Nx3):
    """(N, C, 2) pixels and (N, C) depths of world points in every camera."""
    uv, depth = [], []
    for c in range(cameras_lib.num_cameras(cams)):
        p, z = cameras_lib.project(_camera(cams, c), X_Nx3)
        uv.append(np.asarray(p))
        depth.append(np.asarray(z))
    return np.stack(uv, 1), np.stack(depth, 1)


def test_noise_free_projections_give_the_points_back():
    cams = _ring()
    X = _points(50)
    uv, _ = _project(cams, X)
    got = tri.triangulate(cams, uv, np.ones(uv.shape[:2]), a=A, b=B)
    np.testing.assert_allclose(np.asarray(got.points), X, atol=1e-4)  # 0.1 mm, float32 maths
    assert np.all(np.asarray(got.num_views) == 8)
    assert np.nanmax(np.asarray(got.reprojection_px)) < 0.05


def test_any_two_views_and_any_leading_shape():
    cams = _ring()
    X = _points(12).reshape(3, 4, 3)  # frames × joints
    uv, _ = _project(cams, X.reshape(-1, 3))
    conf = np.zeros((12, 8))
    conf[:, [2, 5]] = 1.0  # two views only
    uv[:, [0, 1, 3, 4, 6, 7]] = np.nan  # and no detection in the others
    got = tri.triangulate(cams, uv.reshape(3, 4, 8, 2), conf.reshape(3, 4, 8), a=A, b=B)
    assert got.points.shape == (3, 4, 3) and got.inliers.shape == (3, 4, 8)
    np.testing.assert_allclose(np.asarray(got.points), X, atol=1e-4)
    assert np.all(np.asarray(got.num_views) == 2)


def test_one_grossly_wrong_view_is_rejected():
    cams = _ring()
    X = _points(30, seed=1)
    uv, _ = _project(cams, X)
    rng = np.random.default_rng(2)
    uv = uv + rng.normal(scale=1.0, size=uv.shape)  # 1 px detection noise everywhere
    wrong = uv.copy()
    wrong[:, 3] += [150.0, -90.0]  # view 4 detects another limb
    conf = np.ones(uv.shape[:2])
    got = tri.triangulate(cams, wrong, conf, a=A, b=B)
    inliers = np.asarray(got.inliers)
    assert not inliers[:, 3].any()
    assert inliers[:, [0, 1, 2, 4, 5, 6, 7]].all()
    honest = conf.copy()
    honest[:, 3] = 0.0  # what the seven honest views give on their own
    without = tri.triangulate(cams, wrong, honest, a=A, b=B)
    np.testing.assert_allclose(np.asarray(got.points), np.asarray(without.points), atol=1e-4)
    error_mm = 1000 * np.linalg.norm(np.asarray(got.points) - X, axis=1)
    assert error_mm.max() < 15.0  # 1 px at 5 m is about 5 mm per view
    # without rejection (every view an inlier) the wrong view drags the point by centimetres
    xy = np.stack([np.asarray(cameras_lib.undistort_points(_camera(cams, c), wrong[:, c]))
                   for c in range(8)], axis=1)  # (N, C, 2)
    plain = np.asarray(jax.vmap(tri.dlt, in_axes=(None, 0, 0))(tri._projections(cams), xy,
                                                                conf))
    assert np.median(1000 * np.linalg.norm(plain - X, axis=1)) > 5 * np.median(error_mm)


def test_a_view_that_sees_the_point_behind_it_is_no_inlier():
    """Views 1 and 2 see the point; view 3 looks away from it and detects something in front
    of itself: the point lies behind view 3, whose error is infinite, and it is left out."""
    ring = _ring(n=2)
    X = np.array([[0.0, 1.0, 0.0]])
    away = cameras_lib.make_camera(1000.0, 1000.0, 960.0, 540.0,
                                   *cameras_lib.look_at([0.0, 1.0, 3.0], [0.0, 1.0, 6.0]))
    cams = cameras_lib.stack_cameras([_camera(ring, 0), _camera(ring, 1), away])
    uv, depth = _project(cams, X)
    assert depth[0, 2] < 0 < depth[0, :2].min()
    uv[0, 2] = [960.0, 540.0]  # its image centre: a detection of something in front of it
    got = tri.triangulate(cams, uv, np.ones((1, 3)), a=A, b=B)
    assert np.isinf(np.asarray(got.reprojection_px)[0, 2])
    assert list(np.asarray(got.inliers)[0]) == [True, True, False]
    np.testing.assert_allclose(np.asarray(got.points)[0], X[0], atol=1e-4)


def test_fewer_than_two_views_give_nan_and_a_count():
    cams = _ring(n=4)
    X = _points(5, seed=3)
    uv, _ = _project(cams, X)
    conf = np.ones((5, 4))
    conf[0, 1:] = 0.0  # one view
    conf[1] = 0.0  # none
    uv[2, :3] = np.nan  # one detection left
    got = tri.triangulate(cams, uv, conf, a=A, b=B)
    points = np.asarray(got.points)
    assert np.isnan(points[:3]).all() and np.isfinite(points[3:]).all()
    assert tri.count_failed(got) == 3
    assert list(np.asarray(got.num_views)[:3]) == [0, 0, 0]


def test_two_views_agree_with_opencv_triangulate_points():
    cams = _ring(n=2, radius=4.0, dist=None)
    X = _points(40, seed=4)
    uv, _ = _project(cams, X)
    uv = uv + np.random.default_rng(5).normal(scale=2.0, size=uv.shape)
    got = np.asarray(tri.triangulate(cams, uv, np.ones(uv.shape[:2]), a=0.01, b=-20.0).points)
    P = [np.asarray([[cams.fx[c], 0, cams.cx[c]], [0, cams.fy[c], cams.cy[c]], [0, 0, 1]])
         @ np.concatenate([np.asarray(cams.R[c]), np.asarray(cams.t[c])[:, None]], 1)
         for c in range(2)]
    h = cv2.triangulatePoints(P[0], P[1], uv[:, 0].T.astype(np.float64),
                              uv[:, 1].T.astype(np.float64))
    expected = (h[:3] / h[3]).T
    np.testing.assert_allclose(got, expected, atol=2e-4)  # 0.2 mm of float32 round-off
    assert np.abs(got - X).max() > 1e-3  # the noise is really there


def test_confidence_weights_the_views():
    cams = _ring(n=3)
    X = _points(1, seed=6)
    uv, _ = _project(cams, X)
    uv[0, 0] += [6.0, 0.0]  # 6 px off: still an inlier at a = 0.5, b = −5
    trusted = tri.triangulate(cams, uv, np.array([[1.0, 0.2, 0.2]]), a=A, b=B)
    doubted = tri.triangulate(cams, uv, np.array([[0.2, 1.0, 1.0]]), a=A, b=B)
    assert np.asarray(trusted.inliers).all() and np.asarray(doubted.inliers).all()
    err = [np.asarray(r.reprojection_px)[0, 0] for r in (trusted, doubted)]
    assert err[0] < err[1]  # the trusted view's detection pulls the point towards itself


def test_the_sigmoid_weight():
    w = np.asarray(tri.sigmoid_weight(np.array([0.0, 10.0, 30.0, np.inf]), A, B))
    np.testing.assert_allclose(w[:3], [1 / (1 + np.exp(B)), 0.5, 1 / (1 + np.exp(15 - 5))],
                               rtol=1e-6)
    assert w[3] == 0.0


def test_bad_shapes_are_named():
    cams = _ring(n=3)
    with pytest.raises(ValueError, match="uv_xCx2, confidence_xC"):
        tri.triangulate(cams, np.zeros((4, 2, 2)), np.ones((4, 2)), a=A, b=B)
