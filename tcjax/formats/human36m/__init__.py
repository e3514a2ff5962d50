"""Human3.6M's files on disk, read and written: the only code in tcjax that knows their syntax.

Everything leaves this package in tcjax's conventions (docs/conventions.md): metres, the world
+y up (the release's +z up is turned by ``H36M_TO_WORLD``), cameras ``x_cam = R @ X + t``, masks
(H, W) bool in image orientation. cdflib (poses) and h5py (masks) are the optional extra
``.[h36m]``, imported only when such a file is read or written. Videos are read and written by
``tcjax.formats.totalcapture``'s video functions (plain mp4). docs/human36m.md describes the
release, its pitfalls, and what is unsure.

Modules: ``layout`` (names, renames, known corrupt files, ``index_release``), ``poses`` (the
D3_Positions .cdf), ``masks`` (the ground_truth_bs .mat), ``calibration`` (the camera JSON),
``world`` (mm, +z up → m, +y up). Every reader raises ``FormatError`` naming the file (and the
variable, frame or JSON line); every writer writes atomically (``tcjax.util.files``).
"""

from tcjax.formats.human36m.calibration import (
    RELEASE_IMAGE_HW,
    load_camera_json,
    read_cameras,
    write_cameras,
)
from tcjax.formats.human36m.layout import (
    CAMERA_FILE,
    KNOWN_CORRUPT,
    RENAMES,
    ReleaseIndex,
    SequenceEntry,
    camera_file_path,
    index_release,
    mask_path,
    parse_stem,
    pose_path,
    video_path,
)
from tcjax.formats.human36m.masks import (
    MASK_KEY,
    iter_masks,
    mask_frame_count,
    read_masks,
    write_masks,
)
from tcjax.formats.human36m.poses import (
    NUM_POSE_JOINTS,
    POSE_VARIABLE,
    read_d3_positions,
    read_pose_frame_count,
    write_d3_positions,
)
from tcjax.formats.human36m.world import H36M_TO_WORLD, MM, points_from_world, points_to_world
from tcjax.formats.totalcapture.errors import FormatError

__all__ = [
    "CAMERA_FILE", "H36M_TO_WORLD", "KNOWN_CORRUPT", "MASK_KEY", "MM", "NUM_POSE_JOINTS",
    "POSE_VARIABLE", "RELEASE_IMAGE_HW", "RENAMES", "FormatError", "ReleaseIndex",
    "SequenceEntry", "camera_file_path", "index_release", "iter_masks", "load_camera_json",
    "mask_frame_count", "mask_path", "parse_stem", "points_from_world", "points_to_world",
    "pose_path", "read_cameras", "read_d3_positions", "read_masks", "read_pose_frame_count",
    "video_path", "write_cameras", "write_d3_positions", "write_masks",
]  # fmt: skip
