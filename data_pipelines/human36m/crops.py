"""Config ``crops``: per kept frame and view, a square crop around the performer.

The crop's centre is the performer's centre found from the masks (no ground truth:
``sequence.performer_centres``, as the PVH's), projected into each view; its side is
``BuildOptions.crop_m`` metres at that depth, resized to ``crop_px`` (``tcjax.streams.crops``).
Joints are projected through each view's own camera (its full video frame, distortion included).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from data_pipelines.human36m import sequence
from data_pipelines.human36m.options import BuildOptions
from tcjax.data.protocol_h36m import CAMERA_IDS, H36M_17
from tcjax.formats import human36m as h36m
from tcjax.formats import totalcapture as tc
from tcjax.streams import crops


def _kept_video_frames(path, kept: np.ndarray) -> Iterator[np.ndarray]:
    """The frames of ``kept`` (increasing indices) of one video, decoded in order."""
    wanted = iter(int(k) for k in kept)
    want = next(wanted, None)
    for i, frame in enumerate(tc.iter_video_frames(path, 0, int(kept[-1]) + 1)):
        if i == want:
            yield frame
            want = next(wanted, None)


def view_crop(cam, frame: np.ndarray, centre_3: np.ndarray, joints_Jx3: np.ndarray,
              options: BuildOptions) -> dict[str, np.ndarray]:
    """One view's crop, box, joints in the image and in the crop, and their visibility."""
    box = crops.crop_box(cam, centre_3, options.crop_m)
    uv, depth = crops.project_points(cam, joints_Jx3)
    uv_crop = crops.to_crop(uv, box, options.crop_px)
    return {"crops": crops.crop_image(frame, box, options.crop_px), "crop_boxes": box,
            "joints_2d": uv.astype(np.float32), "joints_2d_crop": uv_crop,
            "joints_visible": crops.inside_crop(uv_crop, options.crop_px, depth)}


def crop_examples(plan: sequence.SequencePlan, options: BuildOptions
                  ) -> Iterator[tuple[str, dict[str, Any]]]:
    """(key, example) of config ``crops`` for every kept frame, in frame order."""
    joints = h36m.read_d3_positions(plan.entry.pose)[:, list(H36M_17.source_indices)]
    shared = sequence.sequence_constants(plan, options)
    kept = plan.kept_frames(options.stride)
    videos = [_kept_video_frames(plan.entry.videos[c], kept) for c in CAMERA_IDS]
    cams = [sequence.jax_free_camera(c) for c in plan.cams]
    for frames, centres, _ in sequence.performer_centres(plan, options):
        for i, t in enumerate(frames):
            views = [view_crop(cam, next(video), centres[i], joints[t], options)
                     for cam, video in zip(cams, videos, strict=True)]
            example = dict(shared)
            example |= {"frame": np.int32(t), "joints": joints[t], "volume_centre": centres[i]}
            example |= {k: np.stack([v[k] for v in views]) for k in views[0]}
            yield f"S{plan.entry.subject}/{plan.entry.stem}/{int(t):06d}", example
