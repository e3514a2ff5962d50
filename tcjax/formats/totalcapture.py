"""TotalCapture's files on disk, read and written: the only code in tcjax that knows their syntax.

Everything leaves this module in tcjax's conventions (docs/conventions.md): metres, quaternions
scalar-first ``wxyz``, cameras ``x_cam = R @ X + t``, images ``HxWx3`` uint8 BGR, mattes ``HxW``
float32 in [0, 1]. NumPy (and OpenCV for images) only; no JAX.

Layout of a capture (../shared/TOTALCAPTURE.md, plus our choice for mattes and clean plates)::

    <root>/calibration.cal
    <root>/sN/<seq>/gt_skel_gbl_pos.txt               inches, Y up
    <root>/sN/<seq>/gt_skel_gbl_ori.txt               quaternions xyzw
    <root>/sN/<seq>/sN_<seq>_Xsens.sensors            quaternions wxyz + acceleration
    <root>/sN/<seq>/<Seq>_Xsens_AuxFields.sensors     wxyz, acc, gyro, mag
    <root>/sN/<seq>/sN_<seq>_calib_imu_bone.txt       quaternions xyzw
    <root>/sN/<seq>/sN_<seq>_calib_imu_ref.txt        quaternions xyzw
    <root>/sN/<seq>/TC_SN_<seq>_camK.mp4              K = 1..num_cameras
    <root>/sN/<seq>/mattes/TC_SN_<seq>_camK_matte.mp4 optional (our layout): soft mattes, grey video
    <root>/sN/<seq>/clean_plates/camK.png             optional (our layout): per-sequence plate ...
    <root>/clean_plates/camK.png                      ... else the capture-wide plate of camera K

Whether the real download ships mattes or clean plates is unsure, so both are optional everywhere.
Reading is tolerant of letter case in every directory and file name (``S1/`` or ``s1/``,
``Walking2`` or ``walking2``); writing uses the canonical names above (``sequence_paths``).

Every reader raises ``FormatError`` (a ValueError) naming the file and the 1-based line on bad
input. Every writer writes to a temporary name in the destination directory and renames it into
place, so a crash never leaves a half-written file; numbers are written with 9 significant digits,
so that float32 arrays survive a round trip exactly.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from tcjax.cameras import Camera
from tcjax.skeleton import IMU_SITES, TOTALCAPTURE_21

logger = logging.getLogger(__name__)

PathLike = str | os.PathLike

INCH_M = 0.0254
"""Metres per inch: Vicon positions are stored in inches."""

VICON_JOINTS: tuple[str, ...] = tuple(TOTALCAPTURE_21.names)
"""The 21 joint names, in the order the ground-truth files store them."""

XSENS_SITES: tuple[str, ...] = tuple(IMU_SITES)
"""The 13 IMU names, in the order the sensor and calibration files store them."""

# float32 needs 9 significant digits to survive decimal text exactly.
_NUM = "%.9g"


class FormatError(ValueError):
    """A file that does not follow TotalCapture's syntax. ``str(e)`` starts with ``path:line:``.

    Attributes:
      path: the offending file.
      line: 1-based line number, or None where the problem is the file as a whole.
    """

    def __init__(self, path: PathLike, line: int | None, message: str):
        self.path = Path(path)
        self.line = line
        self.message = message
        where = f"{self.path}" if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        # Data-loading workers pickle exceptions; the default would call FormatError(str(self)).
        return (FormatError, (self.path, self.line, self.message))


# ----------------------------------------------------------------------------- containers


class JointPositions(NamedTuple):
    """Vicon joint positions. ``joints_TxJx3`` float32 metres; ``valid_T`` False on NaN frames."""

    names: tuple[str, ...]
    joints_TxJx3: np.ndarray
    valid_T: np.ndarray


class JointOrientations(NamedTuple):
    """Vicon global joint orientations. ``quat_wxyz_TxJx4`` float32; ``valid_T`` as above."""

    names: tuple[str, ...]
    quat_wxyz_TxJx4: np.ndarray
    valid_T: np.ndarray


class XsensFrames(NamedTuple):
    """``sN_<seq>_Xsens.sensors``: sensor → IMU-world orientation and sensor-frame acceleration.

    ``quat_wxyz_TxSx4`` float32; ``acc_TxSx3`` float32 m/s², gravity included; ``valid_T`` bool.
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


# ----------------------------------------------------------------------------- text helpers


