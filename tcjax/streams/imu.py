"""The inertial stream (paper §3.2.2): IMU orientations → bone orientations → forward kinematics.

Each of the 13 Xsens IMUs is rigidly strapped to a bone. Two calibrations per sequence map its raw
orientation (sensor → IMU-world) into the Vicon world: ``q_bone`` (sensor relative to the bone)
and ``q_ref`` (IMU-world relative to the Vicon world). The bone's global orientation is

    q_bone_world = q_ref ⊗ q_imu ⊗ conj(q_bone)        (TotalCapture-Toolbox; wxyz, Hamilton)

(:func:`bone_orientations`). An IMU measures the global rotation of its bone's START joint
(``tcjax.geometry.skeleton.IMU_BONES``). :func:`imu_pose` then runs FK from the root: a measured
joint takes its measured global rotation — its local rotation is ``R_global[parent]ᵀ R_measured``
against the parent's FK rotation — and an unmeasured joint keeps a fixed local rotation
(``rest_local``: identity by default, and ``REST_ROOT_ROTATION`` for an unmeasured root).

The unmeasured spine (``spine``, :data:`SPINE_MODES`). No sensor sits on Spine, Spine1 or Spine2,
between the pelvis IMU (Hips) and the sternum IMU (Spine3). ``spine='fixed'``, the paper's
("unmeasured bones kept fixed") and the default, keeps their identity local rotation, so the
whole Hips→Spine3 bend happens at Spine3 and the chest, neck, head and arms sit where a
straight spine puts them. ``spine='spread'`` (ours) spreads that relative rotation over the
chain by bone length (:func:`spine_chains`, :func:`spread_locals`); the measured rotations are
honoured exactly either way. The shoulders, unmeasured children of Spine3, keep their fixed
local rotation under both: spreading the Spine3→upper-arm rotation onto them would move the arm
by the glenohumeral angle, which the clavicle does not carry.

Placing the stream in the world. IMUs give no position. At test time no ground truth may be used, so
the caller passes the root position, or takes the root-relative joints (``root_position_Tx3=None``,
Hips at the origin, always available) and places them itself: the project puts their mean at the
performer centre found from the PVH without ground truth (:func:`imu_estimates`).

NaN policy. Lost sensor frames arrive as NaN quaternions. They are never replaced (no identity, no
hold-last-value): NaN propagates through the math to the outputs that depend on it — the bone's
own rotation and every joint below it (under ``spine='spread'`` a lost sternum or pelvis sensor
also makes the spine chain's rotations NaN) — while the rest of the frame stays finite.
``valid_T`` is False for every frame with any non-finite sensor rotation or root position;
callers must mask or drop those frames.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from tcjax.geometry import kinematics, rotations
from tcjax.geometry.skeleton import REST_ROOT_ROTATION, TOTALCAPTURE_21, Skeleton, imu_joint_indices


class ImuPose(NamedTuple):
    """The IMU FK solve over T frames (J joints)."""

    R_global_TxJx3x3: jax.Array  # global joint rotations
    joints_TxJx3: jax.Array  # joint positions, metres (root-relative if no root position given)
    R_local_TxJx3x3: jax.Array  # the local rotations in effect (measured ones solved)
    valid_T: jax.Array  # bool: every sensor rotation and the root position finite


def _float_array(x: ArrayLike) -> jax.Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def _shape_error(name: str, expected: str, got: tuple[int, ...]) -> ValueError:
    return ValueError(f"{name}: expected shape {expected}, got {got}")


def bone_orientations(
    q_imu_wxyz: ArrayLike, q_bone_wxyz: ArrayLike, q_ref_wxyz: ArrayLike
) -> jax.Array:
    """Global bone rotations ``(..., N, 3, 3)`` from raw IMU quaternions.

    Args:
      q_imu_wxyz: (..., N, 4) sensor → IMU-world orientations (N = 13 for TotalCapture).
      q_bone_wxyz: (N, 4) per-sensor bone calibration (sensor relative to bone); broadcasts.
      q_ref_wxyz: (N, 4) per-sensor reference calibration (IMU-world → Vicon world); broadcasts.

    Returns ``R(q_ref ⊗ q_imu ⊗ conj(q_bone))``; quaternions need not be unit (they are normalised).
    """
    q_imu = _float_array(q_imu_wxyz)
    if q_imu.ndim < 2 or q_imu.shape[-1] != 4:
        raise _shape_error("q_imu_wxyz", "(..., N, 4)", q_imu.shape)
    n = q_imu.shape[-2]
    calib = {"q_bone_wxyz": _float_array(q_bone_wxyz), "q_ref_wxyz": _float_array(q_ref_wxyz)}
    for name, q in calib.items():
        if q.ndim < 2 or q.shape[-2:] != (n, 4):
            raise _shape_error(name, f"(..., {n}, 4) to match q_imu_wxyz", q.shape)
    q = rotations.quat_multiply(calib["q_ref_wxyz"], q_imu)
    q = rotations.quat_multiply(q, rotations.quat_conjugate(calib["q_bone_wxyz"]))
    return rotations.quat_wxyz_to_matrix(q)


def default_rest_local(skeleton: Skeleton, measured_joints: Sequence[int]) -> np.ndarray:
    """(J, 3, 3) fixed local rotations for unmeasured joints: identity, and ``REST_ROOT_ROTATION``
    for the root when no IMU measures it (so the rest pose stands upright, +y up)."""
    rest = np.tile(np.eye(3), (skeleton.num_joints, 1, 1))
    if 0 not in measured_joints:
        rest[0] = REST_ROOT_ROTATION
    return rest


def _measured_indices(skeleton: Skeleton, measured_joints: Sequence[int] | None) -> tuple[int, ...]:
    """The measured joint indices, defaulting to the skeleton's IMU start joints; checked."""
    if measured_joints is None:
        return imu_joint_indices(skeleton)
    indices = tuple(int(j) for j in measured_joints)
    J = skeleton.num_joints
    if len(set(indices)) != len(indices) or not all(0 <= j < J for j in indices):
        raise ValueError(f"measured_joints: expected distinct indices in [0, {J}), got {indices}")
    return indices


