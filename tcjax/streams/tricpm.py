"""Tri-CPM (the paper's §4.1): a CPM's 2-D joints in every view's crop, triangulated into 3-D.

Pure functions of one batch, shared by the CPM's task (tcjax.training.stages: its evaluation pass)
and the evaluation's pictures (tcjax.evaluate):

1. :func:`detect`: the model's last-stage belief maps of each view's crop decoded into joints
   (crop pixels and confidence, tcjax.streams.heatmaps) and mapped into the full image through the
   crop's box ``(x0, y0, side)``;
2. :func:`triangulate_frames`: each frame's C views triangulated with the sigmoid rejection
   ``E = 1 / (1 + exp(a·x + b))`` on re-projection errors x in full-image pixels
   (tcjax.streams.triangulation), through the cameras the examples carry (tcjax.data.protocol);
3. :func:`joints_from_views`: world joints relative to the volume centre, a joint that fewer
   than two views agree on put at the centre (its error counts in full, and nothing is NaN
   downstream).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from tcjax.geometry.cameras import Camera
from tcjax.streams import heatmaps, triangulation
from tcjax.streams.triangulation import Triangulation


def cameras_of_batch(batch: Mapping[str, jax.Array]) -> Camera:
    """The cameras of a batch of examples' camera arrays (``camera_intrinsics`` ``(B, C, 4)``,
    ``camera_dist``, ``camera_R``, ``camera_t``) as one Camera pytree with leaves ``(B, C,
    ...)``; the image size, static and not needed to project, is left at its default."""
    K = batch["camera_intrinsics"]
    return Camera(fx=K[..., 0], fy=K[..., 1], cx=K[..., 2], cy=K[..., 3],
                  dist=batch["camera_dist"], R=batch["camera_R"], t=batch["camera_t"])


def detect(model: Callable[[jax.Array], jax.Array], crops_BxCxSxSx3: jax.Array,
           boxes_BxCx3: jax.Array) -> jax.Array:
    """``(B, C, J, 3)``: each view's joints in full-image pixels (u, v; pixel centres at
    integers) and their confidence, from ``model``'s last-stage belief maps of the uint8
    crops (``model``: float crops ``(N, S, S, 3)`` in [0, 1] → beliefs ``(N, T, H, W, J+1)``)."""
    b, c, size = crops_BxCxSxSx3.shape[:3]
    crops = crops_BxCxSxSx3.reshape(b * c, *crops_BxCxSxSx3.shape[2:])
    beliefs = model(crops.astype(jnp.float32) / 255.0)
    found = heatmaps.decode(beliefs[:, -1], size // beliefs.shape[2])
    found = found.reshape(b, c, *found.shape[1:])
    uv = heatmaps.crop_to_image(found[..., :2], boxes_BxCx3, size)
    return jnp.concatenate([uv, found[..., 2:]], axis=-1)


def triangulate_frames(cams_BxC: Camera, detections_BxCxJx3: jax.Array, a: float, b: float
                       ) -> Triangulation:
    """Each frame's joints triangulated from its C views' detections: points ``(B, J, 3)``
    world metres (NaN where fewer than two views agree), per view ``(B, J, C)``."""
    def one_frame(cams_C, found_CxJx3):
        views_JxCx3 = found_CxJx3.swapaxes(0, 1)
        return triangulation.triangulate(cams_C, views_JxCx3[..., :2], views_JxCx3[..., 2],
                                         a=a, b=b)

    return jax.vmap(one_frame)(cams_BxC, detections_BxCxJx3)


def joints_from_views(points_BxJx3: jax.Array, centre_Bx3: jax.Array) -> jax.Array:
    """``(B, J, 3)`` joints relative to the volume centre; a NaN (failed) joint is 0 (the
    centre)."""
    relative = points_BxJx3 - centre_Bx3[:, None, :]
    return jnp.where(jnp.isfinite(relative), relative, 0.0)
