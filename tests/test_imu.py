"""tcjax.streams.imu on synthetic ground truth: readings made from a known pose must give that pose
back."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tcjax.geometry import kinematics, rotations
from tcjax.geometry import skeleton as sk
from tcjax.streams import imu

SKEL = sk.TOTALCAPTURE_21
J = SKEL.num_joints
IDX = sk.imu_joint_indices(SKEL)
MEASURED = np.isin(np.arange(J), IDX)
T = 4
ATOL = 2e-5

imu_pose = jax.jit(imu.imu_pose, static_argnames=("skeleton", "measured_joints"))


def random_wxyz(n: int, seed: int) -> np.ndarray:
    return np.roll(Rotation.random(n, random_state=seed).as_quat(), 1, axis=-1).astype(np.float32)


def ground_truth(seed: int):
    """A T-frame motion whose unmeasured joints hold fixed (random) local rotations."""
    rng = np.random.default_rng(seed)
    rest = Rotation.random(J, random_state=seed).as_matrix().astype(np.float32)
    moving = Rotation.random(T * J, random_state=seed + 1).as_matrix().reshape(T, J, 3, 3)
    R_local = np.where(MEASURED[:, None, None], moving, rest).astype(np.float32)
    root = rng.normal(size=(T, 3)).astype(np.float32)
    offsets = (SKEL.offsets * rng.uniform(0.9, 1.1, size=(J, 1))).astype(np.float32)
    R_global, joints = kinematics.forward_kinematics_frames(R_local, root, offsets, SKEL.parents)
    return rest, root, offsets, np.asarray(R_global), np.asarray(joints)


def readings(R_global_TxJx3x3: np.ndarray, q_bone: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Raw IMU quaternions the calibrations turn into these bones: conj(q_ref) ⊗ q_bw ⊗ q_bone."""
    q_bw = rotations.matrix_to_quat_wxyz(R_global_TxJx3x3[:, list(IDX)])
    q = rotations.quat_multiply(rotations.quat_conjugate(q_ref), q_bw)
    return np.asarray(rotations.quat_multiply(q, q_bone))


@pytest.fixture(scope="module")
def capture():
    rest, root, offsets, R_global, joints = ground_truth(0)
    q_bone, q_ref = random_wxyz(13, 10), random_wxyz(13, 11)
    q_imu = readings(R_global, q_bone, q_ref)
    return dict(rest=rest, root=root, offsets=offsets, R_global=R_global, joints=joints,
                q_bone=q_bone, q_ref=q_ref, q_imu=q_imu)  # fmt: skip


def test_calibration_recovers_bone_orientations(capture):
    R = imu.bone_orientations(capture["q_imu"], capture["q_bone"], capture["q_ref"])
    assert R.shape == (T, 13, 3, 3)
    np.testing.assert_allclose(R, capture["R_global"][:, list(IDX)], atol=ATOL)


def test_swapping_the_calibrations_fails(capture):
    wrong = imu.bone_orientations(capture["q_imu"], capture["q_ref"], capture["q_bone"])
    angle = rotations.rotation_geodesic_angle(wrong, capture["R_global"][:, list(IDX)])
    assert float(np.min(angle)) > 0.05 and float(np.median(angle)) > 0.5


def test_imu_pose_recovers_rotations_and_joints(capture):
    R = imu.bone_orientations(capture["q_imu"], capture["q_bone"], capture["q_ref"])
    pose = imu_pose(R, SKEL, capture["root"], capture["rest"], offsets_Jx3=capture["offsets"])
    np.testing.assert_allclose(pose.R_global_TxJx3x3, capture["R_global"], atol=1e-4)
    np.testing.assert_allclose(pose.joints_TxJx3, capture["joints"], atol=1e-4)
    # The solved local rotations reproduce the pose under plain FK.
    R_local_ref = kinematics.global_to_local(capture["R_global"], SKEL.parents)
    np.testing.assert_allclose(pose.R_local_TxJx3x3, R_local_ref, atol=1e-4)
    assert pose.valid_T.dtype == bool and bool(pose.valid_T.all())


def test_root_relative_when_no_root_position(capture):
    R = imu.bone_orientations(capture["q_imu"], capture["q_bone"], capture["q_ref"])
    pose = imu_pose(R, SKEL, None, capture["rest"], offsets_Jx3=capture["offsets"])
    expected = capture["joints"] - capture["root"][:, None, :]
    np.testing.assert_allclose(pose.joints_TxJx3, expected, atol=1e-4)


def test_wrong_rest_rotations_move_the_unmeasured_joints(capture):
    # Guards the test above: the fixed locals matter (Spine..Spine2 sit between measured joints).
    R = imu.bone_orientations(capture["q_imu"], capture["q_bone"], capture["q_ref"])
    pose = imu_pose(R, SKEL, capture["root"], offsets_Jx3=capture["offsets"])
    error = np.linalg.norm(np.asarray(pose.joints_TxJx3) - capture["joints"], axis=-1)
    assert error[:, SKEL.index("Spine3")].min() > 0.01