def _read_lines(path: PathLike) -> list[str]:
    """The file's lines without line ends; blank lines at the very end are dropped."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(path, None, "file not found") from None
    except UnicodeDecodeError as e:
        raise FormatError(path, None, f"not a text file ({e.reason})") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise FormatError(path, None, "file is empty")
    return lines


def _parse_floats(
    path: PathLike, rows: list[list[str]], linenos: np.ndarray, n_values: int, what: str
) -> np.ndarray:
    """Rows of number tokens → float64 (N, n_values); the first bad row is named by its line."""
    lengths = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(lengths != n_values)
    if bad.size:
        i = bad[0]
        raise FormatError(
            path, int(linenos[i]), f"expected {n_values} numbers ({what}), found {lengths[i]}"
        )
    if not rows:
        return np.zeros((0, n_values), np.float64)
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError:
        pass  # locate the offending token below, line by line
    for i, row in enumerate(rows):
        for token in row:
            try:
                float(token)
            except ValueError:
                raise FormatError(path, int(linenos[i]), f"not a number: {token!r}") from None
    return np.array([[float(t) for t in row] for row in rows], dtype=np.float64)


def _finite_rows(
    path: PathLike, values_NxK: np.ndarray, linenos: np.ndarray, allow_nan: bool
) -> np.ndarray:
    """Per-row finiteness (N,) bool; without ``allow_nan`` the first NaN/inf row is an error."""
    finite = np.isfinite(values_NxK).all(axis=-1)
    if not allow_nan and not finite.all():
        i = int(np.argmin(finite))
        raise FormatError(
            path, int(linenos[i]), "NaN or infinite value (pass allow_nan=True to mask the frame)"
        )
    return finite


def _parse_int(path: PathLike, lineno: int, token: str, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise FormatError(path, lineno, f"expected an integer ({what}), found {token!r}") from None


def _header_ints(path: PathLike, line: str, fields: tuple[str, ...]) -> list[int]:
    """The integers of a header line (line 1) holding exactly ``fields``."""
    tokens = line.split()
    if len(tokens) != len(fields):
        raise FormatError(path, 1, f"expected '{' '.join(fields)}', found {line!r}")
    return [_parse_int(path, 1, t, f) for t, f in zip(tokens, fields, strict=True)]


def _check_names(
    path: PathLike,
    names: Sequence[str],
    linenos: Sequence[int],
    expected: Sequence[str] | None,
    what: str,
) -> None:
    """Names must equal ``expected`` in order; ``linenos[i]`` is where ``names[i]`` was read."""
    if expected is None:
        return
    if len(names) != len(expected):
        raise FormatError(
            path,
            int(linenos[0]) if len(linenos) else None,
            f"expected {len(expected)} {what}, found {len(names)}",
        )
    for name, want, lineno in zip(names, expected, linenos, strict=True):
        if name != want:
            raise FormatError(
                path,
                int(lineno),
                f"{what} out of order: expected {want!r}, found {name!r} "
                f"(expected order: {', '.join(expected)})",
            )


@contextlib.contextmanager
def _atomic_destination(path: PathLike, suffix: str = "") -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it is renamed onto ``path``.

    ``suffix`` keeps the extension for writers that choose the container by it (OpenCV).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would leave the data unreadable to others
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_text(path: PathLike, lines: Iterable[str]) -> None:
    with _atomic_destination(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        for line in lines:
            f.write(line)
            f.write("\n")


def _as_float32(name: str, x: np.ndarray, shape: tuple[int | str, ...]) -> np.ndarray:
    """``x`` as float32, checking its shape; a str entry (e.g. "T") matches any size."""
    x = np.asarray(x)
    fits = x.ndim == len(shape) and all(
        isinstance(s, str) or s == d for s, d in zip(shape, x.shape, strict=True)
    )
    if not fits:
        want = "x".join(str(s) for s in shape)
        raise ValueError(f"{name}: expected shape {want}, got {x.shape}")
    if not np.issubdtype(x.dtype, np.floating) and not np.issubdtype(x.dtype, np.integer):
        raise ValueError(f"{name}: expected a real dtype, got {x.dtype}")
    return x.astype(np.float32)


def _check_name_list(name: str, names: Sequence[str], n: int) -> tuple[str, ...]:
    names = tuple(names)
    if len(names) != n:
        raise ValueError(f"{name}: expected {n} names, got {len(names)}")
    for s in names:
        if not s or any(c.isspace() for c in s):
            raise ValueError(f"{name}: names must be non-empty without whitespace, got {s!r}")
    return names


def _xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return q[..., [3, 0, 1, 2]]


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return q[..., [1, 2, 3, 0]]


# ----------------------------------------------------------------------------- calibration.cal

# OpenCV's (k1, k2, p1, p2, k3) positions of TotalCapture's radial terms of order 1, 2, 3.
_RADIAL_SLOTS = (0, 1, 4)


def read_calibration(path: PathLike) -> list[Camera]:
    """Reads ``calibration.cal`` into one ``Camera`` per camera, fields as NumPy float32.

    Syntax: a header ``num_cameras distortion_order``, then per camera 7 lines:
    ``min_row max_row min_col max_col`` (the image is ``max - min + 1`` pixels), ``fx fy cx cy``,
    the ``distortion_order`` radial coefficients (order 1 is TotalCapture's single ``k``, stored as
    OpenCV ``k1``; orders 2 and 3 add ``k2``, ``k3``), three rows of R, and t in metres.
    """
    lines = _read_lines(path)
    n_cams, order = _header_ints(path, lines[0], ("num_cameras", "distortion_order"))
    if n_cams < 1:
        raise FormatError(path, 1, f"number of cameras must be positive, found {n_cams}")
    if not 0 <= order <= len(_RADIAL_SLOTS):
        raise FormatError(path, 1, f"distortion order must be 0..3, found {order}")
    per_cam = 7
    n_found = (len(lines) - 1) // per_cam
    if len(lines) - 1 != n_cams * per_cam:
        raise FormatError(
            path,
            1,
            f"header says {n_cams} cameras ({1 + n_cams * per_cam} lines), but the file holds "
            f"{len(lines)} lines ({n_found} whole cameras)",
        )
    cameras = []
    for c in range(n_cams):
        first = 2 + c * per_cam  # 1-based line of this camera's size line

        def numbers(k: int, n: int, what: str, first: int = first) -> np.ndarray:
            lineno = first + k
            rows = [lines[lineno - 1].split()]
            return _parse_floats(path, rows, np.array([lineno]), n, what)[0]

        size = lines[first - 1].split()
        if len(size) != 4:
            raise FormatError(path, first, f"expected 'min_row max_row min_col max_col' ({size})")
        min_row, max_row, min_col, max_col = (
            _parse_int(path, first, s, "image bounds") for s in size
        )
        if min_row != 0 or min_col != 0 or max_row < 0 or max_col < 0:
            # A non-zero origin would shift the principal point; no known file has one.
            raise FormatError(path, first, f"unsupported image bounds {size}: expected 0 H-1 0 W-1")
        intrinsics = numbers(1, 4, "fx fy cx cy")
        radial = numbers(2, order, "radial distortion") if order else np.zeros(0)
        R = np.stack([numbers(3 + r, 3, f"rotation row {r + 1}") for r in range(3)])
        t = numbers(6, 3, "translation")
        values = np.concatenate([intrinsics, radial, R.ravel(), t])
        if not np.isfinite(values).all():
            raise FormatError(path, first, f"camera {c + 1} holds a NaN or infinite value")
        dist = np.zeros(5, np.float32)
        dist[list(_RADIAL_SLOTS[:order])] = radial
        fx, fy, cx, cy = intrinsics.astype(np.float32)
        cameras.append(
            Camera(
                fx=np.asarray(fx),
                fy=np.asarray(fy),
                cx=np.asarray(cx),
                cy=np.asarray(cy),
                dist=dist,
                R=R.astype(np.float32),
                t=t.astype(np.float32),
                width=max_col + 1,
                height=max_row + 1,
            )
        )
    return cameras


def write_calibration(path: PathLike, cameras: Sequence[Camera]) -> None:
    """Writes ``calibration.cal`` for unstacked cameras (fx of shape ()), as ``read_calibration``.

    Raises ValueError if a camera has tangential distortion (p1, p2), which the format cannot hold.
    The distortion order written is the highest radial term in use (at least 1, as the real file).
    """
    if len(cameras) == 0:
        raise ValueError("cameras: expected at least one camera, got none")
    rows = []
    for i, cam in enumerate(cameras):
        name = f"cameras[{i}]"
        fx, fy, cx, cy = (
            _as_float32(f"{name}.{k}", getattr(cam, k), ()) for k in "fx fy cx cy".split()
        )
        dist = _as_float32(f"{name}.dist", cam.dist, (5,))
        if dist[2] != 0 or dist[3] != 0:
            raise ValueError(f"{name}.dist: calibration.cal holds no tangential terms, got {dist}")
        R = _as_float32(f"{name}.R", cam.R, (3, 3))
        t = _as_float32(f"{name}.t", cam.t, (3,))
        rows.append((cam, np.array([fx, fy, cx, cy]), dist, R, t))
    order = max(
        [1] + [s + 1 for _, _, dist, _, _ in rows for s in range(3) if dist[_RADIAL_SLOTS[s]] != 0]
    )

    def fmt(values: np.ndarray) -> str:
        return " ".join(_NUM % v for v in values.tolist())

    lines = [f"{len(cameras)} {order}"]
    for cam, intrinsics, dist, R, t in rows:
        lines.append(f"0 {int(cam.height) - 1} 0 {int(cam.width) - 1}")
        lines.append(fmt(intrinsics))
        lines.append(fmt(dist[list(_RADIAL_SLOTS[:order])]))
        lines.extend(fmt(r) for r in R)
        lines.append(fmt(t))
    _write_text(path, lines)


def read_num_cameras(path: PathLike) -> int:
    """The camera count of ``calibration.cal`` (the whole, small file is parsed to check it)."""
    return len(read_calibration(path))


# ----------------------------------------------------------------------------- Vicon ground truth


def _read_joint_table(
    path: PathLike, group: int, expected_names: Sequence[str] | None, allow_nan: bool
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Header of names, then per frame ``group`` numbers per name → (names, TxJxgroup, valid_T)."""
    lines = _read_lines(path)
    names = tuple(lines[0].split())
    if not names:
        raise FormatError(path, 1, "expected a header of joint names, found an empty line")
    _check_names(path, names, [1] * len(names), expected_names, "joint names")
    rows = [line.split() for line in lines[1:]]
    linenos = np.arange(2, len(lines) + 1)
    values = _parse_floats(path, rows, linenos, group * len(names), f"{group} per joint")
    valid = _finite_rows(path, values, linenos, allow_nan)
    return names, values.reshape(len(rows), len(names), group), valid


