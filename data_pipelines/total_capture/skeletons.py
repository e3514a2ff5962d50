"""Each subject's skeleton (its rest bone offsets), measured on its range-of-motion takes.

The offsets become the example's ``bone_offsets``, which the IMU stream's forward kinematics use.
They are measured on ``CALIBRATION_SEQUENCES`` only, so no test frame's ground truth reaches the
IMU stream; a subject without such a take gets the mean of the others (or the default skeleton).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterable, Sequence

import numpy as np

from tcjax.data.protocol import sequence_label
from tcjax.formats import totalcapture as tc
from tcjax.geometry import kinematics, rotations
from tcjax.geometry.skeleton import TOTALCAPTURE_21

logger = logging.getLogger(__name__)

CALIBRATION_SEQUENCES = ("rom1", "rom2", "rom3")
"""The takes a subject's skeleton is measured from: range-of-motion trials, as a Vicon subject
calibration uses, and never a test sequence of ``tcjax.data.protocol.PROTOCOL``."""


MIN_QUAT_NORM = 1e-6
"""A joint orientation with a smaller norm (Vicon writes 0 0 0 0 for a joint it lost) has no
direction; its frame cannot measure the skeleton."""


def usable_frames(joints_TxJx3: np.ndarray, joint_quat_wxyz_TxJx4: np.ndarray) -> np.ndarray:
    """(T,) bool: frames whose every joint position and orientation is finite and whose every
    quaternion has a norm of at least ``MIN_QUAT_NORM``."""
    joints = np.asarray(joints_TxJx3)
    quats = np.asarray(joint_quat_wxyz_TxJx4)
    finite = np.isfinite(joints).all(axis=(1, 2)) & np.isfinite(quats).all(axis=(1, 2))
    with np.errstate(invalid="ignore", over="ignore"):
        directed = (np.linalg.norm(quats, axis=-1) >= MIN_QUAT_NORM).all(axis=1)
    return finite & directed


def rest_offsets(
    joints_TxJx3: np.ndarray,
    joint_quat_wxyz_TxJx4: np.ndarray,
    parents: Sequence[int],
    label: str = "rest_offsets",
) -> np.ndarray:
    """The subject's rest bone offsets (J, 3) float32 metres from posed ground truth: per frame
    ``R_global[parent]ᵀ (p[j] − p[parent])`` (``kinematics.offsets_from_pose``), then the median
    over frames, which ignores the odd frame where Vicon mislabels a marker. The root's row is 0.

    Frames that are not ``usable_frames`` (a NaN, an infinity, a zero quaternion) are left out
    and counted in a warning naming ``label`` (e.g. 's2 (rom1+rom2)'); ValueError naming it when
    none is left."""
    joints = np.asarray(joints_TxJx3, np.float32)
    quats = np.asarray(joint_quat_wxyz_TxJx4, np.float32)
    J = len(parents)
    if joints.ndim != 3 or joints.shape[1:] != (J, 3) or len(joints) == 0:
        raise ValueError(f"joints_TxJx3: expected shape (T>0, {J}, 3), got {joints.shape}")
    if quats.shape != joints.shape[:2] + (4,):
        raise ValueError(
            f"joint_quat_wxyz_TxJx4: expected shape {joints.shape[:2] + (4,)}, got {quats.shape}"
        )
    keep = usable_frames(joints, quats)
    if not keep.any():
        raise _no_usable_frame(label, len(keep))
    if not keep.all():  # only then indexed: good data stays the very same array
        logger.warning(
            "%s: %d of %d frames have a non-finite joint position or orientation or a zero "
            "quaternion; the skeleton is measured on the other %d",
            label, int((~keep).sum()), len(keep), int(keep.sum()),
        )  # fmt: skip
        joints, quats = joints[keep], quats[keep]
    R_global = rotations.quat_wxyz_to_matrix(rotations.quat_normalize(quats))
    per_frame = np.asarray(kinematics.offsets_from_pose(joints, R_global, parents))
    return np.median(per_frame, axis=0).astype(np.float32)


def _no_usable_frame(label: str, num_frames: int) -> ValueError:
    return ValueError(
        f"{label}: none of the {num_frames} frames has finite joint positions and non-zero "
        "finite orientations, so the skeleton cannot be measured; fix or remove the take's "
        "gt_skel_gbl_pos.txt / gt_skel_gbl_ori.txt"
    )


@dataclasses.dataclass(frozen=True)
class SubjectSkeleton:
    """One subject's rest bone offsets and where they came from.

    Attributes:
      offsets: (J, 3) float32 metres, ``rest_offsets`` of the calibration takes' frames together.
      source: 'rom1+rom2+rom3' (the subject's own takes), 'mean of s1, s2' (no take of its own:
        the mean of the subjects that have them) or 'default' (no subject has any:
        ``TOTALCAPTURE_21.offsets``).
    """

    offsets: np.ndarray
    source: str


def subject_skeletons(
    index: tc.CaptureIndex, subjects: Iterable[int]
) -> dict[int, SubjectSkeleton]:
    """Each subject's skeleton from its ``CALIBRATION_SEQUENCES`` (ground truth of those takes
    only, so no test frame's ground truth reaches the IMU stream). A subject without any takes
    the mean over those with them, and with none at all the default skeleton; both are logged.

    Raises ``FormatError`` naming the file when a calibration take's ground truth is corrupt.
    """
    subjects = sorted(set(subjects))
    measured: dict[int, SubjectSkeleton] = {}
    for subject in subjects:
        takes = [e for e in index.sequences
                 if e.subject == subject and e.sequence in CALIBRATION_SEQUENCES
                 and "gt_pos" in e.files and "gt_ori" in e.files]  # fmt: skip
        if takes:
            measured[subject] = _measured_skeleton(takes)
    out = dict(measured)
    for subject in subjects:
        if subject in out:
            continue
        out[subject] = _stand_in_skeleton(measured)
        source = out[subject].source
        logger.warning(
            "s%d has no calibration take (%s) in %s: its skeleton is the %s",
            subject, "/".join(CALIBRATION_SEQUENCES), index.root,
            source if source == "default" else source.replace("mean", "mean skeleton"),
        )  # fmt: skip
    return out


def _measured_skeleton(takes: Sequence[tc.SequenceEntry]) -> SubjectSkeleton:
    """``rest_offsets`` of all frames of ``takes`` (one subject's calibration takes) together;
    a take whose position and orientation files differ in length gives the frames both have,
    and frames with a NaN or a zero quaternion are left out (logged naming the take)."""
    joints, quats, total = [], [], 0
    for e in takes:
        j = tc.read_vicon_positions(e.path("gt_pos")).joints_TxJx3
        q = tc.read_vicon_orientations(e.path("gt_ori")).quat_wxyz_TxJx4
        if len(j) != len(q):  # the frames both files have, from the start
            logger.warning("%s: %d position and %d orientation frames; the skeleton uses "
                           "the first %d", sequence_label(e), len(j), len(q),
                           min(len(j), len(q)))  # fmt: skip
        n = min(len(j), len(q))
        total += n
        j, q = _usable(j[:n], q[:n], sequence_label(e))
        joints.append(j)
        quats.append(q)
    source = "+".join(e.sequence for e in takes)
    label = f"s{takes[0].subject} ({source})"
    if not sum(len(j) for j in joints):
        raise _no_usable_frame(label, total)
    offsets = rest_offsets(
        np.concatenate(joints), np.concatenate(quats), TOTALCAPTURE_21.parents, label=label
    )
    return SubjectSkeleton(offsets, source)


def _usable(
    joints_TxJx3: np.ndarray, quat_wxyz_TxJx4: np.ndarray, label: str
) -> tuple[np.ndarray, np.ndarray]:
    """The take ``label``'s ``usable_frames``, the others counted in a warning naming it."""
    keep = usable_frames(joints_TxJx3, quat_wxyz_TxJx4)
    if keep.all():
        return joints_TxJx3, quat_wxyz_TxJx4
    logger.warning(
        "%s: %d of %d frames have a non-finite joint position or orientation or a zero "
        "quaternion; they are left out of the subject's skeleton",
        label, int((~keep).sum()), len(keep),
    )  # fmt: skip
    return joints_TxJx3[keep], quat_wxyz_TxJx4[keep]


def _stand_in_skeleton(measured: dict[int, SubjectSkeleton]) -> SubjectSkeleton:
    """The skeleton of a subject without a calibration take: the mean of the ``measured``
    subjects' offsets, or ``TOTALCAPTURE_21.offsets`` when there are none."""
    if measured:
        offsets = np.mean([m.offsets for m in measured.values()], axis=0).astype(np.float32)
        source = "mean of " + ", ".join(f"s{s}" for s in sorted(measured))
        return SubjectSkeleton(offsets, source)
    return SubjectSkeleton(TOTALCAPTURE_21.offsets.astype(np.float32), "default")
