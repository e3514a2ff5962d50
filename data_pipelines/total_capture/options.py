"""How frames become examples: ``BuildOptions``, the settings one tfds ``BuilderConfig`` holds.

The options are checked when they are made, so a bad value fails before any sequence is read.
"""

from __future__ import annotations

import dataclasses
import hashlib

from tcjax.data.protocol import OUTPUTS
from tcjax.formats import totalcapture as tc
from tcjax.streams import matting
from tcjax.streams.volumes import VolumeOptions

MATTE_SOURCES = ("auto", "given", "clean_plate")

CENTRE_FIELDS = ("cameras", "matte_width", "matte_source", "matting_method", "matting_width",
                 "align_policy", "chunk_frames", "search_voxel_m", "centre_threshold",
                 "search_y_m", "centre_height_m")
"""The ``BuildOptions`` fields a sequence's performer centres depend on: which frames and
cameras, how they are matted, and how the performer is searched for in the mattes (the chunk
size too: the search runs on padded chunks of that many frame sets)."""


@dataclasses.dataclass(frozen=True)
class BuildOptions(VolumeOptions):
    """How frames become examples (one ``BuilderConfig`` of the tfds builder holds one of these).

    The volume fields (``grid_size``, ``extent_m``, ``pvh_voxel_m``, ``search_voxel_m``,
    ``centre_threshold``, ``search_y_m``, ``centre_height_m``, ``matte_width``,
    ``chunk_frames``, ``max_missing_centre_fraction``) are ``tcjax.streams.volumes.VolumeOptions``'
    and mean the same in every builder; ``centre_height_m`` is 1.1 here (the 2.4 m cube stands
    10 cm below the floor and reaches 2.3 m, over a performer of 1.95 m with raised arms; the
    crops are centred at that height too), and ``matte_width`` is also the width of the
    ``mattes`` output's stored mattes.

    Attributes:
      output: 'pvh' (a PVH volume per frame), 'mattes' (the C downsampled mattes per frame) or
        'crops' (per view a square crop around the performer centre, with the ground truth's
        2-D joints: Tri-CPM's input; ``tcjax.data.protocol.example_spec``).
      cameras: the calibration's cameras (1-based numbers, as in ``camK``) the examples are made
        from, in this order; None: every camera the capture's ``calibration.cal`` has. A subset
        is a view protocol (Remelli et al. 2020's cameras 1, 3, 5, 7): the PVH, the mattes and
        the example's camera arrays hold those cameras only.
      matte_source: 'given' (the dataset's mattes, error if absent), 'clean_plate' (background
        subtraction against each camera's clean plate), or 'auto' (given where a sequence has them
        for every camera, else clean plates).
      matting_method: the ``tcjax.streams.matting`` method for background subtraction.
      matting_width: width in pixels at which background subtraction runs: each frame and
        its clean plate are area-downsampled to it first (never upsampled), and the matte is
        then downsampled to ``matte_width`` as always. None (the default): the video's own
        width. Matting costs per pixel, and at 1920×1080 it is nearly all of a build
        (``benchmarks.dataset_1080p`` measures it), but matting small frames loses thin limbs
        (the morphology's radii are in pixels, and a mixed pixel at an edge is matted once
        rather than averaged from matted ones): measure before lowering it. At least
        ``matte_width``.
      align_policy: ``tcjax.formats.totalcapture.align_streams`` policy, 'start' or 'end'.
      crop_m: the crops' side, metres at the depth of the performer centre (found from the
        mattes, no ground truth, at ``centre_height_m``; 2.4: ``extent_m``'s cube, whose face
        it is).
      crop_px: the crops' side in pixels after resizing (64: small enough to train a CPM on a
        CPU; Wei et al.'s CPM reads 368).
    """

    output: str = "pvh"
    cameras: tuple[int, ...] | None = None
    matte_source: str = "auto"
    matting_method: str = "colour_distance"
    matting_width: int | None = None
    align_policy: str = "start"
    crop_m: float = 2.4
    crop_px: int = 64

    def __post_init__(self) -> None:
        super().__post_init__()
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
        if not self.crop_m > 0:
            raise ValueError(f"crop_m: expected a positive side in metres, got {self.crop_m}")
        if self.crop_px < 1:
            raise ValueError(f"crop_px: expected a positive integer, got {self.crop_px}")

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
