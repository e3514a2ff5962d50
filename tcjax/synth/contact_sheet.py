"""A contact sheet of a capture: one frame from every camera, ground-truth skeleton drawn on top.

Everything is read back from the files (calibration.cal, gt_skel_gbl_pos.txt, the mp4s) through
tcjax.formats, so the picture checks what is on disk, not what the generator meant.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import jax
import numpy as np

from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras
from tcjax.geometry.skeleton import TOTALCAPTURE_21

_project = jax.jit(cameras.project)

# BGR: the subject's left in blue, right in red, the midline in yellow.
_LEFT, _RIGHT, _MID = (255, 160, 0), (0, 0, 255), (0, 230, 255)


def _bone_colour(name: str) -> tuple[int, int, int]:
    return _LEFT if name.startswith("Left") else _RIGHT if name.startswith("Right") else _MID


def draw_skeleton(image: np.ndarray, uv_Jx2: np.ndarray, depth_J: np.ndarray) -> np.ndarray:
    """Draws the 21-joint skeleton at pixels ``uv_Jx2`` onto a copy of ``image`` (BGR uint8);
    joints behind the camera (``depth_J <= 0``) are left out."""
    if uv_Jx2.shape != (TOTALCAPTURE_21.num_joints, 2):
        raise ValueError(
            f"uv_Jx2: expected shape ({TOTALCAPTURE_21.num_joints}, 2), got {uv_Jx2.shape}"
        )
    out = image.copy()
    scale = max(1, round(image.shape[1] / 480))
    pts = [tuple(int(x) for x in np.round(p)) for p in uv_Jx2]
    for j, parent in enumerate(TOTALCAPTURE_21.parents):
        if parent >= 0 and depth_J[j] > 0 and depth_J[parent] > 0:
            colour = _bone_colour(TOTALCAPTURE_21.names[j])
            cv2.line(out, pts[parent], pts[j], colour, scale, cv2.LINE_AA)
    for j, p in enumerate(pts):
        if depth_J[j] > 0:
            cv2.circle(out, p, scale + 1, _bone_colour(TOTALCAPTURE_21.names[j]), -1, cv2.LINE_AA)
    return out


def contact_sheet(
    root: str | os.PathLike, subject: int, sequence: str, frame: int | None = None, columns: int = 4
) -> np.ndarray:
    """The tiled image (BGR uint8): frame ``frame`` (default: the middle one) of every camera of
    ``s<subject>/<sequence>``, with the ground-truth joints projected through calibration.cal."""
    index = tc.index_capture(root)
    entry = index.get(subject, sequence)
    rig = tc.read_calibration(tc.calibration_path(root))
    joints = tc.read_vicon_positions(entry.path("gt_pos")).joints_TxJx3
    f = len(joints) // 2 if frame is None else frame
    if not 0 <= f < len(joints):
        raise ValueError(f"frame: expected an index in [0, {len(joints)}), got {frame}")
    tiles = []
    for k, cam in enumerate(rig, start=1):
        image = tc.read_video(entry.video(k), f, f + 1)[0]
        uv, depth = _project(cam, joints[f])
        tile = draw_skeleton(image, np.asarray(uv), np.asarray(depth))
        cv2.putText(
            tile,
            f"cam{k}",
            (4, 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        tiles.append(tile)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    sheet = np.concatenate(rows, axis=0)
    label = f"s{subject}/{sequence.lower()} frame {f}"
    cv2.putText(
        sheet,
        label,
        (4, sheet.shape[0] - 6),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return sheet


def write_contact_sheet(
    root: str | os.PathLike,
    path: str | os.PathLike | None = None,
    subject: int | None = None,
    sequence: str | None = None,
    frame: int | None = None,
) -> Path:
    """Writes ``contact_sheet(...)`` as a PNG (default ``<root>/contact_sheet.png``) for the given
    or else the first (subject, sequence) of the capture; returns the path."""
    index = tc.index_capture(root)
    if not index.sequences:
        raise ValueError(f"root: no sequences found under {root}")
    first = index.sequences[0]
    subject = first.subject if subject is None else subject
    sequence = first.sequence if sequence is None else sequence
    sheet = contact_sheet(root, subject, sequence, frame)
    path = Path(root) / "contact_sheet.png" if path is None else Path(path)
    ok, data = cv2.imencode(".png", sheet)
    if not ok:
        raise OSError(f"{path}: OpenCV cannot encode the contact sheet")
    path.write_bytes(data.tobytes())
    return path
