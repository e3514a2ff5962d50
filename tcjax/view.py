"""A capture and a trained run in 3-D over time: a Rerun recording (``make view``).

    python -m tcjax.view --capture=data/synth [--sequence=s4/walking2] [--workdir=work/demo] \
        [--split=test_unseen] [--out=results/demo/view.rrd] [--frames=0:300] [--image_width=480] \
        [--convention_error=none] [--spawn] [--screenshot=view.png]

Writes a ``.rrd`` file that the Rerun viewer opens (``rerun view.rrd``; ``pip install -e '.[view]'``
installs both). Everything is read the way the dataset builder reads it (``tcjax.streams.capture``:
the same alignment and mattes; ``tcjax.streams.volumes``: the same PVH), so what the recording
shows is what the dataset holds. Entities, in the Vicon world (metres, +y up):

  world/cameras/camK            the camera's pose (world → camera, OpenCV axes) and pinhole (K,
                                resolution); its distortion and full size as ``AnyValues``
  world/cameras/camK/image      the video frame, undistorted (so the pinhole projects onto it),
                                ``--image_width`` pixels wide, JPEG
  world/cameras/camK/matte      the soft matte, undistorted alike, drawn over the frame at half
                                opacity (toggle it in the viewer)
  world/vicon/joints, bones     the Vicon skeleton, joints labelled
  world/vicon/bone_axes         the Vicon orientation of each IMU's bone, as x/y/z arrows (pale)
  world/imu/bone_axes           the IMU solve's bone orientations q_ref ⊗ q_imu ⊗ conj(q_bone)
                                (``tcjax.streams.imu.bone_orientations``), drawn at the same joints
                                (saturated); where they disagree, the two triads part
  world/pvh                     the dataset's 30³ PVH around the performer centre found without
                                ground truth: voxel centres above ``--pvh_threshold``
  imu_error_deg/<site>          the angle between IMU and Vicon bone orientation, per sensor
and, with ``--workdir`` (its test predictions, ``tcjax.evaluation.scoring.load_predictions``):
  world/estimates/<stream>      each stream's joints and bones
  mpjpe_mm/<stream>             per-frame MPJPE; joint_error_mm/<stream>: per joint
  summary                       the sequence's MPJPE per stream, over all its test frames

``--convention_error`` reads the IMU files with a known mistake (``CONVENTION_ERRORS``), to see
what a convention error looks like: the IMU triads leave the Vicon ones and the error series
jumps to tens of degrees. ``--screenshot`` renders the recording with the viewer, headless (it
needs a Vulkan or OpenGL driver; Mesa's software one does: ``apt install mesa-vulkan-drivers``).
"""

from __future__ import annotations

import dataclasses
import logging
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from absl import app, flags
from tqdm import tqdm

from tcjax.evaluation import scoring
from tcjax.evaluation.tables import STREAM_NAMES
from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras as cameras_lib
from tcjax.geometry import rotations
from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21, imu_joint_indices
from tcjax.streams import capture as capture_lib
from tcjax.streams import imu
from tcjax.streams import volumes as volumes_lib
from tcjax.util import progress

logger = logging.getLogger("tcjax.view")

CONVENTION_ERRORS: Mapping[str, str] = {
    "none": "the files read as documented (docs/totalcapture.md)",
    "calibration_read_wxyz": "the calib_imu_{bone,ref} files (scalar last, xyzw) read scalar "
                             "first, like the .sensors files",
    "sensors_read_xyzw": "the .sensors file (scalar first, wxyz) read scalar last, like the "
                         "calibration files",
}
"""``--convention_error`` choices: how the IMU quaternions are (mis)read."""

DEFAULT_FRAMES = 300
"""Frames recorded when ``--frames`` is not given (5 s at 60 Hz: a real take is minutes long)."""

_MATCH_M = 1e-3  # predictions' truth and the capture's ground truth agree to this (metres)
_AXIS_COLOURS = np.array([[230, 40, 40], [40, 200, 40], [50, 90, 240]], np.uint8)  # x, y, z
_PALE = 0.45  # how much of the axis colour the Vicon triads keep (the rest is white)
_VICON_COLOUR = (235, 235, 235)
_STREAM_COLOURS = {
    "pvh": (70, 140, 255), "pvh_tsp": (0, 200, 255), "imu": (255, 160, 40),
    "imu_tsp": (255, 210, 0), "average": (190, 120, 255), "fused": (255, 60, 60),
    "mean_pose": (150, 150, 150),
}


