"""Where a Human3.6M release's files are, what their names mean, and the index of what is on disk.

Layout of the release per subject (vision.imar.ro; the names as the community scripts read
them: facebookresearch/VideoPose3D ``data/prepare_data_h36m.py``, una-dinosauria/3d-pose-baseline
``data_utils.py``, karfly/learnable-triangulation-pytorch ``mvn/datasets/human36m_preprocessing``)::

    <root>/S<k>/MyPoseFeatures/D3_Positions/<stem>.cdf            32 joints, mm, world (z up)
    <root>/S<k>/Videos/<stem>.<camera>.mp4                         50 Hz, 1000×1000 or 1000×1002
    <root>/S<k>/MySegmentsMat/ground_truth_bs/<stem>.<camera>.mat  masks, MATLAB v7.3 (HDF5)
    <root>/camera-parameters.json                                  the cameras (calibration.py)

A stem is ``<Action>`` or ``<Action> <n>`` (``Directions``, ``Directions 1``, ``TakingPhoto 1``).
Pitfalls handled here: subjects spell two actions differently (``TakingPhoto`` / ``Photo``,
``WalkingDog`` / ``WalkDog``: ``RENAMES``, as VideoPose3D canonicalises them); the sub-action
numbers differ per subject (``Directions`` + ``Directions 1``, ``Discussion 2`` + ``Discussion 3``,
…), so the example's ``subaction`` (1 or 2) is the stem's rank among its action's stems of that
subject, ordered by the number after the space (none counts as 0); a stem is parsed whole, so
``SittingDown`` is never taken for ``Sitting`` nor ``WalkDog`` for ``Walking``; the release's
S11 ``Directions.54138969.mp4`` is corrupt (``KNOWN_CORRUPT``). Files whose stem is not one of
the 15 actions (e.g. ``_ALL``) are listed in ``ReleaseIndex.unrecognised``, never guessed at.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

from tcjax.formats.totalcapture.errors import PathLike

FPS = 50.0
"""Frame rate of the release's videos and poses (its D3_Positions are at the video rate)."""

CAMERA_IDS: tuple[str, ...] = ("54138969", "55011271", "58860488", "60457274")
"""The release's cameras in the usual order; ``camera_numbers`` 1..4 name them in examples."""

ACTIONS: tuple[str, ...] = (
    "Directions", "Discussion", "Eating", "Greeting", "Phoning", "Photo", "Posing", "Purchases",
    "Sitting", "SittingDown", "Smoking", "Waiting", "WalkDog", "Walking", "WalkTogether",
)  # fmt: skip
"""The 15 canonical actions (Trumble et al. 2017, Table 2; VideoPose3D's spelling)."""

SUBJECTS: tuple[int, ...] = (1, 5, 6, 7, 8, 9, 11)
"""The subjects of the release (Ionescu et al. 2014): S2, S3, S4 and S10 were never published."""


def sequence_label(subject: int, sequence: str) -> str:
    """'S9/TakingPhoto 1': how metadata, logs and errors name a sequence (the release's stem)."""
    return f"S{subject}/{sequence}"


RENAMES: Mapping[str, str] = {"TakingPhoto": "Photo", "WalkingDog": "WalkDog"}
"""Action spellings of some subjects (S1's stems) → the canonical ``ACTIONS`` name."""

KNOWN_CORRUPT: Mapping[tuple[int, str, str], str] = {
    (11, "Directions", "54138969"): "the release's video S11/Videos/Directions.54138969.mp4 is "
    "corrupt (VideoPose3D data/prepare_data_h36m.py: 'Discard corrupted video'); the sequence "
    "needs all four views, so it is skipped",
}
"""(subject, stem, camera) → why the sequence is skipped without being read."""

CAMERA_FILE = "camera-parameters.json"
"""The community camera file's name (karfly/human36m-camera-parameters), at the release root."""

_STEM = re.compile(r"(?P<base>[A-Za-z]+)(?: (?P<number>\d+))?")
_VIEW_FILE = re.compile(r"(?P<stem>.+)\.(?P<camera>\d{8})\.(?P<ext>mp4|mat)")


def parse_stem(stem: str) -> tuple[str, int] | None:
    """'TakingPhoto 1' → ('Photo', 1), 'Directions' → ('Directions', 0): the canonical action and
    the number after the space (0 for none); None when the stem names none of ``ACTIONS``."""
    m = _STEM.fullmatch(stem)
    if m is None:
        return None
    action = RENAMES.get(m["base"], m["base"])
    if action not in ACTIONS:
        return None
    return action, int(m["number"] or 0)


def subject_dir(root: PathLike, subject: int) -> Path:
    return Path(root) / f"S{subject}"


def pose_path(root: PathLike, subject: int, stem: str) -> Path:
    return subject_dir(root, subject) / "MyPoseFeatures" / "D3_Positions" / f"{stem}.cdf"


def video_path(root: PathLike, subject: int, stem: str, camera: str) -> Path:
    return subject_dir(root, subject) / "Videos" / f"{stem}.{camera}.mp4"


