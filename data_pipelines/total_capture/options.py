"""How frames become examples: ``BuildOptions``, the settings one tfds ``BuilderConfig`` holds.

The options are checked when they are made, so a bad value fails before any sequence is read.
"""

from __future__ import annotations

import dataclasses
import hashlib

from tcjax.data.protocol import OUTPUTS
from tcjax.streams.capture import CaptureOptions

CENTRE_FIELDS = ("cameras", "matte_width", "matte_source", "matting_method", "matting_width",
                 "align_policy", "chunk_frames", "search_voxel_m", "centre_threshold",
                 "search_y_m", "centre_height_m")
"""The ``BuildOptions`` fields a sequence's performer centres depend on: which frames and
cameras, how they are matted, and how the performer is searched for in the mattes (the chunk
size too: the search runs on padded chunks of that many frame sets)."""


@dataclasses.dataclass(frozen=True)
class BuildOptions(CaptureOptions):
    """How frames become examples (one ``BuilderConfig`` of the tfds builder holds one of these).

    The volume fields (``grid_size``, ``extent_m``, ``pvh_voxel_m``, ``search_voxel_m``,
    ``centre_threshold``, ``search_y_m``, ``centre_height_m``, ``matte_width``,
    ``chunk_frames``, ``max_missing_centre_fraction``) are ``tcjax.streams.volumes.VolumeOptions``'
    and mean the same in every builder; the fields of how a sequence is read and matted
    (``cameras``, ``matte_source``, ``matting_method``, ``matting_width``, ``align_policy``) are
    ``tcjax.streams.capture.CaptureOptions``', which the viewer reads a sequence under too.
    ``centre_height_m`` is 1.1 here (the 2.4 m cube stands 10 cm below the floor and reaches
    2.3 m, over a performer of 1.95 m with raised arms; the crops are centred at that height
    too), and ``matte_width`` is also the width of the ``mattes`` output's stored mattes.

    Attributes:
      output: 'pvh' (a PVH volume per frame), 'mattes' (the C downsampled mattes per frame) or
        'crops' (per view a square crop around the performer centre, with the ground truth's
        2-D joints: Tri-CPM's input; ``tcjax.data.protocol.example_spec``).
      cameras: (``CaptureOptions``) the cameras the examples are made from; with a subset, the
        PVH, the mattes and the example's camera arrays hold those cameras only.
      crop_m: the crops' side, metres at the depth of the performer centre (found from the
        mattes, no ground truth, at ``centre_height_m``; 2.4: ``extent_m``'s cube, whose face
        it is).
      crop_px: the crops' side in pixels after resizing (64: small enough to train a CPM on a
        CPU; Wei et al.'s CPM reads 368).
    """

    output: str = "pvh"
    crop_m: float = 2.4
    crop_px: int = 64

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.output not in OUTPUTS:
            raise ValueError(f"output: expected one of {OUTPUTS}, got {self.output!r}")
        if not self.crop_m > 0:
            raise ValueError(f"crop_m: expected a positive side in metres, got {self.crop_m}")
        if self.crop_px < 1:
            raise ValueError(f"crop_px: expected a positive integer, got {self.crop_px}")

    def centre_digest(self) -> str:
        """A digest of the fields the performer centres depend on (:data:`CENTRE_FIELDS`):
        configs with equal digests find the same centres in the same capture, whatever they
        make of them (``sequence.SharedCentres``)."""
        fields = {name: getattr(self, name) for name in CENTRE_FIELDS}
        return hashlib.sha256(repr(sorted(fields.items())).encode()).hexdigest()[:16]
