"""tcjax.geometry.kinematics: FK against the plain NumPy loop of tests/oracles, inverses,
invariants."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tcjax.geometry import kinematics as kin
from tcjax.geometry import skeleton as sk
from tests.oracles import kinematics_numpy

SKEL = sk.TOTALCAPTURE_21
PARENTS = SKEL.parents
J = SKEL.num_joints
ATOL = 1e-5
PROPERTY = settings(max_examples=25, deadline=None)

fk = jax.jit(kin.forward_kinematics, static_argnames="parents")
fk_frames = jax.jit(kin.forward_kinematics_frames, static_argnames="parents")
to_local = jax.jit(kin.global_to_local, static_argnames="parents")
from_pose = jax.jit(kin.offsets_from_pose, static_argnames="parents")
lengths = jax.jit(kin.bone_lengths, static_argnames="parents")


def random_pose(seed: int, frames: int | None = None):
    """Random local rotations, root position and jittered offsets (float32)."""
    rng = np.random.default_rng(seed)
    n = J if frames is None else frames * J
    R_local = Rotation.random(n, random_state=seed).as_matrix().astype(np.float32)
    R_local = R_local.reshape((J, 3, 3) if frames is None else (frames, J, 3, 3))
    root = rng.normal(size=(3,) if frames is None else (frames, 3)).astype(np.float32)
    offsets = (SKEL.offsets * rng.uniform(0.8, 1.2, size=(J, 1))).astype(np.float32)
    return R_local, root, offsets


def test_fk_matches_a_numpy_loop():
    R_local, root, offsets = random_pose(0)
    R_global, p = fk(R_local, root, offsets, parents=PARENTS)
    R_ref, p_ref = kinematics_numpy.forward_kinematics(R_local, root, offsets, PARENTS)
    np.testing.assert_allclose(R_global, R_ref, atol=ATOL)
    np.testing.assert_allclose(p, p_ref, atol=ATOL)


def test_identity_rest_pose_is_upright_tpose():
    R_local = np.tile(np.eye(3), (J, 1, 1))
    R_local[0] = sk.REST_ROOT_ROTATION
    root = np.array([0.5, 0.95, -1.0])
    _, p = fk(R_local, root, SKEL.offsets, parents=PARENTS)
    p = np.asarray(p)
    np.testing.assert_allclose(p[0], root, atol=ATOL)
    assert p[SKEL.index("Head"), 1] > p[0, 1] > p[SKEL.index("LeftFoot"), 1]
    assert p[SKEL.index("LeftHand"), 0] > root[0] > p[SKEL.index("RightHand"), 0]
    np.testing.assert_allclose(p[SKEL.index("LeftFoot"), 1], root[1] - 0.85, atol=ATOL)


def test_frames_version_matches_per_frame_and_keeps_batch_shape():
    R_local, root, offsets = random_pose(1, frames=5)
    R_global, p = fk_frames(R_local, root, offsets, parents=PARENTS)
    assert R_global.shape == (5, J, 3, 3) and p.shape == (5, J, 3)
    for t in (0, 4):
        R_t, p_t = fk(R_local[t], root[t], offsets, parents=PARENTS)
        np.testing.assert_allclose(R_global[t], R_t, atol=1e-6)
        np.testing.assert_allclose(p[t], p_t, atol=1e-6)


@PROPERTY
@given(st.integers(0, 2**31 - 1))
def test_fk_then_inverse_recovers_locals_and_offsets(seed):
    R_local, root, offsets = random_pose(seed)
    R_global, p = fk(R_local, root, offsets, parents=PARENTS)
    np.testing.assert_allclose(to_local(R_global, parents=PARENTS), R_local, atol=ATOL)
    recovered = np.asarray(from_pose(p, R_global, parents=PARENTS))
    np.testing.assert_allclose(recovered[1:], offsets[1:], atol=ATOL)
    np.testing.assert_allclose(recovered[0], 0.0)


@PROPERTY
@given(st.integers(0, 2**31 - 1))
def test_bone_lengths_do_not_depend_on_the_rotations(seed):
    R_local, root, _ = random_pose(seed)
    _, p = fk(R_local, root, SKEL.offsets, parents=PARENTS)
    got = np.asarray(lengths(p, parents=PARENTS))
    np.testing.assert_allclose(got[1:], SKEL.bone_lengths()[1:], atol=ATOL)
    assert got[0] == 0.0


def test_batched_inverses_broadcast_over_leading_dims():
    R_local, root, offsets = random_pose(2, frames=6)
    R_global, p = fk_frames(R_local, root, offsets, parents=PARENTS)
    R_b, p_b = R_global.reshape(2, 3, J, 3, 3), p.reshape(2, 3, J, 3)
    np.testing.assert_allclose(
        kin.global_to_local(R_b, PARENTS), R_local.reshape(2, 3, J, 3, 3), atol=ATOL
    )
    assert kin.bone_lengths(p_b, PARENTS).shape == (2, 3, J)
    assert kin.offsets_from_pose(p_b, R_b, PARENTS).shape == (2, 3, J, 3)


def test_measured_fk_pins_global_rotations_and_agrees_with_plain_fk():
    R_local, root, offsets = random_pose(3)
    R_global, p = fk(R_local, root, offsets, parents=PARENTS)
    measured = np.zeros(J, dtype=bool)
    measured[list(sk.imu_joint_indices(SKEL))] = True
    # Only measured rows carry information; the others are garbage that must be ignored.
    R_meas = np.where(measured[:, None, None], R_global, np.nan)
    Rg, pm, Rl = kin.forward_kinematics_measured(R_local, R_meas, measured, root, offsets, PARENTS)
    np.testing.assert_allclose(Rg, R_global, atol=ATOL)
    np.testing.assert_allclose(pm, p, atol=ATOL)
    np.testing.assert_allclose(Rl, R_local, atol=ATOL)
    np.testing.assert_array_equal(np.asarray(Rg)[measured], R_global[measured])


def test_fk_gradients_are_finite():
    R_local, root, offsets = random_pose(4)
    grad = jax.jit(
        jax.grad(lambda R: jnp.sum(kin.forward_kinematics(R, root, offsets, PARENTS)[1] ** 2))
    )(R_local)
    assert np.all(np.isfinite(grad))
    _, p = fk(R_local, root, offsets, parents=PARENTS)
    # The root's zero-length "bone" must not turn the gradient into NaN.
    g_len = jax.grad(lambda x: jnp.sum(kin.bone_lengths(x, PARENTS)))(p)
    assert np.all(np.isfinite(g_len))


def test_nan_rotation_propagates_to_descendants_only():
    R_local, root, offsets = random_pose(5)
    arm = SKEL.index("LeftArm")
    R_local[arm, 0, 0] = np.nan
    R_global, p = fk(R_local, root, offsets, parents=PARENTS)
    bad = np.isnan(np.asarray(p)).any(axis=-1)
    below = {SKEL.index(n) for n in ("LeftForeArm", "LeftHand")}
    assert {int(j) for j in np.flatnonzero(bad)} == below
    assert np.isnan(np.asarray(R_global)[arm]).any()


@pytest.mark.parametrize(
    "args, name",
    [
        ((np.zeros((J - 1, 3, 3)), np.zeros(3), SKEL.offsets), "R_local_Jx3x3"),
        ((np.zeros((J, 3, 3)), np.zeros(2), SKEL.offsets), "root_position_3"),
        ((np.zeros((J, 3, 3)), np.zeros(3), SKEL.offsets[:, :2]), "offsets_Jx3"),
    ],
)
def test_fk_shape_errors_name_the_argument(args, name):
    with pytest.raises(ValueError, match=name):
        kin.forward_kinematics(*args, PARENTS)


def test_other_shape_errors():
    with pytest.raises(ValueError, match="root_position_Tx3"):
        kin.forward_kinematics_frames(
            np.zeros((4, J, 3, 3)), np.zeros((3, 3)), SKEL.offsets, PARENTS
        )
    with pytest.raises(ValueError, match="R_local_TxJx3x3"):
        kin.forward_kinematics_frames(np.zeros((J, 3, 3)), np.zeros((3,)), SKEL.offsets, PARENTS)
    with pytest.raises(ValueError, match="parents"):
        kin.global_to_local(np.zeros((2, 3, 3)), (0, 0))
    with pytest.raises(ValueError, match="measured_J"):
        kin.forward_kinematics_measured(
            np.zeros((J, 3, 3)),
            np.zeros((J, 3, 3)),
            np.zeros(J),
            np.zeros(3),
            SKEL.offsets,
            PARENTS,
        )
