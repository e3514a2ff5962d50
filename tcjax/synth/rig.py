"""The synthetic camera rig: 8 calibrated cameras on a ring around the capture area.

Like TotalCapture's studio: cameras about 5.5 m from the centre of a ~4 × 4 m area, at 1.5–2.5 m
height, looking at the middle of the volume, with the real rig's intrinsics (fx ≈ 1280 px at
1920 × 1080) scaled to the chosen image size and a small radial term k1 on normalised coordinates.
"""

from __future__ import annotations

import jax
import numpy as np

from tcjax.geometry import cameras
from tcjax.geometry.cameras import Camera

FULL_WIDTH, FULL_HEIGHT = 1920, 1080
"""TotalCapture's image size, which the intrinsics below refer to."""
_look_at = jax.jit(cameras.look_at)
FOCAL_PX = 1280.0
"""Focal length at 1920 × 1080, pixels (the real calibration has 1260–1300)."""


def make_rig(
    width: int = 480,
    height: int = 270,
    *,
    rng: np.random.Generator,
    num_cameras: int = 8,
    ring_radius_m: float = 5.5,
    height_range_m: tuple[float, float] = (1.5, 2.5),
    target_3: tuple[float, float, float] = (0.0, 1.0, 0.0),
    k1_range: tuple[float, float] = (-0.04, 0.04),
) -> list[Camera]:
    """``num_cameras`` single cameras, evenly spread on a ring (±6° jitter), looking at
    ``target_3`` (±0.2 m jitter), with a little roll (±1°), intrinsics jittered by ~2 % around the
    real rig's and scaled by ``width / 1920`` and ``height / 1080``, and k1 drawn in ``k1_range``.
    """
    if width < 16 or height < 16:
        raise ValueError(f"width, height: expected at least 16 pixels, got {width}x{height}")
    if num_cameras < 1:
        raise ValueError(f"num_cameras: expected at least 1, got {num_cameras}")
    rig = []
    for k in range(num_cameras):
        azimuth = 2 * np.pi * k / num_cameras + np.deg2rad(rng.uniform(-6, 6))
        position = np.array(
            [
                ring_radius_m * np.sin(azimuth),
                rng.uniform(*height_range_m),
                ring_radius_m * np.cos(azimuth),
            ]
        )
        target = np.asarray(target_3) + rng.uniform(-0.2, 0.2, size=3)
        R, t = _look_at(position, target)
        roll = np.deg2rad(rng.uniform(-1, 1))
        c, s = np.cos(roll), np.sin(roll)
        R_roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # about the optical axis
        R = R_roll @ np.asarray(R, np.float64)
        t = R_roll @ np.asarray(t, np.float64)
        fx = FOCAL_PX * rng.uniform(0.98, 1.02)
        full = cameras.make_camera(
            fx=fx,
            fy=fx * rng.uniform(0.998, 1.002),
            cx=(FULL_WIDTH - 1) / 2 + rng.uniform(-15, 15),
            cy=(FULL_HEIGHT - 1) / 2 + rng.uniform(-10, 10),
            R=R,
            t=t,
            dist=np.array([rng.uniform(*k1_range), 0.0, 0.0, 0.0, 0.0]),
            width=FULL_WIDTH,
            height=FULL_HEIGHT,
        )
        cam = cameras.scale_image(full, width / FULL_WIDTH, height / FULL_HEIGHT)
        rig.append(cam)
    return rig
