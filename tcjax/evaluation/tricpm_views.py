"""Tri-CPM's per-view detections of an evaluation split, as training leaves them for the pictures.

``<workdir>/predictions/<split>.tri_cpm_views.npz`` (docs/conventions.md, "Training outputs")
holds, for each of the split's F frames that the crops dataset has, the CPM's detections in
each of the C views and their triangulation with the sigmoid rejection, as they made the
``tri_cpm`` stream:

  subject, sequence, frame  (F,)          which frame (int, str, int)
  row                       (F,) int64    its row in ``predictions/<split>.npz``
  detections                (F, C, J, 3)  u, v full-image pixels (pixel centres at integers),
                                          confidence
  inliers                   (F, J, C)     bool: the views each joint was triangulated from
  reprojection_px           (F, J, C)     each view's re-projection error at the joint, pixels
  weights                   (F, J, C)     confidence · E(reprojection_px), in [0, 1]
  camera_numbers            (C,) int32    the views' cameras (1-based ``camK``)
  a, b                      ()            the sigmoid E = 1 / (1 + exp(a·x + b))
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import numpy as np

SUFFIX = ".tri_cpm_views.npz"

_KEYS = ("subject", "sequence", "frame", "row", "detections", "inliers", "reprojection_px",
         "weights", "camera_numbers", "a", "b")


def views_path(workdir: str | Path, split: str) -> Path:
    """``<workdir>/predictions/<split>.tri_cpm_views.npz``."""
    return Path(workdir) / "predictions" / f"{split}{SUFFIX}"


@dataclasses.dataclass(frozen=True)
class Views:
    """One split's Tri-CPM views (module docstring); ``sequence_F`` lower case."""

    subject_F: np.ndarray
    sequence_F: np.ndarray
    frame_F: np.ndarray
    row_F: np.ndarray
    detections_FxCxJx3: np.ndarray
    inliers_FxJxC: np.ndarray
    reprojection_px_FxJxC: np.ndarray
    weights_FxJxC: np.ndarray
    camera_numbers: tuple[int, ...]
    a: float
    b: float

    def __len__(self) -> int:
        return len(self.frame_F)

    def rows_of(self, subject: int, sequence: str, frames: np.ndarray) -> np.ndarray:
        """``(K,)`` int64: the rows holding the ``frames`` of take ``subject`` ``sequence`` that
        the file has, in the order of ``frames``."""
        index = {(int(s), str(q), int(f)): i for i, (s, q, f) in enumerate(zip(
            self.subject_F, self.sequence_F, self.frame_F, strict=True))}
        keys = [(int(subject), str(sequence).lower(), int(f)) for f in frames]
        return np.array([index[k] for k in keys if k in index], np.int64)


def read_views(path: str | Path) -> Views:
    """The views file at ``path``; ValueError naming it and the array when one is missing or
    has another shape than the module docstring's."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable .npz ({e})") from e
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing array(s) {missing}; has {sorted(arrays)}")
    detections = arrays["detections"]
    if detections.ndim != 4 or detections.shape[3] != 3:
        raise ValueError(f"{path}: detections: expected shape (F, C, J, 3), got "
                         f"{detections.shape}")
    F, C, J, _ = detections.shape
    expected = {"subject": (F,), "sequence": (F,), "frame": (F,), "row": (F,),
                "inliers": (F, J, C), "reprojection_px": (F, J, C), "weights": (F, J, C),
                "camera_numbers": (C,), "a": (), "b": ()}
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise ValueError(f"{path}: {key}: expected shape {shape} (detections are "
                             f"{detections.shape}), got {arrays[key].shape}")
    return Views(
        subject_F=arrays["subject"].astype(np.int64),
        sequence_F=np.char.lower(arrays["sequence"].astype(str)),
        frame_F=arrays["frame"].astype(np.int64),
        row_F=arrays["row"].astype(np.int64),
        detections_FxCxJx3=detections,
        inliers_FxJxC=arrays["inliers"].astype(bool),
        reprojection_px_FxJxC=arrays["reprojection_px"],
        weights_FxJxC=arrays["weights"],
        camera_numbers=tuple(int(k) for k in arrays["camera_numbers"]),
        a=float(arrays["a"]),
        b=float(arrays["b"]),
    )