SPINE_MODES = ("fixed", "spread")
"""How :func:`imu_pose` poses the unmeasured joints between the measured root and the sternum
sensor: ``'fixed'`` (the paper's: their fixed ``rest_local``) or ``'spread'`` (the measured
relative rotation spread over them by bone length, :func:`spread_locals`)."""


def _check_spine(spine: str) -> str:
    if spine not in SPINE_MODES:
        raise ValueError(f"spine: expected one of {SPINE_MODES}, got {spine!r}")
    return spine


def spine_chains(skeleton: Skeleton, measured_joints: Sequence[int] | None = None
                 ) -> tuple[tuple[int, ...], ...]:
    """The chains ``spine='spread'`` poses: each an unbranched run of unmeasured joints that
    starts at a child of the measured root and ends at (and includes) the first measured joint
    below them, in root-to-top order. For TOTALCAPTURE_21 with its 13 IMUs that is one chain,
    (Spine, Spine1, Spine2, Spine3): Hips → the sternum sensor's joint.

    Only chains hanging from the root: elsewhere (the shoulders, between the sternum and the
    upper-arm sensors) the measured relative rotation is mostly the next joint's own, not a bend
    shared along the bones. A run that branches or ends without a measured joint is not a chain.
    """
    measured = set(_measured_indices(skeleton, measured_joints))
    if 0 not in measured:
        return ()
    chains = []
    for start in skeleton.children(0):
        chain, j = [], start
        while j not in measured:
            children = skeleton.children(j)
            if len(children) != 1:
                chain = []
                break
            chain.append(j)
            j = children[0]
        if chain:
            chains.append((*chain, j))
    return tuple(chains)


