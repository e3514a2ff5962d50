"""3-D convolutions as matrix products, for XLA's CPU backend.

XLA's CPU convolution runs the ConvNet's training step at roughly a third of what the same
machine's GEMM reaches (benchmarks/convnet_bench.py measures it). Written as dots, the same
convolutions run at GEMM speed, and for 3x3x3 kernels Winograd's minimal filtering needs several
times fewer multiplications still. Both are plain jax.numpy, so autodiff derives their gradients,
which are again dots of the same shapes.

  * `patch_conv3d` — im2col: the k³ strided slices of the padded input side by side, then one
    GEMM ``(N·D'·H'·W', k³·C_in) @ (k³·C_in, C_out)``. Any kernel, stride and padding; used for
    the first layer (5³, stride 2, one input channel), where patches are small.
  * `winograd_conv3d` — F(m×m×m, 3×3×3) (Lavin & Gray, 2016): tiles of (m+2)³ inputs are
    transformed, multiplied channel-wise as (m+2)³ independent GEMMs
    ``(N·tiles, C_in) @ (C_in, C_out)``, and transformed back into m³ outputs each. Stride 1,
    padding 1 ('SAME') only, which is every 3³ layer of the paper's net.

`conv_general_dilated_fn(impl)` wraps these in lax.conv_general_dilated's signature so that
flax's `nnx.Conv` keeps its parameters and only the arithmetic changes.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

CONV_IMPLS = ("xla", "gemm", "winograd")

# Interpolation points of the Toom-Cook construction, besides the point at infinity; the small
# ones first, as they keep the transforms' entries (and the rounding error) small.
_POINTS = (0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5)


@functools.cache
def winograd_matrices(m: int, r: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The F(m, r) transforms ``(B^T, G, A^T)`` of shapes (n, n), (n, r), (m, n), n = m + r - 1.

    A 1-D correlation of a length-n input tile d with an r-tap filter g,
    ``y[j] = sum_k d[j + k] g[k]`` for j < m, equals ``A^T ((G g) * (B^T d))``. Built from the
    points `_POINTS` and infinity as in Lavin & Gray's wincnn.
    """
    n = m + r - 1
    if not 2 <= n <= len(_POINTS) + 1:
        raise ValueError(f"m: expected 1 <= m <= {len(_POINTS) + 2 - r}, got {m}")
    p = np.array(_POINTS[:n - 1], np.float64)
    at = np.zeros((m, n))
    at[:, :n - 1] = p[None, :] ** np.arange(m)[:, None]
    at[m - 1, n - 1] = 1.0
    f = np.array([np.prod([pi - pl for pl in p if pl != pi]) for pi in p])
    g = np.zeros((n, r))
    g[:n - 1] = p[:, None] ** np.arange(r)[None, :] / f[:, None]
    g[n - 1, r - 1] = 1.0
    # Rows of B^T: the coefficients (ascending powers) of M(x) / (x - p_i), M(x) = prod (x - p_l),
    # and of M(x) itself for the point at infinity.
    full = np.polynomial.polynomial.polyfromroots(p)
    bt = np.zeros((n, n))
    for i, pi in enumerate(p):
        quotient, _ = np.polynomial.polynomial.polydiv(full, np.array([-pi, 1.0]))
        bt[i, :len(quotient)] = quotient
    bt[n - 1] = full
    return bt.astype(np.float32), g.astype(np.float32), at.astype(np.float32)


def _combine(terms: list[tuple[float, jax.Array]]) -> jax.Array:
    """sum_i c_i x_i, written with adds and negations where c is ±1 (they are most entries)."""
    out = None
    for c, x in terms:
        x = x if c == 1.0 else -x if c == -1.0 else c * x
        out = x if out is None else out + x
    assert out is not None
    return out


def _tile_transform(x: jax.Array, axis: int, bt: np.ndarray, m: int, tiles: int) -> jax.Array:
    """Along ``axis`` (length m·tiles + 2): ``out[c, ..., t, ...] = sum_j bt[c, j] x[m t + j]``.

    Strided slices and adds only, which XLA fuses into one pass; the new axis c comes first.
    """
    comps = []
    for row in bt:
        comps.append(_combine([
            (float(c), lax.slice_in_dim(x, j, j + m * (tiles - 1) + 1, m, axis))
            for j, c in enumerate(row) if c != 0.0]))
    return jnp.stack(comps, 0)


def _output_transform(y: jax.Array, at: np.ndarray) -> jax.Array:
    """``out[i, ...] = sum_c at[i, c] y[c, ...]`` over the leading axis."""
    return jnp.stack([_combine([(float(c), y[k]) for k, c in enumerate(row) if c != 0.0])
                      for row in at], 0)


