"""TotalCapture sequences → per-frame examples: the logic behind the tfds builder ``total_capture``.

The builder (data_pipelines/total_capture) stays thin; everything it does lives here, importable
and testable without tfds:

- ``PROTOCOL``: the paper's splits (subjects × sequences), and ``select_sequences`` to find which
  of them a capture holds (the rest are skipped with a logged line, never an error).
- ``build_sequence``: one sequence, read through ``tcjax.formats.totalcapture``, its streams cut to
  one length by ``align_streams``, each frame set turned into 8 soft mattes (the dataset's own, or
  background subtraction against the camera's clean plate with ``tcjax.matting``), downsampled,
  and — for the ``pvh`` output — a PVH volume centred on the performer found without ground truth
  (``tcjax.pvh``, jit, batched over frames). Per-frame arrays go to ``.npy`` files in a scratch
  directory, so memory stays bounded by one chunk of frames whatever the sequence length.
- ``frame_examples``: the pure step from one built sequence to its per-frame example dicts, with
  the keys and dtypes of docs/conventions.md ("The dataset example").
- ``SequenceStore``: builds the sequences a split needs, in a pool of worker processes with a
  progress bar, keeps those another split will need again (``test`` and ``test_seen`` share
  sequences) and deletes the rest as soon as they are written.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import logging
import multiprocessing
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tqdm

from tcjax import cameras as cameras_lib
from tcjax import kinematics, matting, pvh, rotations
from tcjax.formats import totalcapture as tc
from tcjax.skeleton import IMU_SITES, TOTALCAPTURE_21

logger = logging.getLogger(__name__)

NUM_CAMERAS = 8
NUM_JOINTS = TOTALCAPTURE_21.num_joints
NUM_IMUS = len(IMU_SITES)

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

OUTPUTS = ("pvh", "mattes")
MATTE_SOURCES = ("auto", "given", "clean_plate")


@dataclasses.dataclass(frozen=True)
class BuildOptions:
    """How frames become examples (one ``BuilderConfig`` of the tfds builder holds one of these).

    Attributes:
      output: 'pvh' (a PVH volume per frame) or 'mattes' (the 8 downsampled mattes per frame).
      grid_size: voxels along each edge of the stored volume (the network's input, 30 in the paper).
      extent_m: edge of the cubic volume around the performer, metres (2.4: a performer of 1.9 m
        with raised arms fits around a centre at hip height).
      pvh_voxel_m: voxel size of the fine PVH before the Gaussian downsampling to ``grid_size``.
        The paper's ≈1 cm samples full-HD mattes; 2 cm matches 240-pixel mattes (a 2 cm voxel at
        5 m is about half a pixel) and is 4 fine voxels per stored one at the defaults.
      search_voxel_m: voxel size of the coarse PVH that finds the performer (no ground truth).
      centre_threshold: coarse occupancy a voxel needs to count towards the performer's centre.
        Soft mattes multiply over 8 views, so a body a few pixels wide (small images) reaches
        only a few tenths; the centroid is occupancy-weighted, so faint voxels weigh little.
      search_y_m: heights (world +y, metres; the floor is y = 0) searched for the performer; the
        horizontal search area is derived from the camera ring (``search_box``).
      matte_width: width in pixels of the working mattes (the height keeps the aspect ratio); the
        PVH samples them and the ``mattes`` output stores them. Never upsampled: images narrower
        than this keep their size.
      matte_source: 'given' (the dataset's mattes, error if absent), 'clean_plate' (background
        subtraction against each camera's clean plate), or 'auto' (given where a sequence has them
        for every camera, else clean plates).
      matting_method: the ``tcjax.matting`` method for background subtraction.
      align_policy: ``tcjax.formats.totalcapture.align_streams`` policy, 'start' or 'end'.
      chunk_frames: frame sets per PVH batch (bounds memory: mattes of one chunk, never a video).
    """

    output: str = "pvh"
    grid_size: int = 30
    extent_m: float = 2.4
    pvh_voxel_m: float = 0.02
    search_voxel_m: float = 0.1
    centre_threshold: float = 0.1
    search_y_m: tuple[float, float] = (-0.1, 2.5)
    matte_width: int = 240
    matte_source: str = "auto"
    matting_method: str = "colour_distance"
    align_policy: str = "start"
    chunk_frames: int = 16

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output: expected one of {OUTPUTS}, got {self.output!r}")
        if self.matte_source not in MATTE_SOURCES:
            raise ValueError(
                f"matte_source: expected one of {MATTE_SOURCES}, got {self.matte_source!r}"
            )
        if self.matting_method not in matting.METHODS:
            raise ValueError(
                f"matting_method: expected one of {tuple(matting.METHODS)}, "
                f"got {self.matting_method!r}"
            )
        if self.align_policy not in tc.ALIGN_POLICIES:
            raise ValueError(
                f"align_policy: expected one of {tc.ALIGN_POLICIES}, got {self.align_policy!r}"
            )
        for name in ("grid_size", "matte_width", "chunk_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not 0 < self.centre_threshold < 1:
            raise ValueError(
                f"centre_threshold: expected an occupancy in (0, 1), got {self.centre_threshold}"
            )
        if not 0 < self.search_voxel_m or not self.search_y_m[0] < self.search_y_m[1]:
            raise ValueError(
                f"search_voxel_m, search_y_m: expected a positive size and lo < hi, got "
                f"{self.search_voxel_m}, {self.search_y_m}"
            )
        if not 0 < self.pvh_voxel_m <= self.extent_m:
            raise ValueError(
                f"pvh_voxel_m: expected 0 < pvh_voxel_m <= extent_m={self.extent_m}, "
                f"got {self.pvh_voxel_m}"
            )

    @property
    def voxel_size_m(self) -> float:
        """Edge of one stored voxel, metres: ``extent_m / grid_size``."""
        return self.extent_m / self.grid_size


# ----------------------------------------------------------------------------- the example spec


def example_spec(options: BuildOptions) -> dict[str, tuple[tuple[int | None, ...], np.dtype]]:
    """Every array key of an example → (shape, dtype); None marks a size fixed per dataset (the
    matte resolution). ``sequence`` (a string) is not listed. This is docs/conventions.md's table.
    """
    C, J, S = NUM_CAMERAS, NUM_JOINTS, NUM_IMUS
    f32, i32, u8 = np.dtype(np.float32), np.dtype(np.int32), np.dtype(np.uint8)
    spec: dict[str, tuple[tuple[int | None, ...], np.dtype]] = {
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
        "camera_intrinsics": ((C, 4), f32),
        "camera_dist": ((C, 5), f32),
        "camera_R": ((C, 3, 3), f32),
        "camera_t": ((C, 3), f32),
        "camera_image_hw": ((2,), i32),
    }
    if options.output == "pvh":
        g = options.grid_size
        spec["volume"] = ((g, g, g), u8)
    else:
        spec["mattes"] = ((C, None, None), u8)
    return spec


# Keys stored once per frame (in the scratch .npy files); the rest are constant over a sequence.
_PER_FRAME_KEYS = ("volume_centre", "imu_quat_wxyz", "imu_acc", "joints", "joint_quat_wxyz")


# ----------------------------------------------------------------------------- splits


def select_sequences(
    index: tc.CaptureIndex, split: str
) -> tuple[list[tc.SequenceEntry], list[str]]:
    """The sequences of ``split`` (a ``PROTOCOL`` key) present in ``index``, and the labels
    ('s4/acting3') of those absent, each logged once here."""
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


def sequence_label(entry: tc.SequenceEntry) -> str:
    """'s1/walking2': how metadata, logs and errors name a sequence."""
    return f"s{entry.subject}/{entry.sequence}"


# ----------------------------------------------------------------------------- pure helpers


def rest_offsets(
    joints_TxJx3: np.ndarray, joint_quat_wxyz_TxJx4: np.ndarray, parents: Sequence[int]
) -> np.ndarray:
    """The subject's rest bone offsets (J, 3) float32 metres from posed ground truth: per frame
    ``R_global[parent]ᵀ (p[j] − p[parent])`` (``kinematics.offsets_from_pose``), then the median
    over frames, which ignores the odd frame where Vicon mislabels a marker. The root's row is 0."""
    joints = np.asarray(joints_TxJx3, np.float32)
    quats = np.asarray(joint_quat_wxyz_TxJx4, np.float32)
    J = len(parents)
    if joints.ndim != 3 or joints.shape[1:] != (J, 3) or len(joints) == 0:
        raise ValueError(f"joints_TxJx3: expected shape (T>0, {J}, 3), got {joints.shape}")
    if quats.shape != joints.shape[:2] + (4,):
        raise ValueError(
            f"joint_quat_wxyz_TxJx4: expected shape {joints.shape[:2] + (4,)}, got {quats.shape}"
        )
    R_global = rotations.quat_wxyz_to_matrix(rotations.quat_normalize(quats))
    per_frame = np.asarray(kinematics.offsets_from_pose(joints, R_global, parents))
    return np.median(per_frame, axis=0).astype(np.float32)