def _write_joint_table(path: PathLike, names: Sequence[str], values_TxJxG: np.ndarray) -> None:
    group = values_TxJxG.shape[-1]
    row = "\t".join([" ".join([_NUM] * group)] * len(names))
    body = (row % tuple(v) for v in values_TxJxG.reshape(len(values_TxJxG), -1).tolist())
    _write_text(path, ["\t".join(names), *body])


def read_vicon_positions(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = VICON_JOINTS,
    allow_nan: bool = False,
) -> JointPositions:
    """Reads ``gt_skel_gbl_pos.txt`` (inches) into metres.

    Syntax: a tab-separated header of joint names, then per frame one ``x y z`` group per joint.
    ``expected_names`` (None: any) must match the header in order.
    """
    names, inches, valid = _read_joint_table(path, 3, expected_names, allow_nan)
    return JointPositions(names, (inches * INCH_M).astype(np.float32), valid)


def write_vicon_positions(
    path: PathLike, joints_TxJx3: np.ndarray, names: Sequence[str] = VICON_JOINTS
) -> None:
    """Writes ``gt_skel_gbl_pos.txt`` from positions in metres (stored in inches); NaN is kept."""
    joints = _as_float32("joints_TxJx3", joints_TxJx3, ("T", "J", 3))
    names = _check_name_list("names", names, joints.shape[1])
    _write_joint_table(path, names, joints.astype(np.float64) / INCH_M)


