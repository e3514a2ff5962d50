"""3-D convolutions as matrix products, for XLA's CPU backend.

On CPU, XLA's own 3-D convolution runs the paper's ConvNet training step well below the PyTorch
peer's speed (``python -m benchmarks.convnet_bench --compare xla,gemm`` times the step with each
of ``CONV_IMPLS`` beside the peer). These formulations put the work into GEMMs, which XLA runs
near the machine's peak:

  * `patch_conv3d` — im2col: the kd·kh·kw strided slices of the padded input side by side, then
    one GEMM ``(N·D'·H'·W', k³·C_in) @ (k³·C_in, C_out)``. Any kernel, stride and padding; it
    computes the first layer (5³, stride 2, one input channel), whose patches are small.
  * `winograd_conv3d` — F(m³, 3³) minimal filtering (Lavin & Gray, 2016): tiles of (m+2)³
    inputs are transformed, multiplied channel-wise as (m+2)³ independent GEMMs
    ``(N·tiles, C_in) @ (C_in, C_out)`` and transformed back into m³ outputs each: 2.7x fewer
    multiplications than a direct 3³ convolution at m = 5. Stride 1 and padding 1 ('SAME') only,
    which is every 3³ layer of the paper's net. Its gradient is written out (custom_vjp) in the
    same transformed domain: the transposed GEMMs on the saved tiles, and the transforms'
    transposes as interleaves, which autodiff would emit as one padded copy per coefficient
    (which slows the whole training step down).

`conv_general_dilated_fn(impl)` wraps them in lax.conv_general_dilated's signature so that flax's
`nnx.Conv` keeps its parameters and initialisation and only the arithmetic changes. Results
agree with lax.conv_general_dilated to float32 rounding (about 1e-5 relative at m = 5);
tests/test_models.py checks values and gradients.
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


def _interleave(parts: list[jax.Array], axis: int) -> jax.Array:
    """Stack ``parts`` (each with T along ``axis``) into positions ``len(parts)·t + i``."""
    stacked = jnp.stack(parts, axis + 1)
    return stacked.reshape(*stacked.shape[:axis], -1, *stacked.shape[axis + 2:])


def _pad_axis(x: jax.Array, axis: int, widths: tuple[int, int]) -> jax.Array:
    return jnp.pad(x, [(0, 0)] * axis + [widths] + [(0, 0)] * (x.ndim - axis - 1))


def _tiles_in(x: jax.Array, axis: int, bt: np.ndarray, m: int, tiles: int) -> jax.Array:
    """Input transform along ``axis`` (length m·T + 2): ``v[c, t] = Σ_j bt[c, j] x[m t + j]``.

    Strided slices and adds, which XLA fuses into one pass; the component axis c comes first.
    """
    taps = [lax.slice_in_dim(x, j, j + m * (tiles - 1) + 1, m, axis) for j in range(m + 2)]
    return jnp.stack([_combine([(float(c), taps[j]) for j, c in enumerate(row) if c != 0.0])
                      for row in bt], 0)


def _tiles_in_transposed(v: jax.Array, axis: int, bt: np.ndarray, m: int,
                         length: int) -> jax.Array:
    """The transpose of `_tiles_in`: ``dx[m t + j] += Σ_c bt[c, j] dv[c, t]``, c consumed.

    Taps j < m of tile t land on tile t's own m positions, taps m and m + 1 on the next tile's
    first two: two interleaves and one add, where autodiff's transpose of the strided slices
    makes a padded copy per coefficient (several times slower on XLA's CPU backend).
    """
    n = m + 2
    taps = [_combine([(float(bt[c, j]), v[c]) for c in range(n) if bt[c, j] != 0.0])
            for j in range(n)]
    own = _interleave(taps[:m], axis)
    spill = jnp.stack(taps[m:], axis + 1)
    spill = _pad_axis(spill, axis + 1, (0, m - 2)).reshape(own.shape)
    own, spill = _pad_axis(own, axis, (0, m)), _pad_axis(spill, axis, (m, 0))
    return lax.slice_in_dim(own + spill, 0, length, axis=axis)


def _tiles_out(y: jax.Array, axis: int, at: np.ndarray, m: int) -> jax.Array:
    """Output transform: ``out[.., m t + i, ..] = Σ_c at[i, c] y[c, .., t, ..]``, c consumed."""
    n = m + 2
    return _interleave([_combine([(float(row[c]), y[c]) for c in range(n) if row[c] != 0.0])
                        for row in at], axis)


def _tiles_out_transposed(dy: jax.Array, axis: int, at: np.ndarray, m: int,
                          tiles: int) -> jax.Array:
    """The transpose of `_tiles_out`: ``dm[c, .., t, ..] = Σ_i at[i, c] dy[.., m t + i, ..]``."""
    split = dy.reshape(*dy.shape[:axis], tiles, m, *dy.shape[axis + 1:])
    taps = [lax.index_in_dim(split, i, axis + 1, keepdims=False) for i in range(m)]
    return jnp.stack([_combine([(float(at[i, c]), taps[i]) for i in range(m) if at[i, c] != 0.0])
                      for c in range(m + 2)], 0)


def _kernel_in(w: jax.Array, g: np.ndarray) -> jax.Array:
    """U = (G ⊗ G ⊗ G) w: (3, 3, 3, C, O) → (n, n, n, C, O) in (c_w, c_h, c_d) order.

    One axis at a time with adds, as the tiles: one GEMM with the (n³, 27) Kronecker matrix has
    K = 27, which XLA's CPU GEMMs run at a fraction of their speed.
    """
    u = w
    for axis in range(3):
        u = jnp.stack([_combine([(float(c), lax.index_in_dim(u, i, axis, keepdims=False))
                                 for i, c in enumerate(row) if c != 0.0]) for row in g], 0)
    return u


def _kernel_in_transposed(du: jax.Array, g: np.ndarray) -> jax.Array:
    """The transpose of `_kernel_in`: (n, n, n, C, O) in (c_w, c_h, c_d) order → (3, 3, 3, C, O)."""
    dw = du
    for remaining in (2, 1, 0):
        # The leading axis is the last one transformed (w, then h, then d); its taps go behind
        # the components still to undo, in front of the taps already restored.
        dw = jnp.stack([_combine([(float(g[a, i]), dw[a]) for a in range(g.shape[0])
                                  if g[a, i] != 0.0]) for i in range(g.shape[1])], remaining)
    return dw


def _winograd_forward(x: jax.Array, w: jax.Array, m: int, precision: Any
                      ) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """y = winograd(x, w) and the transformed tiles and kernel the backward pass reuses."""
    bt, g, at = winograd_matrices(m)
    n = m + 2
    batch, *spatial, c_in = x.shape
    c_out = w.shape[-1]
    tiles = [-(-s // m) for s in spatial]
    # One voxel of 'SAME' padding before; after, enough to fill the last tile's m + 2 inputs.
    pad = [(1, m * t + 1 - s) for t, s in zip(tiles, spatial, strict=True)]
    v = jnp.pad(x, [(0, 0), *pad, (0, 0)])                  # N, L_d, L_h, L_w, C
    v = _tiles_in(v, 1, bt, m, tiles[0])                    # c_d, N, T_d, L_h, L_w, C
    v = _tiles_in(v, 3, bt, m, tiles[1])                    # c_h, c_d, N, T_d, T_h, L_w, C
    v = _tiles_in(v, 5, bt, m, tiles[2])                    # c_w, c_h, c_d, N, T_d, T_h, T_w, C
    v_PxRxC = v.reshape(n ** 3, -1, c_in)
    u_PxCxO = _kernel_in(w, g).reshape(n ** 3, c_in, c_out)
    y = jnp.einsum("prc,pco->pro", v_PxRxC, u_PxCxO, precision=precision)
    y = y.reshape(n, n, n, batch, *tiles, c_out)
    y = _tiles_out(y, 5, at, m)                             # c_h, c_d, N, T_d, T_h, W', O
    y = _tiles_out(y, 3, at, m)                             # c_d, N, T_d, H', W', O
    y = _tiles_out(y, 1, at, m)                             # N, D', H', W', O
    return y[:, :spatial[0], :spatial[1], :spatial[2]], (v_PxRxC, u_PxCxO)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _winograd(x: jax.Array, w: jax.Array, m: int, precision: Any) -> jax.Array:
    return _winograd_forward(x, w, m, precision)[0]


def _winograd_fwd(x, w, m, precision):
    return _winograd_forward(x, w, m, precision)


def _winograd_bwd(m, precision, residuals, dy):
    """dx, dw from dy with the forward's transformed tiles V and kernel U, in the same domain."""
    v_PxRxC, u_PxCxO = residuals
    bt, g, at = winograd_matrices(m)
    n = m + 2
    batch, *spatial, _ = dy.shape
    c_in, c_out = u_PxCxO.shape[1:]
    tiles = [-(-s // m) for s in spatial]
    dm = jnp.pad(dy, [(0, 0), *((0, m * t - s) for t, s in zip(tiles, spatial, strict=True)),
                      (0, 0)])
    dm = _tiles_out_transposed(dm, 1, at, m, tiles[0])
    dm = _tiles_out_transposed(dm, 3, at, m, tiles[1])
    dm = _tiles_out_transposed(dm, 5, at, m, tiles[2])
    dm_PxRxO = dm.reshape(n ** 3, -1, c_out)
    du = jnp.einsum("prc,pro->pco", v_PxRxC, dm_PxRxO, precision=precision)
    dw = _kernel_in_transposed(du.reshape(n, n, n, c_in, c_out), g)
    dv = jnp.einsum("pro,pco->prc", dm_PxRxO, u_PxCxO, precision=precision)
    dv = dv.reshape(n, n, n, batch, *tiles, c_in)
    lengths = [m * t + 2 for t in tiles]
    dx = _tiles_in_transposed(dv, 5, bt, m, lengths[2])
    dx = _tiles_in_transposed(dx, 3, bt, m, lengths[1])
    dx = _tiles_in_transposed(dx, 1, bt, m, lengths[0])
    return dx[:, 1:1 + spatial[0], 1:1 + spatial[1], 1:1 + spatial[2]], dw.astype(u_PxCxO.dtype)


_winograd.defvjp(_winograd_fwd, _winograd_bwd)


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
    m = winograd_tile(x_NxDxHxWxC.shape[1:4]) if m is None else m
    if m < 2:
        raise ValueError(f"m: expected at least 2, got {m}")
    return _winograd(x_NxDxHxWxC, w_3x3x3xCxO, m, precision)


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