CALIBRATION_SEQUENCES = ("rom1", "rom2", "rom3")
"""The takes a subject's skeleton is measured from: range-of-motion trials, as a Vicon subject
calibration uses, and never a test sequence of ``PROTOCOL``."""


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
        if not takes:
            continue
        joints, quats = [], []
        for e in takes:
            j = tc.read_vicon_positions(e.path("gt_pos")).joints_TxJx3
            q = tc.read_vicon_orientations(e.path("gt_ori")).quat_wxyz_TxJx4
            if len(j) != len(q):  # the frames both files have, from the start
                logger.warning("%s: %d position and %d orientation frames; the skeleton uses "
                               "the first %d", sequence_label(e), len(j), len(q),
                               min(len(j), len(q)))  # fmt: skip
            n = min(len(j), len(q))
            joints.append(j[:n])
            quats.append(q[:n])
        offsets = rest_offsets(np.concatenate(joints), np.concatenate(quats),
                               TOTALCAPTURE_21.parents)  # fmt: skip
        measured[subject] = SubjectSkeleton(offsets, "+".join(e.sequence for e in takes))
    out = dict(measured)
    for subject in subjects:
        if subject in out:
            continue
        if measured:
            offsets = np.mean([m.offsets for m in measured.values()], axis=0).astype(np.float32)
            source = "mean of " + ", ".join(f"s{s}" for s in sorted(measured))
        else:
            offsets, source = TOTALCAPTURE_21.offsets.astype(np.float32), "default"
        logger.warning(
            "s%d has no calibration take (%s) in %s: its skeleton is the %s",
            subject, "/".join(CALIBRATION_SEQUENCES), index.root,
            source if source == "default" else source.replace("mean", "mean skeleton"),
        )  # fmt: skip
        out[subject] = SubjectSkeleton(offsets, source)
    return out


