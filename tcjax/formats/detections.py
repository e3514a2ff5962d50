"""External 2-D joint detections (OpenPose, MMPose, ViTPose, …) in one file layout, for Tri-CPM.

A user with a 2-D detector's output for a TotalCapture-layout capture feeds it to the
triangulation (``tcjax.streams.triangulation``) in place of the project's own CPM. One ``.npz`` per
sequence and camera (docs/detections.md)::

    <root>/s<N>/<sequence>/cam<K>.npz
        keypoints  (F, J, 3) float   x, y in full-image pixels of camera K's video (u = column,
                                     v = row, pixel centres at integers, distorted as the video
                                     is), confidence in [0, 1]; NaN x/y or confidence 0: none
        joints     (J,) str          the detector's joint names, in ``keypoints`` order
        frames     (F,) int          optional: each row's frame in the video (default 0…F−1)

The joints are mapped to TotalCapture's 21 (``TOTALCAPTURE_21`` order) by name: the names of
``TOTALCAPTURE_21`` themselves, or one of the keypoint sets of :data:`KEYPOINT_SETS` (COCO-17,
OpenPose BODY_25), each through its table of joints that stand for the same body point. A
TotalCapture joint with no counterpart (the spine joints, the clavicles; the head for COCO) is
left undetected (NaN, confidence 0); nothing is interpolated. The counterparts are the same
joints, not the same points: a detector follows its training set's annotation convention, the
Vicon joints are centres of a fitted skeleton (``docs/detections.md``).

Every problem is a :class:`FormatError` naming the file.
"""

from __future__ import annotations

import os
import types
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tcjax.formats.totalcapture.errors import FormatError
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.util import files

PathLike = str | os.PathLike

COCO_17: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
"""COCO's 17 keypoints (MMPose's and ViTPose's default), in their order."""

BODY_25: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)
"""OpenPose's BODY_25 keypoints, in their order."""

_LIMBS = {  # TotalCapture joint → (COCO-17, BODY_25) keypoint at the same joint
    "RightArm": ("right_shoulder", "RShoulder"), "RightForeArm": ("right_elbow", "RElbow"),
    "RightHand": ("right_wrist", "RWrist"), "LeftArm": ("left_shoulder", "LShoulder"),
    "LeftForeArm": ("left_elbow", "LElbow"), "LeftHand": ("left_wrist", "LWrist"),
    "RightUpLeg": ("right_hip", "RHip"), "RightLeg": ("right_knee", "RKnee"),
    "RightFoot": ("right_ankle", "RAnkle"), "LeftUpLeg": ("left_hip", "LHip"),
    "LeftLeg": ("left_knee", "LKnee"), "LeftFoot": ("left_ankle", "LAnkle"),
}

KEYPOINT_SETS: Mapping[str, tuple[tuple[str, ...], Mapping[str, str]]] = types.MappingProxyType({
    "totalcapture21": (TOTALCAPTURE_21.names, {n: n for n in TOTALCAPTURE_21.names}),
    "coco17": (COCO_17, {tc: pair[0] for tc, pair in _LIMBS.items()}),
    "body25": (BODY_25, {**{tc: pair[1] for tc, pair in _LIMBS.items()},
                         "Neck": "Neck", "Hips": "MidHip"}),
})
"""Keypoint set → (its joint names, {TotalCapture joint: its keypoint}) for the joints that have
a counterpart. A file's ``joints`` must be one set's names (any order, a subset allowed)."""


class Detections(NamedTuple):
    """One camera's detections of one sequence, on TotalCapture's 21 joints.

    Attributes:
      uv_FxJx2: float32 full-image pixels; NaN where not detected.
      confidence_FxJ: float32 in [0, 1]; 0 where not detected.
      frames_F: int64 video frame of each row, ascending.
      keypoint_set: the ``KEYPOINT_SETS`` entry the file's joint names were read as.
    """

    uv_FxJx2: np.ndarray
    confidence_FxJ: np.ndarray
    frames_F: np.ndarray
    keypoint_set: str


def detections_path(root: PathLike, subject: int, sequence: str, camera: int) -> Path:
    """``<root>/s<subject>/<sequence>/cam<camera>.npz``."""
    return Path(root) / f"s{subject}" / sequence.lower() / f"cam{camera}.npz"


def keypoint_set(path: PathLike, joints: Sequence[str]) -> str:
    """The ``KEYPOINT_SETS`` entry whose names hold all of ``joints`` (unique); FormatError
    naming ``path`` and the unknown names otherwise."""
    names = [str(j) for j in joints]
    if len(set(names)) != len(names):
        repeated = sorted({n for n in names if names.count(n) > 1})
        raise FormatError(path, None, f"joints: names repeat: {repeated}")
    for name, (known, _) in KEYPOINT_SETS.items():
        if set(names) <= set(known):
            return name
    closest = min(KEYPOINT_SETS, key=lambda k: len(set(names) - set(KEYPOINT_SETS[k][0])))
    unknown = sorted(set(names) - set(KEYPOINT_SETS[closest][0]))
    raise FormatError(path, None, f"joints: not one keypoint set of {list(KEYPOINT_SETS)}; "
                      f"nearest {closest}, whose names lack {unknown}")


