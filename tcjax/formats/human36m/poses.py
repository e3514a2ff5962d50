"""``MyPoseFeatures/D3_Positions/<stem>.cdf``: the 32 joints of every frame, read with cdflib.

The release's CDF holds one variable ``Pose``; cdflib returns it as (1, N, 96) float64: one
record of N frames × 32 joints × (x, y, z), millimetres, in the release's world (+z up). That is
how VideoPose3D ``data/prepare_data_h36m.py`` reads it (``hf['Pose'].reshape(-1, 32, 3) / 1000``).
cdflib undoes the file's majority (row or column) itself. Readers return tcjax's world: metres,
+y up (``world.py``). cdflib is the optional extra ``.[h36m]``, imported when a file is read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcjax.formats.human36m.world import points_from_world, points_to_world
from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.util import files

POSE_VARIABLE = "Pose"
NUM_POSE_JOINTS = 32


def _cdflib():
    try:
        import cdflib
    except ImportError as e:  # pragma: no cover - the extra is in dev
        raise ImportError("reading Human3.6M's .cdf files needs cdflib: pip install -e '.[h36m]'"
                          ) from e
    return cdflib


def _pose_array(path: PathLike) -> np.ndarray:
    """The ``Pose`` variable as (N, 96) float64 mm; FormatError naming the file and variable."""
    cdflib = _cdflib()
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    try:
        cdf = cdflib.CDF(str(path))
        names = list(cdf.cdf_info().zVariables) + list(cdf.cdf_info().rVariables)
    except Exception as e:  # cdflib raises OSError, ValueError, struct.error ... on bad bytes
        raise FormatError(path, None, f"not a CDF file cdflib can read ({e})") from e
    if POSE_VARIABLE not in names:
        raise FormatError(path, None, f"no variable {POSE_VARIABLE!r} (variables: {names})")
    try:
        pose = np.asarray(cdf.varget(POSE_VARIABLE), np.float64)
    except Exception as e:
        raise FormatError(path, None, f"variable {POSE_VARIABLE!r} cannot be read ({e})") from e
    if pose.ndim == 3 and pose.shape[0] == 1:
        pose = pose[0]
    if pose.ndim != 2 or pose.shape[1] != 3 * NUM_POSE_JOINTS:
        raise FormatError(path, None, f"variable {POSE_VARIABLE!r}: expected shape (1, N, "
                          f"{3 * NUM_POSE_JOINTS}), got {np.shape(cdf.varget(POSE_VARIABLE))}")
    bad = np.flatnonzero(~np.isfinite(pose).all(axis=1))
    if bad.size:
        raise FormatError(path, None, f"variable {POSE_VARIABLE!r}: non-finite values in frame "
                          f"{int(bad[0])} (0-based; {bad.size} frames in all)")
    return pose


def read_pose_frame_count(path: PathLike) -> int:
    """Frames N of a D3_Positions file (the whole variable is read: cheap, ~1 MB)."""
    return len(_pose_array(path))


def read_d3_positions(path: PathLike) -> np.ndarray:
    """The 32 joints of every frame, (N, 32, 3) float32 metres in tcjax's world (+y up).

    FormatError naming the file when it is not a CDF, lacks ``Pose``, has another shape, or holds
    a non-finite value (naming the frame).
    """
    pose = _pose_array(path).reshape(-1, NUM_POSE_JOINTS, 3)
    return points_to_world(pose).astype(np.float32)


def write_d3_positions(path: PathLike, joints_Nx32x3_m: np.ndarray) -> None:
    """Writes a D3_Positions .cdf as the release's: ``Pose`` (1, N, 96) float64 mm, +z up, from
    (N, 32, 3) metres in tcjax's world; atomically (the file appears complete or not at all)."""
    joints = np.asarray(joints_Nx32x3_m, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_POSE_JOINTS, 3) or len(joints) < 1:
        raise ValueError(f"joints_Nx32x3_m: expected shape (N>=1, 32, 3), got {joints.shape}")
    if not np.isfinite(joints).all():
        raise ValueError("joints_Nx32x3_m: expected finite values")
    data = points_from_world(joints).reshape(1, len(joints), 3 * NUM_POSE_JOINTS)
    cdfwrite = _cdflib().cdfwrite
    with files.atomic_path(path, suffix=".cdf") as tmp:
        tmp.unlink()  # cdflib's writer refuses an existing file
        cdf = cdfwrite.CDF(str(tmp), cdf_spec={"Majority": "Row_major"})
        try:
            cdf.write_var({"Variable": POSE_VARIABLE, "Data_Type": cdfwrite.CDF.CDF_DOUBLE,
                           "Num_Elements": 1, "Rec_Vary": True,
                           "Dim_Sizes": [len(joints), 3 * NUM_POSE_JOINTS]}, var_data=data)
        finally:
            cdf.close()
