"""Checking every file a build will read, before the first frame set is processed.

A TotalCapture build runs for hours; a file it cannot read, found at the last sequence, would
waste them. ``validate_build`` reads what ``sequence.build_sequence`` and
``skeletons.subject_skeletons`` read, cheaply: ``calibration.cal`` and the text streams are parsed
in full (they are small), each video and each camera's given mattes are opened for their frame
count and their first frame only, and each clean plate is decoded. It reports every problem at
once, each naming the file (and, for text files, the line), in one ``InvalidCaptureError``.

Beyond what the readers check, each video's, matte video's and clean plate's image size must be
the calibration's image size for its camera: the build would otherwise resize the mattes to the
calibrated grid without a word (stretched or upsampled), and the PVH would carve a wrong hull.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.pool import SequenceBuildError
from data_pipelines.total_capture.skeletons import CALIBRATION_SEQUENCES
from tcjax.data.protocol import sequence_label
from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import Camera
from tcjax.streams.capture import REQUIRED_STREAMS, matte_source, read_rig

MAX_LISTED = 20
"""Problems spelled out in the error; the rest are counted."""

_CAL_LINES_PER_CAMERA = 7


class InvalidCaptureError(SequenceBuildError):
    """Bad input found before anything was built; one line per problem, each naming the file
    (and line), prefixed with the sequence for files of one sequence."""


def validate_build(
    index: tc.CaptureIndex, entries: Sequence[tc.SequenceEntry], options: BuildOptions
) -> None:
    """Checks every file a build of ``entries`` (sequences of ``index``) under ``options`` reads,
    and the calibration takes their subjects' skeletons are measured on; raises
    ``InvalidCaptureError`` listing every problem found."""
    if index.calibration is None:
        raise InvalidCaptureError(f"{tc.calibration_path(index.root)}: file not found")
    try:
        numbers, cams = read_rig(index.calibration, options)
    except tc.FormatError as e:
        raise InvalidCaptureError(str(e)) from e
    problems: list[str] = []
    checked: dict[Path, str | None] = {}  # a file shared by sequences (a clean plate) once
    for entry in _skeleton_takes(index, entries):
        for stream in ("gt_pos", "gt_ori"):
            problems += _attempt(entry, checked, entry.files[stream], _text_check(entry, stream))
    unique = {sequence_label(e): e for e in entries}  # a sequence in several splits once
    for entry in unique.values():
        problems += _check_sequence(entry, numbers, cams, index.calibration, options, checked)
    if problems:
        raise InvalidCaptureError(_summary(index.root, problems))


def _skeleton_takes(
    index: tc.CaptureIndex, entries: Iterable[tc.SequenceEntry]
) -> list[tc.SequenceEntry]:
    """The takes ``skeletons.subject_skeletons`` measures the subjects of ``entries`` on."""
    subjects = {e.subject for e in entries}
    return [e for e in index.sequences
            if e.subject in subjects and e.sequence in CALIBRATION_SEQUENCES
            and "gt_pos" in e.files and "gt_ori" in e.files]  # fmt: skip


def _summary(root: Path, problems: list[str]) -> str:
    unique = list(dict.fromkeys(problems))
    lines = [
        f"{root}: {len(unique)} problem(s) in the files the build would read; nothing "
        "was built. Fix each file, or remove its sequence (absent sequences are skipped):"
    ]
    lines += [f"  {p}" for p in unique[:MAX_LISTED]]
    if len(unique) > MAX_LISTED:
        lines.append(f"  ... and {len(unique) - MAX_LISTED} more")
    return "\n".join(lines)


def _attempt(
    entry: tc.SequenceEntry,
    checked: dict[Path, str | None],
    path: Path,
    check: Callable[[Path], None],
) -> list[str]:
    """Runs ``check(path)`` once per path; its FormatError as a problem line, prefixed with the
    sequence when ``path`` lies in the sequence's directory."""
    if path not in checked:
        try:
            check(path)
            checked[path] = None
        except tc.FormatError as e:
            checked[path] = str(e)
    problem = checked[path]
    if problem is None:
        return []
    inside = Path(path).is_relative_to(entry.directory)
    return [f"{sequence_label(entry)}: {problem}" if inside else problem]


# ----------------------------------------------------------------------------- text streams

_READERS: dict[str, Callable[[Path], object]] = {
    "gt_pos": lambda p: tc.read_vicon_positions(p).joints_TxJx3,
    "gt_ori": lambda p: tc.read_vicon_orientations(p).quat_wxyz_TxJx4,
    "imu": lambda p: tc.read_xsens(p).quat_wxyz_TxSx4,
    "calib_imu_bone": lambda p: tc.read_imu_calibration(p).quat_wxyz_Sx4,
    "calib_imu_ref": lambda p: tc.read_imu_calibration(p).quat_wxyz_Sx4,
}