@dataclasses.dataclass(frozen=True)
class Window:
    """The aligned frames ``start:stop`` of one sequence, and the streams they index."""

    start: int
    stop: int
    slices: Mapping[str, slice]  # stream → its frames (as in ``tc.Alignment.slices``)

    @property
    def frames(self) -> np.ndarray:
        """(F,) the aligned frame numbers: the dataset's ``frame`` key."""
        return np.arange(self.start, self.stop)


def parse_frames(text: str | None, num_frames: int) -> tuple[int, int]:
    """``start:stop`` (either may be empty) of a ``num_frames`` long sequence; None: the first
    ``DEFAULT_FRAMES``. ValueError naming ``--frames`` when it is malformed or selects nothing."""
    if text is None:
        return 0, min(num_frames, DEFAULT_FRAMES)
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        start = int(parts[0]) if parts[0] else 0
        stop = int(parts[1]) if parts[1] else num_frames
    except ValueError:
        raise ValueError(f"--frames: expected start:stop (e.g. 0:300), got {text!r}") from None
    stop = min(stop, num_frames)
    if not 0 <= start < stop:
        raise ValueError(f"--frames: {text!r} selects no frame of a sequence of {num_frames} "
                         "aligned frames")
    return start, stop


def window(alignment: tc.Alignment, start: int, stop: int) -> Window:
    """Frames ``start:stop`` of an aligned sequence, as a slice of every stream."""
    return Window(start, stop, {k: slice(s.start + start, s.start + stop)
                                for k, s in alignment.slices.items()})


