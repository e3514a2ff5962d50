"""Belief maps for the CPM (Wei et al., CVPR 2016): Gaussian targets, the staged loss, decoding.

Coordinates are ``(u, v)`` = (column, row) in pixels with **pixel centres at integers**: pixel
``(0, 0)`` covers ``[-0.5, 0.5)²``, as ``tcjax.geometry.cameras`` (OpenCV) has it. A belief map of
stride ``s`` has cell ``(r, c)`` summarising the ``s × s`` crop pixels ``[c·s, (c+1)·s) × [r·s,
(r+1)·s)``, so the cell's centre is at crop pixel ``(c·s + (s−1)/2, r·s + (s−1)/2)`` — where Wei et
al.'s released code places its label Gaussians (``start = stride/2 − 0.5``). :func:`decode` inverts
:func:`gaussian_targets` exactly (to float32 rounding) for peaks at least a cell inside the map.

Maps are channels last, ``K = J + 1``: the J joints, then the background channel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

# Below this fraction of a map's peak, values are floored before decode takes logs: a Gaussian
# sampled a cell and a half from its peak stays above it for σ ≥ 0.29 cells (σ = 7 px at stride 8
# in Wei et al. is 0.875 cells), and a network's zero or negative neighbour stays finite.
_LOG_FLOOR = 1e-6


def cell_centres_px(size: int, stride: int) -> jax.Array:
    """The crop-pixel coordinate of each of ``size`` cells' centres along one axis: ``(size,)``."""
    return jnp.arange(size, dtype=jnp.float32) * stride + (stride - 1) / 2


def _map_hw(map_size: int | tuple[int, int]) -> tuple[int, int]:
    return (map_size, map_size) if isinstance(map_size, int) else tuple(map_size)


def gaussian_maps(uv_BxJx2: jax.Array, map_size: int | tuple[int, int], stride: int,
                  sigma_px: float | jax.Array) -> jax.Array:
    """Unnormalised Gaussians ``exp(−d²/2σ²)`` (peak 1) at each point: ``(B, H, W, J)``.

    ``d`` is the distance in crop pixels from ``uv`` to each cell's centre; ``sigma_px`` is in
    crop pixels too. Not truncated (Wei et al.'s code zeroes values below 0.01).
    """
    h, w = _map_hw(map_size)
    gu_W = cell_centres_px(w, stride)
    gv_H = cell_centres_px(h, stride)
    u_BxJ, v_BxJ = uv_BxJx2[..., 0], uv_BxJx2[..., 1]
    # Separable: exp(−(du² + dv²)/2σ²) = exp(−du²/2σ²) · exp(−dv²/2σ²).
    eu_BxJxW = jnp.exp(-jnp.square(gu_W - u_BxJ[..., None]) / (2 * sigma_px ** 2))
    ev_BxJxH = jnp.exp(-jnp.square(gv_H - v_BxJ[..., None]) / (2 * sigma_px ** 2))
    return jnp.einsum("bjh,bjw->bhwj", ev_BxJxH, eu_BxJxW)


@functools.partial(jax.jit, static_argnames=("map_size", "stride"))
def gaussian_targets(joints_uv_BxJx2: jax.Array, visible_BxJ: jax.Array,
                     map_size: int | tuple[int, int], stride: int,
                     sigma_px: float | jax.Array) -> jax.Array:
    """Wei et al.'s ideal belief maps, ``(B, H, W, J+1)`` float32 in [0, 1].

    Args:
      joints_uv_BxJx2: joint positions in crop pixels (centres at integers, module docstring).
      visible_BxJ: bool; a joint that is not visible (not labelled, or outside the crop) gets an
        all-zero map, as in Wei et al.'s code, so the detector learns to say "not here".
      map_size: ``H`` (= ``W``) or ``(H, W)``, cells; the crop is ``stride·H × stride·W`` pixels.
      stride: crop pixels per cell (the CPM's ``stride``, 8 in the paper).
      sigma_px: the Gaussians' standard deviation in crop pixels (7 at 368² in Wei et al.).

    The last channel is the background, ``1 − max`` over the joint maps (Wei et al.).
    """
    joints_BxHxWxJ = gaussian_maps(joints_uv_BxJx2.astype(jnp.float32), map_size, stride,
                                   sigma_px)
    joints_BxHxWxJ = jnp.where(visible_BxJ[:, None, None, :], joints_BxHxWxJ, 0.0)
    background_BxHxWx1 = 1.0 - joints_BxHxWxJ.max(axis=-1, keepdims=True, initial=0.0)
    return jnp.concatenate([joints_BxHxWxJ, background_BxHxWx1], axis=-1)


@jax.jit
def intermediate_loss(beliefs_BxTxHxWxK: jax.Array, targets_BxHxWxK: jax.Array,
                      weights_BxK: jax.Array | None = None) -> jax.Array:
    """Wei et al.'s intermediate supervision: Σ_t Σ_k Σ_cells (b_t − b*)², averaged over B.

    Every stage's beliefs are compared with the same targets and the stages' errors summed
    (Wei et al. Eq. 4, there without our mean over the batch, and Caffe's EuclideanLoss adds a
    factor ½ we leave out). Wei et al. weight every map, joints and background, equally: a
    joint missing from the image is supervised towards its zero map, not masked out; that is
    the default here. ``weights_BxK`` (e.g. 0 for joints with no label at all, 1 elsewhere)
    scales each map's squared error.

    Returns a float32 scalar, squared belief units.
    """
    sq_BxTxK = jnp.square(beliefs_BxTxHxWxK - targets_BxHxWxK[:, None]).sum(axis=(2, 3))
    if weights_BxK is not None:
        sq_BxTxK = sq_BxTxK * weights_BxK[:, None, :]
    return sq_BxTxK.sum(axis=(1, 2)).mean()


