"""tcjax.geometry.cameras against OpenCV (cv2.projectPoints / undistortPoints / resize) and by
properties."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcjax.geometry import cameras as cm

PROPERTY = settings(max_examples=40, deadline=None)
DIST = (-0.18, 0.04, 0.0012, -0.0009, -0.004)  # k1 k2 p1 p2 k3: a wide-angle lens, not extreme

project = jax.jit(cm.project)
pixel_to_ray = jax.jit(cm.pixel_to_ray)


def rig_camera(position=(3.0, 1.8, -2.0), target=(0.0, 1.0, 0.0), dist=DIST, **kw) -> cm.Camera:
    R, t = cm.look_at(jnp.asarray(position), jnp.asarray(target))
    return cm.make_camera(1280.0, 1282.5, 961.3, 538.2, np.asarray(R), np.asarray(t), dist, **kw)


def cv2_project(cam: cm.Camera, X: np.ndarray) -> np.ndarray:
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=np.float64)
    rvec, _ = cv2.Rodrigues(np.asarray(cam.R, np.float64))
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, np.asarray(cam.t, np.float64), K,
                              np.asarray(cam.dist, np.float64))
    return uv.reshape(-1, 2)


def points_in_view(n: int, seed: int = 0) -> np.ndarray:
    """World points around the target (0, 1, 0) of ``rig_camera``, metres."""
    return np.random.default_rng(seed).uniform([-1.0, 0.0, -1.0], [1.0, 2.0, 1.0], (n, 3))


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), DIST, (0.1, -0.02, 0, 0, 0.003)])
def test_project_matches_opencv(dist):
    cam = rig_camera(dist=dist)
    X = points_in_view(500)
    uv, depth = project(cam, X.astype(np.float32))
    np.testing.assert_allclose(np.asarray(uv), cv2_project(cam, X), atol=1e-3)
    Xc = X @ np.asarray(cam.R, np.float64).T + np.asarray(cam.t, np.float64)
    np.testing.assert_allclose(np.asarray(depth), Xc[:, 2], atol=1e-5)


def test_undistort_points_matches_opencv():
    cam = rig_camera()
    uv = np.random.default_rng(1).uniform([0, 0], [1919, 1079], (300, 2))
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(cam.dist, np.float64), None,
                              None, None, crit).reshape(-1, 2)
    np.testing.assert_allclose(np.asarray(cm.undistort_points(cam, uv)), ref, atol=2e-6)


@PROPERTY
@given(u=st.floats(0, 1919), v=st.floats(0, 1079), depth=st.floats(0.3, 12.0),
       seed=st.integers(0, 2**16))
def test_project_of_pixel_ray_round_trips(u, v, depth, seed):
    rng = np.random.default_rng(seed)
    position = rng.uniform([-5, 0.5, -5], [5, 3, 5])
    cam = rig_camera(position=position, target=rng.uniform([-1, 0.5, -1], [1, 1.5, 1]))
    origin, d = pixel_to_ray(cam, np.array([[u, v]], np.float32))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d), axis=-1), 1.0, atol=1e-5)
    X = origin + depth * d
    uv, z = project(cam, X)
    assert float(z[0]) > 0
    np.testing.assert_allclose(np.asarray(uv[0]), [u, v], atol=2e-2)


def test_camera_centre_is_minus_R_transpose_t():
    cam = rig_camera(position=(2.5, 1.7, -3.1))
    np.testing.assert_allclose(np.asarray(cm.camera_centre(cam)), [2.5, 1.7, -3.1], atol=1e-5)
    Xc = cm.world_to_camera(cam, cm.camera_centre(cam)[None])
    np.testing.assert_allclose(np.asarray(Xc), 0.0, atol=1e-5)


def test_totalcapture_convention_is_R_X_plus_t_not_R_of_X_minus_T():
    """calibration.cal's t means x_cam = R·X + t (TOTALCAPTURE.md); Human3.6M's R·(X − T) differs.

    Uses the calibration example's intrinsics and translation. A point straight ahead of the camera
    centre −Rᵀt projects to the principal point under R·X + t; reading t as a position T does not.
    """
    R = np.asarray(cm.look_at(jnp.array([3.0, 2.0, 4.0]), jnp.array([0.0, 1.0, 0.0]))[0])
    t = np.array([0.820506, 0.59704, 5.33591])
    cam = cm.make_camera(1284.32, 1286.38, 959.5, 539.5, R, t, (1.40869e-05, 0, 0, 0, 0))
    centre = -R.T @ t
    ahead = centre + 3.0 * R[2]  # the optical axis in the world is R's third row
    uv, depth = project(cam, ahead[None].astype(np.float32))
    np.testing.assert_allclose(np.asarray(uv[0]), [959.5, 539.5], atol=1e-3)
    np.testing.assert_allclose(float(depth[0]), 3.0, atol=1e-5)
    Xc_h36m = (ahead - t) @ R.T  # R·(X − T) with T = t
    uv_h36m = 1284.32 * Xc_h36m[:2] / Xc_h36m[2] + np.array([959.5, 539.5])
    assert np.linalg.norm(uv_h36m - np.asarray(uv[0])) > 50.0


@pytest.mark.parametrize("k1, outward", [(0.2, True), (-0.2, False)])
def test_radial_term_moves_points_the_right_way(k1, outward):
    """Positive k1 (pincushion) pushes off-centre points away from the principal point."""
    plain = rig_camera(dist=(0, 0, 0, 0, 0))
    radial = rig_camera(dist=(k1, 0, 0, 0, 0))
    X = points_in_view(200, seed=3).astype(np.float32)
    pp = np.array([float(plain.cx), float(plain.cy)])
    r_plain = np.linalg.norm(np.asarray(project(plain, X)[0]) - pp, axis=-1)
    r_radial = np.linalg.norm(np.asarray(project(radial, X)[0]) - pp, axis=-1)
    off = r_plain > 50
    assert off.sum() > 100
    assert np.all((r_radial[off] > r_plain[off]) == outward)
    # Along the same ray: the shift is purely radial.
    d_plain = np.asarray(project(plain, X)[0])[off] - pp
    d_radial = np.asarray(project(radial, X)[0])[off] - pp
    cos = (d_plain * d_radial).sum(-1) / (r_plain[off] * r_radial[off])
    np.testing.assert_allclose(cos, 1.0, atol=1e-5)


def test_shape_errors_name_the_argument():
    cam = rig_camera()
    with pytest.raises(ValueError, match=r"X_Nx3: expected shape \(N, 3\), got \(5, 2\)"):
        cm.project(cam, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="uv_Nx2"):
        cm.pixel_to_ray(cam, np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"R: expected shape \(3, 3\), got \(3,\)"):
        cm.make_camera(1, 1, 0, 0, np.zeros(3), np.zeros(3))
    stacked = cm.stack_cameras([cam, cam])
    with pytest.raises(ValueError, match=r"cam\.fx: expected shape \(\)"):
        cm.project(stacked, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="position_3"):
        cm.look_at(np.zeros(2), np.zeros(3))


def test_stack_cameras_and_vmap():
    a, b = rig_camera(), rig_camera(position=(-3.0, 2.2, 1.0))
    rig = cm.stack_cameras([a, b])
    assert cm.num_cameras(rig) == 2 and rig.R.shape == (2, 3, 3) and rig.dist.shape == (2, 5)
    X = points_in_view(10).astype(np.float32)
    uv = jax.vmap(cm.project, (0, None))(rig, X)[0]
    np.testing.assert_allclose(np.asarray(uv[1]), np.asarray(cm.project(b, X)[0]), atol=1e-4)
    with pytest.raises(ValueError, match="image sizes must be equal"):
        cm.stack_cameras([a, rig_camera(width=640, height=480)])
    with pytest.raises(ValueError, match="empty"):
        cm.stack_cameras([])


def test_dict_round_trip():
    rig = cm.stack_cameras([rig_camera(), rig_camera(position=(1.0, 2.0, 3.0))])
    back = cm.camera_from_dict(cm.camera_to_dict(rig))
    for k in ("fx", "cx", "dist", "R", "t"):
        np.testing.assert_array_equal(np.asarray(getattr(back, k)), np.asarray(getattr(rig, k)))
    assert (back.width, back.height) == (rig.width, rig.height)
    with pytest.raises(ValueError, match="missing camera fields"):
        cm.camera_from_dict({"fx": 1.0})


def test_scale_image_matches_a_resized_image():
    """A blob's centroid in a cv2.INTER_AREA-shrunk image lies where the scaled camera projects."""
    R, t = cm.look_at(jnp.array([3.0, 1.8, -2.0]), jnp.array([0.0, 1.0, 0.0]))
    cam = cm.make_camera(520.0, 521.0, 301.7, 250.2, np.asarray(R), np.asarray(t), width=640,
                         height=480)
    X = np.array([[0.1, 1.2, 0.2]], np.float32)
    u, v = np.asarray(project(cam, X)[0][0])
    yy, xx = np.mgrid[0:480, 0:640]
    img = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0**2)).astype(np.float32)
    for s in (0.5, 0.25):
        small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        scaled = cm.scale_image(cam, s)
        assert (scaled.width, scaled.height) == (small.shape[1], small.shape[0])
        ys, xs = np.mgrid[0 : small.shape[0], 0 : small.shape[1]]
        centroid = np.array([(xs * small).sum(), (ys * small).sum()]) / small.sum()
        np.testing.assert_allclose(np.asarray(project(scaled, X)[0][0]), centroid, atol=0.02)
        # The naive cx·s is off by (s − 1)/2 pixels: the test can tell the two apart.
        assert abs(float(cam.cx) * s - (float(scaled.cx))) > 0.1