def rotation_power(R_x3x3: ArrayLike, t: ArrayLike) -> jax.Array:
    """``R^t`` ``(..., 3, 3)``: the rotation a fraction ``t (...)`` of the way along the geodesic
    from identity to ``R`` (slerp from identity), ``exp(t · log R)``; shapes broadcast.

    tcjax.geometry.rotations has no slerp or matrix power, so this is one, built from its
    :func:`~tcjax.geometry.rotations.matrix_to_axis_angle` and
    :func:`~tcjax.geometry.rotations.axis_angle_to_matrix`. The log takes the angle in [0, π]; at
    exactly π the geodesic is not unique. Powers of one rotation commute, so ``R^a R^b = R^(a+b)``.
    NaN propagates.
    """
    t = jnp.asarray(t)
    return rotations.axis_angle_to_matrix(t[..., None] * rotations.matrix_to_axis_angle(R_x3x3))


def spread_locals(R_root_3x3: ArrayLike, R_top_3x3: ArrayLike, offsets_Jx3: ArrayLike,
                  chain: Sequence[int]) -> jax.Array:
    """Local rotations ``(len(chain), 3, 3)`` that spread the relative rotation
    ``R_rel = R_rootᵀ R_top`` over ``chain`` (its first joint a child of the root, its last the
    measured top) by bone length: joint ``chain[i]`` gets ``R_rel^(f_i)``, ``f_i`` the length of
    the bone that ends at it (``|offsets[chain[i]]|``) over the chain's length Hips→top (equal
    shares if that is 0). The fractions sum to 1, so FK from ``R_root`` reaches ``R_top`` at the
    top and the global rotations between interpolate along the geodesic. Pure; jit-compatible.
    """
    chain = np.asarray(chain, dtype=np.int32)
    lengths = jnp.linalg.norm(jnp.asarray(offsets_Jx3)[chain], axis=-1)
    total = jnp.sum(lengths)
    fractions = jnp.where(total > 0, lengths / jnp.where(total > 0, total, 1.0), 1.0 / len(chain))
    R_rel = jnp.swapaxes(jnp.asarray(R_root_3x3), -1, -2) @ jnp.asarray(R_top_3x3)
    return rotation_power(R_rel, fractions)


