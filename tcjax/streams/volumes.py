"""From soft mattes to the stored volumes: working mattes, the performer's centre, the 30³ PVH.

The steps every builder takes between its mattes and its examples, whatever its dataset's
files: the mattes are area-downsampled to a working size (:func:`matte_size`,
:func:`downsample_matte`) and the cameras rescaled to match (:func:`working_cameras`); the
performer is found without ground truth in a coarse PVH over the box the cameras look at
(:func:`search_box`, :func:`find_centres`); the stored volume is the fine PVH around that
centre, Gaussian-downsampled to ``grid_size``³ (:func:`pvh_volumes`, ``tcjax.streams.pvh``).
A frame that shows no performer gets the last centre found (:func:`fill_missing_centres`); a
sequence that shows none at all is refused (:func:`check_performer_found`).

:class:`VolumeOptions` holds the settings of these steps; each builder's ``BuildOptions``
extends it with its own (``data_pipelines/*/options.py``), so a field means the same in every
builder. World coordinates are metres with +y up and the floor at y = 0 (docs/conventions.md).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import cv2
import numpy as np

from tcjax.geometry import cameras as cameras_lib
from tcjax.streams import pvh

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class VolumeOptions:
    """How a frame set's mattes become a performer centre and a stored PVH volume.

    Attributes:
      grid_size: voxels along each edge of the stored volume (the network's input, 30 in the
        paper).
      extent_m: edge of the cubic volume around the performer, metres (2.4: a performer of 1.9 m
        with raised arms fits around a centre at hip height).
      pvh_voxel_m: voxel size of the fine PVH before the Gaussian downsampling to
        ``grid_size``. The paper's ≈1 cm samples full-HD mattes; 2 cm matches 240-pixel mattes (a
        2 cm voxel at 5 m is about half a pixel) and is 4 fine voxels per stored one.
      search_voxel_m: voxel size of the coarse PVH that finds the performer (no ground truth).
      centre_threshold: coarse occupancy a voxel needs to count towards the performer's centre.
        Soft mattes multiply over the views, so a body a few pixels wide (small images) reaches
        only a few tenths; the centroid is occupancy-weighted, so faint voxels weigh little.
      search_y_m: heights (world +y, metres; the floor is y = 0) searched for the performer; the
        horizontal search area is derived from the cameras (:func:`search_box`).
      centre_height_m: the height of every volume centre above the floor, metres; horizontally
        the centre is the mattes' centroid. A studio's floor is calibrated, so a fixed height
        has no error, where the centroid's height depends on the body and its mattes (a
        performer whose legs the mattes lose gets a higher centroid). None: the centroid's own
        height.
      matte_width: width in pixels of the working mattes (the height keeps the aspect ratio);
        the PVH samples them. Never upsampled: narrower images keep their size. None: the
        images' own size (the paper's full-resolution mattes).
      chunk_frames: frame sets per PVH batch (bounds memory: the mattes of one chunk, never a
        whole sequence).
      max_missing_centre_fraction: fraction of a sequence's frames that may show no performer
        (their volume is centred on the last centre found) before the build warns with the
        count; a sequence with no performer in any frame is an error whatever this says. 0.2: a
        performer briefly leaving the capture area is normal, a fifth of a take is not.
    """

    grid_size: int = 30
    extent_m: float = 2.4
    pvh_voxel_m: float = 0.02
    search_voxel_m: float = 0.1
    centre_threshold: float = 0.1
    search_y_m: tuple[float, float] = (-0.1, 2.5)
    centre_height_m: float | None = 1.1
    matte_width: int | None = 240
    chunk_frames: int = 16
    max_missing_centre_fraction: float = 0.2

    def __post_init__(self) -> None:
        for name in ("grid_size", "chunk_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if self.matte_width is not None and self.matte_width < 1:
            raise ValueError(f"matte_width: expected a positive integer, got {self.matte_width}")
        if not 0 < self.pvh_voxel_m <= self.extent_m:
            raise ValueError(
                f"pvh_voxel_m: expected 0 < pvh_voxel_m <= extent_m={self.extent_m}, "
                f"got {self.pvh_voxel_m}"
            )
        if not 0 < self.centre_threshold < 1:
            raise ValueError(
                f"centre_threshold: expected an occupancy in (0, 1), got {self.centre_threshold}"
            )
        if not 0 < self.search_voxel_m or not self.search_y_m[0] < self.search_y_m[1]:
            raise ValueError(
                f"search_voxel_m, search_y_m: expected a positive size and lo < hi, got "
                f"{self.search_voxel_m}, {self.search_y_m}"
            )
        if self.centre_height_m is not None and not np.isfinite(self.centre_height_m):
            raise ValueError(f"centre_height_m: expected None or a height in metres, "
                             f"got {self.centre_height_m}")
        if not 0 <= self.max_missing_centre_fraction <= 1:
            raise ValueError(
                "max_missing_centre_fraction: expected a fraction in [0, 1], got "
                f"{self.max_missing_centre_fraction}"
            )

    @property
    def voxel_size_m(self) -> float:
        """Edge of one stored voxel, metres: ``extent_m / grid_size``."""
        return self.extent_m / self.grid_size


# ----------------------------------------------------------------------------- working mattes


def matte_size(height: int, width: int, matte_width: int | None) -> tuple[int, int]:
    """(h, w) of the working mattes for ``height × width`` images: width ``min(width,
    matte_width)`` (``width`` itself for None), the height keeping the aspect ratio (at least 1
    pixel)."""
    w = int(width) if matte_width is None else min(int(width), int(matte_width))
    h = max(1, int(round(height * w / width)))
    return h, w


def downsample_matte(matte_HxW: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """A soft matte (H, W) float in [0, 1] → (h, w) uint8 ×255, area-averaged (each small pixel is
    the mean occupancy of the pixels it covers, which is what the PVH samples)."""
    h, w = hw
    matte = np.asarray(matte_HxW, np.float32)
    if matte.ndim != 2:
        raise ValueError(f"matte_HxW: expected a 2-D array, got shape {matte.shape}")
    if matte.shape != (h, w):
        matte = cv2.resize(matte, (w, h), interpolation=cv2.INTER_AREA)
    return np.round(np.clip(matte, 0.0, 1.0) * 255.0).astype(np.uint8)


def working_cameras(
    cams: Sequence[cameras_lib.Camera], matte_width: int | None
) -> tuple[tuple[int, int], list[cameras_lib.Camera]]:
    """The working mattes' (h, w) for ``matte_width`` (:func:`matte_size` of the first camera's
    image) and ``cams`` rescaled to them: the cameras the PVH projects through."""
    H, W = int(cams[0].height), int(cams[0].width)
    hw = matte_size(H, W, matte_width)
    return hw, [cameras_lib.scale_image(c, hw[1] / W, hw[0] / H) for c in cams]


# ----------------------------------------------------------------------------- the performer


def search_box(
    cams: Sequence[cameras_lib.Camera], y_range_m: tuple[float, float], shrink: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) metres of the box where the performer is looked for; vertically
    ``y_range_m`` (the Vicon world has +y up and the floor at y = 0).

    Horizontally it is centred where the cameras look: the point nearest, in least squares, to
    every optical axis seen from above (the capture area, whether the cameras surround it or
    stand on one side of it), and reaches ``shrink`` of the median camera distance from it (the
    middle half of a ring of cameras). Cameras whose axes are near parallel have no such point:
    then the box is the middle ``shrink`` of the box spanned by the camera centres.
    """
    centres = np.stack([np.asarray(cameras_lib.camera_centre(c), np.float64) for c in cams])
    axes = np.stack([np.asarray(c.R, np.float64)[2] for c in cams])  # optical axis, world
    ground, look = centres[:, [0, 2]], axes[:, [0, 2]]
    norms = np.linalg.norm(look, axis=1)
    tilted = norms > 1e-6  # a camera looking straight down has no horizontal axis
    look = look[tilted] / norms[tilted, None]
    normal = np.eye(2)[None] - look[:, :, None] * look[:, None, :]  # projects off each axis
    A = normal.sum(0)
    if len(look) >= 2 and np.linalg.eigvalsh(A)[0] > 0.1 * len(look):
        middle = np.linalg.solve(A, np.einsum("cij,cj->i", normal, ground[tilted]))
        reach = shrink * np.median(np.linalg.norm(ground - middle, axis=1))
        mid = np.array([middle[0], 0.0, middle[1]])
        half = np.array([reach, 0.0, reach])
    else:
        mid = (centres.max(0) + centres.min(0)) / 2
        half = shrink * (centres.max(0) - centres.min(0)) / 2
    lo = np.array([mid[0] - half[0], y_range_m[0], mid[2] - half[2]], np.float32)
    hi = np.array([mid[0] + half[0], y_range_m[1], mid[2] + half[2]], np.float32)
    return lo, hi