def test_look_at_orientation():
    """The target lands on the principal point, world up points up the image, +x_cam is right."""
    position, target = np.array([0.0, 1.5, -4.0]), np.array([0.0, 1.0, 0.0])
    cam = rig_camera(position=position, target=target, dist=(0, 0, 0, 0, 0))
    R = np.asarray(cam.R)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    uv = np.asarray(project(cam, np.array([target, target + [0, 0.3, 0]], np.float32))[0])
    np.testing.assert_allclose(uv[0], [float(cam.cx), float(cam.cy)], atol=1e-3)
    assert uv[1, 1] < uv[0, 1] - 10  # higher in the world → smaller row
    # Looking along +z from z = -4: the viewer's right is world −x.
    right = np.asarray(project(cam, np.array([target + [-0.3, 0, 0]], np.float32))[0][0])
    assert right[0] > uv[0, 0] + 10


def test_box_pixel_bounds_contain_every_point():
    cam = rig_camera()
    rng = np.random.default_rng(5)
    mids = rng.uniform([-1, 0, -1], [1, 2, 1], (64, 3)).astype(np.float32)
    half = np.array([0.04, 0.02, 0.07], np.float32)
    lo, hi, z_lo, z_hi = (np.asarray(a) for a in cm.box_pixel_bounds(cam, mids, half))
    for corner_mix in rng.uniform(-1, 1, (40, 3)):
        uv, z = (np.asarray(a) for a in project(cam, mids + corner_mix * half))
        assert np.all(uv >= lo - 1e-3) and np.all(uv <= hi + 1e-3)
        assert np.all(z >= z_lo - 1e-5) and np.all(z <= z_hi + 1e-5)
    # and are not absurdly loose: a 4-8 cm box at ~3.5 m spans tens of pixels, not hundreds.
    assert np.all(hi - lo < 120)