def _parabola_offset(left: jax.Array, centre: jax.Array, right: jax.Array) -> jax.Array:
    """The vertex of the parabola through (−1, left), (0, centre), (1, right), in [−½, ½].

    0 where the three are not strictly concave (a flat or noisy map); clipped to the argmax's
    own cell otherwise, where a sampled unimodal peak lies.
    """
    curvature = left - 2 * centre + right
    concave = curvature < 0
    offset = 0.5 * (left - right) / jnp.where(concave, curvature, -1.0)
    return jnp.where(concave, jnp.clip(offset, -0.5, 0.5), 0.0)


@functools.partial(jax.jit, static_argnames=("stride",))
def decode(beliefs_BxHxWxK: jax.Array, stride: int) -> jax.Array:
    """Each joint's ``(u, v, confidence)`` from one stage's belief maps: ``(B, J, 3)`` float32.

    ``(u, v)`` are crop pixels (centres at integers); the confidence is the map's value at its
    argmax cell, in belief units (≈ 1 for a confident detection, ≈ 0 for a joint the maps say is
    absent; a raw network output may stray below 0). The background channel (the last) is
    dropped.

    Sub-cell refinement: a parabola through the logs of the argmax and its two neighbours, along
    u and v separately. The log of a Gaussian is a quadratic, so this recovers a
    :func:`gaussian_targets` peak exactly (a parabola through raw values or a 3×3 soft-argmax
    is biased towards the cell centre by up to a tenth of a cell); values are floored at 1e-6
    of the peak first. Along an axis where the argmax is on the map's border there is no
    second neighbour and the offset is 0.
    """
    b, h, w, k = beliefs_BxHxWxK.shape
    maps_BxHWxJ = beliefs_BxHxWxK[..., :k - 1].astype(jnp.float32).reshape(b, h * w, k - 1)
    idx_BxJ = jnp.argmax(maps_BxHWxJ, axis=1)
    row_BxJ, col_BxJ = idx_BxJ // w, idx_BxJ % w

    def at(rows, cols):  # values at clipped cells, (B, J)
        flat = jnp.clip(rows, 0, h - 1) * w + jnp.clip(cols, 0, w - 1)
        return jnp.take_along_axis(maps_BxHWxJ, flat[:, None, :], axis=1)[:, 0]

    peak_BxJ = at(row_BxJ, col_BxJ)
    floor_BxJ = jnp.maximum(peak_BxJ * _LOG_FLOOR, jnp.finfo(jnp.float32).tiny)

    def log(values):
        return jnp.log(jnp.maximum(values, floor_BxJ))

    centre = log(peak_BxJ)
    du = _parabola_offset(log(at(row_BxJ, col_BxJ - 1)), centre, log(at(row_BxJ, col_BxJ + 1)))
    dv = _parabola_offset(log(at(row_BxJ - 1, col_BxJ)), centre, log(at(row_BxJ + 1, col_BxJ)))
    du = jnp.where((col_BxJ > 0) & (col_BxJ < w - 1), du, 0.0)
    dv = jnp.where((row_BxJ > 0) & (row_BxJ < h - 1), dv, 0.0)
    u_BxJ = (col_BxJ + du) * stride + (stride - 1) / 2
    v_BxJ = (row_BxJ + dv) * stride + (stride - 1) / 2
    return jnp.stack([u_BxJ, v_BxJ, peak_BxJ], axis=-1)


def crop_to_image(uv_crop_BxJx2: jax.Array, box_Bx3: jax.Array, crop_size: int) -> jax.Array:
    """Crop pixels → full-image pixels, ``(B, J, 2)`` (pixel centres at integers in both).

    ``box_Bx3 = (x0, y0, side)`` in full-image pixels: the square ``image[y0:y0+side,
    x0:x0+side]`` (its top-left corner at ``(x0 − ½, y0 − ½)``; any float values, the same
    affine map) resized to ``crop_size`` × ``crop_size`` edge to edge (``jax.image.resize``,
    ``cv2.resize``: pixel areas onto pixel areas, not corner centres onto corner centres).
    So ``x = x0 − ½ + (u + ½)·side/S``, as ``tcjax.geometry.cameras.scale_image`` maps principal
    points.
    """
    x0y0_Bx1x2 = box_Bx3[..., None, :2]
    scale_Bx1x1 = box_Bx3[..., None, 2:3] / crop_size
    return x0y0_Bx1x2 - 0.5 + (uv_crop_BxJx2 + 0.5) * scale_Bx1x1


def image_to_crop(uv_image_BxJx2: jax.Array, box_Bx3: jax.Array, crop_size: int) -> jax.Array:
    """Full-image pixels → crop pixels, :func:`crop_to_image`'s exact inverse: ``(B, J, 2)``."""
    x0y0_Bx1x2 = box_Bx3[..., None, :2]
    scale_Bx1x1 = crop_size / box_Bx3[..., None, 2:3]
    return (uv_image_BxJx2 - x0y0_Bx1x2 + 0.5) * scale_Bx1x1 - 0.5