def imu_pose(
    R_bone_world_TxNx3x3: ArrayLike,
    skeleton: Skeleton,
    root_position_Tx3: ArrayLike | None = None,
    rest_local_Jx3x3: ArrayLike | None = None,
    measured_joints: Sequence[int] | None = None,
    offsets_Jx3: ArrayLike | None = None,
    spine: str = "fixed",
) -> ImuPose:
    """Pose from measured bone rotations by forward kinematics from the root (paper §3.2.2).

    Args:
      R_bone_world_TxNx3x3: (T, N, 3, 3) global rotations of the N measured joints, e.g. from
        :func:`bone_orientations`, in ``measured_joints`` order.
      skeleton: the tree (static under jit: it hashes by value).
      root_position_Tx3: (T, 3) root position in metres; None → root-relative joints.
      rest_local_Jx3x3: (J, 3, 3) fixed local rotations of the unmeasured joints (rows of measured
        joints are ignored); None → :func:`default_rest_local`.
      measured_joints: N distinct joint indices; None → ``imu_joint_indices(skeleton)``.
      offsets_Jx3: (J, 3) rest offsets in metres (e.g. a subject's); None → ``skeleton.offsets``.
      spine: one of :data:`SPINE_MODES` (static under jit). ``'fixed'`` (the paper's): every
        unmeasured joint keeps its ``rest_local`` row. ``'spread'``: the joints of
        :func:`spine_chains` (Spine, Spine1, Spine2 for TotalCapture) instead take, per frame,
        their share by bone length of the measured root→top relative rotation
        (:func:`spread_locals`, with ``offsets_Jx3``); ValueError when there is no such chain
        (e.g. the root is unmeasured).

    Returns:
      ``ImuPose`` (see the module docstring for how NaN frames are flagged in ``valid_T``).
    """
    measured_joints = _measured_indices(skeleton, measured_joints)
    chains = spine_chains(skeleton, measured_joints) if _check_spine(spine) == "spread" else ()
    if spine == "spread" and not chains:
        raise ValueError("spine: 'spread' needs the root measured and an unbranched chain of "
                         "unmeasured joints from it to a measured joint; measured_joints "
                         f"{measured_joints} give none")
    J, n = skeleton.num_joints, len(measured_joints)
    R_bone = _float_array(R_bone_world_TxNx3x3)
    if R_bone.ndim != 4 or R_bone.shape[1:] != (n, 3, 3):
        raise _shape_error("R_bone_world_TxNx3x3", f"(T, {n}, 3, 3)", R_bone.shape)
    T = R_bone.shape[0]
    if root_position_Tx3 is None:
        root = jnp.zeros((T, 3), R_bone.dtype)
    else:
        root = _float_array(root_position_Tx3)
        if root.shape != (T, 3):
            raise _shape_error("root_position_Tx3", f"({T}, 3)", root.shape)
    if rest_local_Jx3x3 is None:
        rest_local_Jx3x3 = default_rest_local(skeleton, measured_joints)
    rest = _float_array(rest_local_Jx3x3)
    if rest.shape != (J, 3, 3):
        raise _shape_error("rest_local_Jx3x3", f"({J}, 3, 3)", rest.shape)
    offsets = _float_array(skeleton.offsets if offsets_Jx3 is None else offsets_Jx3)
    if offsets.shape != (J, 3):
        raise _shape_error("offsets_Jx3", f"({J}, 3)", offsets.shape)

    index = np.asarray(measured_joints, dtype=np.int32)
    measured_J = np.zeros(J, dtype=bool)
    measured_J[index] = True
    R_measured = jnp.broadcast_to(jnp.eye(3, dtype=R_bone.dtype), (T, J, 3, 3))
    R_measured = R_measured.at[:, index].set(R_bone)

    def one_frame(R_meas_Jx3x3, root_3):
        rest_Jx3x3 = rest
        for chain in chains:  # the root is measured: its global rotation is R_meas[0]
            spread = spread_locals(R_meas_Jx3x3[0], R_meas_Jx3x3[chain[-1]], offsets, chain)
            rest_Jx3x3 = rest_Jx3x3.at[np.asarray(chain[:-1])].set(spread[:-1])
        return kinematics.forward_kinematics_measured(
            rest_Jx3x3, R_meas_Jx3x3, measured_J, root_3, offsets, skeleton.parents
        )

    R_global, joints, R_local = jax.vmap(one_frame)(R_measured, root)
    valid = jnp.all(jnp.isfinite(R_bone), axis=(1, 2, 3)) & jnp.all(jnp.isfinite(root), axis=1)
    return ImuPose(R_global, joints, R_local, valid)


# ---------------------------------------------------------------------------------------------
# The IMU stream's per-frame estimate, placed in the world.


IMU_PLACEMENTS = ("joint_mean", "root", "vision")
"""Where the IMU stream's pose is put: its joints' mean at the frame's volume centre, its root
(Hips) there (both :func:`imu_estimates`), or where it best fits the vision stream's estimate of
the same frame (:func:`place_on_vision`)."""

CENTRE_PLACEMENTS = IMU_PLACEMENTS[:2]
"""The placements that need only the volume centre (no trained model)."""


@functools.cache
def _imu_solver(skeleton: Skeleton, placement: str, spine: str = "fixed"):
    """The jitted FK solve of a batch of frames, each with its own calibration and offsets."""

    def one(q_imu, q_bone, q_ref, centre, offsets):
        R_bone = bone_orientations(q_imu[None], q_bone, q_ref)
        pose = imu_pose(R_bone, skeleton, None, offsets_Jx3=offsets, spine=spine)
        relative_Jx3 = pose.joints_TxJx3[0]
        if placement == "joint_mean":  # a lost sensor's NaN joints do not move the others
            anchor_3 = jnp.nanmean(relative_Jx3, axis=0)
        else:
            anchor_3 = relative_Jx3[0]
        return relative_Jx3 - anchor_3 + centre

    return jax.jit(jax.vmap(one))


