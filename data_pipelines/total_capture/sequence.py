"""One TotalCapture sequence → scratch arrays on disk → its per-frame examples.

``build_sequence`` reads one sequence through ``tcjax.streams.capture`` (its streams cut to one
length by ``align_streams``, and each frame set's C soft mattes, one per camera of
``BuildOptions.cameras``, default all the calibration has: the dataset's own, or background
subtraction against the camera's clean plate), downsamples them and, for the ``pvh`` output,
computes a PVH volume centred on the performer found without ground truth
(``tcjax.streams.volumes``, jit, batched over frames). Per-frame arrays go to ``.npy``
files in a scratch directory (by ordinary writes, ``scratch.ArrayWriter``, so a full disk is an
error naming the file), so memory stays bounded by one chunk of frames whatever the sequence length.
A sequence where no frame shows a performer is an error; one where many frames show none, a
warning (``BuildOptions.max_missing_centre_fraction``).

``frame_examples`` is the pure step from one built sequence to its per-frame example dicts, with
the keys and dtypes of docs/conventions.md ("The dataset example", ``tcjax.data.protocol``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from data_pipelines.total_capture import scratch
from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.skeletons import SubjectSkeleton
from tcjax.data.protocol import camera_arrays, sequence_label
from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import crops as crops_lib
from tcjax.streams.capture import frame_mattes, read_motion, sequence_inputs
from tcjax.streams.volumes import (
    check_performer_found,
    downsample_matte,
    fill_missing_centres,
    find_centres,
    pvh_volumes,
    search_box,
    working_cameras,
)

logger = logging.getLogger(__name__)


class SharedCentres:
    """A directory of performer centres that one build found, for the configs built after it.

    A sequence's centres depend on its mattes and the search (``BuildOptions.centre_digest``),
    not on what a config makes of them, so a build of several configs (``--config pvh,crops``)
    needs to find them once: the ``crops`` config, which reads the mattes for nothing else, then
    skips matting altogether (on the demo's capture that is two thirds of its build). Files are
    ``s<subject>_<sequence>.<digest>.npy``, (T, 3) float32 world metres with NaN rows where no
    performer was found, written whole (a temporary file renamed into place), so a reader sees
    a sequence's centres entirely or not at all. The directory outlives one config's build, not
    the command that made it (``data_pipelines.total_capture.__main__`` removes it).
    """

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)

    def _path(self, entry: tc.SequenceEntry, options: BuildOptions) -> Path:
        return self.directory / f"s{entry.subject}_{entry.sequence}.{options.centre_digest()}.npy"

    def load(self, entry: tc.SequenceEntry, options: BuildOptions,
             num_frames: int) -> np.ndarray | None:
        """The sequence's centres (T, 3) if a build under equal centre options saved them, else
        None; ValueError naming the file when it holds another number of frames than
        ``num_frames``."""
        path = self._path(entry, options)
        if not path.exists():
            return None
        # Read as frame_examples reads (the tfds test harness forbids np.load on paths here).
        centres = np.array(np.lib.format.open_memmap(path, mode="r"))
        if centres.shape != (num_frames, 3):
            raise ValueError(f"{path}: expected centres of shape ({num_frames}, 3), got "
                             f"{centres.shape}")
        return centres

    def save(self, entry: tc.SequenceEntry, options: BuildOptions,
             centres_Tx3: np.ndarray) -> None:
        """Saves the sequence's centres (as ``find_centres`` gave them, NaN rows included)."""
        path = self._path(entry, options)
        part = path.with_name(f"{path.name}.{os.getpid()}.part")
        scratch.save_array(part, np.asarray(centres_Tx3, np.float32))
        os.replace(part, path)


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
        """'s1/walking2' (``tcjax.data.protocol.sequence_label``)."""
        return sequence_label(self)


def build_sequence(
    entry: tc.SequenceEntry,
    calibration: Path,
    skeleton: SubjectSkeleton,
    options: BuildOptions,
    out_dir: Path,
    progress: Callable[[int], None] | None = None,
    centres: SharedCentres | None = None,
) -> BuiltSequence:
    """Reads, aligns and processes one sequence into ``out_dir`` (created, in an existing parent;
    one .npy per per-frame key). ``skeleton`` is the subject's (``subject_skeletons``): the
    example's ``bone_offsets``. ``progress(n)`` is called after each chunk of ``n`` frame sets.
    With ``centres``, the performer centres another config's build saved there are used, and
    the ``crops`` output reads no mattes; centres found here are saved there.

    Raises ``FormatError`` naming the file when an input file is missing or corrupt, OSError
    naming the file when a scratch file cannot be written (a full disk), ValueError naming the
    sequence when no frame shows a performer; ``out_dir`` is removed on any failure.
    """
    inputs = sequence_inputs(entry, calibration, options)
    numbers, cams, source = inputs.numbers, inputs.cams, inputs.matte_source
    alignment = inputs.alignment
    T = alignment.num_frames

    per_frame, constants = read_motion(entry, alignment.slices)
    hw, scaled = working_cameras(cams, options.matte_width)
    constants |= _sequence_constants(skeleton, numbers, cams, scaled, options)
    rig = cameras_lib.stack_cameras(scaled)

    out_dir.mkdir()  # in an existing scratch space; never exists: each sequence is built once
    try:  # nothing half-built stays behind
        for key, value in per_frame.items():
            scratch.save_array(out_dir / f"{key}.npy", value)
        known = None if centres is None else centres.load(entry, options, T)
        # The crops output reads the mattes only to find the centres.
        streams_in = (None if known is not None and options.output == "crops"
                      else frame_mattes(entry, source, options, alignment.slices, numbers))
        box = search_box(cams, options.search_y_m)
        cropper = (_Cropper(entry, alignment.slices, numbers, cams, options)
                   if options.output == "crops" else None)
        found = _write_frames(streams_in, rig, box, options, T, hw, out_dir, progress,
                              cropper, known)
        missing_centres = int(np.isnan(found).any(axis=1).sum())
        if cropper is not None:
            _write_crop_joints(out_dir, cams, options.crop_px)
        if centres is not None and known is None:
            centres.save(entry, options, found)
        check_performer_found(sequence_label(entry), missing_centres, T, options)
    except BaseException:
        shutil.rmtree(out_dir, ignore_errors=True)
        raise

    report = {
        "subject": entry.subject,
        "sequence": entry.sequence,
        "num_frames": T,
        "stream_frames": dict(inputs.lengths),
        "align_policy": alignment.policy,
        "dropped_frames": dict(alignment.dropped),
        **_matte_report(entry, source, options, numbers),
        "skeleton": skeleton.source,
        "frames_without_performer": missing_centres,
    }
    return BuiltSequence(entry.subject, entry.sequence, T, out_dir, constants, report)


def _matte_report(
    entry: tc.SequenceEntry, source: str, options: BuildOptions, cams: Sequence[int]
) -> dict[str, Any]:
    """Where the sequence's mattes came from, for the metadata: ``mattes`` 'given:<form>' (the
    forms of ``tc.MATTE_FORMATS`` its cameras used) or 'clean_plate:<method>', and per camera
    the file that was read (relative to the capture root): ``matte_files`` or ``clean_plates``,
    the latter showing whether the sequence's own plate or the capture's won."""
    root = entry.directory.parent.parent

    def relative(path: Path) -> str:
        return str(Path(path).relative_to(root)) if Path(path).is_relative_to(root) else str(path)

    if source == "given":
        forms = sorted({tc.matte_format(entry.mattes[k]) for k in cams})
        return {"mattes": "given:" + "+".join(forms),
                "matte_files": {f"cam{k}": relative(entry.mattes[k]) for k in cams}}
    return {"mattes": f"clean_plate:{options.matting_method}",
            "clean_plates": {f"cam{k}": relative(entry.clean_plates[k]) for k in cams}}


def _sequence_constants(
    skeleton: SubjectSkeleton,
    numbers: Sequence[int],
    cams: Sequence[cameras_lib.Camera],
    scaled: Sequence[cameras_lib.Camera],
    options: BuildOptions,
) -> dict[str, np.ndarray]:
    """The example keys constant over a sequence besides the IMU calibration: ``bone_offsets``,
    the camera keys and the volume's extent and voxel size."""
    constants = {"bone_offsets": np.asarray(skeleton.offsets, np.float32)}
    # The mattes output carries cameras for the matte pixel grid it stores; pvh the video's grid.
    constants |= camera_arrays(scaled if options.output == "mattes" else cams, numbers)
    constants["volume_extent"] = np.float32(options.extent_m)
    constants["volume_voxel_size"] = np.float32(options.voxel_size_m)
    return constants


class _Cropper:
    """The ``crops`` output's per-view crops: each camera's aligned video frames, cropped around
    each frame's performer centre as it is found (``tcjax.streams.crops``: ``crop_m`` at the
    centre's
    depth, resized to ``crop_px``), through the full-resolution ``cams``."""

    def __init__(self, entry: tc.SequenceEntry, slices: Mapping[str, slice],
                 numbers: Sequence[int], cams: Sequence[cameras_lib.Camera],
                 options: BuildOptions):
        self.videos = [tc.iter_video_frames(entry.video(k), slices[f"cam{k}"].start,
                                            slices[f"cam{k}"].stop) for k in numbers]
        self.cams, self.options = list(cams), options

    def __call__(self, centres_Bx3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The next ``B`` frame sets' crops ``(B, C, S, S, 3)`` uint8 BGR and boxes ``(B, C,
        3)`` (x0, y0, side), around ``centres_Bx3`` (world metres)."""
        S, side_m = self.options.crop_px, self.options.crop_m
        crops = np.zeros((len(centres_Bx3), len(self.cams), S, S, 3), np.uint8)
        boxes = np.zeros((len(centres_Bx3), len(self.cams), 3), np.float32)
        for b, centre in enumerate(centres_Bx3):
            for c, (cam, video) in enumerate(zip(self.cams, self.videos, strict=True)):
                boxes[b, c] = crops_lib.crop_box(cam, centre, side_m)
                crops[b, c] = crops_lib.crop_image(next(video), boxes[b, c], S)
        return crops, boxes


def _write_crop_joints(out_dir: Path, cams: Sequence[cameras_lib.Camera], crop_px: int) -> None:
    """``joints_2d.npy`` (T, C, J, 2) full-image pixels, ``joints_2d_crop.npy`` (T, C, J, 2) and
    ``joints_visible.npy`` (T, C, J) bool, from the scratch ``joints.npy`` (T, J, 3) metres and
    ``crop_boxes.npy`` (T, C, 3): the ground truth projected with distortion into each view."""
    # Read as frame_examples reads (the tfds test harness forbids np.load on paths here).
    joints = np.array(np.lib.format.open_memmap(out_dir / "joints.npy", mode="r"))
    boxes = np.array(np.lib.format.open_memmap(out_dir / "crop_boxes.npy", mode="r"))
    T, J = joints.shape[:2]
    full = np.zeros((T, len(cams), J, 2), np.float32)
    in_crop = np.zeros_like(full)
    visible = np.zeros((T, len(cams), J), bool)
    for c, cam in enumerate(cams):
        uv, depth = crops_lib.project_points(cam, joints.reshape(-1, 3))
        full[:, c] = uv.reshape(T, J, 2)
        depth = depth.reshape(T, J)
        for t in range(T):
            in_crop[t, c] = crops_lib.to_crop(full[t, c], boxes[t, c], crop_px)
            visible[t, c] = crops_lib.inside_crop(in_crop[t, c], crop_px, depth[t])
    for name, array in (("joints_2d", full), ("joints_2d_crop", in_crop),
                        ("joints_visible", visible)):
        scratch.save_array(out_dir / f"{name}.npy", array)


def _write_frames(
    streams_in: Sequence[Iterator[np.ndarray]] | None,
    rig: cameras_lib.Camera,
    box: tuple[np.ndarray, np.ndarray],
    options: BuildOptions,
    T: int,
    hw: tuple[int, int],
    out_dir: Path,
    progress: Callable[[int], None] | None,
    cropper: _Cropper | None = None,
    known_centres_Tx3: np.ndarray | None = None,
) -> np.ndarray:
    """Writes ``volume_centre.npy`` (T, 3) and ``volume.npy`` (T, G, G, G), ``mattes.npy``
    (T, C, h, w), or ``crops.npy`` (T, C, S, S, 3) and ``crop_boxes.npy`` (T, C, 3) (with
    ``cropper``) into ``out_dir``, one chunk of frame sets at a time from the per-camera matte
    ``streams_in`` (None: the crops output with ``known_centres_Tx3``, which needs no mattes);
    returns the centres as found (T, 3), NaN rows where no performer was (the stored centre of
    such a frame is the last found). ``known_centres_Tx3``, centres found before under the same
    options (``SharedCentres``), are used in place of a search."""
    C = int(np.shape(rig.fx)[0])
    if options.output == "pvh":
        g = options.grid_size
        name, shape = "volume.npy", (T, g, g, g)
    elif options.output == "mattes":
        name, shape = "mattes.npy", (T, C, *hw)
    else:
        name, shape = "crops.npy", (T, C, options.crop_px, options.crop_px, 3)
    # Ordinary writes, not a memory map: a full disk is an OSError naming the file, not SIGBUS.
    with (
        scratch.ArrayWriter(out_dir / "volume_centre.npy", np.float32, (T, 3)) as centre_T,
        scratch.ArrayWriter(out_dir / name, np.uint8, shape) as frames_out,
        scratch.ArrayWriter(out_dir / "crop_boxes.npy", np.float32, (T, C, 3)) if cropper
        else contextlib.nullcontext() as boxes_out,
    ):
        return _write_chunks(streams_in, rig, box, options, T, hw, centre_T, frames_out, progress,
                             cropper, boxes_out, known_centres_Tx3)


def _write_chunks(
    streams_in: Sequence[Iterator[np.ndarray]] | None,
    rig: cameras_lib.Camera,
    box: tuple[np.ndarray, np.ndarray],
    options: BuildOptions,
    T: int,
    hw: tuple[int, int],
    centre_T: scratch.ArrayWriter,
    frames_out: scratch.ArrayWriter,
    progress: Callable[[int], None] | None,
    cropper: _Cropper | None = None,
    boxes_out: scratch.ArrayWriter | None = None,
    known_centres_Tx3: np.ndarray | None = None,
) -> np.ndarray:
    """``_write_frames``'s loop: the T frames' centres and volumes (or mattes, or crops and
    their boxes) appended to the writers a chunk at a time; returns the centres as found."""
    last_centre = (box[0] + box[1]) / 2
    found = np.empty((T, 3), np.float32)
    # Every chunk has the same number of frame sets (the last padded with empty mattes), so the
    # jitted PVH compiles once per sequence shape, not once more for the remainder.
    chunk_frames = min(options.chunk_frames, T)
    chunk = None if streams_in is None else np.zeros(
        (chunk_frames, len(streams_in), *hw), np.uint8)
    for start in range(0, T, chunk_frames):
        B = min(chunk_frames, T - start)
        if chunk is not None:
            chunk[B:] = 0
            for b in range(B):
                for c, stream in enumerate(streams_in):
                    chunk[b, c] = downsample_matte(next(stream), hw)
        if known_centres_Tx3 is None:
            centres = find_centres(chunk, rig, box, options)[:B]
        else:
            centres = known_centres_Tx3[start:start + B]
        found[start:start + B] = centres
        if cropper is not None:
            output = None
        elif options.output == "pvh":
            padded = np.full((chunk_frames, 3), np.nan, np.float32)
            padded[:B] = centres
            output = pvh_volumes(chunk, rig, padded, box, options)[:B]
        else:
            output = chunk[:B]
        centres = fill_missing_centres(centres, last_centre)
        last_centre = centres[-1]
        centre_T.append(centres)
        if cropper is not None:
            crops, boxes = cropper(centres)
            frames_out.append(crops)
            boxes_out.append(boxes)
        else:
            frames_out.append(output)
        if progress is not None:
            progress(B)
    return found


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