def _text_check(entry: tc.SequenceEntry, stream: str) -> Callable[[Path], None]:
    """Parses the stream's file in full; a framed stream must hold the frames the index counted
    and at least one."""

    def check(path: Path) -> None:
        parsed = np.asarray(_READERS[stream](path))
        if stream not in entry.frame_counts:
            return
        n, counted = len(parsed), int(entry.frame_counts[stream])
        if n != counted:
            raise tc.FormatError(path, None, f"parsed {n} frames, the index counted {counted}")
        if n == 0:
            raise tc.FormatError(path, None, "holds no frames")

    return check


# ----------------------------------------------------------------------------- one sequence


def _check_sequence(
    entry: tc.SequenceEntry,
    numbers: Sequence[int],
    cams: Sequence[Camera],
    calibration: Path,
    options: BuildOptions,
    checked: dict[Path, str | None],
) -> list[str]:
    """The problems of every file one sequence's build reads (module docstring), for cameras
    ``numbers`` (1-based) with calibrations ``cams``."""
    label = sequence_label(entry)
    canonical = tc.sequence_paths(".", entry.subject, entry.sequence, max(numbers))  # names only
    problems = []
    for stream in REQUIRED_STREAMS:
        if stream not in entry.files:
            path = entry.directory / getattr(canonical, stream).name
            problems.append(f"{label}: {path}: file not found (stream {stream!r})")
        else:
            problems += _attempt(entry, checked, entry.files[stream], _text_check(entry, stream))
    source = matte_source(entry, options, numbers)
    for k, cam in zip(numbers, cams, strict=True):
        size = _CalibratedSize(calibration, k, cam)
        if k not in entry.videos:
            path = entry.directory / canonical.videos[k - 1].name
            problems.append(f"{label}: {path}: file not found (video of camera {k})")
        else:
            problems += _attempt(entry, checked, entry.videos[k], size.video_check)
        if source == "given":
            if k not in entry.mattes:
                path = entry.directory / "mattes" / canonical.mattes[k - 1].name
                problems.append(f"{label}: {path}: file not found (matte_source='given')")
            else:
                problems += _attempt(entry, checked, entry.mattes[k], size.matte_check)
        elif k not in entry.clean_plates:
            path = entry.directory / "clean_plates" / f"cam{k}.png"
            problems.append(
                f"{label}: {path}: missing clean plate of camera {k} (neither here nor in the "
                "capture's clean_plates/), and the sequence has no mattes of its own"
            )
        else:
            problems += _attempt(entry, checked, entry.clean_plates[k], size.plate_check)
    return problems


class _CalibratedSize:
    """Camera ``k``'s image size in ``calibration`` (line ``line``), and the checks that an image
    file of that camera has it."""

    def __init__(self, calibration: Path, k: int, cam: Camera):
        self.calibration, self.k = calibration, k
        self.hw = (int(cam.height), int(cam.width))
        self.line = 2 + (k - 1) * _CAL_LINES_PER_CAMERA

    def mismatch(self, path: Path, what: str, hw: tuple[int, int]) -> tc.FormatError:
        (h, w), (H, W) = hw, self.hw
        return tc.FormatError(
            path, None,
            f"{what} of camera {self.k} is {w}x{h} pixels, but {self.calibration}:{self.line} "
            f"gives camera {self.k} an image of {W}x{H} ('0 {H - 1} 0 {W - 1}'); the build "
            f"would resize its mattes to {W}x{H}. Re-encode the {what} at {W}x{H}, or correct "
            f"camera {self.k}'s image bounds in the calibration",
        )  # fmt: skip

    def video_check(self, path: Path) -> None:
        """The video opens, claims at least one frame, decodes its first frame, and that frame
        has the calibrated size."""
        if tc.video_frame_count(path) < 1:
            raise tc.FormatError(path, None, "the container holds no frames")
        first = tc.read_video(path, 0, 1)[0]  # decodes that frame only
        if first.shape[:2] != self.hw:
            raise self.mismatch(path, "video", first.shape[:2])

    def matte_check(self, path: Path) -> None:
        """Given mattes (any form of ``tc.MATTE_FORMATS``): at least one frame, the first one
        decodes and has the calibrated size."""
        if tc.matte_frame_count(path) < 1:
            raise tc.FormatError(path, None, "the given mattes hold no frames")
        first = next(tc.iter_given_mattes(path, 0, 1))
        if first.shape[:2] != self.hw:
            raise self.mismatch(path, "matte video" if tc.matte_format(path) == "mp4"
                                else "given matte", first.shape[:2])

    def plate_check(self, path: Path) -> None:
        """The clean plate decodes and has the calibrated size."""
        plate = tc.read_clean_plate(path)
        if plate.shape[:2] != self.hw:
            raise self.mismatch(path, "clean plate", plate.shape[:2])
