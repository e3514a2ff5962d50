"""tcjax.geometry.rotations against scipy.spatial.transform.Rotation (scalar-LAST xyzw) and by
properties."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from tcjax.geometry import rotations as rot

ATOL = 2e-5  # float32 arithmetic
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

quats = hnp.arrays(np.float64, 4, elements=st.floats(-1.0, 1.0)).filter(
    lambda q: np.linalg.norm(q) > 0.1
)
rotvecs = hnp.arrays(np.float64, 3, elements=st.floats(-2.0, 2.0))
PROPERTY = settings(max_examples=60, deadline=None)

# jit once per shape so hypothesis examples do not re-trace.
to_matrix = jax.jit(rot.quat_wxyz_to_matrix)
to_quat = jax.jit(rot.matrix_to_quat_wxyz)
aa_to_matrix = jax.jit(rot.axis_angle_to_matrix)
matrix_to_aa = jax.jit(rot.matrix_to_axis_angle)
multiply = jax.jit(rot.quat_multiply)


def random_rotations(n: int, seed: int = 0) -> Rotation:
    return Rotation.random(n, random_state=seed)


def wxyz_of(r: Rotation) -> np.ndarray:
    return np.roll(r.as_quat(), 1, axis=-1)


def same_up_to_sign(q1: np.ndarray, q2: np.ndarray, atol: float = ATOL) -> bool:
    return np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol)


# --- against scipy -------------------------------------------------------------------------------


def test_xyzw_wxyz_are_inverse_rolls():
    q = np.arange(24.0).reshape(2, 3, 4)
    np.testing.assert_array_equal(rot.xyzw_to_wxyz(q), np.roll(q, 1, axis=-1))
    np.testing.assert_array_equal(rot.wxyz_to_xyzw(rot.xyzw_to_wxyz(q)), q)


def test_quat_to_matrix_matches_scipy():
    r = random_rotations(64)
    np.testing.assert_allclose(to_matrix(wxyz_of(r)), r.as_matrix(), atol=ATOL)


def test_unnormalised_quaternion_is_normalised_first():
    r = random_rotations(8, seed=1)
    np.testing.assert_allclose(to_matrix(3.7 * wxyz_of(r)), r.as_matrix(), atol=ATOL)


def test_matrix_to_quat_matches_scipy_canonical():
    r = random_rotations(64, seed=2)
    expected = np.roll(r.as_quat(canonical=True), 1, axis=-1)
    np.testing.assert_allclose(to_quat(r.as_matrix()), expected, atol=ATOL)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, np.pi / 2, np.pi - 1e-3, np.pi])
def test_matrix_to_quat_robust_at_extreme_angles(angle):
    axes = np.random.default_rng(3).normal(size=(32, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    r = Rotation.from_rotvec(angle * axes)
    q = np.asarray(to_quat(r.as_matrix()))
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=ATOL)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(to_matrix(q), r.as_matrix(), atol=ATOL)


def test_quat_multiply_matches_scipy_composition():
    r1, r2 = random_rotations(32, seed=4), random_rotations(32, seed=5)
    q = multiply(wxyz_of(r1), wxyz_of(r2))
    np.testing.assert_allclose(to_matrix(q), (r1 * r2).as_matrix(), atol=ATOL)


def test_quat_rotate_matches_matrix_and_scipy():
    r = random_rotations(32, seed=6)
    v = np.random.default_rng(6).normal(size=(32, 3))
    out = rot.quat_rotate(wxyz_of(r), v)
    np.testing.assert_allclose(out, r.apply(v), atol=ATOL)
    np.testing.assert_allclose(out, np.einsum("nij,nj->ni", to_matrix(wxyz_of(r)), v), atol=ATOL)


def test_conjugate_is_inverse():
    r = random_rotations(16, seed=7)
    q = wxyz_of(r)
    np.testing.assert_allclose(to_matrix(rot.quat_conjugate(q)), r.inv().as_matrix(), atol=ATOL)


def test_axis_angle_matches_scipy_both_ways():
    r = random_rotations(64, seed=8)
    np.testing.assert_allclose(aa_to_matrix(r.as_rotvec()), r.as_matrix(), atol=ATOL)
    np.testing.assert_allclose(matrix_to_aa(r.as_matrix()), r.as_rotvec(), atol=1e-4)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_intrinsic_matches_scipy_uppercase(order):
    angles = np.random.default_rng(9).uniform(-np.pi, np.pi, size=(16, 3))
    expected = Rotation.from_euler(order, angles).as_matrix()
    np.testing.assert_allclose(rot.euler_to_matrix(angles, order=order), expected, atol=ATOL)


def test_euler_is_product_in_channel_order_not_extrinsic():
    a = np.array([0.3, -0.7, 1.1])
    R = np.asarray(rot.euler_to_matrix(a, order="ZXY"))
    Rz = Rotation.from_euler("Z", a[0]).as_matrix()
    Rx = Rotation.from_euler("X", a[1]).as_matrix()
    Ry = Rotation.from_euler("Y", a[2]).as_matrix()
    np.testing.assert_allclose(R, Rz @ Rx @ Ry, atol=ATOL)
    # Extrinsic (scipy lowercase) composes the other way round: a real, different rotation.
    assert not np.allclose(R, Rotation.from_euler("zxy", a).as_matrix(), atol=1e-2)


def test_euler_rejects_bad_order():
    with pytest.raises(ValueError, match="order"):
        rot.euler_to_matrix(np.zeros(3), order="ZXZ")


def test_vertical_rotation_is_about_plus_y():
    theta = np.array([-2.0, 0.0, 0.5, np.pi])
    R = np.asarray(rot.vertical_rotation(theta))
    np.testing.assert_allclose(R, Rotation.from_euler("y", theta[:, None]).as_matrix(), atol=ATOL)
    np.testing.assert_allclose(
        R @ np.array([0.0, 1.0, 0.0]), np.tile([0.0, 1.0, 0.0], (4, 1)), atol=ATOL
    )
    # A quarter turn takes +z to +x.
    np.testing.assert_allclose(
        rot.vertical_rotation(np.pi / 2) @ np.array([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0], atol=ATOL
    )


def test_geodesic_angle_matches_scipy_magnitude():
    ra, rb = random_rotations(64, seed=10), random_rotations(64, seed=11)
    angle = rot.rotation_geodesic_angle(ra.as_matrix(), rb.as_matrix())
    np.testing.assert_allclose(angle, (ra.inv() * rb).magnitude(), atol=1e-4)
    small = Rotation.from_rotvec([1e-3, 0.0, 0.0]).as_matrix()
    np.testing.assert_allclose(rot.rotation_geodesic_angle(np.eye(3), small), 1e-3, rtol=1e-3)


# --- properties ----------------------------------------------------------------------------------


@PROPERTY
@given(quats)
def test_quat_matrix_quat_round_trip_up_to_sign(q):
    q_unit = q / np.linalg.norm(q)
    assert same_up_to_sign(np.asarray(to_quat(to_matrix(q))), q_unit)


@PROPERTY
@given(quats)
def test_matrix_is_orthonormal_with_det_one(q):
    R = np.asarray(to_matrix(q), dtype=np.float64)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=ATOL)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=ATOL)


@PROPERTY
@given(quats, quats)
def test_quaternion_product_is_matrix_product(p, q):
    lhs = to_matrix(multiply(p, q))
    rhs = to_matrix(p) @ to_matrix(q)
    np.testing.assert_allclose(lhs, rhs, atol=ATOL)


@PROPERTY
@given(rotvecs)
def test_axis_angle_round_trip(v):
    assume(np.linalg.norm(v) < np.pi - 1e-2)
    np.testing.assert_allclose(matrix_to_aa(aa_to_matrix(v)), v, atol=1e-4)
    np.testing.assert_allclose(aa_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=ATOL)


# --- gradients, batching, pitfalls, errors -------------------------------------------------------


def test_axis_angle_gradient_at_zero_is_the_generators():
    jac = jax.jit(jax.jacfwd(rot.axis_angle_to_matrix))(jnp.zeros(3))  # (3, 3, 3): d R_ij / d v_k
    assert np.all(np.isfinite(jac))
    generators = [
        [[0, 0, 0], [0, 0, -1], [0, 1, 0]],
        [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
        [[0, -1, 0], [1, 0, 0], [0, 0, 0]],
    ]
    for k in range(3):
        np.testing.assert_allclose(jac[..., k], generators[k], atol=1e-6)


@pytest.mark.parametrize("angle", [0.0, np.pi])
def test_matrix_to_quat_and_axis_angle_gradients_are_finite(angle):
    R = jnp.asarray(Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix(), dtype=jnp.float32)
    assert np.all(np.isfinite(jax.jit(jax.jacfwd(rot.matrix_to_quat_wxyz))(R)))
    assert np.all(np.isfinite(jax.jit(jax.jacfwd(rot.matrix_to_axis_angle))(R)))


def test_leading_batch_dims_jit_and_vmap_agree():
    r = random_rotations(24, seed=12)
    q = wxyz_of(r).reshape(2, 3, 4, 4)
    R = rot.quat_wxyz_to_matrix(q)
    assert R.shape == (2, 3, 4, 3, 3)
    np.testing.assert_allclose(R.reshape(24, 3, 3), r.as_matrix(), atol=ATOL)
    np.testing.assert_allclose(jax.vmap(rot.matrix_to_quat_wxyz)(R), to_quat(R), atol=1e-6)
    # Broadcasting: one quaternion against a batch.
    prod = rot.quat_multiply(q[:1, :1, :1], q)
    assert prod.shape == q.shape


def test_reading_wxyz_as_xyzw_gives_a_different_rotation():
    r = random_rotations(32, seed=13)
    q_wxyz = wxyz_of(r)
    right = np.asarray(rot.quat_wxyz_to_matrix(q_wxyz))
    # The mistake: handing a wxyz quaternion to code that expects xyzw, or vice versa.
    wrong = np.asarray(rot.quat_wxyz_to_matrix(rot.xyzw_to_wxyz(q_wxyz)))
    np.testing.assert_allclose(right, r.as_matrix(), atol=ATOL)
    np.testing.assert_allclose(
        Rotation.from_quat(rot.wxyz_to_xyzw(q_wxyz)).as_matrix(), right, atol=ATOL
    )
    angles = np.asarray(rot.rotation_geodesic_angle(right, wrong))
    assert np.median(angles) > 0.5


@pytest.mark.parametrize(
    "fn, shape",
    [
        (rot.quat_normalize, (4,)),
        (rot.quat_wxyz_to_matrix, (4,)),
        (rot.matrix_to_quat_wxyz, (3, 3)),
        (rot.axis_angle_to_matrix, (3,)),
        (rot.matrix_to_axis_angle, (3, 3)),
        (rot.euler_to_matrix, (3,)),
        (rot.vertical_rotation, ()),
        (lambda q: rot.quat_multiply(q, np.array([1.0, 0.0, 0.0, 0.0])), (4,)),
        (lambda q: rot.quat_rotate(q, np.ones(3)), (4,)),
        (lambda R: rot.rotation_geodesic_angle(R, np.eye(3)), (3, 3)),
    ],
)
def test_nan_in_nan_out_never_identity(fn, shape):
    out = np.asarray(fn(np.full(shape, np.nan)))
    # vertical_rotation keeps its fixed y row/column; every other output is NaN throughout.
    assert np.all(np.isnan(out)) or (fn is rot.vertical_rotation and np.isnan(out).sum() == 4)


def test_single_nan_entry_poisons_the_quaternion():
    R = np.eye(3)
    R[0, 1] = np.nan
    assert np.all(np.isnan(rot.matrix_to_quat_wxyz(R)))


def test_zero_quaternion_is_nan_not_identity():
    assert np.all(np.isnan(rot.quat_wxyz_to_matrix(np.zeros(4))))


@pytest.mark.parametrize(
    "fn, arg, name",
    [
        (rot.quat_wxyz_to_matrix, np.zeros((5, 3)), "q_wxyz"),
        (rot.matrix_to_quat_wxyz, np.zeros((3, 4)), "R"),
        (rot.axis_angle_to_matrix, np.zeros(4), "axis_angle"),
        (rot.xyzw_to_wxyz, np.zeros(3), "q_xyzw"),
        (rot.euler_to_matrix, np.zeros((2, 2)), "angles"),
    ],
)
def test_shape_errors_name_the_argument(fn, arg, name):
    with pytest.raises(ValueError, match=name):
        fn(arg)
