"""The 13 Xsens IMUs: the ``.sensors`` streams and the per-sequence IMU calibration files.

- ``sN_<seq>_Xsens.sensors``: ``<n_sensors>\\t<n_frames>``, then per frame a line holding its index
  (from 1) and one line per sensor ``Name qw qx qy qz ax ay az``: sensor → IMU-world orientation,
  scalar FIRST, and sensor-frame acceleration (m/s², gravity included).
- ``<Seq>_Xsens_AuxFields.sensors``: the same blocks with 13 values per sensor: quaternion wxyz,
  acceleration, gyroscope, magnetometer.
- ``sN_<seq>_calib_imu_bone.txt`` / ``sN_<seq>_calib_imu_ref.txt``: a count line, then per sensor
  ``Name qx qy qz qw``, scalar LAST.

Every reader rejects a NaN or infinite value, and a quaternion whose norm is further than
``QUAT_NORM_TOLERANCE`` from 1 (a zero quaternion, as a lost sensor might leave, included), with a
FormatError naming the line and the sensor: there is no lost-sensor mode, because no frame may
silently become NaN and the dataset builder could not mask it. Norms within the tolerance are
renormalised (within ``QUAT_EXACT_EPS`` of 1 they are kept bit for bit).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.text import (
    NUM,
    as_float32,
    check_name_list,
    check_names,
    finite_rows,
    header_ints,
    parse_floats,
    read_lines,
    unit_quaternions,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)
from tcjax.geometry.skeleton import IMU_SITES
from tcjax.util import files

XSENS_SITES: tuple[str, ...] = tuple(IMU_SITES)
"""The 13 IMU names, in the order the sensor and calibration files store them."""

SENSOR_HEADER = ("n_sensors", "n_frames")
"""The fields of a ``.sensors`` file's first line."""


class XsensFrames(NamedTuple):
    """``sN_<seq>_Xsens.sensors``: sensor → IMU-world orientation and sensor-frame acceleration.

    ``quat_wxyz_TxSx4`` float32 unit quaternions; ``acc_TxSx3`` float32 m/s², gravity included;
    ``valid_T`` bool, all True (a NaN frame is an error).
    """

    names: tuple[str, ...]
    quat_wxyz_TxSx4: np.ndarray
    acc_TxSx3: np.ndarray
    valid_T: np.ndarray


class XsensAuxFrames(NamedTuple):
    """``<Seq>_Xsens_AuxFields.sensors``: as ``XsensFrames`` plus gyroscope and magnetometer.

    ``gyro_TxSx3`` and ``mag_TxSx3`` are in the sensor frame, float32, in the file's units (the
    dataset does not document them; rad/s and normalised field strength are the Xsens defaults).
    """

    names: tuple[str, ...]
    quat_wxyz_TxSx4: np.ndarray
    acc_TxSx3: np.ndarray
    gyro_TxSx3: np.ndarray
    mag_TxSx3: np.ndarray
    valid_T: np.ndarray


class ImuCalibration(NamedTuple):
    """``*_calib_imu_{bone,ref}.txt``: one quaternion per sensor, float32 wxyz."""

    names: tuple[str, ...]
    quat_wxyz_Sx4: np.ndarray


# ----------------------------------------------------------------------------- .sensors blocks


def _count_blocks(path: PathLike, body: list[str], n_sensors: int, n_frames: int) -> int:
    """Frames in the lines after the header, checking every frame index line and the count."""
    block = n_sensors + 1
    # Index lines first: a missing or extra sensor line shows up at the next index line.
    for start in range(0, len(body), block):
        lineno = start + 2
        tokens = body[start].split()
        want = start // block + 1
        if len(tokens) != 1 or tokens[0] != str(want):
            raise FormatError(
                path, lineno, f"expected frame index line '{want}', found {body[start]!r}"
            )
    if len(body) % block:
        last = len(body) // block * block + 2
        raise FormatError(
            path, last, f"truncated frame: {len(body) % block - 1} of {n_sensors} sensor lines"
        )
    t_found = len(body) // block
    if t_found != n_frames:
        raise FormatError(path, 1, f"header says {n_frames} frames, the file holds {t_found}")
    return t_found


