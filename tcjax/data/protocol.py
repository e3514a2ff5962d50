"""The dataset's contract: what a TotalCapture example holds and which sequences form each split.

This is the leaf that the builder (``data_pipelines/total_capture``), the data feed
(``tcjax.data.input``) and the scorer (``tcjax.evaluation.scoring``, ``tcjax.evaluate``) share, so
that neither the feed nor the scorer imports the builder:

- ``PROTOCOL``: the paper's splits (Trumble et al. 2017, §4) as subjects × sequences, and
  ``select_sequences`` to find which of them a capture holds.
- ``example_spec``: every array key of an example with its shape and dtype (docs/conventions.md,
  "The dataset example").
- ``camera_arrays`` / ``cameras_from_example`` / ``camera_numbers``: how the cameras travel
  inside an example.

The number of cameras C is the dataset's: the capture's ``calibration.cal`` says how many it has
(TotalCapture's rig has 8, ``TOTALCAPTURE_CAMERAS``) and a builder config may keep a subset of
them; every camera array of an example is ``(C, ...)`` and ``camera_numbers`` (C,) says which
cameras of the calibration (1-based) they are.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from tcjax.geometry import cameras as cameras_lib
from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21

logger = logging.getLogger(__name__)

TOTALCAPTURE_CAMERAS = 8
"""Cameras of TotalCapture's own rig; a capture may have any number (its calibration says).
"""
NUM_JOINTS = TOTALCAPTURE_21.num_joints
NUM_IMUS = len(IMU_SITES)

OUTPUTS = ("pvh", "mattes", "crops")
"""What an example stores besides its poses: a PVH volume, the downsampled mattes, or per-view
person crops with the ground truth's 2-D joints (Tri-CPM's input)."""

_TRAIN_SEQUENCES = ("rom1", "rom2", "rom3", "walking1", "walking3", "freestyle1", "freestyle2",
                    "acting1", "acting2")  # fmt: skip
_TEST_SEQUENCES = ("walking2", "freestyle3", "acting3")

PROTOCOL: Mapping[str, tuple[tuple[int, ...], tuple[str, ...]]] = {
    "train": ((1, 2, 3), _TRAIN_SEQUENCES),
    "test": ((1, 2, 3, 4, 5), _TEST_SEQUENCES),
    "test_seen": ((1, 2, 3), _TEST_SEQUENCES),
    "test_unseen": ((4, 5), _TEST_SEQUENCES),
}
"""The paper's protocol (Trumble et al. 2017, §4): split → (subjects, sequences). ``test`` is the
union of ``test_seen`` and ``test_unseen``."""

SEEN_SUBJECTS: tuple[int, ...] = PROTOCOL["train"][0]
"""Subjects whose takes are in the training split; the others are unseen at test time."""

Spec = dict[str, tuple[tuple[int | None, ...], np.dtype]]


def example_spec(output: str = "pvh", grid_size: int = 30, num_cameras: int | None = None,
                 crop_px: int | None = None) -> Spec:
    """Every array key of an example → (shape, dtype); None marks a size fixed per dataset (the
    matte resolution, and the camera count when ``num_cameras`` is None). ``sequence`` (a
    string) is not listed. This is docs/conventions.md's table.

    Args:
      output: one of ``OUTPUTS``: 'pvh' adds ``volume`` (grid_size³ uint8), 'mattes' adds
        ``mattes`` (C×H×W uint8), 'crops' adds per view ``crops`` (C×S×S×3 uint8 BGR, as
        OpenCV decodes), ``crop_boxes`` (C×3: x0, y0, side in full-image pixels;
        tcjax.streams.crops), the ground truth's ``joints_2d`` (C×J×2 full-image pixels, distortion
        applied) and ``joints_2d_crop`` (C×J×2 crop pixels), and ``joints_visible`` (C×J bool: on
        the crop and in front of the camera).
      grid_size: voxels along each edge of the stored volume.
      num_cameras: C, the cameras of every camera array; None: the dataset's, whatever it is.
      crop_px: S, the crops' side (None: the dataset's).
    """
    if output not in OUTPUTS:
        raise ValueError(f"output: expected one of {OUTPUTS}, got {output!r}")
    if num_cameras is not None and num_cameras < 1:
        raise ValueError(f"num_cameras: expected at least 1 or None, got {num_cameras}")
    C, J, S = num_cameras, NUM_JOINTS, NUM_IMUS
    f32, i32, u8 = np.dtype(np.float32), np.dtype(np.int32), np.dtype(np.uint8)
    spec: Spec = {
        "subject": ((), i32),
        "frame": ((), i32),
        "num_frames": ((), i32),
        "volume_centre": ((3,), f32),
        "volume_extent": ((), f32),
        "volume_voxel_size": ((), f32),
        "imu_quat_wxyz": ((S, 4), f32),
        "imu_acc": ((S, 3), f32),
        "imu_bone_wxyz": ((S, 4), f32),
        "imu_ref_wxyz": ((S, 4), f32),
        "joints": ((J, 3), f32),
        "joint_quat_wxyz": ((J, 4), f32),
        "bone_offsets": ((J, 3), f32),
        **camera_spec(C),
    }
    if output == "pvh":
        spec["volume"] = ((grid_size, grid_size, grid_size), u8)
    elif output == "mattes":
        spec["mattes"] = ((C, None, None), u8)
    else:
        spec |= crop_spec(C, J, crop_px)
    return spec


def camera_spec(num_cameras: int | None) -> Spec:
    """The camera keys of an example (any dataset's; ``camera_arrays``): numbers (C,),
    intrinsics (C, 4), dist (C, 5), R (C, 3, 3), t (C, 3), image_hw (2,); None: the dataset's C."""
    C = num_cameras
    f32, i32 = np.dtype(np.float32), np.dtype(np.int32)
    return {"camera_numbers": ((C,), i32), "camera_intrinsics": ((C, 4), f32),
            "camera_dist": ((C, 5), f32), "camera_R": ((C, 3, 3), f32), "camera_t": ((C, 3), f32),
            "camera_image_hw": ((2,), i32)}


def crop_spec(num_cameras: int | None, num_joints: int, crop_px: int | None) -> Spec:
    """The keys a ``crops`` example adds (any dataset's: TotalCapture's, Human3.6M's): per view
    ``crops`` (C×S×S×3 uint8 BGR), ``crop_boxes`` (C×3: x0, y0, side in full-image pixels),
    ``joints_2d`` and ``joints_2d_crop`` (C×J×2 float32, full-image and crop pixels) and
    ``joints_visible`` (C×J bool); None marks a size fixed per dataset."""
    C, J, S = num_cameras, num_joints, crop_px
    f32 = np.dtype(np.float32)
    return {"crops": ((C, S, S, 3), np.dtype(np.uint8)), "crop_boxes": ((C, 3), f32),
            "joints_2d": ((C, J, 2), f32), "joints_2d_crop": ((C, J, 2), f32),
            "joints_visible": ((C, J), np.dtype(bool))}


class _SequenceEntry(Protocol):
    subject: int
    sequence: str


class _CaptureIndex(Protocol):
    root: Any

    def get(self, subject: int, sequence: str) -> Any: ...


def sequence_label(entry: _SequenceEntry) -> str:
    """'s1/walking2': how metadata, logs and errors name a sequence."""
    return f"s{entry.subject}/{entry.sequence}"


def select_sequences(index: _CaptureIndex, split: str) -> tuple[list[Any], list[str]]:
    """The sequences of ``split`` (a ``PROTOCOL`` key) present in ``index`` (a
    ``tcjax.formats.totalcapture.CaptureIndex``), and the labels ('s4/acting3') of those absent,
    each logged once here."""
    if split not in PROTOCOL:
        raise ValueError(f"split: expected one of {tuple(PROTOCOL)}, got {split!r}")
    subjects, sequences = PROTOCOL[split]
    present, missing = [], []
    for subject in subjects:
        for sequence in sequences:
            try:
                present.append(index.get(subject, sequence))
            except KeyError:
                missing.append(f"s{subject}/{sequence}")
    if missing:
        logger.warning(
            "split %s: %d of %d sequences are not in %s, skipped: %s",
            split,
            len(missing),
            len(subjects) * len(sequences),
            index.root,
            ", ".join(missing),
        )
    return present, missing


# ----------------------------------------------------------------------------- cameras


def camera_arrays(
    cams: Sequence[cameras_lib.Camera], numbers: Sequence[int] | None = None
) -> dict[str, np.ndarray]:
    """Cameras → the example's camera keys: numbers (C,) 1-based in the calibration, intrinsics
    (C,4) fx fy cx cy px, dist (C,5) OpenCV k1 k2 p1 p2 k3, R (C,3,3) world→camera, t (C,3) m,
    image_hw (2,) the pixels they describe.

    Args:
      cams: the C cameras.
      numbers: their numbers in the capture's calibration (camera k is ``camK``); default
        1..C.
    """
    if not cams:
        raise ValueError("cams: expected at least one camera, got none")
    numbers = tuple(range(1, len(cams) + 1)) if numbers is None else tuple(numbers)
    if len(numbers) != len(cams) or len(set(numbers)) != len(numbers) or min(numbers) < 1:
        raise ValueError(
            f"numbers: expected {len(cams)} distinct camera numbers >= 1, got {numbers}"
        )
    sizes = {(int(c.height), int(c.width)) for c in cams}
    if len(sizes) != 1:
        raise ValueError(f"cams: expected one image size for all cameras, got {sorted(sizes)}")
    return {
        "camera_numbers": np.array(numbers, np.int32),
        "camera_intrinsics": np.array(
            [[float(c.fx), float(c.fy), float(c.cx), float(c.cy)] for c in cams], np.float32
        ),
        "camera_dist": np.stack([np.asarray(c.dist, np.float32) for c in cams]),
        "camera_R": np.stack([np.asarray(c.R, np.float32) for c in cams]),
        "camera_t": np.stack([np.asarray(c.t, np.float32) for c in cams]),
        "camera_image_hw": np.array(sizes.pop(), np.int32),
    }


def cameras_from_example(example: Mapping[str, Any]) -> cameras_lib.Camera:
    """The example's camera keys → C stacked ``Camera`` (the inverse of ``camera_arrays``)."""
    K = np.asarray(example["camera_intrinsics"], np.float32)
    dist = np.asarray(example["camera_dist"], np.float32)
    R = np.asarray(example["camera_R"], np.float32)
    t = np.asarray(example["camera_t"], np.float32)
    height, width = (int(v) for v in np.asarray(example["camera_image_hw"]))
    C = len(K)
    for name, a, shape in (("camera_intrinsics", K, (C, 4)), ("camera_dist", dist, (C, 5)),
                           ("camera_R", R, (C, 3, 3)), ("camera_t", t, (C, 3))):  # fmt: skip
        if a.shape != shape:
            raise ValueError(f"example[{name!r}]: expected shape {shape}, got {a.shape}")
    return cameras_lib.stack_cameras(
        [
            cameras_lib.make_camera(*K[c], R[c], t[c], dist[c], width=width, height=height)
            for c in range(C)
        ]
    )


def camera_numbers(example: Mapping[str, Any]) -> tuple[int, ...]:
    """The calibration's numbers (1-based) of the example's C cameras, in the order of its camera
    arrays; an example without ``camera_numbers`` (built before it existed) has cameras 1..C."""
    if "camera_numbers" in example:
        return tuple(int(k) for k in np.asarray(example["camera_numbers"]).reshape(-1))
    return tuple(range(1, len(np.asarray(example["camera_intrinsics"])) + 1))