def mask_path(root: PathLike, subject: int, stem: str, camera: str) -> Path:
    return (subject_dir(root, subject) / "MySegmentsMat" / "ground_truth_bs"
            / f"{stem}.{camera}.mat")


def camera_file_path(root: PathLike) -> Path:
    return Path(root) / CAMERA_FILE


@dataclasses.dataclass(frozen=True)
class SequenceEntry:
    """One (subject, stem) of the release and the files found for it.

    Attributes:
      subject: e.g. 9.
      stem: the release's name, as found ('TakingPhoto 1').
      action: the canonical action ('Photo').
      subaction: 1-based rank of the stem among its action's stems of this subject (see the
        module docstring); 1 or 2 on the release.
      pose: the D3_Positions .cdf, or None when absent.
      videos, masks: camera id → the file, for the cameras found.
    """

    subject: int
    stem: str
    action: str
    subaction: int
    pose: Path | None
    videos: Mapping[str, Path]
    masks: Mapping[str, Path]

    @property
    def label(self) -> str:
        return sequence_label(self.subject, self.stem)

    @property
    def renamed(self) -> str | None:
        """'TakingPhoto → Photo' when the stem spells the action differently, else None."""
        base = _STEM.fullmatch(self.stem)["base"]
        return f"{base} → {self.action}" if base != self.action else None

    def known_corrupt(self) -> str | None:
        """Why the release's copy of this sequence is unusable (``KNOWN_CORRUPT``), or None."""
        for camera in CAMERA_IDS:
            reason = KNOWN_CORRUPT.get((self.subject, self.stem, camera))
            if reason is not None:
                return reason
        return None


@dataclasses.dataclass(frozen=True)
class ReleaseIndex:
    """What ``index_release`` found.

    Attributes:
      root: the release root.
      camera_file: the camera JSON, or None when absent.
      sequences: every recognised (subject, stem), by subject then action then subaction.
      unrecognised: files whose stem names none of the 15 actions (relative paths), skipped.
      subaction_counts: 'S9/Photo' → how many stems the action has (2 on the release); the
        builder reports those that differ.
    """

    root: Path
    camera_file: Path | None
    sequences: tuple[SequenceEntry, ...]
    unrecognised: tuple[str, ...]
    subaction_counts: Mapping[str, int]

    def subjects(self) -> tuple[int, ...]:
        return tuple(sorted({e.subject for e in self.sequences}))

    def of_subjects(self, subjects: Iterable[int]) -> list[SequenceEntry]:
        wanted = set(subjects)
        return [e for e in self.sequences if e.subject in wanted]


def _stems_in(directory: Path, root: Path, unrecognised: list[str]) -> dict[str, dict[str, Path]]:
    """stem → camera → path for the ``<stem>.<camera>.<ext>`` files of ``directory``."""
    found: dict[str, dict[str, Path]] = {}
    if not directory.is_dir():
        return found
    for path in sorted(directory.iterdir()):
        m = _VIEW_FILE.fullmatch(path.name)
        if m is None or m["camera"] not in CAMERA_IDS or parse_stem(m["stem"]) is None:
            if path.is_file() and not path.name.startswith("."):
                unrecognised.append(str(path.relative_to(root)))
            continue
        found.setdefault(m["stem"], {})[m["camera"]] = path
    return found


def index_release(root: PathLike, subjects: Iterable[int] = SUBJECTS) -> ReleaseIndex:
    """Every recognised sequence of ``subjects`` under ``root`` (nothing is opened: the files'
    contents are checked by their readers). Subjects without a directory are absent."""
    root = Path(root)
    entries: list[SequenceEntry] = []
    unrecognised: list[str] = []
    counts: dict[str, int] = {}
    for subject in sorted(set(subjects)):
        base = subject_dir(root, subject)
        if not base.is_dir():
            continue
        poses: dict[str, Path] = {}
        pose_dir = base / "MyPoseFeatures" / "D3_Positions"
        if pose_dir.is_dir():
            for path in sorted(pose_dir.glob("*.cdf")):
                if parse_stem(path.stem) is None:
                    unrecognised.append(str(path.relative_to(root)))
                else:
                    poses[path.stem] = path
        videos = _stems_in(base / "Videos", root, unrecognised)
        masks = _stems_in(base / "MySegmentsMat" / "ground_truth_bs", root, unrecognised)
        stems = set(poses) | set(videos) | set(masks)
        by_action: dict[str, list[tuple[int, str]]] = {}
        for stem in stems:
            action, number = parse_stem(stem)
            by_action.setdefault(action, []).append((number, stem))
        for action in ACTIONS:
            ranked = sorted(by_action.get(action, []))
            if ranked:
                counts[f"S{subject}/{action}"] = len(ranked)
            for rank, (_, stem) in enumerate(ranked, start=1):
                entries.append(SequenceEntry(subject, stem, action, rank, poses.get(stem),
                                             videos.get(stem, {}), masks.get(stem, {})))
    camera_file = camera_file_path(root)
    return ReleaseIndex(root, camera_file if camera_file.is_file() else None, tuple(entries),
                        tuple(unrecognised), counts)
