"""tcjax.streams.imu's ``spine`` option: the unmeasured Spine..Spine2 kept fixed (the paper's) or
given
their share by bone length of the measured Hips→sternum rotation ('spread')."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from experiments import base_config
from experiments import paper as paper_experiment
from tcjax.geometry import kinematics
from tcjax.geometry import skeleton as sk
from tcjax.streams import imu
from tcjax.training import pipeline

SKEL = sk.TOTALCAPTURE_21
J = SKEL.num_joints
IDX = sk.imu_joint_indices(SKEL)
MEASURED = np.isin(np.arange(J), IDX)
CHAIN = tuple(SKEL.indices(["Spine", "Spine1", "Spine2", "Spine3"]))
T = 3

imu_pose = jax.jit(imu.imu_pose, static_argnames=("skeleton", "measured_joints", "spine"))


def below(j: int) -> set[int]:
    """``j`` and every joint under it."""
    out = {j}
    for c in range(J):
        if SKEL.parents[c] in out:
            out.add(c)
    return out


def bent_capture(seed: int, bend_deg: float = 50.0):
    """T frames whose spine truly bends by a random rotation spread by bone length (built with
    scipy, independently of tcjax.streams.imu); the other unmeasured joints keep identity locals."""
    rng = np.random.default_rng(seed)
    offsets = SKEL.offsets * rng.uniform(0.8, 1.2, size=(J, 1))
    lengths = np.linalg.norm(offsets[list(CHAIN)], axis=-1)
    fractions = lengths / lengths.sum()
    R_local = np.tile(np.eye(3), (T, J, 1, 1))
    moving = Rotation.random(T * J, random_state=seed).as_matrix().reshape(T, J, 3, 3)
    R_local[:, MEASURED] = moving[:, MEASURED]
    axes = rng.normal(size=(T, 3))
    rotvec = np.deg2rad(bend_deg) * axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    for j, f in zip(CHAIN, fractions, strict=True):
        R_local[:, j] = Rotation.from_rotvec(f * rotvec).as_matrix()
    R_global, joints = kinematics.forward_kinematics_frames(
        R_local.astype(np.float32), np.zeros((T, 3), np.float32), offsets.astype(np.float32),
        SKEL.parents)
    return (np.asarray(R_global)[:, list(IDX)], offsets.astype(np.float32), np.asarray(joints),
            R_local.astype(np.float32))


def test_the_spine_chain_is_hips_to_the_sternum_sensor():
    assert imu.spine_chains(SKEL) == (CHAIN,)
    assert SKEL.index(sk.IMU_BONES["Sternum"][0]) == CHAIN[-1]
    # Without the pelvis sensor there is no measured root to spread from.
    no_pelvis = tuple(j for j in IDX if j != 0)
    assert imu.spine_chains(SKEL, no_pelvis) == ()
    with pytest.raises(ValueError, match="spine"):
        imu.imu_pose(np.tile(np.eye(3), (1, 12, 1, 1)), SKEL, measured_joints=no_pelvis,
                     spine="spread")


def test_rotation_power_follows_the_geodesic():
    R = Rotation.random(5, random_state=3)
    half = np.asarray(imu.rotation_power(R.as_matrix(), np.full(5, 0.5)))
    np.testing.assert_allclose(half @ half, R.as_matrix(), atol=1e-5)
    for t in (0.0, 0.3, 1.0):
        expected = Rotation.from_rotvec(t * R.as_rotvec()).as_matrix()
        np.testing.assert_allclose(imu.rotation_power(R.as_matrix(), t), expected, atol=1e-5)


def test_spread_recovers_a_spine_bent_by_bone_length_and_fixed_does_not():
    R_bone, offsets, joints, R_local = bent_capture(0)
    spread = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine="spread")
    fixed = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine="fixed")
    np.testing.assert_allclose(spread.joints_TxJx3, joints, atol=1e-5)
    np.testing.assert_allclose(spread.R_local_TxJx3x3[:, list(CHAIN)], R_local[:, list(CHAIN)],
                               atol=1e-5)
    error = np.linalg.norm(np.asarray(fixed.joints_TxJx3) - joints, axis=-1)
    assert error[:, SKEL.index("Spine3")].min() > 0.05  # a 50° bend, ~0.3 m of spine
    assert error[:, SKEL.index("Head")].min() > 0.05
    np.testing.assert_array_equal(np.asarray(fixed.R_local_TxJx3x3)[:, list(CHAIN[:-1])],
                                  np.broadcast_to(np.eye(3), (T, 3, 3, 3)))


@pytest.mark.parametrize("spine", imu.SPINE_MODES)
def test_measured_rotations_are_honoured_exactly(spine):
    R_bone, offsets, _, _ = bent_capture(1)
    pose = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine=spine)
    np.testing.assert_array_equal(np.asarray(pose.R_global_TxJx3x3)[:, list(IDX)], R_bone)


def test_identity_relative_rotation_gives_the_same_pose():
    R_bone, offsets, _, _ = bent_capture(2)
    R_bone[:, IDX.index(CHAIN[-1])] = R_bone[:, IDX.index(0)]  # sternum turned as the pelvis
    spread = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine="spread")
    fixed = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine="fixed")
    for a, b in zip(spread, fixed, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_a_lost_sternum_sensor_makes_only_the_chain_and_below_nan():
    R_bone, offsets, joints, _ = bent_capture(3)
    R_bone[1, IDX.index(CHAIN[-1])] = np.nan
    pose = imu_pose(R_bone, SKEL, offsets_Jx3=offsets, spine="spread")
    np.testing.assert_array_equal(pose.valid_T, [True, False, True])
    nan_joints = np.isnan(np.asarray(pose.joints_TxJx3)[1]).any(-1)
    # Spine sits on the Hips' (measured) rotation; Spine1 and up hang from the chain.
    assert set(np.flatnonzero(nan_joints)) == set(CHAIN[1:]) | below(CHAIN[-1])
    nan_rotations = np.isnan(np.asarray(pose.R_global_TxJx3x3)[1]).any(axis=(-1, -2))
    shoulders = set(SKEL.indices(["RightShoulder", "LeftShoulder"]))
    assert set(np.flatnonzero(nan_rotations)) == set(CHAIN) | shoulders
    np.testing.assert_allclose(np.asarray(pose.joints_TxJx3)[[0, 2]], joints[[0, 2]], atol=1e-5)


def test_imu_estimates_passes_spine_through():
    R_bone, offsets, joints, _ = bent_capture(4)
    q = np.asarray(imu.rotations.matrix_to_quat_wxyz(R_bone))
    identity = np.broadcast_to(np.array([1.0, 0, 0, 0], np.float32), q.shape)
    centre = np.arange(T * 3, dtype=np.float32).reshape(T, 3)
    frames = dict(imu_quat_wxyz=q, imu_bone_wxyz=identity, imu_ref_wxyz=identity, centre=centre,
                  bone_offsets=np.broadcast_to(offsets, (T, J, 3)))
    spread = imu.imu_estimates(frames, chunk=4, placement="root", spine="spread")
    np.testing.assert_allclose(spread, joints + centre[:, None], atol=1e-5)
    fixed = imu.imu_estimates(frames, chunk=4, placement="root")  # the default
    assert np.linalg.norm(fixed - spread, axis=-1).max() > 0.05
    with pytest.raises(ValueError, match="spine"):
        imu.imu_estimates(frames, spine="bent")


def test_the_paper_keeps_the_spine_fixed_and_check_config_names_imu_spine():
    assert base_config().imu.spine == "fixed"
    assert paper_experiment.get_config().imu.spine == "fixed"
    config = base_config()
    config.imu.spine = "spread"
    pipeline.check_config(config)
    config.imu.spine = "bent"
    with pytest.raises(ValueError, match=r"imu.spine: expected one of \('fixed', 'spread'\)"):
        pipeline.check_config(config)