def find_centres(
    mattes_BxCxhxw: np.ndarray,
    rig: cameras_lib.Camera,
    box: tuple[np.ndarray, np.ndarray],
    options: VolumeOptions,
) -> np.ndarray:
    """Performer centres (B, 3) float32 m, NaN where no performer is seen: horizontally the
    mattes' centroid, at ``options.centre_height_m`` above the floor unless that is None."""
    centres = np.array(
        pvh.find_performer_centre(
            mattes_BxCxhxw,
            rig,
            box[0],
            box[1],
            voxel_size=options.search_voxel_m,
            pool=1,  # the mattes are already area-downsampled to the working size
            threshold=options.centre_threshold,
        ),
        np.float32,
    )
    if options.centre_height_m is not None:  # NaN rows (no performer) stay NaN
        centres[:, 1] = np.where(np.isnan(centres[:, 1]), np.nan, options.centre_height_m)
    return centres


def pvh_volumes(
    mattes_BxCxhxw: np.ndarray,
    rig: cameras_lib.Camera,
    centres_Bx3: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    options: VolumeOptions,
) -> np.ndarray:
    """PVH volumes (B, G, G, G) uint8 ×255 around ``centres_Bx3`` (``find_centres``'s, NaN rows
    included: those frames get a volume at the box centre, empty wherever a view sees it)."""
    at = np.where(np.isnan(centres_Bx3), (box[0] + box[1]) / 2, centres_Bx3).astype(np.float32)
    volumes = pvh.pvh_volume(
        mattes_BxCxhxw, rig, at, options.extent_m, options.pvh_voxel_m, options.grid_size
    )
    return np.round(np.clip(np.asarray(volumes), 0.0, 1.0) * 255.0).astype(np.uint8)


