"""One TotalCapture-layout sequence's aligned streams and mattes, read as the builder reads them.

The steps between a sequence's files (``tcjax.formats.totalcapture``) and its per-frame arrays,
shared by the ``total_capture`` builder, the viewer (``tcjax.view``) and the benchmarks, so that
what they show or time is what the dataset holds:

- :func:`read_rig`: the calibrated cameras of :attr:`CaptureOptions.cameras`;
- :func:`sequence_inputs`: which files the sequence has (a missing one is a ``FormatError``
  naming it), where its mattes come from (:func:`matte_source`) and the alignment that cuts
  every stream to one length (``tc.align_streams``), all before any frame is read;
- :func:`read_motion`: the ground truth and IMU streams cut by the alignment;
- :func:`frame_mattes`: per camera, the aligned frames' soft mattes: the sequence's given ones,
  or background subtraction of each video frame against the camera's clean plate
  (``tcjax.streams.matting``).

:class:`CaptureOptions` holds the settings of these steps and extends
``tcjax.streams.volumes.VolumeOptions``, the steps from the mattes on; the builder's
``BuildOptions`` extends it in turn, so a field means the same in the builder and the viewer.
Camera numbers are 1-based, as in ``camK``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import matting
from tcjax.streams.volumes import VolumeOptions, matte_size

MATTE_SOURCES = ("auto", "given", "clean_plate")
""":attr:`CaptureOptions.matte_source` choices."""

REQUIRED_STREAMS = ("gt_pos", "gt_ori", "imu", "calib_imu_bone", "calib_imu_ref")
"""The text streams (``tc.SequenceEntry.files`` keys) every sequence must have."""


@dataclasses.dataclass(frozen=True)
class CaptureOptions(VolumeOptions):
    """Which cameras of a sequence are read, how its mattes are made, how its streams are cut.

    The volume fields are ``VolumeOptions``'; ``matte_width`` is the width of the working
    mattes the mattes here are downsampled to, after matting.

    Attributes:
      cameras: the calibration's cameras (1-based numbers, as in ``camK``) read, in this order;
        None: every camera the capture's ``calibration.cal`` has. A subset is a view protocol
        (Remelli et al. 2020's cameras 1, 3, 5, 7).
      matte_source: 'given' (the sequence's own mattes, error if absent), 'clean_plate'
        (background subtraction against each camera's clean plate), or 'auto' (given where a
        sequence has them for every camera, else clean plates).
      matting_method: the ``tcjax.streams.matting`` method for background subtraction.
      matting_width: width in pixels at which background subtraction runs: each frame and
        its clean plate are area-downsampled to it first (never upsampled), and the matte is
        then downsampled to ``matte_width`` as always. None (the default): the video's own
        width. Matting costs per pixel, and at 1920×1080 it is nearly all of a build
        (``benchmarks.dataset_1080p`` measures it), but matting small frames loses thin limbs
        (the morphology's radii are in pixels, and a mixed pixel at an edge is matted once
        rather than averaged from matted ones): measure before lowering it. At least
        ``matte_width``.
      align_policy: ``tcjax.formats.totalcapture.align_streams`` policy, 'start' or 'end'.
    """

    cameras: tuple[int, ...] | None = None
    matte_source: str = "auto"
    matting_method: str = "colour_distance"
    matting_width: int | None = None
    align_policy: str = "start"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.matte_source not in MATTE_SOURCES:
            raise ValueError(
                f"matte_source: expected one of {MATTE_SOURCES}, got {self.matte_source!r}"
            )
        if self.matting_method not in matting.METHODS:
            raise ValueError(
                f"matting_method: expected one of {tuple(matting.METHODS)}, "
                f"got {self.matting_method!r}"
            )
        if self.matting_width is not None and (
                self.matting_width < 1
                or (self.matte_width is not None and self.matting_width < self.matte_width)):
            raise ValueError(f"matting_width: expected None or a width of at least matte_width="
                             f"{self.matte_width}, got {self.matting_width}")
        if self.align_policy not in tc.ALIGN_POLICIES:
            raise ValueError(
                f"align_policy: expected one of {tc.ALIGN_POLICIES}, got {self.align_policy!r}"
            )
        if self.cameras is not None:
            numbers = tuple(self.cameras)
            if (not numbers or len(set(numbers)) != len(numbers)
                    or not all(isinstance(k, int) and k >= 1 for k in numbers)):
                raise ValueError(
                    f"cameras: expected distinct camera numbers >= 1 (camK's K) or None, "
                    f"got {self.cameras!r}"
                )
            object.__setattr__(self, "cameras", numbers)

    def camera_numbers(self, num_calibrated: int) -> tuple[int, ...]:
        """The cameras (1-based) of a capture whose calibration has ``num_calibrated``; ValueError
        naming the first of ``cameras`` the calibration lacks."""
        numbers = tuple(range(1, num_calibrated + 1)) if self.cameras is None else self.cameras
        beyond = [k for k in numbers if k > num_calibrated]
        if beyond:
            raise ValueError(
                f"cameras: camera {beyond[0]} was asked for, the calibration has "
                f"{num_calibrated} (cameras 1..{num_calibrated})"
            )
        return numbers


def read_rig(
    calibration: Path, options: CaptureOptions
) -> tuple[tuple[int, ...], list[cameras_lib.Camera]]:
    """The numbers (1-based) and cameras, from ``calibration.cal``, of ``options.cameras`` (every
    camera of the calibration by default); FormatError naming the calibration's header line
    when it lacks one of them."""
    cams = tc.read_calibration(calibration)
    try:
        numbers = options.camera_numbers(len(cams))
    except ValueError as e:
        raise tc.FormatError(calibration, 1, str(e)) from e
    return numbers, [cams[k - 1] for k in numbers]


# ----------------------------------------------------------------------------- mattes


def _area_resize(image_HxWx3: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """A uint8 image area-averaged to ``hw`` (h, w) (``CaptureOptions.matting_width``)."""
    return cv2.resize(image_HxWx3, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)


def matte_source(entry: tc.SequenceEntry, options: CaptureOptions, cams: Sequence[int]) -> str:
    """'given' or 'clean_plate': where the mattes of cameras ``cams`` (1-based) come from under
    ``options.matte_source`` ('auto': given where the sequence has them for every camera)."""
    has_given = all(k in entry.mattes for k in cams)
    if options.matte_source == "given" or (options.matte_source == "auto" and has_given):
        return "given"
    return "clean_plate"


def _matte_streams(
    entry: tc.SequenceEntry, options: CaptureOptions, cams: Sequence[int]
) -> tuple[str, dict[str, int]]:
    """Where this sequence's mattes come from (``matte_source``) for cameras ``cams``
    (1-based) and the extra stream lengths that alignment must respect (the given mattes)."""
    if matte_source(entry, options, cams) == "given":
        canonical = tc.sequence_paths(".", entry.subject, entry.sequence, max(cams))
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


def frame_mattes(
    entry: tc.SequenceEntry,
    source: str,
    options: CaptureOptions,
    slices: Mapping[str, slice],
    cams: Sequence[int],
) -> list[Iterator[np.ndarray]]:
    """One iterator per camera of ``cams`` (1-based) yielding its aligned frames' soft mattes
    (H, W) float32 in [0, 1]: the given mattes for ``source`` 'given', else each video frame
    matted against the camera's clean plate (at ``options.matting_width``). ``slices``: each
    stream's frames (``tc.Alignment.slices``, or a window of them)."""

    def given(k: int) -> Iterator[np.ndarray]:
        s = slices[f"matte_cam{k}"]
        yield from tc.iter_given_mattes(entry.mattes[k], s.start, s.stop)

    def subtracted(k: int) -> Iterator[np.ndarray]:
        plate = tc.read_clean_plate(entry.clean_plates[k])
        hw = matte_size(*plate.shape[:2], options.matting_width)
        resize = hw != plate.shape[:2]
        small_plate = _area_resize(plate, hw) if resize else plate
        s = slices[f"cam{k}"]
        for image in tc.iter_video_frames(entry.video(k), s.start, s.stop):
            if image.shape != plate.shape:
                raise tc.FormatError(
                    entry.clean_plates[k], None,
                    f"clean plate is {plate.shape}, camera {k}'s video frames are {image.shape}",
                )  # fmt: skip
            frame = _area_resize(image, hw) if resize else image
            yield matting.soft_matte(frame, small_plate, method=options.matting_method)

    make = given if source == "given" else subtracted
    return [make(k) for k in cams]


# ----------------------------------------------------------------------------- inputs


def _check_inputs_present(entry: tc.SequenceEntry, cams: Sequence[int]) -> None:
    """FormatError naming the first expected file (canonical name) the sequence lacks, of its
    text streams and the videos of cameras ``cams`` (1-based)."""
    canonical = tc.sequence_paths(".", entry.subject, entry.sequence, max(cams))  # names only
    for stream in REQUIRED_STREAMS:
        if stream not in entry.files:
            path = entry.directory / getattr(canonical, stream).name
            raise tc.FormatError(path, None, f"file not found (stream {stream!r})")
    for k in cams:
        if k not in entry.videos:
            path = entry.directory / canonical.videos[k - 1].name
            raise tc.FormatError(path, None, f"file not found (video of camera {k})")


def read_motion(
    entry: tc.SequenceEntry, slices: Mapping[str, slice]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Ground truth and IMU streams cut by the alignment: (per-frame arrays, per-sequence ones).

    Per frame (F of ``slices``' frames): ``joints`` (F, J, 3) metres, ``joint_quat_wxyz`` (F, J,
    4), ``imu_quat_wxyz`` (F, S, 4), ``imu_acc`` (F, S, 3); per sequence: ``imu_bone_wxyz`` and
    ``imu_ref_wxyz`` (S, 4). FormatError naming the file when a reader parses another number
    of frames than the index counted (a corrupt file)."""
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


@dataclasses.dataclass(frozen=True)
class SequenceInputs:
    """What reading one sequence takes, found and aligned before any frame is read.

    Attributes:
      numbers: the 1-based numbers of the cameras it uses (``CaptureOptions.cameras``).
      cams: their calibrated cameras, at the videos' resolution.
      matte_source: 'given' or 'clean_plate' (``matte_source``).
      lengths: the frame count of every stream read, before alignment.
      alignment: how those streams are cut to one length (``tc.align_streams``).
    """

    numbers: tuple[int, ...]
    cams: list[cameras_lib.Camera]
    matte_source: str
    lengths: Mapping[str, int]
    alignment: tc.Alignment


def sequence_inputs(
    entry: tc.SequenceEntry, calibration: Path, options: CaptureOptions
) -> SequenceInputs:
    """The cameras, the matte source and the alignment of one sequence under ``options``;
    FormatError naming the file when one it needs is missing or no frame is left."""
    numbers, cams = read_rig(calibration, options)
    _check_inputs_present(entry, numbers)
    source, matte_lengths = _matte_streams(entry, options, numbers)
    lengths, alignment = _align(entry, numbers, matte_lengths, options.align_policy)
    return SequenceInputs(tuple(numbers), list(cams), source, lengths, alignment)


def _align(
    entry: tc.SequenceEntry, cams: Sequence[int], matte_lengths: Mapping[str, int], policy: str
) -> tuple[dict[str, int], tc.Alignment]:
    """The frame counts of the streams a sequence's reading uses (ground truth, IMUs, the videos
    of cameras ``cams``, and the given mattes in ``matte_lengths``) and their ``align_streams``
    under ``policy``; FormatError when no frame is left."""
    streams = ("gt_pos", "gt_ori", "imu", *(f"cam{k}" for k in cams))
    lengths = {s: int(entry.frame_counts[s]) for s in streams} | matte_lengths
    # Labelled as tcjax.data.protocol.sequence_label labels a sequence ('s1/walking2').
    label = f"s{entry.subject}/{entry.sequence}"
    alignment = tc.align_streams(lengths, policy, label=label)
    if alignment.num_frames == 0:
        raise tc.FormatError(entry.directory, None, f"no frames left after alignment {lengths}")
    return lengths, alignment
