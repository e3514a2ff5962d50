"""Vicon ground truth: ``gt_skel_gbl_pos.txt`` (inches) and ``gt_skel_gbl_ori.txt`` (xyzw).

Both files hold a tab-separated header of joint names, then one line per frame with one
tab-separated group per joint: ``x y z`` positions in inches, Y up, or ``x y z w`` global
orientation quaternions (scalar last). They come out in metres and wxyz.

A NaN or infinite value is an error naming the line; only ``read_vicon_positions`` can keep such
frames instead (``allow_nan``). Orientations must be unit quaternions (``unit_quaternions``: a
norm further than ``QUAT_NORM_TOLERANCE`` from 1 is an error naming the line and the joint).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.text import (
    NUM,
    as_float32,
    check_name_list,
    check_names,
    finite_rows,
    parse_floats,
    read_lines,
    unit_quaternions,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.util import files

INCH_M = 0.0254
"""Metres per inch: Vicon positions are stored in inches."""

VICON_JOINTS: tuple[str, ...] = tuple(TOTALCAPTURE_21.names)
"""The 21 joint names, in the order the ground-truth files store them."""


class JointPositions(NamedTuple):
    """Vicon joint positions. ``joints_TxJx3`` float32 metres; ``valid_T`` False on NaN frames."""

    names: tuple[str, ...]
    joints_TxJx3: np.ndarray
    valid_T: np.ndarray


class JointOrientations(NamedTuple):
    """Vicon global joint orientations. ``quat_wxyz_TxJx4`` float32 unit quaternions; ``valid_T``
    all True (a NaN frame is an error)."""

    names: tuple[str, ...]
    quat_wxyz_TxJx4: np.ndarray
    valid_T: np.ndarray


def _read_joint_table(
    path: PathLike, group: int, expected_names: Sequence[str] | None, allow_nan: bool, fix: str
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    """Header of names, then per frame ``group`` numbers per name → (names, TxJxgroup float64,
    valid_T, the line of each frame (T,)); ``fix`` ends the message of a NaN error."""
    lines = read_lines(path)
    names = tuple(lines[0].split())
    if not names:
        raise FormatError(path, 1, "expected a header of joint names, found an empty line")
    check_names(path, names, [1] * len(names), expected_names, "joint names")
    rows = [line.split() for line in lines[1:]]
    linenos = np.arange(2, len(lines) + 1)
    values = parse_floats(path, rows, linenos, group * len(names), f"{group} per joint")
    valid = finite_rows(path, values, linenos, allow_nan, fix)
    return names, values.reshape(len(rows), len(names), group), valid, linenos


def _write_joint_table(path: PathLike, names: Sequence[str], values_TxJxG: np.ndarray) -> None:
    group = values_TxJxG.shape[-1]
    row = "\t".join([" ".join([NUM] * group)] * len(names))
    body = (row % tuple(v) for v in values_TxJxG.reshape(len(values_TxJxG), -1).tolist())
    files.write_lines(path, ["\t".join(names), *body])


def read_vicon_positions(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = VICON_JOINTS,
    allow_nan: bool = False,
) -> JointPositions:
    """Reads ``gt_skel_gbl_pos.txt`` (inches) into metres.

    Syntax: a tab-separated header of joint names, then per frame one ``x y z`` group per joint.
    ``expected_names`` (None: any) must match the header in order. A NaN or infinite value is an
    error naming its line, unless ``allow_nan``: then the frame is kept as read and flagged False
    in ``valid_T``.
    """
    fix = "repair the value, or read with allow_nan=True to mask the frame"
    names, inches, valid, _ = _read_joint_table(path, 3, expected_names, allow_nan, fix)
    return JointPositions(names, (inches * INCH_M).astype(np.float32), valid)


def write_vicon_positions(
    path: PathLike, joints_TxJx3: np.ndarray, names: Sequence[str] = VICON_JOINTS
) -> None:
    """Writes ``gt_skel_gbl_pos.txt`` from positions in metres (stored in inches); NaN is kept."""
    joints = as_float32("joints_TxJx3", joints_TxJx3, ("T", "J", 3))
    names = check_name_list("names", names, joints.shape[1])
    _write_joint_table(path, names, joints.astype(np.float64) / INCH_M)


def read_vicon_orientations(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = VICON_JOINTS,
) -> JointOrientations:
    """Reads ``gt_skel_gbl_ori.txt``: the file's ``x y z w`` groups come back as wxyz.

    A NaN or infinite value, or a quaternion whose norm is further than ``QUAT_NORM_TOLERANCE``
    from 1, is an error naming the line (and the joint); norms within it are renormalised
    (those within ``QUAT_EXACT_EPS`` of 1 are kept bit for bit).
    """
    fix = "repair the value, or cut the take before this frame"
    names, xyzw, valid, linenos = _read_joint_table(path, 4, expected_names, False, fix)
    xyzw = unit_quaternions(path, xyzw, linenos[:, None], names, "joint")
    return JointOrientations(names, xyzw_to_wxyz(xyzw).astype(np.float32), valid)


def write_vicon_orientations(
    path: PathLike, quat_wxyz_TxJx4: np.ndarray, names: Sequence[str] = VICON_JOINTS
) -> None:
    """Writes ``gt_skel_gbl_ori.txt`` from wxyz quaternions (stored as xyzw)."""
    quat = as_float32("quat_wxyz_TxJx4", quat_wxyz_TxJx4, ("T", "J", 4))
    names = check_name_list("names", names, quat.shape[1])
    _write_joint_table(path, names, wxyz_to_xyzw(quat))