def centres_and_volumes(
    mattes_BxCxhxw: np.ndarray,
    rig: cameras_lib.Camera,
    box: tuple[np.ndarray, np.ndarray],
    options: VolumeOptions,
    with_volumes: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`find_centres` and, ``with_volumes``, :func:`pvh_volumes` around them (else None:
    a builder whose examples hold no volume, e.g. crops, needs the centres only)."""
    centres = find_centres(mattes_BxCxhxw, rig, box, options)
    if not with_volumes:
        return centres, None
    return centres, pvh_volumes(mattes_BxCxhxw, rig, centres, box, options)


def check_performer_found(
    label: str, missing: int, num_frames: int, options: VolumeOptions
) -> None:
    """ValueError naming the sequence ``label`` when none of its ``num_frames`` frames showed a
    performer (``missing`` of them did not: every centre would be a guess); a warning with the
    count when more than ``options.max_missing_centre_fraction`` of them did not."""
    if missing >= num_frames:
        raise ValueError(
            f"{label}: no performer found in any of its {num_frames} frames (no voxel of the "
            f"search box {options.search_y_m} m high reaches centre_threshold="
            f"{options.centre_threshold} in the mattes); check the clean plates or the "
            "sequence's mattes, the calibration, or search_y_m/centre_threshold"
        )
    if missing > options.max_missing_centre_fraction * num_frames:
        logger.warning(
            "%s: NO PERFORMER FOUND in %d of %d frames (%.0f%%, above "
            "max_missing_centre_fraction=%g); their volumes are centred on the last centre "
            "found: check the mattes of this sequence",
            label, missing, num_frames, 100 * missing / num_frames,
            options.max_missing_centre_fraction,
        )  # fmt: skip


def fill_missing_centres(centres_Tx3: np.ndarray, previous_3: np.ndarray) -> np.ndarray:
    """NaN rows (no performer found) take the last found centre, starting from ``previous_3``."""
    out = np.array(centres_Tx3, np.float32)
    last = np.asarray(previous_3, np.float32)
    for t in range(len(out)):
        if np.isnan(out[t]).any():
            out[t] = last
        else:
            last = out[t]
    return out