def _read_sensor_blocks(
    path: PathLike, n_values: int, expected_names: Sequence[str] | None
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """``<n_sensors>\\t<n_frames>``, then per frame its index (from 1) and one line per sensor
    ``Name v1 .. v_n_values`` (the first 4 a wxyz quaternion) → (names, values TxSxn_values
    float64 with unit quaternions, valid_T all True)."""
    lines = read_lines(path)
    n_sensors, n_frames = header_ints(path, lines[0], SENSOR_HEADER)
    if n_sensors < 1 or n_frames < 0:
        raise FormatError(path, 1, f"bad counts: {n_sensors} sensors, {n_frames} frames")
    block = n_sensors + 1
    body = lines[1:]
    t_found = _count_blocks(path, body, n_sensors, n_frames)
    sensor_idx = np.array([i for i in range(len(body)) if i % block], dtype=np.int64)
    linenos = sensor_idx + 2
    tokens = [body[i].split() for i in sensor_idx.tolist()]
    names_TS = [row[0] if row else "" for row in tokens]
    values = parse_floats(
        path, [row[1:] for row in tokens], linenos, n_values, f"{n_values} per sensor"
    )
    first = names_TS[:n_sensors]
    want = tuple(expected_names) if expected_names is not None else tuple(first)
    check_names(path, first, linenos[:n_sensors].tolist(), want, "sensor names")
    mismatch = np.flatnonzero(
        np.array(names_TS, dtype=object) != np.tile(np.array(want, object), t_found)
    )
    if mismatch.size:
        i = int(mismatch[0])
        raise FormatError(
            path,
            int(linenos[i]),
            f"sensor names out of order: expected {want[i % n_sensors]!r}, found {names_TS[i]!r}",
        )
    finite = finite_rows(path, values, linenos)
    values = values.reshape(t_found, n_sensors, n_values)
    shape = (t_found, n_sensors)
    values[..., :4] = unit_quaternions(
        path, values[..., :4], linenos.reshape(shape), want, "sensor"
    )
    return want, values, finite.reshape(shape).all(axis=1)


def _write_sensor_blocks(path: PathLike, names: Sequence[str], values_TxSxK: np.ndarray) -> None:
    n_frames, n_sensors, k = values_TxSxK.shape

    def lines() -> Iterator[str]:
        yield f"{n_sensors}\t{n_frames}"
        row_fmt = "\t".join([NUM] * k)
        rows = [f"{name}\t{row_fmt}" for name in names]
        for t, frame in enumerate(values_TxSxK.tolist()):
            yield str(t + 1)
            for fmt, v in zip(rows, frame, strict=True):
                yield fmt % tuple(v)

    files.write_lines(path, lines())


# ----------------------------------------------------------------------------- sensor streams


def read_xsens(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = XSENS_SITES,
) -> XsensFrames:
    """Reads ``sN_<seq>_Xsens.sensors``: per sensor line ``Name qw qx qy qz ax ay az`` (wxyz).

    ``expected_names`` (None: whatever the first frame holds) must match every frame in order.
    NaN and non-unit quaternions are errors (module docstring).
    """
    names, v, valid = _read_sensor_blocks(path, 7, expected_names)
    return XsensFrames(names, v[..., :4].astype(np.float32), v[..., 4:].astype(np.float32), valid)


def write_xsens(
    path: PathLike,
    quat_wxyz_TxSx4: np.ndarray,
    acc_TxSx3: np.ndarray,
    names: Sequence[str] = XSENS_SITES,
) -> None:
    """Writes ``sN_<seq>_Xsens.sensors`` from wxyz quaternions and accelerations (m/s²)."""
    quat = as_float32("quat_wxyz_TxSx4", quat_wxyz_TxSx4, ("T", "S", 4))
    acc = as_float32("acc_TxSx3", acc_TxSx3, quat.shape[:2] + (3,))
    names = check_name_list("names", names, quat.shape[1])
    _write_sensor_blocks(path, names, np.concatenate([quat, acc], axis=-1))


def read_xsens_aux(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = XSENS_SITES,
) -> XsensAuxFrames:
    """Reads ``<Seq>_Xsens_AuxFields.sensors``: per sensor ``Name`` + 13 values
    (quaternion wxyz, acceleration, gyroscope, magnetometer), laid out as the Xsens file."""
    names, v, valid = _read_sensor_blocks(path, 13, expected_names)
    v = v.astype(np.float32)
    return XsensAuxFrames(names, v[..., :4], v[..., 4:7], v[..., 7:10], v[..., 10:], valid)


def write_xsens_aux(
    path: PathLike,
    quat_wxyz_TxSx4: np.ndarray,
    acc_TxSx3: np.ndarray,
    gyro_TxSx3: np.ndarray,
    mag_TxSx3: np.ndarray,
    names: Sequence[str] = XSENS_SITES,
) -> None:
    """Writes ``<Seq>_Xsens_AuxFields.sensors`` (see ``read_xsens_aux``)."""
    quat = as_float32("quat_wxyz_TxSx4", quat_wxyz_TxSx4, ("T", "S", 4))
    ts3 = quat.shape[:2] + (3,)
    parts = [quat] + [
        as_float32(n, x, ts3)
        for n, x in (("acc_TxSx3", acc_TxSx3), ("gyro_TxSx3", gyro_TxSx3), ("mag_TxSx3", mag_TxSx3))
    ]
    names = check_name_list("names", names, quat.shape[1])
    _write_sensor_blocks(path, names, np.concatenate(parts, axis=-1))


# ----------------------------------------------------------------------------- IMU calibration


def read_imu_calibration(
    path: PathLike, *, expected_names: Sequence[str] | None = XSENS_SITES
) -> ImuCalibration:
    """Reads ``*_calib_imu_bone.txt`` or ``*_calib_imu_ref.txt``: a count line, then per sensor
    ``Name qx qy qz qw`` (scalar last, unlike the sensor files); returned as wxyz.

    A NaN, or a quaternion further than ``QUAT_NORM_TOLERANCE`` from unit norm, is an error naming
    the line and the sensor: there is no frame to mask, the whole sequence depends on it.
    """
    lines = read_lines(path)
    (n,) = header_ints(path, lines[0], ("n_sensors",))
    if len(lines) - 1 != n:
        raise FormatError(
            path, 1, f"header says {n} sensors, the file holds {len(lines) - 1} lines"
        )
    tokens = [line.split() for line in lines[1:]]
    linenos = np.arange(2, len(lines) + 1)
    names = tuple(row[0] if row else "" for row in tokens)
    xyzw = parse_floats(path, [row[1:] for row in tokens], linenos, 4, "qx qy qz qw")
    check_names(path, names, linenos.tolist(), expected_names, "sensor names")
    finite_rows(path, xyzw, linenos, fix="repair the value: the whole take depends on it")
    xyzw = unit_quaternions(path, xyzw[None], linenos[None], names, "sensor")[0]
    return ImuCalibration(names, xyzw_to_wxyz(xyzw).astype(np.float32))


def write_imu_calibration(
    path: PathLike, quat_wxyz_Sx4: np.ndarray, names: Sequence[str] = XSENS_SITES
) -> None:
    """Writes ``*_calib_imu_bone.txt`` / ``*_calib_imu_ref.txt`` from wxyz (stored as xyzw)."""
    quat = as_float32("quat_wxyz_Sx4", quat_wxyz_Sx4, ("S", 4))
    names = check_name_list("names", names, len(quat))
    row = "\t".join([NUM] * 4)
    xyzw = wxyz_to_xyzw(quat).tolist()
    lines = [str(len(names))]
    lines += [f"{name}\t{row % tuple(q)}" for name, q in zip(names, xyzw, strict=True)]
    files.write_lines(path, lines)