def _arrays(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FormatError(path, None, "file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise FormatError(path, None, f"not a readable .npz ({e})") from e


def read_detections(path: PathLike) -> Detections:
    """One camera's detections file (module docstring), mapped to ``TOTALCAPTURE_21``."""
    path = Path(path)
    arrays = _arrays(path)
    missing = [k for k in ("keypoints", "joints") if k not in arrays]
    if missing:
        raise FormatError(path, None, f"missing array(s) {missing}; has {sorted(arrays)}")
    keypoints, joints = arrays["keypoints"], arrays["joints"]
    if joints.ndim != 1 or joints.dtype.kind not in "US":
        raise FormatError(path, None, f"joints: expected (J,) strings, got {joints.dtype} "
                          f"{joints.shape}")
    if keypoints.ndim != 3 or keypoints.shape[1:] != (len(joints), 3):
        raise FormatError(path, None, f"keypoints: expected shape (F, {len(joints)}, 3) (x, y, "
                          f"confidence of each of the {len(joints)} joints), got {keypoints.shape}")
    if keypoints.dtype.kind != "f":
        raise FormatError(path, None, f"keypoints: expected floats, got {keypoints.dtype}")
    F = len(keypoints)
    frames = arrays.get("frames", np.arange(F))
    if frames.shape != (F,) or frames.dtype.kind not in "iu":
        raise FormatError(path, None, f"frames: expected ({F},) integers, got {frames.dtype} "
                          f"{frames.shape}")
    if F and (frames.min() < 0 or np.any(np.diff(frames) <= 0)):
        raise FormatError(path, None, "frames: expected ascending video frames from 0, each once")
    confidence = keypoints[..., 2].astype(np.float32)
    detected = np.isfinite(keypoints[..., :2]).all(-1) & (np.nan_to_num(confidence) > 0)
    bad = np.isnan(confidence) | (confidence < 0) | (confidence > 1)
    if bad.any():
        f, j = np.argwhere(bad)[0]
        raise FormatError(path, None, f"keypoints: confidence must lie in [0, 1]; frame row {f}, "
                          f"joint {str(joints[j])!r} has {confidence[f, j]}")
    name = keypoint_set(path, joints)
    _, to_source = KEYPOINT_SETS[name]
    column = {str(n): i for i, n in enumerate(joints)}
    uv = np.full((F, TOTALCAPTURE_21.num_joints, 2), np.nan, np.float32)
    conf = np.zeros((F, TOTALCAPTURE_21.num_joints), np.float32)
    for j, tc_name in enumerate(TOTALCAPTURE_21.names):
        src = column.get(to_source.get(tc_name, ""))
        if src is None:
            continue
        ok = detected[:, src]
        uv[ok, j] = keypoints[ok, src, :2]
        conf[ok, j] = confidence[ok, src]
    return Detections(uv, conf, frames.astype(np.int64), name)


def write_detections(path: PathLike, keypoints_FxJx3: np.ndarray, joints: Sequence[str],
                     frames_F: np.ndarray | None = None) -> Path:
    """Writes one detections file of the layout above (for tests and converters)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"keypoints": np.asarray(keypoints_FxJx3, np.float32),
              "joints": np.asarray([str(j) for j in joints])}
    if frames_F is not None:
        arrays["frames"] = np.asarray(frames_F, np.int64)
    return files.write_npz(path, **arrays)


def sequence_detections(root: PathLike, subject: int, sequence: str, cameras: Sequence[int],
                        frames_F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The detections of ``cameras`` (1-based) at video ``frames_F``, stacked for
    ``tcjax.streams.triangulation.triangulate``: uv ``(F, 21, C, 2)`` and confidence ``(F, 21, C)``;
    a
    frame a camera's file lacks is undetected there. FormatError when a camera has no file."""
    frames_F = np.asarray(frames_F, np.int64)
    uv = np.full((len(frames_F), TOTALCAPTURE_21.num_joints, len(cameras), 2), np.nan, np.float32)
    conf = np.zeros((len(frames_F), TOTALCAPTURE_21.num_joints, len(cameras)), np.float32)
    for c, k in enumerate(cameras):
        det = read_detections(detections_path(root, subject, sequence, k))
        if not len(det.frames_F):
            continue
        rows = np.clip(np.searchsorted(det.frames_F, frames_F), 0, len(det.frames_F) - 1)
        found = det.frames_F[rows] == frames_F
        uv[found, :, c] = det.uv_FxJx2[rows[found]]
        conf[found, :, c] = det.confidence_FxJ[rows[found]]
    return uv, conf