def imu_estimates(frames: Mapping[str, ArrayLike], skeleton: Skeleton = TOTALCAPTURE_21,
                  chunk: int = 1024, placement: str = "joint_mean", spine: str = "fixed"
                  ) -> np.ndarray:
    """World joints ``(N, J, 3)`` from each frame's IMU readings by the FK solve.

    ``frames`` maps ``imu_quat_wxyz`` (N,S,4), ``imu_bone_wxyz`` (N,S,4), ``imu_ref_wxyz``
    (N,S,4), ``centre`` (N,3) metres and ``bone_offsets`` (N,J,3) metres to arrays that slice
    along N (``tcjax.data.input.FrameArrays`` memory-maps them). Frames are solved ``chunk`` at a
    time, the last chunk padded by repeating its last frame, so one compiled shape serves every
    split.

    IMUs measure no position, so the pose is placed by the frame's volume centre, the performer
    centre found from the PVH without ground truth (the paper does not say how). That centre is
    the middle of the body's occupancy: ``placement='joint_mean'`` puts the middle of the
    skeleton, the mean of its joints, there; ``'root'`` puts the Hips there, which sit below it
    by an amount that depends on the body (measured on the demo capture's test frames: 19 to
    208 mm per subject). On the demo, placing the joint mean cut the IMU stream's MPJPE from 79
    to 50 mm on seen and from 126 to 97 mm on unseen subjects. Each frame uses its subject's rest
    offsets. Frames with a lost sensor (NaN) give NaN in the joints below it, which
    :func:`tcjax.data.input.finite_rows` leaves out of training. ``spine`` is :func:`imu_pose`'s
    (``config.imu.spine``): ``'fixed'``, the paper's, or ``'spread'``.
    """
    if placement not in CENTRE_PLACEMENTS:
        raise ValueError(f"placement: expected one of {CENTRE_PLACEMENTS}, got {placement!r} "
                         "('vision' needs the vision stream: place_on_vision)")
    solve = _imu_solver(skeleton, placement, _check_spine(spine))
    n = len(frames["centre"])
    out = []
    for start in range(0, n, chunk):
        rows = slice(start, min(start + chunk, n))
        args = [_pad_rows(np.asarray(frames[k][rows]), chunk) for k in
                ("imu_quat_wxyz", "imu_bone_wxyz", "imu_ref_wxyz", "centre", "bone_offsets")]
        out.append(np.asarray(solve(*args), np.float32)[: rows.stop - rows.start])
    return np.concatenate(out)


def place_on_vision(imu_NxJx3: ArrayLike, vision_NxJx3: ArrayLike) -> np.ndarray:
    """The IMU stream ``(N, J, 3)`` float32, metres, translated per frame to where it best fits
    ``vision_NxJx3`` (the ConvNet's per-frame estimate): by the least-squares translation, the
    mean over joints of ``vision − imu``.

    IMUs give the skeleton's shape and orientation, not its place. The volume centre places it
    by the middle of the body's occupancy, whose offset from the skeleton depends on the body
    (so it cannot transfer from seen subjects to unseen ones); the vision stream estimates the
    skeleton's own joints, so its mean is the skeleton's mean. A joint the IMUs lost (NaN) does
    not move the fit; a frame without a finite vision estimate gives NaN.
    """
    imu_NxJx3 = np.asarray(imu_NxJx3, np.float64)
    vision_NxJx3 = np.asarray(vision_NxJx3, np.float64)
    if imu_NxJx3.ndim != 3 or imu_NxJx3.shape[-1] != 3 or vision_NxJx3.shape != imu_NxJx3.shape:
        raise ValueError(f"place_on_vision: expected two (N, J, 3) arrays, got {imu_NxJx3.shape} "
                         f"and {vision_NxJx3.shape}")
    both = np.isfinite(imu_NxJx3).all(-1) & np.isfinite(vision_NxJx3).all(-1)
    gap = np.where(both[..., None], vision_NxJx3 - imu_NxJx3, 0.0).sum(axis=1)
    count = both.sum(axis=1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        shift_Nx3 = np.where(count > 0, gap / np.maximum(count, 1), np.nan)
    return (imu_NxJx3 + shift_Nx3[:, None, :]).astype(np.float32)


def _pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    """``x`` padded along axis 0 to ``rows`` by repeating its last row."""
    return np.pad(x, [(0, rows - len(x))] + [(0, 0)] * (x.ndim - 1), mode="edge")