def test_default_rest_gives_the_upright_tpose():
    upright = np.broadcast_to(sk.REST_ROOT_ROTATION, (1, 13, 3, 3))
    pose = imu.imu_pose(upright, SKEL)
    R_local = np.tile(np.eye(3), (J, 1, 1))
    R_local[0] = sk.REST_ROOT_ROTATION
    _, joints = kinematics.forward_kinematics(R_local, np.zeros(3), SKEL.offsets, SKEL.parents)
    np.testing.assert_allclose(pose.joints_TxJx3[0], joints, atol=1e-6)
    assert pose.joints_TxJx3[0, SKEL.index("Head"), 1] > 0.5


def test_unmeasured_root_stands_on_rest_root_rotation():
    # Without the pelvis IMU the root keeps REST_ROOT_ROTATION.
    no_pelvis = tuple(j for j in IDX if j != 0)
    R = np.broadcast_to(np.eye(3), (2, len(no_pelvis), 3, 3))
    pose = imu_pose(R, SKEL, measured_joints=no_pelvis)
    root_rest = np.broadcast_to(sk.REST_ROOT_ROTATION, (2, 3, 3))
    np.testing.assert_allclose(pose.R_global_TxJx3x3[:, 0], root_rest, atol=1e-6)
    np.testing.assert_allclose(pose.R_global_TxJx3x3[:, SKEL.index("Neck")], R[:, 0], atol=1e-6)


def test_nan_frames_are_flagged_and_never_identity(capture):
    q_imu = capture["q_imu"].copy()
    q_imu[1, sk.IMU_SITES.index("L_Foot")] = np.nan
    q_imu[2, sk.IMU_SITES.index("Pelvis")] = np.nan
    R = imu.bone_orientations(q_imu, capture["q_bone"], capture["q_ref"])
    pose = imu_pose(R, SKEL, capture["root"], capture["rest"], offsets_Jx3=capture["offsets"])
    np.testing.assert_array_equal(pose.valid_T, [True, False, False, True])
    joints, R_global = np.asarray(pose.joints_TxJx3), np.asarray(pose.R_global_TxJx3x3)
    # Frame 1: only the left foot's rotation is lost; it is NaN, not identity, and no joint moves.
    foot = SKEL.index("LeftFoot")
    assert np.isnan(R_global[1, foot]).all()
    np.testing.assert_allclose(joints[1], capture["joints"][1], atol=1e-4)
    # Frame 2: the pelvis carries everything, so every joint but the root is NaN.
    assert np.isnan(joints[2, 1:]).all(axis=-1).all() and np.isfinite(joints[2, 0]).all()
    # Valid frames are untouched.
    np.testing.assert_allclose(joints[[0, 3]], capture["joints"][[0, 3]], atol=1e-4)


def test_nan_root_position_is_flagged(capture):
    R = imu.bone_orientations(capture["q_imu"], capture["q_bone"], capture["q_ref"])
    root = capture["root"].copy()
    root[3] = np.nan
    pose = imu_pose(R, SKEL, root, capture["rest"])
    np.testing.assert_array_equal(pose.valid_T, [True, True, True, False])
    assert np.isnan(np.asarray(pose.joints_TxJx3)[3]).all()


@pytest.mark.parametrize(
    "args, name",
    [
        ((np.ones((T, 13, 3)), np.ones((13, 4)), np.ones((13, 4))), "q_imu_wxyz"),
        ((np.ones((T, 13, 4)), np.ones((12, 4)), np.ones((13, 4))), "q_bone_wxyz"),
        ((np.ones((T, 13, 4)), np.ones((13, 4)), np.ones(4)), "q_ref_wxyz"),
    ],
)
def test_bone_orientation_shape_errors(args, name):
    with pytest.raises(ValueError, match=name):
        imu.bone_orientations(*args)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(R_bone_world_TxNx3x3=np.zeros((T, 12, 3, 3))), "R_bone_world_TxNx3x3"),
        (dict(R_bone_world_TxNx3x3=np.zeros((13, 3, 3))), "R_bone_world_TxNx3x3"),
        (dict(root_position_Tx3=np.zeros((T + 1, 3))), "root_position_Tx3"),
        (dict(rest_local_Jx3x3=np.zeros((J - 1, 3, 3))), "rest_local_Jx3x3"),
        (dict(offsets_Jx3=np.zeros((J, 2))), "offsets_Jx3"),
        (dict(measured_joints=(0, 0)), "measured_joints"),
    ],
)
def test_imu_pose_shape_errors(kwargs, name):
    args = dict(R_bone_world_TxNx3x3=np.zeros((T, 13, 3, 3)), skeleton=SKEL) | kwargs
    with pytest.raises(ValueError, match=name):
        imu.imu_pose(**args)