def read_vicon_orientations(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = VICON_JOINTS,
    allow_nan: bool = False,
) -> JointOrientations:
    """Reads ``gt_skel_gbl_ori.txt``: the file's ``x y z w`` groups come back as wxyz."""
    names, xyzw, valid = _read_joint_table(path, 4, expected_names, allow_nan)
    return JointOrientations(names, _xyzw_to_wxyz(xyzw).astype(np.float32), valid)


def write_vicon_orientations(
    path: PathLike, quat_wxyz_TxJx4: np.ndarray, names: Sequence[str] = VICON_JOINTS
) -> None:
    """Writes ``gt_skel_gbl_ori.txt`` from wxyz quaternions (stored as xyzw)."""
    quat = _as_float32("quat_wxyz_TxJx4", quat_wxyz_TxJx4, ("T", "J", 4))
    names = _check_name_list("names", names, quat.shape[1])
    _write_joint_table(path, names, _wxyz_to_xyzw(quat))


# ----------------------------------------------------------------------------- Xsens sensor files

_SENSOR_HEADER = ("n_sensors", "n_frames")


def _read_sensor_blocks(
    path: PathLike, n_values: int, expected_names: Sequence[str] | None, allow_nan: bool
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """``<n_sensors>\\t<n_frames>``, then per frame its index (from 1) and one line per sensor
    ``Name v1 .. v_n_values`` → (names, values TxSxn_values float64, valid_T)."""
    lines = _read_lines(path)
    n_sensors, n_frames = _header_ints(path, lines[0], _SENSOR_HEADER)
    if n_sensors < 1 or n_frames < 0:
        raise FormatError(path, 1, f"bad counts: {n_sensors} sensors, {n_frames} frames")
    block = n_sensors + 1
    body = lines[1:]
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
    sensor_idx = np.array([i for i in range(len(body)) if i % block], dtype=np.int64)
    linenos = sensor_idx + 2
    tokens = [body[i].split() for i in sensor_idx.tolist()]
    names_TS = [row[0] if row else "" for row in tokens]
    values = _parse_floats(
        path, [row[1:] for row in tokens], linenos, n_values, f"{n_values} per sensor"
    )
    first = names_TS[:n_sensors]
    want = tuple(expected_names) if expected_names is not None else tuple(first)
    _check_names(path, first, linenos[:n_sensors].tolist(), want, "sensor names")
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
    values = values.reshape(t_found, n_sensors, n_values)
    finite = _finite_rows(path, values.reshape(-1, n_values), linenos, allow_nan)
    return want, values, finite.reshape(t_found, n_sensors).all(axis=1)


def _write_sensor_blocks(path: PathLike, names: Sequence[str], values_TxSxK: np.ndarray) -> None:
    n_frames, n_sensors, k = values_TxSxK.shape

    def lines() -> Iterator[str]:
        yield f"{n_sensors}\t{n_frames}"
        row_fmt = "\t".join([_NUM] * k)
        rows = [f"{name}\t{row_fmt}" for name in names]
        for t, frame in enumerate(values_TxSxK.tolist()):
            yield str(t + 1)
            for fmt, v in zip(rows, frame, strict=True):
                yield fmt % tuple(v)

    _write_text(path, lines())


def read_xsens(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = XSENS_SITES,
    allow_nan: bool = False,
) -> XsensFrames:
    """Reads ``sN_<seq>_Xsens.sensors``: per sensor line ``Name qw qx qy qz ax ay az`` (wxyz).

    ``expected_names`` (None: whatever the first frame holds) must match every frame in order.
    """
    names, v, valid = _read_sensor_blocks(path, 7, expected_names, allow_nan)
    return XsensFrames(names, v[..., :4].astype(np.float32), v[..., 4:].astype(np.float32), valid)


def write_xsens(
    path: PathLike,
    quat_wxyz_TxSx4: np.ndarray,
    acc_TxSx3: np.ndarray,
    names: Sequence[str] = XSENS_SITES,
) -> None:
    """Writes ``sN_<seq>_Xsens.sensors`` from wxyz quaternions and accelerations (m/s²)."""
    quat = _as_float32("quat_wxyz_TxSx4", quat_wxyz_TxSx4, ("T", "S", 4))
    acc = _as_float32("acc_TxSx3", acc_TxSx3, quat.shape[:2] + (3,))
    names = _check_name_list("names", names, quat.shape[1])
    _write_sensor_blocks(path, names, np.concatenate([quat, acc], axis=-1))


def read_xsens_aux(
    path: PathLike,
    *,
    expected_names: Sequence[str] | None = XSENS_SITES,
    allow_nan: bool = False,
) -> XsensAuxFrames:
    """Reads ``<Seq>_Xsens_AuxFields.sensors``: per sensor ``Name`` + 13 values
    (quaternion wxyz, acceleration, gyroscope, magnetometer), laid out as the Xsens file."""
    names, v, valid = _read_sensor_blocks(path, 13, expected_names, allow_nan)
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
    quat = _as_float32("quat_wxyz_TxSx4", quat_wxyz_TxSx4, ("T", "S", 4))
    ts3 = quat.shape[:2] + (3,)
    parts = [quat] + [
        _as_float32(n, x, ts3)
        for n, x in (("acc_TxSx3", acc_TxSx3), ("gyro_TxSx3", gyro_TxSx3), ("mag_TxSx3", mag_TxSx3))
    ]
    names = _check_name_list("names", names, quat.shape[1])
    _write_sensor_blocks(path, names, np.concatenate(parts, axis=-1))


# ----------------------------------------------------------------------------- IMU calibration


def read_imu_calibration(
    path: PathLike, *, expected_names: Sequence[str] | None = XSENS_SITES
) -> ImuCalibration:
    """Reads ``*_calib_imu_bone.txt`` or ``*_calib_imu_ref.txt``: a count line, then per sensor
    ``Name qx qy qz qw`` (scalar last, unlike the sensor files); returned as wxyz.

    A NaN is always an error here: there is no frame to mask, the whole sequence depends on it.
    """
    lines = _read_lines(path)
    (n,) = _header_ints(path, lines[0], ("n_sensors",))
    if len(lines) - 1 != n:
        raise FormatError(
            path, 1, f"header says {n} sensors, the file holds {len(lines) - 1} lines"
        )
    tokens = [line.split() for line in lines[1:]]
    linenos = np.arange(2, len(lines) + 1)
    names = tuple(row[0] if row else "" for row in tokens)
    xyzw = _parse_floats(path, [row[1:] for row in tokens], linenos, 4, "qx qy qz qw")
    _check_names(path, names, linenos.tolist(), expected_names, "sensor names")
    _finite_rows(path, xyzw, linenos, allow_nan=False)
    return ImuCalibration(names, _xyzw_to_wxyz(xyzw).astype(np.float32))


def write_imu_calibration(
    path: PathLike, quat_wxyz_Sx4: np.ndarray, names: Sequence[str] = XSENS_SITES
) -> None:
    """Writes ``*_calib_imu_bone.txt`` / ``*_calib_imu_ref.txt`` from wxyz (stored as xyzw)."""
    quat = _as_float32("quat_wxyz_Sx4", quat_wxyz_Sx4, ("S", 4))
    names = _check_name_list("names", names, len(quat))
    row = "\t".join([_NUM] * 4)
    xyzw = _wxyz_to_xyzw(quat).tolist()
    lines = [str(len(names))]
    lines += [f"{name}\t{row % tuple(q)}" for name, q in zip(names, xyzw, strict=True)]
    _write_text(path, lines)


# ---------------------------------------------------------------------------- video, mattes, plates


def _open_video(path: PathLike) -> cv2.VideoCapture:
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FormatError(path, None, "OpenCV cannot open this video")
    return cap


def video_frame_count(path: PathLike) -> int:
    """Frames in a video, from the container's header (cheap: nothing is decoded).

    Exact for files written by ``write_video``; for other encoders it is the container's claim.
    """
    cap = _open_video(path)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def video_fps(path: PathLike) -> float:
    """Frame rate stored in the container, frames per second."""
    cap = _open_video(path)
    try:
        return float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()


def iter_video_frames(
    path: PathLike, start: int = 0, stop: int | None = None
) -> Iterator[np.ndarray]:
    """Decodes frames ``start .. stop-1`` (0-based) one at a time, each HxWx3 uint8 BGR.

    Frames before ``start`` are grabbed without being converted (cheaper than decoding into arrays;
    seeking is not exact in mp4). A video that ends before ``stop`` raises FormatError.
    """
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"start, stop: expected 0 <= start <= stop, got {start}, {stop}")
    cap = _open_video(path)
    try:
        for i in range(start):
            if not cap.grab():
                raise FormatError(path, None, f"video ends at frame {i}, before start={start}")
        i = start
        while stop is None or i < stop:
            ok, frame = cap.read()
            if not ok:
                if stop is not None:
                    raise FormatError(path, None, f"video ends at frame {i}, before stop={stop}")
                return
            yield frame
            i += 1
    finally:
        cap.release()


