"""TotalCapture's files on disk, read and written: the only code in tcjax that knows their syntax.

Everything leaves this package in tcjax's conventions (docs/conventions.md): metres, quaternions
scalar-first ``wxyz``, cameras ``x_cam = R @ X + t``, images ``HxWx3`` uint8 BGR, mattes ``HxW``
float32 in [0, 1]. NumPy (and OpenCV for images) only; no JAX. The files themselves, and what is
unsure about them, are described in docs/totalcapture.md.

Modules (import the names from this package; the split is for reading):
  errors       FormatError, raised by every reader with the file and 1-based line at fault
  text         line, number and name parsing shared by the text readers and writers
  calibration  calibration.cal ⇄ Camera
  vicon        gt_skel_gbl_pos.txt (inches) and gt_skel_gbl_ori.txt (xyzw)
  xsens        the .sensors streams (wxyz) and the calib_imu_bone/ref files (xyzw)
  video        camera videos, matte videos, clean plates
  mattes       given mattes in any of their forms (matte video, PNG frames, .npz)
  layout       canonical paths (sequence_paths) and the index of a capture (index_capture)
  align        cutting streams of different lengths to one (align_streams)

Every writer writes to a temporary name in the destination directory and renames it into place
(``tcjax.util.files``), so a crash never leaves a half-written file; numbers are written with 9
significant digits, so that float32 arrays survive a round trip exactly. Readers check what
the syntax cannot: unit quaternions (``QUAT_NORM_TOLERANCE``, renormalised beyond
``QUAT_EXACT_EPS``), proper camera rotations (``ROTATION_TOLERANCE``), and videos that decode
every frame their container declares.
"""

from tcjax.formats.totalcapture.align import ALIGN_POLICIES, Alignment, align_streams
from tcjax.formats.totalcapture.calibration import (
    ROTATION_TOLERANCE,
    read_calibration,
    read_num_cameras,
    write_calibration,
)
from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.layout import (
    TEXT_STREAMS,
    CaptureIndex,
    SequenceEntry,
    SequencePaths,
    calibration_path,
    clean_plate_path,
    index_capture,
    sequence_paths,
)
from tcjax.formats.totalcapture.mattes import (
    MATTE_FORMATS,
    iter_given_mattes,
    matte_format,
    matte_frame_count,
)
from tcjax.formats.totalcapture.text import QUAT_EXACT_EPS, QUAT_NORM_TOLERANCE
from tcjax.formats.totalcapture.vicon import (
    INCH_M,
    VICON_JOINTS,
    JointOrientations,
    JointPositions,
    read_vicon_orientations,
    read_vicon_positions,
    write_vicon_orientations,
    write_vicon_positions,
)
from tcjax.formats.totalcapture.video import (
    iter_matte_frames,
    iter_video_frames,
    read_clean_plate,
    read_mattes,
    read_video,
    video_fps,
    video_frame_count,
    write_clean_plate,
    write_mattes,
    write_video,
)
from tcjax.formats.totalcapture.xsens import (
    XSENS_SITES,
    ImuCalibration,
    XsensAuxFrames,
    XsensFrames,
    read_imu_calibration,
    read_xsens,
    read_xsens_aux,
    write_imu_calibration,
    write_xsens,
    write_xsens_aux,
)

__all__ = [
    "ALIGN_POLICIES",
    "INCH_M",
    "QUAT_EXACT_EPS",
    "QUAT_NORM_TOLERANCE",
    "ROTATION_TOLERANCE",
    "TEXT_STREAMS",
    "VICON_JOINTS",
    "XSENS_SITES",
    "MATTE_FORMATS",
    "Alignment",
    "CaptureIndex",
    "FormatError",
    "ImuCalibration",
    "JointOrientations",
    "JointPositions",
    "PathLike",
    "SequenceEntry",
    "SequencePaths",
    "XsensAuxFrames",
    "XsensFrames",
    "align_streams",
    "calibration_path",
    "clean_plate_path",
    "index_capture",
    "iter_given_mattes",
    "iter_matte_frames",
    "iter_video_frames",
    "matte_format",
    "matte_frame_count",
    "read_calibration",
    "read_clean_plate",
    "read_imu_calibration",
    "read_mattes",
    "read_num_cameras",
    "read_video",
    "read_vicon_orientations",
    "read_vicon_positions",
    "read_xsens",
    "read_xsens_aux",
    "sequence_paths",
    "video_fps",
    "video_frame_count",
    "write_calibration",
    "write_clean_plate",
    "write_imu_calibration",
    "write_mattes",
    "write_video",
    "write_vicon_orientations",
    "write_vicon_positions",
    "write_xsens",
    "write_xsens_aux",
]
