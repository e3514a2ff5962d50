"""``calibration.cal``: the cameras of a capture, read into and written from ``Camera`` values.

Syntax: a header ``num_cameras distortion_order``, then per camera 7 lines:
``min_row max_row min_col max_col`` (the image is ``max - min + 1`` pixels), ``fx fy cx cy``
(pixels), the ``distortion_order`` radial coefficients (order 1 is TotalCapture's single ``k``,
stored as OpenCV ``k1``; orders 2 and 3 add ``k2``, ``k3``), three rows of R, and t in metres, with
``x_cam = R @ X + t``. R must be a rotation to ``ROTATION_TOLERANCE``; it is returned as read.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.text import (
    NUM,
    as_float32,
    header_ints,
    parse_floats,
    parse_int,
    read_lines,
)
from tcjax.geometry.cameras import Camera
from tcjax.util import files

# OpenCV's (k1, k2, p1, p2, k3) positions of TotalCapture's radial terms of order 1, 2, 3.
_RADIAL_SLOTS = (0, 1, 4)
_LINES_PER_CAMERA = 7

ROTATION_TOLERANCE = 1e-3
"""Largest ``max |R Rᵀ − I|`` and ``|det R − 1|`` a camera's rotation may have. Rounding stays far
below it: 6 significant digits (the real file) leave ~3e-6, 4 decimals ~2e-4; a scaled (by 0.1 %
or more), sheared, singular or mirrored (det −1) matrix, or a corrupt digit, goes beyond it."""


def _read_header(path: PathLike, lines: list[str]) -> tuple[int, int]:
    """(num_cameras, distortion_order) of line 1, checked against the file's length."""
    n_cams, order = header_ints(path, lines[0], ("num_cameras", "distortion_order"))
    if n_cams < 1:
        raise FormatError(path, 1, f"number of cameras must be positive, found {n_cams}")
    if not 0 <= order <= len(_RADIAL_SLOTS):
        raise FormatError(path, 1, f"distortion order must be 0..3, found {order}")
    per_cam = _LINES_PER_CAMERA
    n_found = (len(lines) - 1) // per_cam
    if len(lines) - 1 != n_cams * per_cam:
        raise FormatError(
            path,
            1,
            f"header says {n_cams} cameras ({1 + n_cams * per_cam} lines), but the file holds "
            f"{len(lines)} lines ({n_found} whole cameras)",
        )
    return n_cams, order


def _read_camera(path: PathLike, lines: list[str], c: int, order: int) -> Camera:
    """Camera ``c`` (0-based) of the file's ``lines``, fields as NumPy float32."""
    first = 2 + c * _LINES_PER_CAMERA  # 1-based line of this camera's size line

    def numbers(k: int, n: int, what: str) -> np.ndarray:
        lineno = first + k
        rows = [lines[lineno - 1].split()]
        return parse_floats(path, rows, np.array([lineno]), n, what)[0]

    size = lines[first - 1].split()
    if len(size) != 4:
        raise FormatError(path, first, f"expected 'min_row max_row min_col max_col' ({size})")
    min_row, max_row, min_col, max_col = (parse_int(path, first, s, "image bounds") for s in size)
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
    _check_rotation(path, first + 3, c, R)
    dist = np.zeros(5, np.float32)
    dist[list(_RADIAL_SLOTS[:order])] = radial
    fx, fy, cx, cy = intrinsics.astype(np.float32)
    return Camera(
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


def _check_rotation(path: PathLike, lineno: int, c: int, R_3x3: np.ndarray) -> None:
    """FormatError at ``lineno`` (R's first row) unless R (float64) is a proper rotation to
    ``ROTATION_TOLERANCE``: orthonormal rows and det +1."""
    ortho = float(np.abs(R_3x3 @ R_3x3.T - np.eye(3)).max())
    det = float(np.linalg.det(R_3x3))
    if ortho > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise FormatError(
            path,
            lineno,
            f"camera {c + 1}: rotation (lines {lineno}-{lineno + 2}) is not a rotation: "
            f"max |R Rᵀ - I| = {ortho:.3g}, det R = {det:.6g}; expected orthonormal rows and "
            f"det +1 (to {ROTATION_TOLERANCE:g}): re-export the calibration, or fix this camera's "
            "R (x_cam = R X + t)",
        )


def read_calibration(path: PathLike) -> list[Camera]:
    """Reads ``calibration.cal`` (module docstring) into one ``Camera`` per camera, fields as
    NumPy float32."""
    lines = read_lines(path)
    n_cams, order = _read_header(path, lines)
    return [_read_camera(path, lines, c, order) for c in range(n_cams)]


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
            as_float32(f"{name}.{k}", getattr(cam, k), ()) for k in "fx fy cx cy".split()
        )
        dist = as_float32(f"{name}.dist", cam.dist, (5,))
        if dist[2] != 0 or dist[3] != 0:
            raise ValueError(f"{name}.dist: calibration.cal holds no tangential terms, got {dist}")
        R = as_float32(f"{name}.R", cam.R, (3, 3))
        t = as_float32(f"{name}.t", cam.t, (3,))
        rows.append((cam, np.array([fx, fy, cx, cy]), dist, R, t))
    order = max(
        [1] + [s + 1 for _, _, dist, _, _ in rows for s in range(3) if dist[_RADIAL_SLOTS[s]] != 0]
    )

    def fmt(values: np.ndarray) -> str:
        return " ".join(NUM % v for v in values.tolist())

    lines = [f"{len(cameras)} {order}"]
    for cam, intrinsics, dist, R, t in rows:
        lines.append(f"0 {int(cam.height) - 1} 0 {int(cam.width) - 1}")
        lines.append(fmt(intrinsics))
        lines.append(fmt(dist[list(_RADIAL_SLOTS[:order])]))
        lines.extend(fmt(r) for r in R)
        lines.append(fmt(t))
    files.write_lines(path, lines)


def read_num_cameras(path: PathLike) -> int:
    """The camera count of ``calibration.cal`` (the whole, small file is parsed to check it)."""
    return len(read_calibration(path))
