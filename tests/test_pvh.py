"""tcjax.streams.pvh against the NumPy oracle (tcjax/testing/pvh_numpy.py), analytic hulls and
scipy.

Tolerances: the oracle is float64; tcjax works in float32 (≈1e-6 on occupancies in [0, 1]) and the
sparse path may read blocks certainly below ``skip_below`` (1e-6) as 0. ATOL = 5e-6 covers both.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage

from tcjax.geometry import cameras as cm
from tcjax.geometry import rotations
from tcjax.streams import pvh, pvh_sparse
from tcjax.testing import pvh_numpy as oracle
from tcjax.testing import scenes

ATOL = 5e-6
# Odd image sizes exercise the padding of the cell tables.
W, H = 83, 61
SMALL = dict(extent=1.6, voxel_size=0.05, out_size=8)  # n = 32: two 16³ blocks per axis
CENTRE = np.array([0.05, 0.95, -0.1])


@pytest.fixture(scope="module")
def rig():
    cams = scenes.ring_rig(n_cams=4, radius=3.0, heights=(1.6, 2.3), focal=60.0, width=W,
                           height=H, dist=(-0.08, 0.01, 0.001, -0.0005, 0.0))
    return cams, cm.camera_from_dict(cams)


def blocky_mattes(C: int, seed: int) -> np.ndarray:
    """Smooth random mattes with wide flat 0 and 1 regions and soft borders (C, H, W) float32."""
    rng = np.random.default_rng(seed)
    noise = scipy.ndimage.gaussian_filter(rng.normal(size=(C, H, W)), (0, 3, 3))
    return np.clip(noise / noise.std() * 1.5 + 0.2, 0, 1).astype(np.float32)


def test_downsample_matrix_is_the_oracle_and_a_sampled_gaussian_filter():
    A = pvh.gaussian_downsample_matrix(90, 0.01, 30, 0.5, truncate=4.1)
    np.testing.assert_allclose(A, oracle.downsample_matrix(90, 0.01, 30, 0.5, 4.1), atol=1e-12)
    np.testing.assert_allclose(A.sum(1), 1.0, atol=1e-12)
    # Factor 3: output o sits on fine voxel 3o + 1, σ = 1.5 fine voxels; in the interior the rows
    # are scipy's Gaussian filter sampled there.
    x = np.random.default_rng(0).random(90)
    filtered = scipy.ndimage.gaussian_filter1d(x, 1.5, truncate=4.1, mode="constant")[1::3]
    np.testing.assert_allclose((A @ x)[3:-3], filtered[3:-3], atol=1e-12)
    with pytest.raises(ValueError, match="out_size"):
        pvh.gaussian_downsample_matrix(10, 0.01, 20)


@pytest.mark.parametrize("outside", ["unknown", "empty"])
@pytest.mark.parametrize("seed", [0, 1])
def test_agrees_with_oracle_on_random_mattes(rig, outside, seed):
    cams_np, cams = rig
    mattes = blocky_mattes(4, seed)
    ref = oracle.pvh_volume(mattes, cams_np, CENTRE, outside=outside, **SMALL)
    assert ref.max() > 0.1 and ref.min() < 0.05  # not a trivial volume
    sparse = pvh.pvh_volume(mattes, cams, CENTRE, outside=outside, **SMALL)
    dense = pvh.pvh_volume(mattes, cams, CENTRE, outside=outside, method="dense", **SMALL)
    assert sparse.shape == (8, 8, 8) and sparse.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(sparse), ref, atol=ATOL)
    np.testing.assert_allclose(np.asarray(dense), ref, atol=ATOL)


def test_capsule_person_at_one_centimetre_matches_oracle():
    """The paper's resolution (1 cm) on a grid of several blocks, images 320×240.

    Tiny chunks force many while-loop rounds over blocks and pairs, with ragged last chunks.
    """
    cams_np = scenes.ring_rig(n_cams=6, radius=3.5, focal=230.0, width=320, height=240)
    cams = cm.camera_from_dict(cams_np)
    root = np.array([0.3, 0.0, -0.2])
    mattes = scenes.render_mattes(cams_np, scenes.human_capsules(root=root, arm_raise=0.6))
    centre = root + [0.0, 1.0, 0.0]
    kw = dict(extent=0.64, voxel_size=0.01, out_size=16)  # upper body, 64³ fine voxels
    ref = oracle.pvh_volume(mattes, cams_np, centre, **kw)
    out = pvh.pvh_volume(mattes, cams, centre, chunk_blocks=2, chunk_pairs=5, **kw)
    assert ref.max() > 0.5
    np.testing.assert_allclose(np.asarray(out), ref, atol=ATOL)


def test_sphere_visual_hull_is_the_intersection_of_cones(rig):
    """With hard mattes of a sphere, occupancy is 1 exactly inside every viewing cone, else ~0."""
    cams_np, cams = rig
    centre, radius = np.array([0.1, 1.0, 0.05]), 0.35
    mattes = scenes.render_mattes(cams_np, [(centre, centre, radius)], soft=False)
    rng = np.random.default_rng(2)
    X = centre + rng.uniform(-0.5, 0.5, (4000, 3))
    # A point is in cone c when the ray from camera c through it passes within `radius` of the
    # centre; keep points farther than 1.5 pixels from every cone's boundary (bilinear reach).
    inside_all, margin_ok = np.ones(len(X), bool), np.ones(len(X), bool)
    for c in range(4):
        o = -cams_np["R"][c].T @ cams_np["t"][c]
        d = (X - o) / np.linalg.norm(X - o, axis=1, keepdims=True)
        to_c = centre - o
        along = d @ to_c
        miss = np.linalg.norm(to_c - along[:, None] * d, axis=1)
        pixel = np.linalg.norm(to_c) / cams_np["fx"][c]  # one pixel at the sphere, metres
        inside_all &= (miss < radius) & (along > 0)
        margin_ok &= np.abs(miss - radius) > 1.5 * pixel
    occ = np.asarray(pvh.occupancy_at_points(mattes, cams, X.astype(np.float32)))
    assert inside_all[margin_ok].sum() > 300 and (~inside_all[margin_ok]).sum() > 300
    np.testing.assert_allclose(occ[margin_ok & inside_all], 1.0, atol=1e-6)
    assert np.all(occ[margin_ok & ~inside_all] <= 1e-6)
    np.testing.assert_allclose(occ, oracle.occupancy(mattes, cams_np, X), atol=ATOL)
    # The filtered volume's centroid is the sphere's (the hull is symmetric about it up to the rig).
    vol = np.asarray(pvh.pvh_volume(mattes, cams, centre, **SMALL))
    grid = pvh.VoxelGrid(jnp.asarray(centre), 1.6, 0.2)
    c_vol = (np.asarray(grid.voxel_centres()) * vol[..., None]).sum((0, 1, 2)) / vol.sum()
    np.testing.assert_allclose(c_vol, centre, atol=0.03)


def test_outside_policy(rig):
    """A point no view sees is 1 under "unknown" (empty product) and ~0 under "empty"."""
    cams_np, cams = rig
    mattes = np.ones((4, H, W), np.float32)
    X = np.array([[0.0, 1.0, 0.0], [0.0, 60.0, 0.0], [40.0, 1.0, 0.0]], np.float32)
    unknown = np.asarray(pvh.occupancy_at_points(mattes, cams, X, outside="unknown"))
    empty = np.asarray(pvh.occupancy_at_points(mattes, cams, X, outside="empty"))
    np.testing.assert_allclose(unknown, [1.0, 1.0, 1.0], atol=1e-6)
    assert empty[0] == pytest.approx(1.0) and np.all(empty[1:] < 1e-6)
    # Each view is a factor: seen by k of 4 views through a matte of 0.5 gives 0.5^k.
    half = np.full((4, H, W), 0.5, np.float32)
    np.testing.assert_allclose(np.asarray(pvh.occupancy_at_points(half, cams, X[:1])), 0.5**4,
                               rtol=1e-5)
    # A grid pushed against camera 0 (some of it behind, some off its image): the policies
    # differ, and each matches the oracle.
    near = -cams_np["R"][0].T @ cams_np["t"][0] * 0.8 + [0.0, 0.6, 0.0]
    out = {p: np.asarray(pvh.pvh_volume(mattes, cams, near, outside=p, **SMALL))
           for p in ("unknown", "empty")}
    assert np.abs(out["unknown"] - out["empty"]).max() > 0.5
    for p, vol in out.items():
        np.testing.assert_allclose(vol, oracle.pvh_volume(mattes, cams_np, near, outside=p,
                                                          **SMALL), atol=ATOL)
    with pytest.raises(ValueError, match="outside"):
        pvh.pvh_volume(mattes, cams, CENTRE, outside="ignore", **SMALL)


def test_batched_uint8_frames_and_no_retrace(rig):
    cams_np, cams = rig
    frames = np.stack([blocky_mattes(4, s) for s in (3, 4, 5)])
    centres = CENTRE + np.array([[0.0, 0, 0], [0.1, 0, 0], [0, -0.05, 0.1]])
    u8 = np.round(frames * 255).astype(np.uint8)  # (T, C, H, W) uint8 is read as /255
    # Traced once under an outer jit for two different batches of the same shape.
    volumes = jax.jit(chex.assert_max_traces(
        lambda m, c: pvh.pvh_volume(m, cams, c, **SMALL), n=1))
    batch = np.asarray(volumes(u8, centres))
    assert batch.shape == (3, 8, 8, 8)
    for f in range(3):
        ref = oracle.pvh_volume(u8[f] / np.float32(255), cams_np, centres[f], **SMALL)
        np.testing.assert_allclose(batch[f], ref, atol=ATOL)
    volumes(u8[::-1].copy(), centres + 0.05).block_until_ready()
    # The library's own jit: one executable for every frame of one shape.
    pvh.pvh_volume(frames[0], cams, centres[0], **SMALL).block_until_ready()
    before = pvh._pvh_frames._cache_size()
    for f in range(3):
        pvh.pvh_volume(frames[f], cams, centres[f], **SMALL).block_until_ready()
    assert pvh._pvh_frames._cache_size() == before


def test_cell_tables_count_pixels_exactly():
    """The summed-area tables behind the fast path's flatness test, against NumPy cumsums.

    Mostly-one mattes fill cells with the maximum count (the packing of the two counts must not
    overflow), and odd sizes exercise the padding of the last cells.
    """
    rng = np.random.default_rng(7)
    m = np.where(rng.random((2, 45, 70)) < 0.97, 1.0, rng.random((2, 45, 70))).astype(np.float32)
    m[0, :9, :9] = 0.0
    C, (H, W), cell = 2, m.shape[1:], pvh_sparse.CELL
    hc, wc = -(-H // cell), -(-W // cell)
    table = np.asarray(pvh_sparse.flat_tables(jnp.asarray(m), pvh.EPS)).reshape(wc, 2 * C, hc)
    for plane, indicator in ((0, m > pvh.EPS), (C, m < 1)):
        padded = np.zeros((C, hc * cell, wc * cell), np.int64)
        padded[:, :H, :W] = indicator
        cells = padded.reshape(C, hc, cell, wc, cell).sum((2, 4)).cumsum(1).cumsum(2)
        np.testing.assert_array_equal(np.transpose(table[:, plane : plane + C], (1, 2, 0)), cells)


def test_nan_in_a_matte_reaches_the_output(rig):
    cams_np, cams = rig
    mattes = np.ones((4, H, W), np.float32)
    uv = np.asarray(cm.project(jax.tree.map(lambda a: a[0], cams), CENTRE[None])[0][0])
    mattes[0, int(uv[1]), int(uv[0])] = np.nan
    assert np.isnan(np.asarray(pvh.pvh_volume(mattes, cams, CENTRE, **SMALL))).any()


def test_input_errors_name_the_argument(rig):
    _, cams = rig
    good = np.zeros((4, H, W), np.float32)
    with pytest.raises(ValueError, match=rf"mattes: expected shape \(\[T,\] 4, {H}, {W}\)"):
        pvh.pvh_volume(good[:3], cams, CENTRE, **SMALL)
    with pytest.raises(ValueError, match="centre: expected shape"):
        pvh.pvh_volume(good, cams, CENTRE[:2], **SMALL)
    with pytest.raises(ValueError, match="cameras: expected stacked"):
        pvh.pvh_volume(good, jax.tree.map(lambda a: a[0], cams), CENTRE, **SMALL)
    with pytest.raises(ValueError, match="dtype"):
        pvh.pvh_volume(good.astype(np.int32), cams, CENTRE, **SMALL)
    with pytest.raises(ValueError, match="search_hi_3"):
        pvh.find_performer_centre(good, cams, [0, 0, 0], [1, 0, 1])


def test_find_performer_centre(rig):
    cams_np, cams = rig
    spheres = [np.array([0.4, 0.9, -0.3]), np.array([-0.5, 1.2, 0.4])]
    root = np.array([0.3, 0.0, 0.2])
    frames = np.stack([
        *(scenes.render_mattes(cams_np, [(c, c, 0.3)]) for c in spheres),
        scenes.render_mattes(cams_np, scenes.human_capsules(root=root)),
        np.zeros((4, H, W), np.float32),
    ])
    box = dict(search_lo_3=[-1.5, 0.0, -1.5], search_hi_3=[1.5, 2.2, 1.5], pool=2,
               voxel_size=0.06)
    found = np.asarray(pvh.find_performer_centre(frames, cams, **box))
    np.testing.assert_allclose(found[:2], np.stack(spheres), atol=0.04)
    # A person: near the middle of the body (the hull's centroid, not any ground truth).
    np.testing.assert_allclose(found[2], root + [0.0, 0.95, 0.0], atol=0.15)
    assert np.isnan(found[3]).all()  # nobody there


def blob_volume(points: np.ndarray, n: int = 24, sigma: float = 1.5) -> np.ndarray:
    """Gaussian blobs (index units) at ``points`` (k, 3) on an n³ grid."""
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), axis=-1).astype(float)
    d2 = ((idx[..., None, :] - points) ** 2).sum(-1)
    return np.exp(-d2 / (2 * sigma**2)).sum(-1)


def centre_of_mass(vol: np.ndarray, near_3: np.ndarray, radius: float = 4.5) -> np.ndarray:
    """Centre of mass (index units) of ``vol`` within ``radius`` of ``near_3``."""
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in vol.shape], indexing="ij"), axis=-1)
    near = np.linalg.norm(idx - near_3, axis=-1) < radius
    return (idx[near] * vol[near][:, None]).sum(0) / vol[near].sum()


def test_rotation_agrees_with_rotating_the_world():
    n, c = 24, np.full(3, 11.5)
    points = c + np.array([[5.0, 2.0, 0.0], [-2.0, -4.0, 6.0], [0.0, 3.0, -5.0]])
    for theta in (0.0, 0.7, np.pi / 2, -2.2):
        R = np.asarray(rotations.vertical_rotation(theta), np.float64)
        moved = (points - c) @ R.T + c
        rotated = np.asarray(pvh.rotate_volume_about_vertical(blob_volume(points), theta))
        # Each blob's centre of mass moves with the world points (to a small fraction of a voxel;
        # the values themselves differ by trilinear smoothing, a few per cent at the peaks).
        truth = blob_volume(moved)
        for p in moved:
            np.testing.assert_allclose(centre_of_mass(rotated, p), centre_of_mass(truth, p),
                                       atol=0.05)
        np.testing.assert_allclose(rotated, truth, atol=0.08)
        # scipy as the trilinear oracle: output p reads input at Rᵀ(p − c) + c.
        ref = scipy.ndimage.affine_transform(blob_volume(points), R.T, offset=c - R.T @ c,
                                             order=1, mode="grid-constant", cval=0.0)
        np.testing.assert_allclose(rotated, ref, atol=1e-5)
        # With a shift s (voxels) as well: p reads Rᵀ(p − c − s) + c, one resampling.
        s = np.array([1.5, -0.75, 2.25])
        shifted = np.asarray(pvh.rotate_volume_about_vertical(blob_volume(points), theta, s))
        ref = scipy.ndimage.affine_transform(blob_volume(points), R.T,
                                             offset=c - R.T @ (c + s), order=1,
                                             mode="grid-constant", cval=0.0)
        np.testing.assert_allclose(shifted, ref, atol=1e-5)
    # A quarter turn about +y sends +z to +x ("z turns to x"): exact on the grid.
    vol = np.zeros((n, n, n), np.float32)
    vol[11, 14, 18] = 1.0  # offset (−0.5, 2.5, 6.5) from the centre
    q = np.asarray(pvh.rotate_volume_about_vertical(vol, np.pi / 2))
    assert np.unravel_index(q.argmax(), q.shape) == (18, 14, 12)
    with pytest.raises(ValueError, match="volume_DxHxW"):
        pvh.rotate_volume_about_vertical(np.zeros((4, 4)), 0.1)


def test_voxel_grid_follows_the_conventions():
    g = pvh.VoxelGrid(jnp.array([1.0, 2.0, 3.0]), extent=0.4, voxel_size=0.1)
    assert g.n == 4 and g.edge == pytest.approx(0.4)
    X = np.asarray(g.voxel_centres())
    np.testing.assert_allclose(X[0, 0, 0], [0.85, 1.85, 2.85], atol=1e-6)
    np.testing.assert_allclose(X[3, 0, 1], [1.15, 1.85, 2.95], atol=1e-6)  # i ↔ x, k ↔ z
    with pytest.raises(ValueError, match="extent, voxel_size"):
        pvh.VoxelGrid(jnp.zeros(3), 1.0, 0.0)
