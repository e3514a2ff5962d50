"""How frames become examples: ``BuildOptions``, the settings one tfds ``BuilderConfig`` holds.

The options are checked when they are made, so a bad value fails before any sequence is read.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from tcjax.data.protocol import OUTPUTS
from tcjax.formats import totalcapture as tc
from tcjax.streams import matting

MATTE_SOURCES = ("auto", "given", "clean_plate")

CENTRE_FIELDS = ("cameras", "matte_width", "matte_source", "matting_method", "matting_width",
                 "align_policy", "chunk_frames", "search_voxel_m", "centre_threshold",
                 "search_y_m", "centre_height_m")
"""The ``BuildOptions`` fields a sequence's performer centres depend on: which frames and
cameras, how they are matted, and how the performer is searched for in the mattes (the chunk
size too: the search runs on padded chunks of that many frame sets)."""


@dataclasses.dataclass(frozen=True)
class BuildOptions:
    """How frames become examples (one ``BuilderConfig`` of the tfds builder holds one of these).

    Attributes:
      output: 'pvh' (a PVH volume per frame), 'mattes' (the C downsampled mattes per frame) or
        'crops' (per view a square crop around the performer centre, with the ground truth's
        2-D joints: Tri-CPM's input; ``tcjax.data.protocol.example_spec``).
      cameras: the calibration's cameras (1-based numbers, as in ``camK``) the examples are made
        from, in this order; None: every camera the capture's ``calibration.cal`` has. A subset
        is a view protocol (Remelli et al. 2020's cameras 1, 3, 5, 7): the PVH, the mattes and
        the example's camera arrays hold those cameras only.
      grid_size: voxels along each edge of the stored volume (the network's input, 30 in the paper).
      extent_m: edge of the cubic volume around the performer, metres (2.4: a performer of 1.9 m
        with raised arms fits around a centre at hip height).
      pvh_voxel_m: voxel size of the fine PVH before the Gaussian downsampling to ``grid_size``.
        The paper's ≈1 cm samples full-HD mattes; 2 cm matches 240-pixel mattes (a 2 cm voxel at
        5 m is about half a pixel) and is 4 fine voxels per stored one at the defaults.
      search_voxel_m: voxel size of the coarse PVH that finds the performer (no ground truth).
      centre_threshold: coarse occupancy a voxel needs to count towards the performer's centre.
        Soft mattes multiply over 8 views, so a body a few pixels wide (small images) reaches
        only a few tenths; the centroid is occupancy-weighted, so faint voxels weigh little.
      search_y_m: heights (world +y, metres; the floor is y = 0) searched for the performer; the
        horizontal search area is derived from the camera ring (``sequence.search_box``).
      centre_height_m: the height of every volume centre (and crop centre) above the floor,
        metres; horizontally the centre is the mattes' centroid. 1.1: the 2.4 m cube stands
        10 cm below the floor and reaches 2.3 m, over a performer of 1.95 m with raised arms.
        A studio's floor is calibrated, so this height has no error, where the centroid's
        height depends on the body and its mattes: a performer whose legs the mattes lose
        gets a centroid 12-20 cm higher on the skeleton than the others' (docs/totalcapture.md).
        None: the centroid's own height (builds before version 1.2.0).
      matte_width: width in pixels of the working mattes (the height keeps the aspect ratio); the
        PVH samples them and the ``mattes`` output stores them. Never upsampled: images narrower
        than this keep their size. None: the images' own size (the paper's full-resolution
        mattes).
      matte_source: 'given' (the dataset's mattes, error if absent), 'clean_plate' (background
        subtraction against each camera's clean plate), or 'auto' (given where a sequence has them
        for every camera, else clean plates).
      matting_method: the ``tcjax.streams.matting`` method for background subtraction.
      matting_width: width in pixels at which background subtraction runs: each frame and
        its clean plate are area-downsampled to it first (never upsampled), and the matte is
        then downsampled to ``matte_width`` as always. None (the default, and every dataset
        built before this option): the video's own width. Matting costs per pixel, and at
        1920×1080 it is nearly all of a build (``benchmarks.dataset_1080p``), but matting small
        frames loses thin limbs (the morphology's radii are in pixels, and a mixed pixel at an
        edge is matted once rather than averaged from matted ones): measure before lowering it.
        At least ``matte_width``.
      align_policy: ``tcjax.formats.totalcapture.align_streams`` policy, 'start' or 'end'.
      chunk_frames: frame sets per PVH batch (bounds memory: mattes of one chunk, never a video).
      crop_m: the crops' side, metres at the depth of the performer centre (found from the
        mattes, no ground truth, at ``centre_height_m``; 2.4: ``extent_m``'s cube, whose face
        it is).
      crop_px: the crops' side in pixels after resizing (64: small enough to train a CPM on a
        CPU; Wei et al.'s CPM reads 368).
      max_missing_centre_fraction: fraction of a sequence's frames that may show no performer
        (their volume is centred on the last centre found) before the build warns with the
        count; a sequence with no performer in any frame is an error whatever this says. 0.2:
        a performer briefly leaving the capture area is normal, a fifth of a take is not.
    """

    output: str = "pvh"
    cameras: tuple[int, ...] | None = None
    grid_size: int = 30
    extent_m: float = 2.4
    pvh_voxel_m: float = 0.02
    search_voxel_m: float = 0.1
    centre_threshold: float = 0.1
    search_y_m: tuple[float, float] = (-0.1, 2.5)
    centre_height_m: float | None = 1.1
    matte_width: int | None = 240
    matte_source: str = "auto"
    matting_method: str = "colour_distance"
    matting_width: int | None = None
    align_policy: str = "start"
    chunk_frames: int = 16
    max_missing_centre_fraction: float = 0.2
    crop_m: float = 2.4
    crop_px: int = 64

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output: expected one of {OUTPUTS}, got {self.output!r}")
        if self.matte_source not in MATTE_SOURCES:
            raise ValueError(
                f"matte_source: expected one of {MATTE_SOURCES}, got {self.matte_source!r}"
            )
        if self.matting_method not in matting.METHODS:
            raise ValueError(
                f"matting_method: expected one of {tuple(matting.METHODS)}, "
                f"got {self.matting_method!r}"
            )
        if self.matting_width is not None and (
                self.matting_width < 1
                or (self.matte_width is not None and self.matting_width < self.matte_width)):
            raise ValueError(f"matting_width: expected None or a width of at least matte_width="
                             f"{self.matte_width}, got {self.matting_width}")
        if self.align_policy not in tc.ALIGN_POLICIES:
            raise ValueError(
                f"align_policy: expected one of {tc.ALIGN_POLICIES}, got {self.align_policy!r}"
            )
        if self.cameras is not None:
            numbers = tuple(self.cameras)
            if (not numbers or len(set(numbers)) != len(numbers)
                    or not all(isinstance(k, int) and k >= 1 for k in numbers)):
                raise ValueError(
                    f"cameras: expected distinct camera numbers >= 1 (camK's K) or None, "
                    f"got {self.cameras!r}"
                )
            object.__setattr__(self, "cameras", numbers)
        if self.centre_height_m is not None and not np.isfinite(self.centre_height_m):
            raise ValueError(f"centre_height_m: expected None or a height in metres, "
                             f"got {self.centre_height_m}")
        if not self.crop_m > 0:
            raise ValueError(f"crop_m: expected a positive side in metres, got {self.crop_m}")
        for name in ("grid_size", "matte_width", "chunk_frames", "crop_px"):
            if (name != "matte_width" or self.matte_width is not None) and getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not 0 < self.centre_threshold < 1:
            raise ValueError(
                f"centre_threshold: expected an occupancy in (0, 1), got {self.centre_threshold}"
            )
        if not 0 < self.search_voxel_m or not self.search_y_m[0] < self.search_y_m[1]:
            raise ValueError(
                f"search_voxel_m, search_y_m: expected a positive size and lo < hi, got "
                f"{self.search_voxel_m}, {self.search_y_m}"
            )
        if not 0 <= self.max_missing_centre_fraction <= 1:
            raise ValueError(
                "max_missing_centre_fraction: expected a fraction in [0, 1], got "
                f"{self.max_missing_centre_fraction}"
            )
        if not 0 < self.pvh_voxel_m <= self.extent_m:
            raise ValueError(
                f"pvh_voxel_m: expected 0 < pvh_voxel_m <= extent_m={self.extent_m}, "
                f"got {self.pvh_voxel_m}"
            )

    def camera_numbers(self, num_calibrated: int) -> tuple[int, ...]:
        """The cameras (1-based) of a capture whose calibration has ``num_calibrated``; ValueError
        naming the first of ``cameras`` the calibration lacks."""
        numbers = tuple(range(1, num_calibrated + 1)) if self.cameras is None else self.cameras
        beyond = [k for k in numbers if k > num_calibrated]
        if beyond:
            raise ValueError(
                f"cameras: camera {beyond[0]} was asked for, the calibration has "
                f"{num_calibrated} (cameras 1..{num_calibrated})"
            )
        return numbers

    def centre_digest(self) -> str:
        """A digest of the fields the performer centres depend on (:data:`CENTRE_FIELDS`):
        configs with equal digests find the same centres in the same capture, whatever they
        make of them (``sequence.SharedCentres``)."""
        fields = {name: getattr(self, name) for name in CENTRE_FIELDS}
        return hashlib.sha256(repr(sorted(fields.items())).encode()).hexdigest()[:16]

    @property
    def voxel_size_m(self) -> float:
        """Edge of one stored voxel, metres: ``extent_m / grid_size``."""
        return self.extent_m / self.grid_size
