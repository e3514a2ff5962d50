"""One Human3.6M sequence → its per-frame examples (config ``pvh``; ``crops`` in ``crops.py``).

``plan_sequence`` opens every file of a sequence (headers only) before any frame is built: the
pose stream, the four videos and the four mask files, whose frame counts differ by a few frames
in the release; they are cut to the shortest from the start (``tc.align_streams``, policy
'start': the streams start together) and the drops reported. The known corrupt S11
``Directions.54138969`` is skipped without being opened (``KNOWN_CORRUPT``).

The views are not all one size (1000×1002 and 1000×1000 on the release). The PVH samples every
view on one pixel grid, so each view's masks are cut to the common top-left frame (the smallest
height and width: the tall views lose their last 2 rows, and the intrinsics, measured from the
top-left pixel, are unchanged); the example's ``camera_image_hw`` is that common frame and
``camera_video_hw`` (C, 2) each view's own size. The performer's centre is found without ground
truth and the PVH built through the TotalCapture builder's own per-sequence functions.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from data_pipelines.human36m.options import BuildOptions
from tcjax.data.protocol import camera_arrays
from tcjax.data.protocol_h36m import CAMERA_IDS, H36M_17
from tcjax.formats import human36m as h36m
from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import volumes as volumes_lib

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class SequencePlan:
    """What one sequence's build reads, checked before any frame is.

    Attributes:
      entry: the index's entry.
      cams: the four cameras (``CAMERA_IDS`` order) at each view's own image size.
      common_hw: (height, width) of the frame every view is cut to.
      alignment: how the streams (``pose``, ``video:<id>``, ``mask:<id>``) are cut to one length.
      lengths: each stream's frame count before alignment.
    """

    entry: h36m.SequenceEntry
    cams: tuple[cameras_lib.Camera, ...]
    common_hw: tuple[int, int]
    alignment: tc.Alignment
    lengths: Mapping[str, int]

    @property
    def num_frames(self) -> int:
        return self.alignment.num_frames

    def kept_frames(self, stride: int) -> np.ndarray:
        """Indices (0-based, in the pose stream) of the frames made into examples."""
        return np.arange(0, self.num_frames, stride)


def plan_sequence(
    entry: h36m.SequenceEntry, camera_file, camera_json: dict
) -> tuple[SequencePlan | None, str | None]:
    """(plan, None), or (None, why) for a sequence the release is known to have broken.

    Raises FormatError naming the file that is missing or unreadable.
    """
    reason = entry.known_corrupt()
    if reason is not None:
        return None, reason
    root = camera_file.parent
    if entry.pose is None:
        raise tc.FormatError(h36m.pose_path(root, entry.subject, entry.stem), None,
                             "file not found (the sequence has videos or masks)")
    lengths = {"pose": h36m.read_pose_frame_count(entry.pose)}
    sizes = {}
    for cam_id in CAMERA_IDS:
        video = entry.videos.get(cam_id, h36m.video_path(root, entry.subject, entry.stem, cam_id))
        mask = entry.masks.get(cam_id, h36m.mask_path(root, entry.subject, entry.stem, cam_id))
        lengths[f"video:{cam_id}"] = tc.video_frame_count(video)  # FormatError if unopenable
        lengths[f"mask:{cam_id}"] = h36m.mask_frame_count(mask)
        sizes[cam_id] = next(h36m.iter_masks(mask, [0])).shape
    alignment = tc.align_streams(lengths, "start", label=entry.label)
    if alignment.num_frames == 0:
        raise tc.FormatError(entry.pose, None, f"no frames left after alignment {lengths}")
    cams = h36m.read_cameras(camera_file, entry.subject, sizes, data=camera_json)
    common = (min(h for h, _ in sizes.values()), min(w for _, w in sizes.values()))
    return SequencePlan(entry, tuple(cams), common, alignment, lengths), None


def common_cameras(plan: SequencePlan) -> list[cameras_lib.Camera]:
    """The cameras on the common frame (same intrinsics, the common image size)."""
    h, w = plan.common_hw
    return [dataclasses.replace(c, width=w, height=h) for c in plan.cams]


def sequence_constants(plan: SequencePlan, options: BuildOptions) -> dict[str, Any]:
    """The example keys constant over a sequence."""
    cams = [jax_free_camera(c) for c in common_cameras(plan)]
    e = plan.entry
    return {
        "subject": np.int32(e.subject), "sequence": e.stem, "action": e.action,
        "subaction": np.int32(e.subaction), "num_frames": np.int32(plan.num_frames),
        "volume_extent": np.float32(options.extent_m),
        "volume_voxel_size": np.float32(options.voxel_size_m),
        **camera_arrays(cams, range(1, len(cams) + 1)),
        "camera_video_hw": np.array([(c.height, c.width) for c in plan.cams], np.int32),
    }  # fmt: skip


def jax_free_camera(cam: cameras_lib.Camera) -> cameras_lib.Camera:
    return dataclasses.replace(cam, **{k: np.asarray(getattr(cam, k), np.float32)
                                       for k in ("fx", "fy", "cx", "cy", "dist", "R", "t")})


def working_rig(plan: SequencePlan, options: BuildOptions
                ) -> tuple[tuple[int, int], cameras_lib.Camera]:
    """The working mattes' (h, w) and the stacked cameras rescaled to them (what the PVH uses)."""
    h, w = plan.common_hw
    hw = volumes_lib.matte_size(h, w, options.matte_width)
    cams = [cameras_lib.scale_image(jax_free_camera(c), hw[1] / w, hw[0] / h)
            for c in common_cameras(plan)]
    return hw, cameras_lib.stack_cameras(cams)


