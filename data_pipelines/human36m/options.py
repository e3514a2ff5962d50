"""``BuildOptions`` of the human36m builder: the settings one tfds ``BuilderConfig`` holds.

Field names shared with ``data_pipelines.total_capture.options.BuildOptions`` mean the same, so
that builder's per-sequence functions (``search_box``, ``centres_and_volumes``,
``check_performer_found``), imported and not copied, read them from these options too.
"""

from __future__ import annotations

import dataclasses

from tcjax.data.protocol_h36m import CONFIGS


@dataclasses.dataclass(frozen=True)
class BuildOptions:
    """How a sequence's frames become examples.

    Attributes:
      output: 'pvh' (a PVH volume per kept frame) or 'crops' (per-view person crops).
      stride: keep every ``stride``-th frame of the 50 Hz pose stream (5: 10 Hz, the usual).
      grid_size, extent_m, pvh_voxel_m, search_voxel_m, centre_threshold, search_y_m,
        matte_width, chunk_frames, max_missing_centre_fraction: as total_capture's (2.4 m cube,
        30³, 2 cm fine voxels, masks downsampled to at most 240 pixels wide).
      crop_m: side of a crop, metres at the performer's depth (2.2: a standing adult with
        raised arms); crop_px: side of a stored crop, pixels.
      centre_height_m: as total_capture's, but None here: the masks' centroid's own height, as
        the Human3.6M results were measured (total_capture's builder fixes it at 1.1 m since
        its version 1.2.0, docs/totalcapture.md).
    """

    output: str = "pvh"
    stride: int = 5
    grid_size: int = 30
    extent_m: float = 2.4
    pvh_voxel_m: float = 0.02
    search_voxel_m: float = 0.1
    centre_threshold: float = 0.1
    search_y_m: tuple[float, float] = (-0.1, 2.5)
    matte_width: int | None = 240
    chunk_frames: int = 16
    max_missing_centre_fraction: float = 0.2
    crop_m: float = 2.2
    crop_px: int = 64
    centre_height_m: float | None = None

    def __post_init__(self) -> None:
        if self.output not in CONFIGS:
            raise ValueError(f"output: expected one of {CONFIGS}, got {self.output!r}")
        for name in ("stride", "grid_size", "chunk_frames", "crop_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not 0 < self.pvh_voxel_m <= self.extent_m or self.crop_m <= 0:
            raise ValueError(f"pvh_voxel_m, crop_m: expected 0 < pvh_voxel_m <= extent_m and "
                             f"crop_m > 0, got {self.pvh_voxel_m}, {self.crop_m}")
        if not 0 < self.centre_threshold < 1:
            raise ValueError(f"centre_threshold: expected (0, 1), got {self.centre_threshold}")

    @property
    def voxel_size_m(self) -> float:
        """Edge of one stored voxel, metres: ``extent_m / grid_size``."""
        return self.extent_m / self.grid_size