def misread(convention_error: str, q_imu_wxyz: np.ndarray, q_bone_wxyz: np.ndarray,
            q_ref_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IMU and calibration quaternions (wxyz) as a reader making ``convention_error``
    (``CONVENTION_ERRORS``) would have returned them from the same files."""
    if convention_error not in CONVENTION_ERRORS:
        raise ValueError(f"--convention_error: expected one of {tuple(CONVENTION_ERRORS)}, got "
                         f"{convention_error!r}")
    if convention_error == "calibration_read_wxyz":  # file columns (x y z w) taken as (w x y z)
        return (q_imu_wxyz, np.asarray(rotations.wxyz_to_xyzw(q_bone_wxyz)),
                np.asarray(rotations.wxyz_to_xyzw(q_ref_wxyz)))
    if convention_error == "sensors_read_xyzw":  # file columns (w x y z) taken as (x y z w)
        return np.asarray(rotations.xyzw_to_wxyz(q_imu_wxyz)), q_bone_wxyz, q_ref_wxyz
    return q_imu_wxyz, q_bone_wxyz, q_ref_wxyz


def bone_frames(per_frame: Mapping[str, np.ndarray], per_sequence: Mapping[str, np.ndarray],
                convention_error: str = "none") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per IMU site (``IMU_SITES`` order): the IMU solve's bone rotations ``(F, S, 3, 3)``, the
    Vicon orientations of the same joints ``(F, S, 3, 3)`` and the angle between them
    ``(F, S)`` in degrees, from ``tcjax.streams.capture.read_motion``'s arrays."""
    q_imu, q_bone, q_ref = misread(convention_error, per_frame["imu_quat_wxyz"],
                                   per_sequence["imu_bone_wxyz"], per_sequence["imu_ref_wxyz"])
    R_imu = np.asarray(imu.bone_orientations(q_imu, q_bone, q_ref), np.float64)
    joints = list(imu_joint_indices(TOTALCAPTURE_21))
    R_vicon = np.asarray(rotations.quat_wxyz_to_matrix(per_frame["joint_quat_wxyz"]),
                         np.float64)[:, joints]
    angle = np.degrees(np.asarray(rotations.rotation_geodesic_angle(R_imu, R_vicon)))
    return R_imu, R_vicon, angle


def voxel_points(volume_GxGxG: np.ndarray, centre_3: np.ndarray, extent_m: float,
                 threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """World centres ``(N, 3)`` metres and occupancies ``(N,)`` in [0, 1] of the voxels of a
    uint8 (×255) volume above ``threshold``, by docs/conventions.md's
    ``world = centre + (idx − (G−1)/2) · extent / G`` (index axes x, y, z)."""
    g = volume_GxGxG.shape[0]
    occupancy = np.asarray(volume_GxGxG, np.float32) / 255.0
    idx = np.argwhere(occupancy > threshold)
    world = np.asarray(centre_3, np.float64) + (idx - (g - 1) / 2) * (extent_m / g)
    return world, occupancy[tuple(idx.T)]


def bone_strips(joints_Jx3: np.ndarray, parents: Sequence[int]) -> np.ndarray:
    """``(J−1, 2, 3)`` segments from each non-root joint to its parent."""
    return np.stack([np.stack([joints_Jx3[j], joints_Jx3[p]])
                     for j, p in enumerate(parents) if p >= 0])


def axis_arrows(R_Sx3x3: np.ndarray, origins_Sx3: np.ndarray, length_m: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Origins and vectors ``(3S, 3)`` of the x, y, z axes (the rotations' columns) of S frames."""
    vectors = np.swapaxes(R_Sx3x3, -1, -2).reshape(-1, 3) * length_m  # rows: R[:, 0], R[:, 1], …
    return np.repeat(origins_Sx3, 3, axis=0), vectors


def display_camera(cam: cameras_lib.Camera, image_width: int | None) -> cameras_lib.Camera:
    """``cam`` for images ``image_width`` pixels wide (None or wider than the video: its own)."""
    if image_width is None or image_width >= cam.width:
        return cam
    scale = image_width / cam.width
    return cameras_lib.scale_image(cam, scale, round(cam.height * scale) / cam.height)


def intrinsics(cam: cameras_lib.Camera) -> np.ndarray:
    """The 3×3 pinhole matrix K of ``cam``."""
    return np.array([[float(cam.fx), 0.0, float(cam.cx)], [0.0, float(cam.fy), float(cam.cy)],
                     [0.0, 0.0, 1.0]])


def undistorted(image: np.ndarray, cam: cameras_lib.Camera) -> np.ndarray:
    """``image`` (of ``cam``'s size) resampled to the distortion-free pinhole of ``cam``."""
    if (image.shape[1], image.shape[0]) != (cam.width, cam.height):
        image = cv2.resize(image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    dist = np.asarray(cam.dist, np.float64)
    return image if not dist.any() else cv2.undistort(image, intrinsics(cam), dist)


# --- the recording -------------------------------------------------------------------------------


def _rerun():
    try:
        import rerun
    except ImportError as e:
        raise ImportError("tcjax.view needs the Rerun SDK: pip install -e '.[view]' "
                          "(rerun-sdk)") from e
    return rerun


@dataclasses.dataclass(frozen=True)
class RunFrames:
    """A trained run's test predictions of the recorded frames (``F`` of them, maybe fewer than
    the window's: only frames in a test split have predictions)."""

    frames_F: np.ndarray
    streams: Mapping[str, np.ndarray]  # stream → (F, J, 3) metres
    truth_FxJx3: np.ndarray
    mpjpe_mm: Mapping[str, float]  # the sequence's, over all its test frames
    num_test_frames: int


def run_frames(workdir: Path, split: str | None, subject: int, sequence: str,
               gt_window_FxJx3: np.ndarray, win: Window) -> RunFrames:
    """The test predictions of ``workdir`` for one sequence, restricted to ``win``; ValueError
    when the workdir has none of it, or when their ground truth is not the capture's (the
    workdir was trained on another capture)."""
    preds = scoring.load_predictions(workdir, split)
    rows = np.flatnonzero((preds.subject_N == subject) & (preds.sequence_N == sequence))
    if not len(rows):
        have = sorted({f"s{s}/{q}" for s, q in zip(preds.subject_N, preds.sequence_N,
                                                   strict=True)})
        raise ValueError(f"{workdir}: no test predictions of s{subject}/{sequence}; it has "
                         f"{', '.join(have)}")
    num_test_frames = len(rows)
    mpjpe = {s: float(np.nanmean(scoring.frame_errors_mm(a[rows], preds.truth_NxJx3[rows])))
             for s, a in preds.streams.items()}
    rows = rows[np.argsort(preds.frame_N[rows], kind="stable")]
    rows = rows[(preds.frame_N[rows] >= win.start) & (preds.frame_N[rows] < win.stop)]
    frames = preds.frame_N[rows]
    truth = preds.truth_NxJx3[rows]
    if len(rows) and not np.allclose(truth, gt_window_FxJx3[frames - win.start], atol=_MATCH_M,
                                     equal_nan=True):
        raise ValueError(f"{workdir}: its ground truth of s{subject}/{sequence} is not the "
                         "capture's (was it trained on a dataset built from --capture?)")
    return RunFrames(frames, {s: a[rows] for s, a in preds.streams.items()}, truth, mpjpe,
                     num_test_frames)


def _blueprint(rr, numbers: Sequence[int], eye: np.ndarray, target: np.ndarray, run: bool):
    rrb = rr.blueprint
    cameras = rrb.Grid(*[rrb.Spatial2DView(origin=f"world/cameras/cam{k}", name=f"camera {k}")
                         for k in numbers[:4]], grid_columns=2)
    series = [rrb.TimeSeriesView(origin="imu_error_deg", name="IMU vs Vicon bone (deg)")]
    if run:
        series.append(rrb.TimeSeriesView(origin="mpjpe_mm", name="MPJPE per frame (mm)"))
    world = rrb.Spatial3DView(
        origin="world", name="world (Vicon, metres, +y up)",
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=[0.0, 1.0, 0.0]))
    return rrb.Blueprint(rrb.Horizontal(world, rrb.Vertical(cameras, *series),
                                        column_shares=[3, 2]), collapse_panels=True)


def _log_cameras(rec, rr, numbers: Sequence[int], cams: Sequence[cameras_lib.Camera],
                 image_width: int | None) -> list[cameras_lib.Camera]:
    shown = []
    for k, cam in zip(numbers, cams, strict=True):
        view = display_camera(cam, image_width)
        path = f"world/cameras/cam{k}"
        rec.log(path, rr.Transform3D(translation=np.asarray(cam.t), mat3x3=np.asarray(cam.R),
                                     relation=rr.TransformRelation.ChildFromParent), static=True)
        rec.log(path, rr.Pinhole(image_from_camera=intrinsics(view),
                                 resolution=[view.width, view.height],
                                 camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.4),
                static=True)
        rec.log(path, rr.AnyValues(distortion_k1_k2_p1_p2_k3=np.asarray(cam.dist, np.float64),
                                   video_size=np.array([cam.width, cam.height]),
                                   shown_undistorted=True), static=True)
        shown.append(view)
    return shown


def _log_motion_series(rec, rr, frames_F: np.ndarray, error_deg_FxS: np.ndarray) -> None:
    for s, site in enumerate(IMU_SITES):
        rec.send_columns(f"imu_error_deg/{site}", indexes=[rr.TimeColumn("frame",
                                                                          sequence=frames_F)],
                         columns=rr.Scalars.columns(scalars=error_deg_FxS[:, s]))


def _log_run(rec, rr, run: RunFrames, joint_names: Sequence[str]) -> None:
    lines = ["| stream | MPJPE (mm) |", "| --- | ---: |"]
    lines += [f"| {STREAM_NAMES.get(s, s)} | {mm:.1f} |" for s, mm in run.mpjpe_mm.items()]
    rec.log("summary", rr.TextDocument(
        f"MPJPE over the sequence's {run.num_test_frames} test frames\n\n" + "\n".join(lines),
        media_type=rr.MediaType.MARKDOWN), static=True)
    for stream, joints in run.streams.items():
        rec.log(f"joint_error_mm/{stream}", rr.SeriesLines(names=list(joint_names)), static=True)
        rec.log(f"mpjpe_mm/{stream}", rr.SeriesLines(colors=[_STREAM_COLOURS.get(stream)],
                                                      names=[stream]), static=True)
        if not len(run.frames_F):
            continue
        errors = 1000.0 * np.linalg.norm(joints - run.truth_FxJx3, axis=-1)  # (F, J)
        index = [rr.TimeColumn("frame", sequence=run.frames_F)]
        rec.send_columns(f"joint_error_mm/{stream}", indexes=index,
                         columns=rr.Scalars.columns(scalars=errors.ravel()).partition(
                             [errors.shape[1]] * len(errors)))
        rec.send_columns(f"mpjpe_mm/{stream}", indexes=index,
                         columns=rr.Scalars.columns(scalars=np.nanmean(errors, axis=1)))


def _log_skeleton(rec, rr, path: str, joints_Jx3: np.ndarray, colour, names=None) -> None:
    if not np.isfinite(joints_Jx3).all():
        rec.log(path, rr.Clear(recursive=True))
        return
    rec.log(f"{path}/joints", rr.Points3D(joints_Jx3, radii=0.02, colors=[colour], labels=names,
                                          show_labels=False))
    rec.log(f"{path}/bones", rr.LineStrips3D(bone_strips(joints_Jx3, TOTALCAPTURE_21.parents),
                                             radii=0.008, colors=[colour]))


def _log_bone_axes(rec, rr, path: str, R_Sx3x3: np.ndarray, origins_Sx3: np.ndarray,
                   colours: np.ndarray, length_m: float) -> None:
    origins, vectors = axis_arrows(R_Sx3x3, origins_Sx3, length_m)
    rec.log(path, rr.Arrows3D(origins=origins, vectors=vectors,
                              colors=np.tile(colours, (len(R_Sx3x3), 1)), radii=0.008))


def _frames_of(streams: Sequence[Iterator[np.ndarray]]) -> Iterator[list[np.ndarray]]:
    """One list (a frame per camera) at a time from per-camera frame iterators."""
    yield from (list(frame_set) for frame_set in zip(*streams, strict=False))


@dataclasses.dataclass(frozen=True)
class Written:
    """A recording ``record`` wrote: its file and the aligned frames ``start:stop`` it holds."""

    path: Path
    label: str  # 's1/walking2'
    start: int
    stop: int

    @property
    def middle_frame(self) -> int:
        return (self.start + self.stop - 1) // 2


def record(out: Path, capture: Path, subject: int, sequence: str, *,
           frames: str | None = None, options: capture_lib.CaptureOptions | None = None,
           image_width: int | None = 480, convention_error: str = "none",
           pvh_threshold: float = 0.3, workdir: Path | None = None,
           split: str | None = None) -> Written:
    """Writes the recording of frames ``frames`` (``parse_frames``) of ``s<subject>/<sequence>``
    of ``capture`` (and of ``workdir``'s predictions of them) to ``out``, whole or not at all
    (it is renamed into place when complete).

    FormatError naming the file when an input is missing or corrupt, KeyError when the capture
    has no such sequence, ValueError naming the flag for a bad value. ``options``: how the
    sequence is read, matted and turned into volumes (a builder config's ``BuildOptions`` is
    one; default ``CaptureOptions()``, the same settings as the ``pvh`` config's)."""
    rr = _rerun()
    options = options or capture_lib.CaptureOptions()
    index = tc.index_capture(capture)
    entry = index.get(subject, sequence)
    if index.calibration is None:
        raise tc.FormatError(tc.calibration_path(capture), None, "file not found")
    inputs = capture_lib.sequence_inputs(entry, index.calibration, options)
    win = window(inputs.alignment, *parse_frames(frames, inputs.alignment.num_frames))
    per_frame, per_sequence = capture_lib.read_motion(entry, win.slices)
    R_imu, R_vicon, error_deg = bone_frames(per_frame, per_sequence, convention_error)
    joints = np.asarray(per_frame["joints"], np.float64)
    run = (None if workdir is None else
           run_frames(Path(workdir), split, subject, entry.sequence, joints, win))

    label = f"s{subject}/{entry.sequence}"
    rec = rr.RecordingStream("tcjax", recording_id=f"{label} {win.start}:{win.stop}",
                             send_properties=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    rec.save(partial)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    shown = _log_cameras(rec, rr, inputs.numbers, inputs.cams, image_width)
    target = np.nanmean(joints.reshape(-1, 3), axis=0)
    eye = target + np.array([1.5, 0.6, 1.9])
    rec.send_blueprint(_blueprint(rr, inputs.numbers, eye, target, run is not None))
    _log_motion_series(rec, rr, win.frames, error_deg)
    if run is not None:
        _log_run(rec, rr, run, TOTALCAPTURE_21.names)
    run_row = {} if run is None else {int(f): i for i, f in enumerate(run.frames_F)}

    videos = [tc.iter_video_frames(entry.video(k), win.slices[f"cam{k}"].start,
                                   win.slices[f"cam{k}"].stop) for k in inputs.numbers]
    mattes = capture_lib.frame_mattes(entry, inputs.matte_source, options, win.slices,
                                      inputs.numbers)
    hw, working = volumes_lib.working_cameras(inputs.cams, options.matte_width)
    rig = cameras_lib.stack_cameras(working)
    box = volumes_lib.search_box(inputs.cams, options.search_y_m)
    imu_sites = list(imu_joint_indices(TOTALCAPTURE_21))
    pale = (_PALE * _AXIS_COLOURS + (1 - _PALE) * 255).astype(np.uint8)
    chunk = max(1, options.chunk_frames)
    pending: list[tuple[int, list[np.ndarray]]] = []
    complete = False
    try:
        frame_sets = zip(_frames_of(videos), _frames_of(mattes), strict=False)
        bar = tqdm(frame_sets, total=win.stop - win.start, desc=f"view {label}", unit="frame",
                   **progress.bar_options())
        for i, (images, frame_mattes) in enumerate(bar):
            f = win.start + i
            rec.set_time("frame", sequence=f)
            for k, cam, image, matte in zip(inputs.numbers, shown, images, frame_mattes,
                                            strict=True):
                rgb = cv2.cvtColor(undistorted(image, cam), cv2.COLOR_BGR2RGB)
                rec.log(f"world/cameras/cam{k}/image", rr.Image(rgb).compress(jpeg_quality=85))
                grey = undistorted(volumes_lib.downsample_matte(matte, (cam.height, cam.width)),
                                   cam)
                rec.log(f"world/cameras/cam{k}/matte",
                        rr.Image(grey, color_model="L", opacity=0.5, draw_order=1.0))
            _log_skeleton(rec, rr, "world/vicon", joints[i], _VICON_COLOUR, TOTALCAPTURE_21.names)
            at = joints[i, imu_sites]
            if np.isfinite(at).all():
                _log_bone_axes(rec, rr, "world/vicon/bone_axes", R_vicon[i], at, pale, 0.15)
                _log_bone_axes(rec, rr, "world/imu/bone_axes", R_imu[i], at, _AXIS_COLOURS,
                               0.15)
            if f in run_row:
                for stream, est in run.streams.items():
                    _log_skeleton(rec, rr, f"world/estimates/{stream}", est[run_row[f]],
                                  _STREAM_COLOURS.get(stream, (255, 255, 255)))
            pending.append((f, [volumes_lib.downsample_matte(m, hw) for m in frame_mattes]))
            if len(pending) == chunk:
                _log_pvh(rec, rr, pending, rig, box, options, pvh_threshold)
                pending = []
        if pending:
            _log_pvh(rec, rr, pending, rig, box, options, pvh_threshold)
        rec.flush()
        complete = True
    finally:
        rec.disconnect()
        if not complete:
            partial.unlink(missing_ok=True)
    partial.replace(out)
    logger.info("view: %s frames %d:%d of %s (%s) written to %s", label, win.start, win.stop,
                capture, "with " + str(workdir) if workdir else "capture only", out)
    return Written(out, label, win.start, win.stop)


def _log_pvh(rec, rr, pending: Sequence[tuple[int, list[np.ndarray]]], rig: cameras_lib.Camera,
             box: tuple[np.ndarray, np.ndarray], options: volumes_lib.VolumeOptions,
             threshold: float) -> None:
    """The PVH of a chunk of frames, as the builder computes it (``centres_and_volumes``); the
    chunk is padded with empty mattes to ``options.chunk_frames`` frames, so that the PVH
    compiles once whatever the window's length."""
    mattes = np.stack([np.stack(m) for _, m in pending])
    padded = np.zeros((max(options.chunk_frames, len(mattes)), *mattes.shape[1:]), mattes.dtype)
    padded[:len(mattes)] = mattes
    centres, volumes = volumes_lib.centres_and_volumes(padded, rig, box, options)
    for (f, _), centre, volume in zip(pending, centres, volumes, strict=False):
        rec.set_time("frame", sequence=f)
        if np.isnan(centre).any():
            rec.log("world/pvh", rr.Clear(recursive=False))
            continue
        points, occupancy = voxel_points(volume, centre, options.extent_m, threshold)
        rgb = (np.array([255, 140, 0]) * occupancy[:, None]
               + np.array([90, 90, 90]) * (1 - occupancy[:, None]))
        colours = np.concatenate([rgb, np.full((len(rgb), 1), 150)], axis=1).astype(np.uint8)
        rec.log("world/pvh", rr.Points3D(points, radii=0.3 * options.extent_m
                                         / options.grid_size, colors=colours))


def screenshot(recording: Path, png: Path, frame: int | None = None, size: str = "1600x900",
               port: int = 9877, settle_s: float = 2.0) -> Path:
    """Renders ``recording`` at ``frame`` (None: where the viewer opens it) with the Rerun
    viewer, headless, into ``png``; RuntimeError saying why when it cannot (it needs a Vulkan or
    OpenGL driver; on a machine without a GPU, Mesa's software one)."""
    rr = _rerun()
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    executable = Path(sys.executable).with_name("rerun")
    driver = ("a Vulkan or OpenGL driver is needed; without a GPU, Mesa's: apt install "
              "mesa-vulkan-drivers")
    try:
        viewer = rr.Viewer.spawn(headless=True, port=port, hide_welcome_screen=True,
                                 executable_path=str(executable) if executable.is_file() else None,
                                 extra_args=["--window-size", size])
    except Exception as e:  # the SDK raises bare exceptions for a missing binary or adapter
        raise RuntimeError(f"the Rerun viewer could not start to render {recording}: {e} "
                           f"({driver})") from e
    try:
        viewer.open(str(Path(recording).resolve()))
        if frame is None:
            viewer.set_time(play_state="paused")
        else:
            viewer.set_time("frame", sequence=int(frame), play_state="paused")
        time.sleep(settle_s)  # images decode after the cursor moves; the save waits for a paint
        viewer.save_screenshot(str(png))
    except Exception as e:  # a viewer that died (no adapter) or did not answer in time
        raise RuntimeError(f"the Rerun viewer could not render {recording}: {e} ({driver})"
                           ) from e
    finally:
        viewer.quit()
    if not png.is_file():
        raise RuntimeError(f"the Rerun viewer wrote no screenshot of {recording} to {png}")
    return png


# --- the command ---------------------------------------------------------------------------------


def parse_sequence(text: str) -> tuple[int, str]:
    """'s1/walking2' → (1, 'walking2'); ValueError naming ``--sequence`` otherwise."""
    head, _, name = text.partition("/")
    if not (head[:1].lower() == "s" and head[1:].isdigit() and name):
        raise ValueError(f"--sequence: expected s<subject>/<sequence>, e.g. s1/walking2, got "
                         f"{text!r}")
    return int(head[1:]), name.lower()


def shown_sequence(workdir: Path, split: str | None) -> tuple[int, str]:
    """The sequence ``tcjax.evaluate``'s pictures follow in ``workdir``'s predictions."""
    from tcjax.evaluate import shown_sequence as evaluated  # the same choice as the pictures

    return evaluated(scoring.load_predictions(workdir, split))


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """Defines the command's flags on ``flag_values``."""
    flags.DEFINE_string("capture", None, "TotalCapture-layout root (a real download or the "
                        "synthetic capture).", flag_values=flag_values, required=True)
    flags.DEFINE_string("sequence", None, "s<subject>/<sequence>, e.g. s1/walking2; default "
                        "the sequence tcjax.evaluate's pictures follow in --workdir.",
                        flag_values=flag_values)
    flags.DEFINE_string("workdir", None, "A trained workdir: its test predictions of the "
                        "sequence are recorded too.", flag_values=flag_values)
    flags.DEFINE_string("split", None, "The predictions' split (tcjax.evaluate --split); "
                        "default test.", flag_values=flag_values)
    flags.DEFINE_string("out", None, "The .rrd to write; default results/view/"
                        "s<k>_<sequence>.rrd.", flag_values=flag_values)
    flags.DEFINE_string("frames", None, f"start:stop of the aligned frames; default the first "
                        f"{DEFAULT_FRAMES}.", flag_values=flag_values)
    flags.DEFINE_integer("image_width", 480, "Width of the recorded video frames and mattes "
                         "(0: the videos' own).", lower_bound=0, flag_values=flag_values)
    flags.DEFINE_enum("convention_error", "none", list(CONVENTION_ERRORS),
                      "Misread the IMU files on purpose: "
                      + "; ".join(f"{k}: {v}" for k, v in CONVENTION_ERRORS.items()),
                      flag_values=flag_values)
    flags.DEFINE_float("pvh_threshold", 0.3, "Occupancy above which a PVH voxel is drawn.",
                       lower_bound=0.0, upper_bound=1.0, flag_values=flag_values)
    flags.DEFINE_bool("spawn", False, "Open the recording in the Rerun viewer when written.",
                      flag_values=flag_values)
    flags.DEFINE_string("screenshot", None, "Also render the recording headless into this PNG "
                        "(needs a graphics driver; see the module docstring).",
                        flag_values=flag_values)
    flags.DEFINE_integer("screenshot_frame", None, "The frame the screenshot shows; default the "
                         "middle of --frames.", flag_values=flag_values)


def _view_flags(fv: flags.FlagValues) -> int:
    try:
        workdir = Path(fv["workdir"].value) if fv["workdir"].value else None
        if fv["sequence"].value is not None:
            subject, sequence = parse_sequence(fv["sequence"].value)
        elif workdir is not None:
            subject, sequence = shown_sequence(workdir, fv["split"].value)
        else:
            raise ValueError("--sequence: needed without --workdir")
        out = Path(fv["out"].value or f"results/view/s{subject}_{sequence}.rrd")
        written = record(out, Path(fv["capture"].value), subject, sequence,
                      frames=fv["frames"].value, image_width=fv["image_width"].value or None,
                      convention_error=fv["convention_error"].value,
                      pvh_threshold=fv["pvh_threshold"].value, workdir=workdir,
                      split=fv["split"].value)
        if fv["screenshot"].value:
            shown = fv["screenshot_frame"].value
            png = screenshot(written.path, Path(fv["screenshot"].value),
                             written.middle_frame if shown is None else shown)
            print(f"view: screenshot of the viewer written to {png}")
    except (FileNotFoundError, KeyError, ValueError, ImportError, RuntimeError) as e:
        message = e.args[0] if isinstance(e, KeyError) else e
        print(f"view: error: {message}", file=sys.stderr)
        return 1
    path = written.path
    print(f"view: {written.label} frames {written.start}:{written.stop} written to {path} (open "
          f"it with: rerun {path})")
    if fv["spawn"].value:
        subprocess.Popen([sys.executable, "-m", "rerun", str(path)])
    return 0


def main(argv: Sequence[str]) -> int:
    """absl.app's main: records as the flags (module docstring) say; returns the exit code."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {list(argv[1:])}")
    return _view_flags(flags.FLAGS)


def run(argv: Sequence[str]) -> int:
    """The command line as a call, with flags of its own (as ``tcjax.evaluate.run``)."""
    flag_values = flags.FlagValues()
    define_flags(flag_values)
    try:
        rest = flag_values(list(argv))
    except flags.Error as e:
        print(f"view: {e}", file=sys.stderr)
        return 2
    if len(rest) > 1:
        print(f"view: unexpected arguments: {rest[1:]}", file=sys.stderr)
        return 2
    return _view_flags(flag_values)


if __name__ == "__main__":
    define_flags()
    logging.basicConfig(level=logging.INFO)
    app.run(main)

