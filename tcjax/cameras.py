"""Pinhole cameras with OpenCV-style distortion, in TotalCapture's convention ``x_cam = R @ X + t``.

X is in metres in the world (Vicon) frame; pixels follow OpenCV (centre of the top-left pixel at
(0, 0), u = column, v = row).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Camera:
    """One calibrated camera, or C of them stacked along a leading axis (see ``stack_cameras``).

    Attributes:
      fx, fy: focal lengths, pixels. Shape () or (C,).
      cx, cy: principal point, pixels. Shape () or (C,).
      dist: OpenCV distortion (k1, k2, p1, p2, k3), acting on normalised coordinates. TotalCapture's
        single radial term ``x_d = x (1 + k r²)`` is k1 with the rest zero. Shape (5,) or (C, 5).
      R: world → camera rotation. Shape (3, 3) or (C, 3, 3).
      t: world → camera translation, metres. Shape (3,) or (C, 3).
      width, height: image size in pixels (static; equal for all stacked cameras).
    """

    fx: jax.Array
    fy: jax.Array
    cx: jax.Array
    cy: jax.Array
    dist: jax.Array
    R: jax.Array
    t: jax.Array
    width: int = dataclasses.field(metadata=dict(static=True), default=1920)
    height: int = dataclasses.field(metadata=dict(static=True), default=1080)
