"""Where a capture's files are: the canonical names writers use, and the index of what is on disk.

Layout of a capture (docs/totalcapture.md; mattes and clean plates are our own addition)::

    <root>/calibration.cal
    <root>/sN/<seq>/gt_skel_gbl_pos.txt               inches, Y up
    <root>/sN/<seq>/gt_skel_gbl_ori.txt               quaternions xyzw
    <root>/sN/<seq>/sN_<seq>_Xsens.sensors            quaternions wxyz + acceleration
    <root>/sN/<seq>/<Seq>_Xsens_AuxFields.sensors     wxyz, acc, gyro, mag
    <root>/sN/<seq>/sN_<seq>_calib_imu_bone.txt       quaternions xyzw
    <root>/sN/<seq>/sN_<seq>_calib_imu_ref.txt        quaternions xyzw
    <root>/sN/<seq>/TC_SN_<seq>_camK.mp4              K = 1..num_cameras
    <root>/sN/<seq>/mattes/TC_SN_<seq>_camK_matte.mp4 optional (our layout): given mattes, a grey
    <root>/sN/<seq>/mattes/camK/<frame>.png           video, PNG frames or an .npz of (frames,
    <root>/sN/<seq>/mattes/camK.npz                   H, W) uint8 (one form per camera; mattes.py)
    <root>/sN/<seq>/clean_plates/camK.png             optional (our layout): per-sequence plate ...
    <root>/clean_plates/camK.png                      ... else the capture-wide plate of camera K

Clean plates are looked for per camera, the more specific first: the sequence's own
``clean_plates/camK.png`` (the background or exposure changed between takes), else the capture's.
``SequenceEntry.clean_plates`` holds the one that wins.

Whether the real download ships mattes or clean plates is unsure, so both are optional everywhere.
Reading is tolerant of letter case in every directory and file name (``S1/`` or ``s1/``,
``Walking2`` or ``walking2``); writing uses the canonical names above (``sequence_paths``).
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Mapping
from pathlib import Path

from tcjax.formats.totalcapture.calibration import read_num_cameras
from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.mattes import matte_frame_count
from tcjax.formats.totalcapture.text import header_ints
from tcjax.formats.totalcapture.video import video_frame_count
from tcjax.formats.totalcapture.xsens import SENSOR_HEADER

logger = logging.getLogger(__name__)

# ----------------------------------------------------------------------------- writing: the names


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


# ----------------------------------------------------------------------------- reading: the index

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
_MATTE_NPZ_RE = re.compile(r"^cam(\d+)\.npz$", re.IGNORECASE)
_MATTE_DIR_RE = re.compile(r"^cam(\d+)$", re.IGNORECASE)
_PLATE_RE = re.compile(r"^cam(\d+)\.png$", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class SequenceEntry:
    """One sequence found on disk.

    Attributes:
      subject: 1-based subject number; sequence: lower-case name, e.g. 'walking2'.
      directory: the sequence's directory, as spelled on disk.
      files: stream → path for the text files present (keys from ``TEXT_STREAMS``).
      videos, mattes, clean_plates: camera (1-based) → path, for those present. ``mattes``: the
        given mattes (a matte video, a directory of PNG frames, or an .npz; ``mattes.py``).
        ``clean_plates`` already resolves the per-sequence plate, else the capture-wide one.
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
    n_sensors, n_frames = header_ints(path, header, SENSOR_HEADER)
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


def _matte_files(directory: Path | None) -> dict[int, Path]:
    """Camera → its given mattes in ``directory`` (a sequence's ``mattes/``), in any of the three
    forms; FormatError when one camera has two."""
    if directory is None or not directory.is_dir():
        return {}
    found: dict[int, Path] = {}
    for key, child in _children_by_lower_name(directory).items():
        m = ((_MATTE_RE.match(key) or _MATTE_NPZ_RE.match(key)) if child.is_file()
             else _MATTE_DIR_RE.match(key) if child.is_dir() else None)
        if m:
            cam = int(m.group(1))
            if cam in found:
                raise FormatError(child, None, f"camera {cam}'s mattes are also in "
                                  f"{found[cam].name!r}: keep one form per camera")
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
    mattes = _matte_files(children.get("mattes"))
    plates = {**root_plates, **_camera_files(children.get("clean_plates"), _PLATE_RE)}
    counts: dict[str, int] = {}
    for stream in ("gt_pos", "gt_ori"):
        if stream in files:
            counts[stream] = max(_count_text_lines(files[stream]) - 1, 0)
    for stream in ("imu", "imu_aux"):
        if stream in files:
            counts[stream] = _count_sensor_frames(files[stream])
    counts.update({f"cam{k}": video_frame_count(p) for k, p in videos.items()})
    counts.update({f"matte_cam{k}": matte_frame_count(p) for k, p in mattes.items()})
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


def _check_cameras(calib: Path, num_cameras: int, entries: list[SequenceEntry]) -> None:
    """FormatError naming the calibration's header line when a video or matte is of a camera
    beyond its count, or when a sequence with videos lacks the video of a calibrated camera
    (every missing one named). A sequence without any video (ground truth and IMUs only) is
    indexed: it cannot be built into PVH examples, and the build says so."""
    for entry in entries:
        for cams in (entry.videos, entry.mattes):
            beyond = [k for k in cams if k > num_cameras]
            if beyond:
                raise FormatError(
                    calib, 1,
                    f"header says {num_cameras} cameras, but {cams[beyond[0]]} is camera "
                    f"{beyond[0]}",
                )  # fmt: skip
    missing = []
    for entry in entries:
        if not entry.videos:
            continue
        canonical = sequence_paths(entry.directory.parent.parent, entry.subject, entry.sequence,
                                   num_cameras)  # fmt: skip
        missing += [f"{entry.directory / canonical.videos[k - 1].name} (camera {k})"
                    for k in range(1, num_cameras + 1) if k not in entry.videos]  # fmt: skip
    if missing:
        raise FormatError(
            calib, 1,
            f"header says {num_cameras} cameras, but {len(missing)} video(s) of them are "
            "missing: " + ", ".join(missing),
        )  # fmt: skip


def index_capture(root: PathLike) -> CaptureIndex:
    """Finds the subjects and sequences under ``root`` with their files and frame counts.

    A sequence is any directory ``sN/<name>`` holding at least one known file or video. Missing
    streams are simply absent from the entry (``SequenceEntry.path`` raises when one is needed).
    If ``calibration.cal`` is present its header is read, and a video of a camera beyond its
    count, or a sequence with videos but not one for every camera, raises FormatError naming the
    calibration's header line and every missing video.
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
        _check_cameras(calib, num_cameras, entries)
    entries.sort(key=lambda e: (e.subject, e.sequence))
    logger.info(
        "indexed %s: %d sequences of subjects %s",
        root,
        len(entries),
        sorted({e.subject for e in entries}),
    )
    return CaptureIndex(root, calib, num_cameras, tuple(entries))