def winograd_tile(spatial: Sequence[int], max_m: int = 5) -> int:
    """The output tile edge m ≤ max_m that transforms the fewest input values.

    Per channel, F(m³, 3³) on an edge s makes ceil(s / m)·(m + 2) transformed values per axis;
    GEMM work and memory traffic both scale with their product over the axes. On the paper's
    15³ layers this picks m = 5 (exact tiles), on 7³ m = 4. Above 5 the float32 rounding error
    grows quickly with the transforms' larger entries.
    """
    def cost(m: int) -> int:
        return math.prod(-(-s // m) * (m + 2) for s in spatial)
    return min(range(2, max_m + 1), key=lambda m: (cost(m), m))


def winograd_conv3d(x_NxDxHxWxC: jax.Array, w_3x3x3xCxO: jax.Array, *, m: int | None = None,
                    precision: Any = None) -> jax.Array:
    """3x3x3 cross-correlation, stride 1, zero padding 1 ('SAME'), by Winograd F(m³, 3³).

    Args:
      x_NxDxHxWxC: input, channels last.
      w_3x3x3xCxO: kernel, DHWIO (flax's layout).
      m: output tile edge; None picks `winograd_tile`. Multiplications per output fall from 27
        to ((m+2)/m)³ (m = 2: 8, m = 4: 3.4, m = 5: 2.7), rounding errors grow from about 1e-6
        relative (m = 2) to 3e-5 (m = 5) in float32.
      precision: passed to the channel GEMMs.

    Returns:
      N x D x H x W x O, as lax.conv_general_dilated with padding 'SAME'.
    """
    if w_3x3x3xCxO.ndim != 5 or w_3x3x3xCxO.shape[:3] != (3, 3, 3):
        raise ValueError(f"w_3x3x3xCxO: expected shape (3, 3, 3, C, O), got {w_3x3x3xCxO.shape}")
    if x_NxDxHxWxC.ndim != 5 or x_NxDxHxWxC.shape[-1] != w_3x3x3xCxO.shape[3]:
        raise ValueError(f"x_NxDxHxWxC: expected shape (N, D, H, W, {w_3x3x3xCxO.shape[3]}), "
                         f"got {x_NxDxHxWxC.shape}")
    batch, *spatial, c_in = x_NxDxHxWxC.shape
    m = winograd_tile(spatial) if m is None else m
    bt, g, at = winograd_matrices(m)
    n = m + 2
    c_out = w_3x3x3xCxO.shape[-1]
    tiles = [-(-s // m) for s in spatial]
    # One voxel of 'SAME' padding before; after, enough to fill the last tile's m + 2 inputs.
    pad = [(1, m * t + 1 - s) for t, s in zip(tiles, spatial, strict=True)]
    x = jnp.pad(x_NxDxHxWxC, [(0, 0), *pad, (0, 0)])
    # Transform D, then H, then W: each prepends its component axis, hence c_w, c_h, c_d order.
    v = _tile_transform(x, 1, bt, m, tiles[0])
    v = _tile_transform(v, 3, bt, m, tiles[1])
    v = _tile_transform(v, 5, bt, m, tiles[2])
    v_PxTxC = v.reshape(n ** 3, -1, c_in)
    # The kernel transform G ⊗ G ⊗ G as one (n³, 27) matrix: a single small GEMM each way.
    g3 = np.einsum("ai,bj,ck->cbaijk", g, g, g).reshape(n ** 3, 27)
    u_PxCxO = (g3 @ w_3x3x3xCxO.reshape(27, -1)).reshape(n ** 3, c_in, c_out)
    y_PxTxO = jnp.einsum("ptc,pco->pto", v_PxTxC, u_PxCxO, precision=precision)
    y = y_PxTxO.reshape(n, n, n, batch, *tiles, c_out)              # c_w, c_h, c_d, N, tiles, O
    y = _output_transform(y, at)                                    # i_w, c_h, c_d, ...
    y = _output_transform(jnp.moveaxis(y, 1, 0), at)                # i_h, i_w, c_d, ...
    y = _output_transform(jnp.moveaxis(y, 2, 0), at)                # i_d, i_h, i_w, ...
    y = jnp.transpose(y, (3, 4, 0, 5, 1, 6, 2, 7))                  # N, t_d, i_d, t_h, i_h, ...
    y = y.reshape(batch, *(m * t for t in tiles), c_out)
    return y[:, :spatial[0], :spatial[1], :spatial[2]]


def patch_conv3d(x_NxDxHxWxC: jax.Array, w_KxKxKxCxO: jax.Array, strides: Sequence[int],
                 padding: Sequence[tuple[int, int]], *, precision: Any = None) -> jax.Array:
    """3-D cross-correlation as im2col + one GEMM.

    Args:
      x_NxDxHxWxC: input, channels last.
      w_KxKxKxCxO: kernel, DHWIO (any kernel shape kd x kh x kw).
      strides: (sd, sh, sw).
      padding: ((lo, hi),) * 3 zeros around the spatial axes.
      precision: passed to the GEMM.

    Returns:
      N x D' x H' x W' x O, as lax.conv_general_dilated with the same arguments.
    """
    if x_NxDxHxWxC.ndim != 5 or w_KxKxKxCxO.ndim != 5 or (
            x_NxDxHxWxC.shape[-1] != w_KxKxKxCxO.shape[3]):
        raise ValueError(f"x_NxDxHxWxC, w_KxKxKxCxO: expected (N, D, H, W, C) and "
                         f"(kd, kh, kw, C, O), got {x_NxDxHxWxC.shape} and {w_KxKxKxCxO.shape}")
    cols = jnp.pad(x_NxDxHxWxC, [(0, 0), *padding, (0, 0)])
    kernel = w_KxKxKxCxO.shape[:3]
    # Separably, one axis at a time: kd + kh + kw strided slices instead of kd·kh·kw (XLA's
    # compile time grows with the slice count). Each pass appends its tap axis before C, so the
    # taps end up (i, j, k, c), the kernel's row-major DHWI order.
    for axis in range(3):
        size, k, stride = cols.shape[1 + axis], kernel[axis], strides[axis]
        limit = (size - k) // stride * stride + 1
        cols = jnp.stack([lax.slice_in_dim(cols, i, i + limit, stride, 1 + axis)
                          for i in range(k)], axis=-2)
        if axis:
            cols = cols.reshape(*cols.shape[:4], -1, cols.shape[-1])
    cols = cols.reshape(*cols.shape[:4], -1)
    w = w_KxKxKxCxO.reshape(-1, w_KxKxKxCxO.shape[-1])
    return jnp.einsum("ndhwk,ko->ndhwo", cols, w, precision=precision)


def _is_channels_last_3d(dimension_numbers: Any) -> bool:
    spec = lax.ConvDimensionNumbers((0, 4, 1, 2, 3), (4, 3, 0, 1, 2), (0, 4, 1, 2, 3))
    return dimension_numbers == spec or dimension_numbers == ("NDHWC", "DHWIO", "NDHWC")


@functools.cache  # one function object per impl, so equal models have equal (hashable) graphdefs
def conv_general_dilated_fn(impl: str) -> Callable[..., jax.Array]:
    """A drop-in for lax.conv_general_dilated, as flax's `nnx.Conv` calls it, using ``impl``.

    ``"xla"``: lax.conv_general_dilated itself. ``"gemm"``: `patch_conv3d` for every layer.
    ``"winograd"``: `winograd_conv3d` for 3³ stride-1 'SAME' layers, `patch_conv3d` otherwise.
    The replacements cover channels-last 3-D convolutions without dilation or feature groups,
    which is what nnx.Conv asks for on NDHWC input; anything else raises ValueError.
    """
    if impl not in CONV_IMPLS:
        raise ValueError(f"impl: expected one of {CONV_IMPLS}, got {impl!r}")
    if impl == "xla":
        return lax.conv_general_dilated

    def conv(lhs: jax.Array, rhs: jax.Array, window_strides: Sequence[int],
             padding: str | Sequence[tuple[int, int]], lhs_dilation: Sequence[int] | None = None,
             rhs_dilation: Sequence[int] | None = None, dimension_numbers: Any = None,
             feature_group_count: int = 1, precision: Any = None,
             preferred_element_type: Any = None, out_sharding: Any = None) -> jax.Array:
        del out_sharding  # single-device layers; the caller's sharding constraints stay outside
        ones = (1, 1, 1)
        if (not _is_channels_last_3d(dimension_numbers) or feature_group_count != 1
                or tuple(lhs_dilation or ones) != ones or tuple(rhs_dilation or ones) != ones
                or preferred_element_type is not None):
            raise ValueError(f"conv impl {impl!r}: only channels-last 3-D convolutions without "
                             "dilation, groups or preferred_element_type are supported")
        strides = tuple(window_strides)
        if isinstance(padding, str):
            padding = lax.padtype_to_pads(lhs.shape[1:4], rhs.shape[:3], strides, padding)
        pads = tuple(tuple(p) for p in padding)
        if impl == "winograd" and rhs.shape[:3] == (3, 3, 3) and strides == ones and (
                pads == ((1, 1),) * 3):
            return winograd_conv3d(lhs, rhs, precision=precision)
        return patch_conv3d(lhs, rhs, strides, pads, precision=precision)

    return conv


def conv_macs(spatial_out: Sequence[int], kernel: Sequence[int], c_in: int, c_out: int) -> int:
    """Multiply-accumulates of a direct convolution producing ``spatial_out`` per example."""
    return math.prod(spatial_out) * math.prod(kernel) * c_in * c_out