def matte_size(height: int, width: int, matte_width: int) -> tuple[int, int]:
    """(h, w) of the working mattes for ``height × width`` images: width ``min(width,
    matte_width)``, the height keeping the aspect ratio (at least 1 pixel)."""
    w = min(int(width), int(matte_width))
    h = max(1, int(round(height * w / width)))
    return h, w


def downsample_matte(matte_HxW: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """A soft matte (H, W) float in [0, 1] → (h, w) uint8 ×255, area-averaged (each small pixel is
    the mean occupancy of the pixels it covers, which is what the PVH samples)."""
    h, w = hw
    matte = np.asarray(matte_HxW, np.float32)
    if matte.ndim != 2:
        raise ValueError(f"matte_HxW: expected a 2-D array, got shape {matte.shape}")
    if matte.shape != (h, w):
        matte = cv2.resize(matte, (w, h), interpolation=cv2.INTER_AREA)
    return np.round(np.clip(matte, 0.0, 1.0) * 255.0).astype(np.uint8)


def camera_arrays(cams: Sequence[cameras_lib.Camera]) -> dict[str, np.ndarray]:
    """Cameras → the example's camera keys: intrinsics (C,4) fx fy cx cy px, dist (C,5) OpenCV
    k1 k2 p1 p2 k3, R (C,3,3) world→camera, t (C,3) m, image_hw (2,) the pixels they describe."""
    if not cams:
        raise ValueError("cams: expected at least one camera, got none")
    sizes = {(int(c.height), int(c.width)) for c in cams}
    if len(sizes) != 1:
        raise ValueError(f"cams: expected one image size for all cameras, got {sorted(sizes)}")
    return {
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


# ----------------------------------------------------------------------------- one sequence


@dataclasses.dataclass(frozen=True)
class BuiltSequence:
    """One sequence after ``build_sequence``: small and picklable (crosses process boundaries).

    Attributes:
      subject, sequence: e.g. 1, 'walking2'.
      num_frames: the aligned length T.
      directory: scratch directory holding one ``<key>.npy`` (T, ...) per per-frame key.
      constants: the keys constant over the sequence (calibration, IMU calibration, offsets).
      report: what went into the dataset's metadata: stream lengths before alignment, the policy,
        the frames dropped per stream, and where the mattes came from.
    """

    subject: int
    sequence: str
    num_frames: int
    directory: Path
    constants: Mapping[str, np.ndarray]
    report: Mapping[str, Any]

    @property
    def label(self) -> str:
        return f"s{self.subject}/{self.sequence}"


_REQUIRED_STREAMS = ("gt_pos", "gt_ori", "imu", "calib_imu_bone", "calib_imu_ref")


def _check_inputs_present(entry: tc.SequenceEntry) -> None:
    """FormatError naming the first expected file (canonical name) the sequence lacks."""
    canonical = tc.sequence_paths(".", entry.subject, entry.sequence, NUM_CAMERAS)  # names only
    for stream in _REQUIRED_STREAMS:
        if stream not in entry.files:
            path = entry.directory / getattr(canonical, stream).name
            raise tc.FormatError(path, None, f"file not found (stream {stream!r})")
    for k in range(1, NUM_CAMERAS + 1):
        if k not in entry.videos:
            path = entry.directory / canonical.videos[k - 1].name
            raise tc.FormatError(path, None, f"file not found (video of camera {k})")


def _read_motion(
    entry: tc.SequenceEntry, slices: Mapping[str, slice]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Ground truth and IMU streams cut by the alignment: (per-frame arrays, per-sequence ones)."""
    pos = tc.read_vicon_positions(entry.path("gt_pos"))
    ori = tc.read_vicon_orientations(entry.path("gt_ori"))
    imu = tc.read_xsens(entry.path("imu"))
    bone = tc.read_imu_calibration(entry.path("calib_imu_bone"))
    ref = tc.read_imu_calibration(entry.path("calib_imu_ref"))
    # The index counted lines; a reader that parsed a different number means a corrupt file.
    for stream, n in (("gt_pos", len(pos.joints_TxJx3)), ("gt_ori", len(ori.quat_wxyz_TxJx4)),
                      ("imu", len(imu.quat_wxyz_TxSx4))):  # fmt: skip
        if n != entry.frame_counts[stream]:
            raise tc.FormatError(
                entry.path(stream), None,
                f"parsed {n} frames, the index counted {entry.frame_counts[stream]}",
            )  # fmt: skip
    joints = pos.joints_TxJx3[slices["gt_pos"]]
    joint_quat = ori.quat_wxyz_TxJx4[slices["gt_ori"]]
    per_frame = {
        "joints": joints,
        "joint_quat_wxyz": joint_quat,
        "imu_quat_wxyz": imu.quat_wxyz_TxSx4[slices["imu"]],
        "imu_acc": imu.acc_TxSx3[slices["imu"]],
    }
    per_sequence = {
        "imu_bone_wxyz": bone.quat_wxyz_Sx4,
        "imu_ref_wxyz": ref.quat_wxyz_Sx4,
    }
    return per_frame, per_sequence


def _matte_streams(
    entry: tc.SequenceEntry, options: BuildOptions, num_cameras: int
) -> tuple[str, dict[str, int]]:
    """Where this sequence's mattes come from ('given' or 'clean_plate') and the extra stream
    lengths that alignment must respect (the given matte videos)."""
    cams = range(1, num_cameras + 1)
    has_given = all(k in entry.mattes for k in cams)
    if options.matte_source == "given" or (options.matte_source == "auto" and has_given):
        canonical = tc.sequence_paths(".", entry.subject, entry.sequence, num_cameras)
        for k in cams:
            if k not in entry.mattes:
                path = entry.directory / "mattes" / canonical.mattes[k - 1].name
                raise tc.FormatError(path, None, "file not found (matte_source='given')")
        return "given", {f"matte_cam{k}": entry.frame_counts[f"matte_cam{k}"] for k in cams}
    for k in cams:
        if k not in entry.clean_plates:
            raise tc.FormatError(
                entry.directory / "clean_plates" / f"cam{k}.png",
                None,
                f"missing clean plate of camera {k} (neither here nor in the capture's "
                "clean_plates/), and the sequence has no mattes of its own",
            )
    return "clean_plate", {}


def _frame_mattes(
    entry: tc.SequenceEntry,
    source: str,
    options: BuildOptions,
    slices: Mapping[str, slice],
    num_cameras: int,
) -> list[Iterator[np.ndarray]]:
    """One iterator per camera yielding its aligned frames' soft mattes (H, W) float32 in [0, 1]."""

    def given(k: int) -> Iterator[np.ndarray]:
        s = slices[f"matte_cam{k}"]
        yield from tc.iter_matte_frames(entry.mattes[k], s.start, s.stop)

    def subtracted(k: int) -> Iterator[np.ndarray]:
        plate = tc.read_clean_plate(entry.clean_plates[k])
        s = slices[f"cam{k}"]
        for image in tc.iter_video_frames(entry.video(k), s.start, s.stop):
            if image.shape != plate.shape:
                raise tc.FormatError(
                    entry.clean_plates[k], None,
                    f"clean plate is {plate.shape}, camera {k}'s video frames are {image.shape}",
                )  # fmt: skip
            yield matting.soft_matte(image, plate, method=options.matting_method)

    make = given if source == "given" else subtracted
    return [make(k) for k in range(1, num_cameras + 1)]


def search_box(
    cams: Sequence[cameras_lib.Camera], y_range_m: tuple[float, float], shrink: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) metres of the box where the performer is looked for: horizontally the middle
    ``shrink`` of the box spanned by the camera centres (the capture area lies inside the ring of
    cameras), vertically ``y_range_m`` (the Vicon world has +y up and the floor at y = 0)."""
    centres = np.stack([np.asarray(cameras_lib.camera_centre(c), np.float64) for c in cams])
    mid = (centres.max(0) + centres.min(0)) / 2
    half = shrink * (centres.max(0) - centres.min(0)) / 2
    lo = np.array([mid[0] - half[0], y_range_m[0], mid[2] - half[2]], np.float32)
    hi = np.array([mid[0] + half[0], y_range_m[1], mid[2] + half[2]], np.float32)
    return lo, hi


def _centres_and_volumes(
    mattes_BxCxhxw: np.ndarray,
    rig: cameras_lib.Camera,
    box: tuple[np.ndarray, np.ndarray],
    options: BuildOptions,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Performer centres (B, 3) float32 m (NaN where no performer is seen) and, for the ``pvh``
    output, PVH volumes (B, G, G, G) uint8 ×255 around them (None for ``mattes``)."""
    centres = np.asarray(
        pvh.find_performer_centre(
            mattes_BxCxhxw,
            rig,
            box[0],
            box[1],
            voxel_size=options.search_voxel_m,
            pool=1,  # the mattes are already area-downsampled to the working size
            threshold=options.centre_threshold,
        ),
        np.float32,
    )
    if options.output != "pvh":
        return centres, None
    # Frames without a performer get a volume at the box centre: empty wherever a view sees it.
    at = np.where(np.isnan(centres), (box[0] + box[1]) / 2, centres).astype(np.float32)
    volumes = pvh.pvh_volume(
        mattes_BxCxhxw, rig, at, options.extent_m, options.pvh_voxel_m, options.grid_size
    )
    return centres, np.round(np.clip(np.asarray(volumes), 0.0, 1.0) * 255.0).astype(np.uint8)


def fill_missing_centres(centres_Tx3: np.ndarray, previous_3: np.ndarray) -> np.ndarray:
    """NaN rows (no performer found) take the last found centre, starting from ``previous_3``."""
    out = np.array(centres_Tx3, np.float32)
    last = np.asarray(previous_3, np.float32)
    for t in range(len(out)):
        if np.isnan(out[t]).any():
            out[t] = last
        else:
            last = out[t]
    return out


def build_sequence(
    entry: tc.SequenceEntry,
    calibration: Path,
    skeleton: SubjectSkeleton,
    options: BuildOptions,
    out_dir: Path,
    progress: Callable[[int], None] | None = None,
) -> BuiltSequence:
    """Reads, aligns and processes one sequence into ``out_dir`` (created, in an existing parent;
    one .npy per per-frame key). ``skeleton`` is the subject's (``subject_skeletons``): the
    example's ``bone_offsets``. ``progress(n)`` is called after each chunk of ``n`` frame sets.

    Raises ``FormatError`` naming the file when an input file is missing or corrupt.
    """
    label = sequence_label(entry)
    cams = tc.read_calibration(calibration)
    if len(cams) != NUM_CAMERAS:
        raise tc.FormatError(
            calibration, 1, f"expected {NUM_CAMERAS} cameras (TotalCapture's rig), got {len(cams)}"
        )
    _check_inputs_present(entry)
    source, matte_lengths = _matte_streams(entry, options, NUM_CAMERAS)
    streams = ("gt_pos", "gt_ori", "imu", *(f"cam{k}" for k in range(1, NUM_CAMERAS + 1)))
    lengths = {s: int(entry.frame_counts[s]) for s in streams} | matte_lengths
    alignment = tc.align_streams(lengths, options.align_policy, label=label)
    T = alignment.num_frames
    if T == 0:
        raise tc.FormatError(entry.directory, None, f"no frames left after alignment {lengths}")

    per_frame, constants = _read_motion(entry, alignment.slices)
    constants["bone_offsets"] = np.asarray(skeleton.offsets, np.float32)
    H, W = int(cams[0].height), int(cams[0].width)
    hw = matte_size(H, W, options.matte_width)
    scaled = [cameras_lib.scale_image(c, hw[1] / W, hw[0] / H) for c in cams]
    # The mattes output carries cameras for the matte pixel grid it stores; pvh the video's grid.
    constants |= camera_arrays(scaled if options.output == "mattes" else cams)
    constants["volume_extent"] = np.float32(options.extent_m)
    constants["volume_voxel_size"] = np.float32(options.voxel_size_m)
    rig = cameras_lib.stack_cameras(scaled)

    out_dir.mkdir()  # in an existing scratch space; never exists: each sequence is built once
    for key, value in per_frame.items():
        np.save(out_dir / f"{key}.npy", np.ascontiguousarray(value))
    centre_T = np.lib.format.open_memmap(out_dir / "volume_centre.npy", "w+", np.float32, (T, 3))
    if options.output == "pvh":
        g = options.grid_size
        frames_out = np.lib.format.open_memmap(out_dir / "volume.npy", "w+", np.uint8, (T, g, g, g))
    else:
        frames_out = np.lib.format.open_memmap(
            out_dir / "mattes.npy", "w+", np.uint8, (T, NUM_CAMERAS, *hw)
        )
    streams_in = _frame_mattes(entry, source, options, alignment.slices, NUM_CAMERAS)
    box = search_box(cams, options.search_y_m)
    last_centre = (box[0] + box[1]) / 2
    missing_centres = 0
    # Every chunk has the same number of frame sets (the last padded with empty mattes), so the
    # jitted PVH compiles once per sequence shape, not once more for the remainder.
    chunk_frames = min(options.chunk_frames, T)
    chunk = np.zeros((chunk_frames, NUM_CAMERAS, *hw), np.uint8)
    for start in range(0, T, chunk_frames):
        B = min(chunk_frames, T - start)
        chunk[B:] = 0
        for b in range(B):
            for c, stream in enumerate(streams_in):
                chunk[b, c] = downsample_matte(next(stream), hw)
        centres, volumes = _centres_and_volumes(chunk, rig, box, options)
        centres = centres[:B]
        missing_centres += int(np.isnan(centres).any(axis=1).sum())
        centres = fill_missing_centres(centres, last_centre)
        last_centre = centres[-1]
        centre_T[start : start + B] = centres
        frames_out[start : start + B] = volumes[:B] if volumes is not None else chunk[:B]
        if progress is not None:
            progress(B)
    centre_T.flush()
    frames_out.flush()
    del centre_T, frames_out

    report = {
        "subject": entry.subject,
        "sequence": entry.sequence,
        "num_frames": T,
        "stream_frames": dict(lengths),
        "align_policy": alignment.policy,
        "dropped_frames": dict(alignment.dropped),
        "mattes": source if source == "given" else f"clean_plate:{options.matting_method}",
        "skeleton": skeleton.source,
        "frames_without_performer": missing_centres,
    }
    return BuiltSequence(entry.subject, entry.sequence, T, out_dir, constants, report)


def frame_examples(built: BuiltSequence) -> Iterator[tuple[str, dict[str, Any]]]:
    """(key, example) for every frame of a built sequence, in frame order.

    Keys are ``s<subject>_<sequence>_<frame:06d>``: unique, and stable across builds (tfds orders
    records by a hash of the key). Arrays are copied out of the scratch files.
    """
    paths = sorted(built.directory.glob("*.npy"))
    frames = {p.stem: np.lib.format.open_memmap(p, mode="r") for p in paths}
    for key, array in frames.items():
        if len(array) != built.num_frames:
            raise ValueError(
                f"{built.directory / key}.npy: expected {built.num_frames} frames, got {len(array)}"
            )
    shared = {
        "subject": np.int32(built.subject),
        "sequence": built.sequence,
        "num_frames": np.int32(built.num_frames),
        **built.constants,
    }
    for t in range(built.num_frames):
        example = dict(shared)
        example["frame"] = np.int32(t)
        for key, array in frames.items():
            example[key] = np.array(array[t])
        yield f"s{built.subject}_{built.sequence}_{t:06d}", example


# ----------------------------------------------------------------------------- many sequences


class SequenceBuildError(RuntimeError):
    """A sequence failed to build; the message names the sequence and, for bad input, the file.

    A plain one-message exception, so it crosses the worker pool intact (``FormatError`` takes
    three arguments and would not unpickle).
    """


_PROGRESS: Any = None  # a worker's queue of finished frame counts (set by _init_worker)
_STOP: Any = None  # an event the parent sets to cancel the workers' sequences


def _exit_with_parent(parent: int) -> None:
    # A build killed outright (SIGKILL) cannot stop its workers, busy or idle; they stop here.
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _init_worker(progress: Any, stop: Any, parent: int) -> None:
    """Worker setup: report progress through ``progress``, give up a sequence once ``stop`` is
    set, exit when ``parent`` (the pid that started the pool; it may already be gone) dies; one
    thread for OpenCV, and no GPU memory preallocation (the workers share one device)."""
    global _PROGRESS, _STOP
    _PROGRESS, _STOP = progress, stop
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    cv2.setNumThreads(1)


def _report_to_parent(n: int) -> None:
    if _STOP.is_set():
        raise SequenceBuildError("cancelled: another sequence failed or the build was stopped")
    _PROGRESS.put(n)


def _build_reporting(
    entry: tc.SequenceEntry,
    calibration: Path,
    skeleton: SubjectSkeleton,
    options: BuildOptions,
    out_dir: Path,
    progress: Callable[[int], None] | None = None,
) -> BuiltSequence:
    """``build_sequence`` with errors turned into ``SequenceBuildError``; progress goes to
    ``progress``, else to the worker's queue."""
    if progress is None and _PROGRESS is not None:
        progress = _report_to_parent
    try:
        return build_sequence(entry, calibration, skeleton, options, out_dir, progress=progress)
    except Exception as e:  # any failure, so that it names the sequence wherever it was raised
        raise SequenceBuildError(f"{sequence_label(entry)}: {type(e).__name__}: {e}") from e


def expected_frames(entry: tc.SequenceEntry) -> int:
    """The aligned length a sequence will have (the shortest stream the index counted), for
    progress bars; 0 when a stream is missing (the build then stops on it)."""
    counts = [
        n for s, n in entry.frame_counts.items() if s in ("gt_pos", "gt_ori", "imu")
        or s.startswith("cam")
    ]  # fmt: skip
    return min(counts, default=0)


class SequenceStore:
    """Builds sequences on demand and hands them out, each until its last user is done.

    Args:
      calibration: the capture's ``calibration.cal``.
      skeletons: subject → its skeleton (``subject_skeletons``), for every subject built.
      options: how frames become examples.
      scratch_dir: where built sequences wait to be written (created; removed by ``close``).
      uses: sequence label → how many splits will ask for it; a sequence is deleted from scratch
        once handed out that many times, so only sequences shared by splits stay on disk.
      num_workers: processes building sequences in parallel; 1 builds in this process.
    """

    def __init__(
        self,
        calibration: Path,
        skeletons: Mapping[int, SubjectSkeleton],
        options: BuildOptions,
        scratch_dir: Path,
        uses: Mapping[str, int],
        num_workers: int = 1,
    ):
        if num_workers < 1:
            raise ValueError(f"num_workers: expected at least 1, got {num_workers}")
        self.calibration = Path(calibration)
        self.skeletons = dict(skeletons)
        self.options = options
        self.scratch_dir = Path(scratch_dir)
        self.num_workers = num_workers
        self.reports: dict[str, Mapping[str, Any]] = {}
        self._uses = collections.Counter(uses)
        self._built: dict[str, BuiltSequence] = {}
        self.scratch_dir.mkdir(parents=True, exist_ok=True)

    def iter_built(
        self, entries: Sequence[tc.SequenceEntry], desc: str = ""
    ) -> Iterator[BuiltSequence]:
        """Every entry built (in the order they finish), reusing those already built."""
        todo = []
        for entry in entries:
            label = sequence_label(entry)
            if label in self._built:
                yield self._built[label]
                self._release(label)
            else:
                todo.append(entry)
        for built in self._build(todo, desc):
            self._built[built.label] = built
            self.reports[built.label] = built.report
            yield built
            self._release(built.label)

    def close(self) -> None:
        """Removes the scratch directory and everything still in it."""
        self._built.clear()
        shutil.rmtree(self.scratch_dir, ignore_errors=True)

    def _release(self, label: str) -> None:
        self._uses[label] -= 1
        if self._uses[label] <= 0:
            shutil.rmtree(self._built.pop(label).directory, ignore_errors=True)

    def _skeleton(self, entry: tc.SequenceEntry) -> SubjectSkeleton:
        if entry.subject not in self.skeletons:
            raise ValueError(f"skeletons: no skeleton for s{entry.subject} (have "
                             f"{sorted(self.skeletons)})")
        return self.skeletons[entry.subject]

    def _out_dir(self, entry: tc.SequenceEntry) -> Path:
        return self.scratch_dir / f"s{entry.subject}_{entry.sequence}"

    def _build(self, todo: Sequence[tc.SequenceEntry], desc: str) -> Iterator[BuiltSequence]:
        if not todo:
            return
        bar = tqdm.tqdm(
            total=sum(expected_frames(e) for e in todo),
            desc=f"{desc}: building {len(todo)} sequences" if desc else "building sequences",
            unit=" frame sets",
            leave=False,
        )
        with bar:
            workers = min(self.num_workers, len(todo))
            if workers <= 1:
                for entry in todo:
                    yield _build_reporting(
                        entry, self.calibration, self._skeleton(entry), self.options,
                        self._out_dir(entry), bar.update,
                    )  # fmt: skip
            else:
                yield from self._build_in_pool(todo, workers, bar)

    def _build_in_pool(
        self, todo: Sequence[tc.SequenceEntry], workers: int, bar: tqdm.tqdm
    ) -> Iterator[BuiltSequence]:
        # spawn, not fork: the parent may hold JAX/XLA threads, which fork does not survive.
        ctx = multiprocessing.get_context("spawn")
        progress, stop = ctx.Queue(), ctx.Event()
        pool = concurrent.futures.ProcessPoolExecutor(
            workers,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(progress, stop, os.getpid()),
        )
        waiting = list(todo)
        pending: set[concurrent.futures.Future] = set()
        finished = False
        try:
            while waiting or pending:
                # Keep every worker busy while this process writes what is done, but no more
                # than that in flight, so finished-but-unwritten sequences stay few on disk.
                while waiting and len(pending) < 2 * workers:
                    entry = waiting.pop(0)
                    pending.add(
                        pool.submit(
                            _build_reporting,
                            entry,
                            self.calibration,
                            self._skeleton(entry),
                            self.options,
                            self._out_dir(entry),
                        )
                    )
                done, pending = concurrent.futures.wait(
                    pending, timeout=0.5, return_when=concurrent.futures.FIRST_COMPLETED
                )
                _drain(progress, bar)
                for future in done:
                    yield future.result()
            finished = True
        finally:
            # On failure or interruption, workers stop at their next chunk; wait for that, so
            # none writes into the scratch space after it is removed.
            if not finished:
                stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            _drain(progress, bar)


def _drain(progress: Any, bar: tqdm.tqdm) -> None:
    while True:
        try:
            bar.update(progress.get_nowait())
        except queue.Empty:
            return


def default_num_workers() -> int:
    """Worker processes for a build: ``TCJAX_DATASET_WORKERS`` if set, else the CPU count."""
    value = os.environ.get("TCJAX_DATASET_WORKERS")
    if value is None:
        return os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"TCJAX_DATASET_WORKERS: expected a positive integer, got {value!r}")
    return int(value)


def options_metadata(options: BuildOptions) -> dict[str, Any]:
    """The build options and the orders of the example's joint and IMU axes, for the metadata."""
    return {
        "build_options": dataclasses.asdict(options),
        "joint_names": list(TOTALCAPTURE_21.names),
        "joint_parents": list(TOTALCAPTURE_21.parents),
        "imu_sites": list(IMU_SITES),
        "num_cameras": NUM_CAMERAS,
    }


def build_summary(
    reports: Mapping[str, Mapping[str, Any]], skipped: Mapping[str, Iterable[str]]
) -> dict[str, Any]:
    """The dataset's metadata about its inputs: per sequence the report of ``build_sequence``
    (stream lengths before alignment, frames dropped, matte source), and per split the protocol
    sequences the capture lacked. Sorted, so that equal builds write equal metadata."""
    return {
        "sequences": {label: dict(reports[label]) for label in sorted(reports)},
        "skipped_sequences": {split: sorted(labels) for split, labels in sorted(skipped.items())},
    }
