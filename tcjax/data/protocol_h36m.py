"""Human3.6M's contract: the 17 joints, the 15 actions, the cameras, the splits, the example.

The leaf that the ``human36m`` builder (``data_pipelines/human36m``) and the training and scoring
side share, as ``tcjax.data.protocol`` is for TotalCapture (whose crop keys it shares): no cdflib
or h5py, so the training side imports it without the ``.[h36m]`` extra. docs/human36m.md
describes the release, its pitfalls and the example.

- ``H36M_17``: the standard 17 of the release's 32 joints (``JointSet``: names, parents, the
  indices into the 32), in the order of una-dinosauria/3d-pose-baseline ``data_utils.H36M_NAMES``
  and facebookresearch/VideoPose3D ``common/h36m_dataset.py`` (which keeps the complement of
  joints 4, 5, 9, 10, 11, 16, 20–24, 28–31 and rewires both shoulders to the thorax): checked
  against both (tests/test_h36m_formats.py holds the table).
- ``PROTOCOL``: train S1, S5, S6, S7, S8 / test S9, S11. The release's own facts (``ACTIONS``,
  ``CAMERA_IDS``, ``FPS``, ``SUBJECTS``, ``sequence_label``) live with its file layout in
  ``tcjax.formats.human36m.layout`` and are re-exported here.
- ``example_spec``: every array key of an example of config ``pvh`` or ``crops``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from tcjax.data.protocol import camera_spec, crop_spec
from tcjax.formats.human36m.layout import (  # noqa: F401  the release's facts, re-exported
    ACTIONS,
    CAMERA_IDS,
    FPS,
    SUBJECTS,
    sequence_label,
)

PROTOCOL: Mapping[str, tuple[int, ...]] = {"train": (1, 5, 6, 7, 8), "test": (9, 11)}
"""The usual protocol (Ionescu et al. 2014; Trumble et al. 2017, §4): split → subjects."""

if sorted(s for subjects in PROTOCOL.values() for s in subjects) != list(SUBJECTS):
    raise AssertionError(f"PROTOCOL {PROTOCOL} must split the release's subjects {SUBJECTS}")

H36M_32_PARENTS: tuple[int, ...] = (
    -1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12, 16, 17, 18, 19, 20, 19, 22, 12, 24,
    25, 26, 27, 28, 27, 30,
)  # fmt: skip
"""Parents of the release's 32 joints (VideoPose3D ``h36m_skeleton``)."""


@dataclasses.dataclass(frozen=True)
class JointSet:
    """A set of joints without rest offsets (``tcjax.geometry.skeleton.Skeleton`` without
    ``offsets``).

    Attributes:
      names: joint names, length J, unique.
      parents: parent index of each joint, -1 for the root (first); parents precede children.
      source_indices: each joint's index among the release's 32 ``Pose`` joints.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    source_indices: tuple[int, ...]

    def __post_init__(self) -> None:
        J = len(self.names)
        if len(set(self.names)) != J or len(self.parents) != J or len(self.source_indices) != J:
            raise ValueError("names, parents, source_indices: expected J unique names, J of each")
        if self.parents[0] != -1 or any(not 0 <= p < j for j, p in enumerate(self.parents) if j):
            raise ValueError(f"parents: expected a root first and parents before children, got "
                             f"{self.parents}")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def indices(self, names: Sequence[str]) -> tuple[int, ...]:
        return tuple(self.index(n) for n in names)


H36M_17 = JointSet(
    names=("Hip", "RHip", "RKnee", "RFoot", "LHip", "LKnee", "LFoot", "Spine", "Thorax",
           "Neck/Nose", "Head", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist"),
    parents=(-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15),
    source_indices=(0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27),
)  # fmt: skip
"""The standard 17 joints of the 32, in the usual order; ``joints`` of an example."""

NUM_JOINTS = H36M_17.num_joints
NUM_CAMERAS = len(CAMERA_IDS)
CONFIGS = ("pvh", "crops")

Spec = dict[str, tuple[tuple[int, ...], np.dtype]]


def example_spec(config: str = "pvh", grid_size: int = 30, crop_px: int = 64) -> Spec:
    """Every array key of a ``human36m`` example → (shape, dtype); the Text keys ``sequence``
    and ``action`` are not listed (docs/human36m.md, "The example").

    Both configs: ``subject``, ``subaction``, ``frame`` (index in the 50 Hz pose stream),
    ``num_frames`` (the sequence's aligned length), the volume's ``volume_centre`` (3,) m,
    ``volume_extent`` and ``volume_voxel_size`` m, ``joints`` (17, 3) m, and the camera keys of
    ``tcjax.data.protocol.camera_arrays`` (C = 4) plus ``camera_video_hw`` (4, 2): each view's own
    (height, width), since the views are not all one size (``camera_image_hw`` is the common
    frame the intrinsics are used in, 1000 × 1000 on the release).

    Args:
      config: 'pvh' adds ``volume`` (grid_size³ uint8 ×255); 'crops' adds ``crops``
        (4, crop_px, crop_px, 3) uint8 BGR, ``crop_boxes`` (4, 3) float32 (x0, y0, side) in
        full-image pixels, ``joints_2d`` (4, 17, 2) and ``joints_2d_crop`` (4, 17, 2) float32
        pixels, ``joints_visible`` (4, 17) bool.
      grid_size: voxels along each edge of the volume.
      crop_px: side of the stored crops, pixels.
    """
    if config not in CONFIGS:
        raise ValueError(f"config: expected one of {CONFIGS}, got {config!r}")
    C, J = NUM_CAMERAS, NUM_JOINTS
    f32, i32, u8 = np.dtype(np.float32), np.dtype(np.int32), np.dtype(np.uint8)
    spec: Spec = {
        "subject": ((), i32),
        "subaction": ((), i32),
        "frame": ((), i32),
        "num_frames": ((), i32),
        "volume_centre": ((3,), f32),
        "volume_extent": ((), f32),
        "volume_voxel_size": ((), f32),
        "joints": ((J, 3), f32),
        **camera_spec(C),
        "camera_video_hw": ((C, 2), i32),
    }
    if config == "pvh":
        spec["volume"] = ((grid_size, grid_size, grid_size), u8)
    else:
        spec |= crop_spec(C, J, crop_px)
    return spec
