"""``BuildOptions`` of the human36m builder: the settings one tfds ``BuilderConfig`` holds.

The volume fields are ``tcjax.streams.volumes.VolumeOptions``', so they mean the same as in the
total_capture builder, and the same library steps (``search_box``, ``centres_and_volumes``,
``check_performer_found``) read them.
"""

from __future__ import annotations

import dataclasses

from tcjax.data.protocol_h36m import CONFIGS
from tcjax.streams.volumes import VolumeOptions


@dataclasses.dataclass(frozen=True)
class BuildOptions(VolumeOptions):
    """How a sequence's frames become examples.

    The volume fields keep ``VolumeOptions``' defaults (2.4 m cube, 30³, 2 cm fine voxels, masks
    downsampled to at most 240 pixels wide) except ``centre_height_m``, which is None here: the
    masks' centroid's own height, as the published Human3.6M results were measured (the
    total_capture builder fixes the height at 1.1 m above its calibrated floor).

    Attributes:
      output: 'pvh' (a PVH volume per kept frame) or 'crops' (per-view person crops).
      stride: keep every ``stride``-th frame of the 50 Hz pose stream (5: 10 Hz, the usual).
      crop_m: side of a crop, metres at the performer's depth (2.2: a standing adult with
        raised arms); crop_px: side of a stored crop, pixels.
    """

    centre_height_m: float | None = None
    output: str = "pvh"
    stride: int = 5
    crop_m: float = 2.2
    crop_px: int = 64

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.output not in CONFIGS:
            raise ValueError(f"output: expected one of {CONFIGS}, got {self.output!r}")
        for name in ("stride", "crop_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if self.crop_m <= 0:
            raise ValueError(f"crop_m: expected a positive side in metres, got {self.crop_m}")
