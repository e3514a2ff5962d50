"""The cameras: the community ``camera-parameters.json`` ⇄ tcjax ``Camera`` (metres, +y up).

The release ships its cameras obfuscated in the release code's ``metadata.xml``; its exact
decoding is not documented in public code, so it is not implemented here. What is read instead is
the JSON that karfly/human36m-camera-parameters extracts from it (``generate.py`` there, from the
``metadata.npy`` of the release code), which learnable-triangulation-pytorch and others use::

    {"intrinsics": {"54138969": {"calibration_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                                 "distortion": [k1, k2, p1, p2, k3]}, ...},
     "extrinsics": {"S1": {"54138969": {"R": 3×3, "t": [[tx], [ty], [tz]]}, ...}, ...}}

``x_cam = R @ X + t`` with X and t in millimetres in the release's world (+z up); pixels as
OpenCV's. The distortion is used as OpenCV's (k1, k2, p1, p2, k3): the radial terms are the
release's exactly; its tangential model (3d-pose-baseline ``cameras.project_point_radial``)
differs from OpenCV's by terms of order p·x²: at most 0.56 px, in the image corners, on
the release's S1 camera 54138969
(tests/test_h36m_formats.py measures it). Readers convert to tcjax (metres, +y up:
``R' = R @ H36M_TO_WORLDᵀ``, ``t' = t / 1000``). The JSON has no image sizes: callers pass them
(the masks' or videos'), else ``RELEASE_IMAGE_HW`` (VideoPose3D ``common/h36m_dataset.py``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from tcjax.formats.human36m.layout import CAMERA_IDS
from tcjax.formats.human36m.world import H36M_TO_WORLD, MM
from tcjax.formats.totalcapture.calibration import ROTATION_TOLERANCE
from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.geometry import cameras as cameras_lib
from tcjax.util import files

RELEASE_IMAGE_HW: Mapping[str, tuple[int, int]] = {
    "54138969": (1002, 1000), "55011271": (1000, 1000),
    "58860488": (1000, 1000), "60457274": (1002, 1000),
}  # fmt: skip
"""(height, width) of each camera's videos and masks in the release."""


def _number_array(path: PathLike, where: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError) as e:
        raise FormatError(path, None, f"{where}: expected numbers, got {value!r}") from e
    if a.size != int(np.prod(shape)) or not np.isfinite(a).all():
        raise FormatError(path, None, f"{where}: expected {shape} finite numbers, got shape "
                          f"{a.shape}")
    return a.reshape(shape)


def _get(path: PathLike, d, keys: Sequence[str]):
    for i, k in enumerate(keys):
        if not isinstance(d, dict) or k not in d:
            raise FormatError(path, None, f"no {'/'.join(keys[:i + 1])!r} in the camera file")
        d = d[k]
    return d


def load_camera_json(path: PathLike) -> dict:
    """The parsed JSON; FormatError with the line of a syntax error."""
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise FormatError(path, e.lineno, f"not JSON: {e.msg}") from e


def read_cameras(
    path: PathLike,
    subject: int,
    image_hw: Mapping[str, tuple[int, int]] | None = None,
    camera_ids: Sequence[str] = CAMERA_IDS,
    data: dict | None = None,
) -> list[cameras_lib.Camera]:
    """The cameras ``camera_ids`` of ``subject`` (float64 NumPy leaves), metres, tcjax's world.

    Args:
      path: the camera JSON (module docstring).
      subject: e.g. 9 (the JSON's ``S9``).
      image_hw: camera id → (height, width) in pixels; default ``RELEASE_IMAGE_HW``.
      camera_ids: which cameras, in this order.
      data: the JSON already parsed (``load_camera_json``), to parse it once for all subjects.
    Raises FormatError naming the file and the missing or bad entry.
    """
    data = load_camera_json(path) if data is None else data
    image_hw = RELEASE_IMAGE_HW if image_hw is None else image_hw
    out = []
    for cam_id in camera_ids:
        K = _number_array(path, f"intrinsics/{cam_id}/calibration_matrix",
                          _get(path, data, ("intrinsics", cam_id, "calibration_matrix")), (3, 3))
        dist = _number_array(path, f"intrinsics/{cam_id}/distortion",
                             _get(path, data, ("intrinsics", cam_id, "distortion")), (5,))
        where = f"extrinsics/S{subject}/{cam_id}"
        R = _number_array(path, f"{where}/R", _get(path, data, ("extrinsics", f"S{subject}",
                                                                cam_id, "R")), (3, 3))
        t = _number_array(path, f"{where}/t", _get(path, data, ("extrinsics", f"S{subject}",
                                                                cam_id, "t")), (3,))
        err = np.abs(R @ R.T - np.eye(3)).max()
        if err > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
            raise FormatError(path, None, f"{where}/R: not a rotation (|R Rᵀ − I| = {err:.2g}, "
                              f"det {np.linalg.det(R):.3f})")
        if abs(K[0, 1]) > 1e-9 or np.any(K[2] != (0, 0, 1)) or K[1, 0] != 0:
            raise FormatError(path, None, f"intrinsics/{cam_id}/calibration_matrix: expected "
                              f"[[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        if cam_id not in image_hw:
            raise ValueError(f"image_hw: no size for camera {cam_id}")
        h, w = image_hw[cam_id]
        f64 = np.float64
        out.append(cameras_lib.Camera(
            fx=f64(K[0, 0]), fy=f64(K[1, 1]), cx=f64(K[0, 2]), cy=f64(K[1, 2]), dist=dist,
            R=R @ H36M_TO_WORLD.T, t=t * MM, width=int(w), height=int(h),
        ))
    return out


def camera_entry(cam: cameras_lib.Camera) -> tuple[dict, dict]:
    """(intrinsics, extrinsics) JSON entries of one tcjax camera (mm, the release's world)."""
    R = np.asarray(cam.R, np.float64) @ H36M_TO_WORLD
    t = np.asarray(cam.t, np.float64) / MM
    K = [[float(cam.fx), 0.0, float(cam.cx)], [0.0, float(cam.fy), float(cam.cy)],
         [0.0, 0.0, 1.0]]
    intrinsics = {"calibration_matrix": K,
                  "distortion": [float(v) for v in np.asarray(cam.dist)]}
    return intrinsics, {"R": R.tolist(), "t": [[float(v)] for v in t]}


def write_cameras(
    path: PathLike, rigs: Mapping[int, Sequence[cameras_lib.Camera]],
    camera_ids: Sequence[str] = CAMERA_IDS,
) -> None:
    """Writes the community camera JSON for subject → its cameras (in ``camera_ids`` order).
    The intrinsics are per camera (the JSON's, as the release's, shared by all subjects): every
    subject's camera k must have the same ones."""
    data: dict = {"intrinsics": {}, "extrinsics": {}}
    for subject in sorted(rigs):
        cams = rigs[subject]
        if len(cams) != len(camera_ids):
            raise ValueError(f"rigs[{subject}]: expected {len(camera_ids)} cameras")
        data["extrinsics"][f"S{subject}"] = {}
        for cam_id, cam in zip(camera_ids, cams, strict=True):
            intrinsics, extrinsics = camera_entry(cam)
            if data["intrinsics"].setdefault(cam_id, intrinsics) != intrinsics:
                raise ValueError(f"rigs[{subject}]: camera {cam_id}'s intrinsics differ from "
                                 "another subject's")
            data["extrinsics"][f"S{subject}"][cam_id] = extrinsics
    files.write_json(path, data, indent=2)
