"""tcjax.streams.heatmaps: the pixel-centre convention, targets ↔ decode, the staged loss, crop ↔
image."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcjax.streams import heatmaps as hm


def _inner_joints(rng, batch, joints, crop, stride):
    """Joint positions at random non-integer crop pixels, at least 1.5 cells from the border."""
    return rng.uniform(1.5 * stride, crop - 1 - 1.5 * stride,
                       size=(batch, joints, 2)).astype(np.float32)


def test_cell_centres_follow_pixel_centres_at_integers():
    # Cell c covers crop pixels c·s .. c·s + s − 1, whose centres average c·s + (s − 1)/2.
    np.testing.assert_array_equal(hm.cell_centres_px(3, 8), [3.5, 11.5, 19.5])
    np.testing.assert_array_equal(hm.cell_centres_px(2, 1), [0.0, 1.0])
    # A joint on cell (r, c)'s centre peaks there at exactly 1, symmetric about it.
    uv = np.array([[[2 * 4 + 1.5, 1 * 4 + 1.5]]], np.float32)  # (c, r) = (2, 1) at stride 4
    t = np.asarray(hm.gaussian_targets(uv, np.ones((1, 1), bool), 5, 4, 2.0))[0, ..., 0]
    assert np.unravel_index(t.argmax(), t.shape) == (1, 2) and t[1, 2] == 1.0
    np.testing.assert_allclose(t[1, 1], t[1, 3], rtol=1e-6)
    np.testing.assert_allclose(t[0, 2], t[2, 2], rtol=1e-6)


@pytest.mark.parametrize("crop, stride, sigma", [(368, 8, 7.0), (64, 4, 3.0),
                                                 (32, 4, 1.5)])
def test_targets_decode_round_trip_below_a_tenth_of_a_pixel(crop, stride, sigma):
    rng = np.random.default_rng(crop + stride)
    uv = _inner_joints(rng, 3, 7, crop, stride)
    targets = hm.gaussian_targets(uv, np.ones((3, 7), bool), crop // stride, stride, sigma)
    assert targets.shape == (3, crop // stride, crop // stride, 8)
    decoded = np.asarray(hm.decode(targets, stride))
    assert decoded.shape == (3, 7, 3)
    assert np.abs(decoded[..., :2] - uv).max() < 0.1
    # The confidence is the map's peak, the nearest cell centre's exp(−d²/2σ²).
    np.testing.assert_allclose(decoded[..., 2], np.asarray(targets)[..., :-1].max(axis=(1, 2)))
    assert (decoded[..., 2] > np.exp(-stride ** 2 / 4 / sigma ** 2) - 1e-6).all()


def test_invisible_joints_give_zero_maps_zero_confidence_and_background_is_one_minus_max():
    rng = np.random.default_rng(1)
    uv = _inner_joints(rng, 2, 4, 64, 4)
    visible = np.array([[True, False, True, True], [False, False, False, False]])
    t = np.asarray(hm.gaussian_targets(uv, visible, 16, 4, 3.0))
    assert (t[0, ..., 1] == 0).all() and (t[1, ..., :4] == 0).all()
    np.testing.assert_allclose(t[..., 4], 1 - t[..., :4].max(axis=-1))
    assert (t[1, ..., 4] == 1).all()
    decoded = np.asarray(hm.decode(t, 4))
    assert np.isfinite(decoded).all()
    assert decoded[0, 1, 2] == 0 and (decoded[1, :, 2] == 0).all()
    assert (decoded[0, [0, 2, 3], 2] > 0.5).all()


def test_decode_is_finite_on_flat_negative_and_border_maps():
    maps = np.zeros((1, 6, 6, 4), np.float32)
    maps[0, ..., 0] = -0.3                        # flat and negative: no fit, offset 0
    maps[0, 0, 3, 1] = 1.0                        # peak on the top border: v at cell 0's centre
    maps[0, 0, 2, 1] = maps[0, 0, 4, 1] = 0.5     # symmetric along u: no offset
    maps[0, 2, 2, 2] = 1.0                        # an isolated spike, neighbours 0: clipped to ½
    maps[0, 2, 3, 2] = 1e-3
    d = np.asarray(hm.decode(maps, 8))
    assert np.isfinite(d).all()
    np.testing.assert_allclose(d[0, 0], [3.5, 3.5, -0.3])
    np.testing.assert_allclose(d[0, 1], [3 * 8 + 3.5, 3.5, 1.0])
    assert 2 * 8 + 3.5 < d[0, 2, 0] <= 2.5 * 8 + 3.5 and d[0, 2, 1] == 2 * 8 + 3.5


def test_loss_is_zero_for_perfect_beliefs_and_counts_every_stage():
    rng = np.random.default_rng(2)
    targets = np.asarray(hm.gaussian_targets(_inner_joints(rng, 2, 3, 32, 4),
                                             np.ones((2, 3), bool), 8, 4, 2.0))
    perfect = np.repeat(targets[:, None], 4, axis=1)   # T = 4 stages
    assert float(hm.intermediate_loss(perfect, targets)) == 0.0
    for t in range(4):                                 # one cell off by 0.5 in any one stage
        beliefs = perfect.copy()
        beliefs[0, t, 3, 5, 1] += 0.5
        np.testing.assert_allclose(hm.intermediate_loss(beliefs, targets), 0.25 / 2, rtol=1e-5)
    beliefs = perfect + 0.5                            # every cell, map and stage off by 0.5
    np.testing.assert_allclose(hm.intermediate_loss(beliefs, targets), 4 * 8 * 8 * 4 * 0.25,
                               rtol=1e-6)
    # Weights scale each (example, map)'s error: zero for one map removes exactly its share.
    weights = np.ones((2, 4), np.float32)
    weights[:, 2] = 0
    np.testing.assert_allclose(hm.intermediate_loss(beliefs, targets, weights),
                               4 * 8 * 8 * 3 * 0.25, rtol=1e-6)


def test_crop_to_image_maps_pixel_areas_and_image_to_crop_inverts_it():
    box = np.array([[100.0, 50.0, 200.0]], np.float32)    # 200 image pixels onto 100 crop pixels
    corners = np.array([[[-0.5, -0.5], [0.0, 0.0], [99.5, 99.5]]], np.float32)
    np.testing.assert_allclose(hm.crop_to_image(corners, box, 100),
                               [[[99.5, 49.5], [100.5, 50.5], [299.5, 249.5]]])
    rng = np.random.default_rng(3)
    boxes = np.concatenate([rng.uniform(-50, 500, (4, 2)), rng.uniform(20, 900, (4, 1))],
                           axis=1).astype(np.float32)
    uv = rng.uniform(-10, 74, (4, 5, 2)).astype(np.float32)
    there = hm.crop_to_image(uv, boxes, 64)
    np.testing.assert_allclose(hm.image_to_crop(there, boxes, 64), uv, atol=2e-4)
    np.testing.assert_allclose(hm.crop_to_image(hm.image_to_crop(there, boxes, 64), boxes, 64),
                               there, atol=2e-3)


def test_the_crop_convention_is_jax_image_resize_s():
    """A blob's centroid in a crop cut and resized by jax.image.resize is image_to_crop's."""
    yy, xx = np.mgrid[:200, :260].astype(np.float32)
    centre = np.array([123.3, 77.8], np.float32)
    image = np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * 6.0 ** 2))
    box = np.array([[60.0, 20.0, 160.0]], np.float32)   # image[20:180, 60:220] → 64 × 64
    crop = np.asarray(jax.image.resize(jnp.asarray(image[20:180, 60:220]), (64, 64), "linear"))
    v, u = np.mgrid[:64, :64]
    centroid = np.array([(u * crop).sum(), (v * crop).sum()]) / crop.sum()
    expected = np.asarray(hm.image_to_crop(centre[None, None], box, 64))[0, 0]
    np.testing.assert_allclose(centroid, expected, atol=0.02)


def test_one_compile_per_shape():
    rng = np.random.default_rng(4)
    vis = np.ones((2, 3), bool)
    hm.decode(hm.gaussian_targets(_inner_joints(rng, 2, 3, 32, 4), vis, 8, 4, 2.0), 4)
    before = hm.gaussian_targets._cache_size(), hm.decode._cache_size()
    for sigma in (1.5, 2.5):                           # σ is traced, not static
        t = hm.gaussian_targets(_inner_joints(rng, 2, 3, 32, 4), vis, 8, 4, sigma)
        hm.decode(t, 4)
    assert (hm.gaussian_targets._cache_size(), hm.decode._cache_size()) == before