def read_video(path: PathLike, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Decodes ``TC_SN_<seq>_camK.mp4`` frames ``start .. stop-1`` into TxHxWx3 uint8 BGR.

    Mind the memory: a full real sequence is tens of GB; use ``iter_video_frames`` for those.
    """
    frames = list(iter_video_frames(path, start, stop))
    if not frames:
        raise FormatError(path, None, f"no frames decoded in [{start}, {stop})")
    return np.stack(frames)


def _check_frame(name: str, frame: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {frame.dtype}")
    if shape is not None and frame.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {frame.shape}")
    return frame


def write_video(
    path: PathLike, frames: Iterable[np.ndarray], fps: float = 60.0, *, is_color: bool = True
) -> int:
    """Encodes frames (each HxWx3 uint8 BGR, or HxW uint8 when ``is_color`` is False) with
    OpenCV's 'mp4v' codec; returns the number written. Same input, same bytes.

    ``frames`` may be a TxHxWx3 array or any iterable (so long videos need not sit in memory).
    """
    if fps <= 0:
        raise ValueError(f"fps: expected a positive rate, got {fps}")
    channels = (3,) if is_color else ()
    with _atomic_destination(path, suffix=Path(path).suffix) as tmp:
        writer = None
        shape = None
        n = 0
        try:
            for frame in frames:
                frame = _check_frame(f"frames[{n}]", frame, shape)
                if writer is None:
                    if frame.ndim != 2 + len(channels) or frame.shape[2:] != channels:
                        want = "HxWx3" if is_color else "HxW"
                        raise ValueError(f"frames[0]: expected {want}, got {frame.shape}")
                    shape = frame.shape
                    h, w = frame.shape[:2]
                    if h % 2 or w % 2:
                        # mp4v stores yuv420: FFmpeg silently crops odd sizes to even ones, so the
                        # decoded video would no longer match its clean plate or calibration.
                        raise ValueError(
                            f"frames[0]: mp4v needs an even width and height, got {w}x{h} ({path})"
                        )
                    writer = cv2.VideoWriter(
                        str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h), is_color
                    )
                    if not writer.isOpened():
                        raise OSError(f"{path}: OpenCV cannot open an mp4v writer")
                writer.write(np.ascontiguousarray(frame))
                n += 1
        finally:
            if writer is not None:
                writer.release()
        if n == 0:
            raise ValueError("frames: expected at least one frame, got none")
    return n


def iter_matte_frames(
    path: PathLike, start: int = 0, stop: int | None = None
) -> Iterator[np.ndarray]:
    """Decodes a matte video frame by frame, each HxW float32 in [0, 1]."""
    for frame in iter_video_frames(path, start, stop):
        # Grey was encoded as YUV; the decoded channels agree up to rounding, so take their mean.
        yield (frame.mean(axis=-1, dtype=np.float32) / np.float32(255)).astype(np.float32)


def read_mattes(path: PathLike, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Decodes ``mattes/TC_SN_<seq>_camK_matte.mp4`` into TxHxW float32 in [0, 1]."""
    mattes = list(iter_matte_frames(path, start, stop))
    if not mattes:
        raise FormatError(path, None, f"no frames decoded in [{start}, {stop})")
    return np.stack(mattes)


def write_mattes(path: PathLike, mattes: Iterable[np.ndarray], fps: float = 60.0) -> int:
    """Encodes soft mattes (each HxW float in [0, 1]) as a grey mp4v video, 8 bits (lossy)."""

    def quantised() -> Iterator[np.ndarray]:
        for i, m in enumerate(mattes):
            m = np.asarray(m)
            if m.ndim != 2 or not np.issubdtype(m.dtype, np.floating):
                raise ValueError(f"mattes[{i}]: expected HxW float, got {m.shape} {m.dtype}")
            if not (np.all(m >= 0) and np.all(m <= 1)):
                raise ValueError(f"mattes[{i}]: expected values in [0, 1]")
            yield np.round(m * 255).astype(np.uint8)

    return write_video(path, quantised(), fps, is_color=False)


def read_clean_plate(path: PathLike) -> np.ndarray:
    """Reads a clean plate (the empty scene seen by one camera), HxWx3 uint8 BGR."""
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FormatError(path, None, "OpenCV cannot decode this image")
    return image


def write_clean_plate(path: PathLike, image_HxWx3: np.ndarray) -> None:
    """Writes a clean plate, HxWx3 uint8 BGR, as lossless PNG."""
    image = _check_frame("image_HxWx3", image_HxWx3, None)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image_HxWx3: expected HxWx3, got {image.shape}")
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: OpenCV cannot encode the image")
    with _atomic_destination(path) as tmp:
        tmp.write_bytes(data.tobytes())


# ----------------------------------------------------------------------------- layout


@dataclasses.dataclass(frozen=True)
class SequencePaths:
    """The canonical (writing) paths of one sequence; see the module docstring for the layout."""

    directory: Path
    gt_pos: Path
    gt_ori: Path
    imu: Path
    imu_aux: Path
    calib_imu_bone: Path
    calib_imu_ref: Path
    videos: tuple[Path, ...]
    mattes: tuple[Path, ...]
    clean_plates: tuple[Path, ...]


def calibration_path(root: PathLike) -> Path:
    return Path(root) / "calibration.cal"


def clean_plate_path(root: PathLike, camera: int) -> Path:
    """The capture-wide clean plate of camera ``camera`` (1-based)."""
    return Path(root) / "clean_plates" / f"cam{camera}.png"


def sequence_paths(
    root: PathLike, subject: int, sequence: str, num_cameras: int = 8
) -> SequencePaths:
    """Where a writer puts subject ``subject`` (1-based), sequence ``sequence`` ('walking2')."""
    seq = sequence.lower()
    d = Path(root) / f"s{subject}" / seq
    stem = f"s{subject}_{seq}"
    cams = range(1, num_cameras + 1)
    return SequencePaths(
        directory=d,
        gt_pos=d / "gt_skel_gbl_pos.txt",
        gt_ori=d / "gt_skel_gbl_ori.txt",
        imu=d / f"{stem}_Xsens.sensors",
        imu_aux=d / f"{seq.capitalize()}_Xsens_AuxFields.sensors",
        calib_imu_bone=d / f"{stem}_calib_imu_bone.txt",
        calib_imu_ref=d / f"{stem}_calib_imu_ref.txt",
        videos=tuple(d / f"TC_S{subject}_{seq}_cam{k}.mp4" for k in cams),
        mattes=tuple(d / "mattes" / f"TC_S{subject}_{seq}_cam{k}_matte.mp4" for k in cams),
        clean_plates=tuple(d / "clean_plates" / f"cam{k}.png" for k in cams),
    )


# ----------------------------------------------------------------------------- capture index

# Streams whose length counts in alignment, with the reader that knows each.
TEXT_STREAMS = ("gt_pos", "gt_ori", "imu", "imu_aux", "calib_imu_bone", "calib_imu_ref")
_FIXED_NAMES = {"gt_skel_gbl_pos.txt": "gt_pos", "gt_skel_gbl_ori.txt": "gt_ori"}
_SUFFIX_NAMES = {
    "_xsens.sensors": "imu",
    "_xsens_auxfields.sensors": "imu_aux",
    "_calib_imu_bone.txt": "calib_imu_bone",
    "_calib_imu_ref.txt": "calib_imu_ref",
}
_SUBJECT_RE = re.compile(r"^s(\d+)$", re.IGNORECASE)
_VIDEO_RE = re.compile(r"^tc_s\d+_.+_cam(\d+)\.mp4$", re.IGNORECASE)
_MATTE_RE = re.compile(r"^tc_s\d+_.+_cam(\d+)_matte\.mp4$", re.IGNORECASE)
_PLATE_RE = re.compile(r"^cam(\d+)\.png$", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class SequenceEntry:
    """One sequence found on disk.

    Attributes:
      subject: 1-based subject number; sequence: lower-case name, e.g. 'walking2'.
      directory: the sequence's directory, as spelled on disk.
      files: stream → path for the text files present (keys from ``TEXT_STREAMS``).
      videos, mattes, clean_plates: camera (1-based) → path, for those present. ``clean_plates``
        already resolves the per-sequence plate, else the capture-wide one.
      frame_counts: stream → frames, for 'gt_pos', 'gt_ori', 'imu', 'imu_aux', 'camK', 'matte_camK'
        present; counted from line counts and container headers, nothing parsed or decoded.
    """

    subject: int
    sequence: str
    directory: Path
    files: Mapping[str, Path]
    videos: Mapping[int, Path]
    mattes: Mapping[int, Path]
    clean_plates: Mapping[int, Path]
    frame_counts: Mapping[str, int]

    def path(self, stream: str) -> Path:
        """The file of a text stream; FormatError naming the directory when it is absent."""
        if stream not in TEXT_STREAMS:
            raise ValueError(f"stream: expected one of {TEXT_STREAMS}, got {stream!r}")
        if stream not in self.files:
            raise FormatError(self.directory, None, f"missing file for stream {stream!r}")
        return self.files[stream]

    def video(self, camera: int) -> Path:
        if camera not in self.videos:
            raise FormatError(self.directory, None, f"missing video of camera {camera}")
        return self.videos[camera]


@dataclasses.dataclass(frozen=True)
class CaptureIndex:
    """The subjects and sequences of a capture root (``index_capture``)."""

    root: Path
    calibration: Path | None
    num_cameras: int | None
    sequences: tuple[SequenceEntry, ...]

    @property
    def subjects(self) -> tuple[int, ...]:
        return tuple(sorted({s.subject for s in self.sequences}))

    def get(self, subject: int, sequence: str) -> SequenceEntry:
        """The entry of (subject, sequence), letter case ignored; KeyError if not present."""
        for s in self.sequences:
            if s.subject == subject and s.sequence == sequence.lower():
                return s
        have = ", ".join(f"s{s.subject}/{s.sequence}" for s in self.sequences)
        raise KeyError(f"s{subject}/{sequence} is not in {self.root} (present: {have})")


def _children_by_lower_name(directory: Path) -> dict[str, Path]:
    """Children of ``directory`` by lower-case name; two names equal but for case are an error."""
    out: dict[str, Path] = {}
    for child in sorted(directory.iterdir()):
        key = child.name.lower()
        if key in out:
            raise FormatError(
                child, None, f"ambiguous: {out[key].name!r} is the same name in another case"
            )
        out[key] = child
    return out


def _count_text_lines(path: Path) -> int:
    """Non-trailing-blank lines of a text file, counted on bytes (no parsing)."""
    data = path.read_bytes().rstrip()
    return data.count(b"\n") + 1 if data else 0


def _count_sensor_frames(path: Path) -> int:
    """Frames of a ``.sensors`` file from its line count, checked against its header."""
    with open(path, "rb") as f:
        header = f.readline().decode("utf-8", errors="replace")
    n_sensors, n_frames = _header_ints(path, header, _SENSOR_HEADER)
    body = _count_text_lines(path) - 1
    if body % (n_sensors + 1) or body // (n_sensors + 1) != n_frames:
        raise FormatError(
            path,
            1,
            f"header says {n_frames} frames of {n_sensors + 1} lines, the file holds {body} lines",
        )
    return n_frames


def _camera_files(directory: Path | None, pattern: re.Pattern) -> dict[int, Path]:
    if directory is None or not directory.is_dir():
        return {}
    found: dict[int, Path] = {}
    for key, child in _children_by_lower_name(directory).items():
        m = pattern.match(key)
        if m and child.is_file():
            cam = int(m.group(1))
            if cam in found:
                raise FormatError(child, None, f"camera {cam} also in {found[cam].name!r}")
            found[cam] = child
    return dict(sorted(found.items()))


def _index_sequence(
    subject: int, directory: Path, root_plates: Mapping[int, Path]
) -> SequenceEntry | None:
    children = _children_by_lower_name(directory)
    files: dict[str, Path] = {}
    for key, child in children.items():
        stream = _FIXED_NAMES.get(key) or next(
            (s for suffix, s in _SUFFIX_NAMES.items() if key.endswith(suffix)), None
        )
        if stream is None or not child.is_file():
            continue
        if stream in files:
            raise FormatError(
                child, None, f"two files for stream {stream!r}: also {files[stream].name!r}"
            )
        files[stream] = child
    videos = _camera_files(directory, _VIDEO_RE)
    if not files and not videos:
        return None
    mattes = _camera_files(children.get("mattes"), _MATTE_RE)
    plates = {**root_plates, **_camera_files(children.get("clean_plates"), _PLATE_RE)}
    counts: dict[str, int] = {}
    for stream in ("gt_pos", "gt_ori"):
        if stream in files:
            counts[stream] = max(_count_text_lines(files[stream]) - 1, 0)
    for stream in ("imu", "imu_aux"):
        if stream in files:
            counts[stream] = _count_sensor_frames(files[stream])
    counts.update({f"cam{k}": video_frame_count(p) for k, p in videos.items()})
    counts.update({f"matte_cam{k}": video_frame_count(p) for k, p in mattes.items()})
    return SequenceEntry(
        subject=subject,
        sequence=directory.name.lower(),
        directory=directory,
        files=files,
        videos=videos,
        mattes=mattes,
        clean_plates=dict(sorted(plates.items())),
        frame_counts=counts,
    )


def index_capture(root: PathLike) -> CaptureIndex:
    """Finds the subjects and sequences under ``root`` with their files and frame counts.

    A sequence is any directory ``sN/<name>`` holding at least one known file or video. Missing
    streams are simply absent from the entry (``SequenceEntry.path`` raises when one is needed).
    If ``calibration.cal`` is present it is parsed, and a video of a camera beyond its count raises
    FormatError naming the calibration's header line.
    """
    root = Path(root)
    if not root.is_dir():
        raise FormatError(root, None, "capture root is not a directory")
    children = _children_by_lower_name(root)
    calib = children.get("calibration.cal")
    num_cameras = read_num_cameras(calib) if calib is not None else None
    root_plates = _camera_files(children.get("clean_plates"), _PLATE_RE)
    entries = []
    for key, subject_dir in children.items():
        m = _SUBJECT_RE.match(key)
        if not m or not subject_dir.is_dir():
            continue
        for seq_dir in _children_by_lower_name(subject_dir).values():
            if seq_dir.is_dir():
                entry = _index_sequence(int(m.group(1)), seq_dir, root_plates)
                if entry is not None:
                    entries.append(entry)
    if num_cameras is not None:
        for entry in entries:
            for cams in (entry.videos, entry.mattes):
                beyond = [k for k in cams if k > num_cameras]
                if beyond:
                    raise FormatError(
                        calib,
                        1,
                        f"header says {num_cameras} cameras, but {cams[beyond[0]]} is camera "
                        f"{beyond[0]}",
                    )
    entries.sort(key=lambda e: (e.subject, e.sequence))
    logger.info(
        "indexed %s: %d sequences of subjects %s",
        root,
        len(entries),
        sorted({e.subject for e in entries}),
    )
    return CaptureIndex(root, calib, num_cameras, tuple(entries))


# ----------------------------------------------------------------------------- alignment

ALIGN_POLICIES = ("start", "end")


@dataclasses.dataclass(frozen=True)
class Alignment:
    """How streams of different lengths were cut to one length.

    Attributes:
      policy: 'start' (frame 0 of every stream is the same instant; the tails are cut) or 'end'
        (the last frames coincide; the heads are cut).
      num_frames: the common length (the shortest stream).
      slices: stream → the slice of its frames that is kept.
      dropped: stream → frames dropped (0 for the shortest).
    """

    policy: str
    num_frames: int
    slices: Mapping[str, slice]
    dropped: Mapping[str, int]

    def summary(self) -> str:
        drops = ", ".join(f"{k} -{v}" for k, v in self.dropped.items() if v) or "none"
        return f"{self.num_frames} frames, policy {self.policy!r}, dropped: {drops}"


def align_streams(
    lengths: Mapping[str, int], policy: str = "start", *, label: str = ""
) -> Alignment:
    """Cuts streams to their shortest length under ``policy`` ('start' or 'end', see ``Alignment``).

    Which policy matches the real recordings is unsure (tools disagree); the drops are returned
    and logged, never silent. ``label`` (e.g. 's1/walking2') prefixes the log line.
    """
    if policy not in ALIGN_POLICIES:
        raise ValueError(f"policy: expected one of {ALIGN_POLICIES}, got {policy!r}")
    if not lengths:
        raise ValueError("lengths: expected at least one stream, got none")
    for name, n in lengths.items():
        if int(n) != n or n < 0:
            raise ValueError(f"lengths[{name!r}]: expected a non-negative integer, got {n}")
    n = int(min(lengths.values()))
    if policy == "start":
        slices = {k: slice(0, n) for k in lengths}
    else:
        slices = {k: slice(int(v) - n, int(v)) for k, v in lengths.items()}
    alignment = Alignment(policy, n, slices, {k: int(v) - n for k, v in lengths.items()})
    logger.info("%saligned %s", f"{label}: " if label else "", alignment.summary())
    return alignment