def frame_mattes(plan: SequencePlan, frames: Sequence[int], hw: tuple[int, int]) -> np.ndarray:
    """(B, 4, h, w) uint8 ×255 working mattes of ``frames`` (pose-stream indices; the streams
    start together): each view's masks cut to the common frame, then area-downsampled."""
    H, W = plan.common_hw
    out = np.zeros((len(frames), len(CAMERA_IDS), *hw), np.uint8)
    for c, cam_id in enumerate(CAMERA_IDS):
        path = plan.entry.masks[cam_id]
        for b, mask in enumerate(h36m.iter_masks(path, [int(f) for f in frames])):
            out[b, c] = volumes_lib.downsample_matte(mask[:H, :W].astype(np.float32), hw)
    return out


def performer_centres(plan: SequencePlan, options: BuildOptions
                      ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """(frames (B,), centres (B, 3) m, volumes (B, G, G, G) uint8 or None) per chunk of kept
    frames; centres found without ground truth, missing ones filled with the last found."""
    hw, rig = working_rig(plan, options)
    box = volumes_lib.search_box(common_cameras(plan), options.search_y_m)
    kept = plan.kept_frames(options.stride)
    last = (box[0] + box[1]) / 2
    missing = 0
    B = min(options.chunk_frames, len(kept))
    for start in range(0, len(kept), B):
        frames = kept[start:start + B]
        chunk = np.zeros((B, len(CAMERA_IDS), *hw), np.uint8)  # padded: one compiled shape
        chunk[:len(frames)] = frame_mattes(plan, frames, hw)
        centres, volumes = volumes_lib.centres_and_volumes(
            chunk, rig, box, options, with_volumes=options.output == "pvh")
        centres = centres[:len(frames)]
        missing += int(np.isnan(centres).any(axis=1).sum())
        centres = volumes_lib.fill_missing_centres(centres, last)
        last = centres[-1]
        yield frames, centres, None if volumes is None else volumes[:len(frames)]
    volumes_lib.check_performer_found(plan.entry.label, missing, len(kept), options)


def pvh_examples(plan: SequencePlan, options: BuildOptions
                 ) -> Iterator[tuple[str, dict[str, Any]]]:
    """(key, example) of config ``pvh`` for every kept frame, in frame order; keys
    ``S<k>/<stem>/<frame:06d>``."""
    joints = h36m.read_d3_positions(plan.entry.pose)[:, list(H36M_17.source_indices)]
    shared = sequence_constants(plan, options)
    for frames, centres, volumes in performer_centres(plan, options):
        for i, t in enumerate(frames):
            example = dict(shared)
            example |= {"frame": np.int32(t), "joints": joints[t],
                        "volume_centre": centres[i], "volume": volumes[i]}
            yield f"S{plan.entry.subject}/{plan.entry.stem}/{int(t):06d}", example


def sequence_report(plan: SequencePlan | None, entry: h36m.SequenceEntry,
                    skipped: str | None, options: BuildOptions) -> dict[str, Any]:
    """What the metadata records of one sequence: its names, and what was renamed, trimmed
    (frames dropped per stream) or skipped, and why."""
    report: dict[str, Any] = {"subject": entry.subject, "sequence": entry.stem,
                              "action": entry.action, "subaction": entry.subaction}
    if entry.renamed:
        report["renamed"] = entry.renamed
    if skipped is not None:
        report["skipped"] = skipped
        return report
    assert plan is not None
    report |= {
        "stream_frames": dict(plan.lengths), "num_frames": plan.num_frames,
        "trimmed_frames": {k: v for k, v in plan.alignment.dropped.items() if v},
        "kept_frames": int(len(plan.kept_frames(options.stride))),
        "common_image_hw": list(plan.common_hw),
    }  # fmt: skip
    return report
