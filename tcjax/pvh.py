"""The probabilistic visual hull (PVH) of Trumble et al. (BMVC 2017) §3.1, jit-compiled and chunked.

Definition (the NumPy oracle ``tests/oracles/pvh_numpy.py`` implements exactly this, plainly):

1. Grid. ``n = round(extent / voxel_size)`` voxels per axis; ``volume[i, j, k]`` is the voxel at
   world ``centre + (idx − (n−1)/2) · voxel_size`` along x, y, z (docs/conventions.md).
2. One view. Voxel centre X projects with ``cameras.project`` (OpenCV distortion) to ``(u, v)`` at
   depth z. The view SEES the voxel when ``z > 0`` and ``0 ≤ u ≤ W−1`` and ``0 ≤ v ≤ H−1``; then
   ``p(V|c)`` is the matte read bilinearly at ``(u, v)`` (taps ``⌊u⌋, ⌊u⌋+1`` with ``⌊u⌋`` capped
   at ``W−2``, likewise v), and the view's log factor is ``log(clip(p, eps, 1))``. A view that does
   not see the voxel contributes by the ``outside`` policy: ``"unknown"`` (default) — log factor 0,
   the view is ignored; ``"empty"`` — log factor ``log(eps)``, i.e. the factor 0 of a matte zero.
3. ``occupancy = exp(Σ_views log factor)``: the paper's product over views (eq. 4). ``eps = 1e-6``
   keeps the log finite; a matte value below eps counts as eps. Under ``"unknown"`` a voxel no view
   sees has occupancy 1 (empty product).
4. Down-sampling (the paper's "Gaussian filter" to 30³): output voxel o of ``m = out_size`` per
   axis sits at ``centre + (o − (m−1)/2) · D`` with ``D = n · voxel_size / m`` (the fine edge over
   m), and is the Gaussian-weighted mean of the fine voxels, ``σ = sigma_out_voxels · D``
   (default 0.5, i.e. 0.5·n/m fine voxels — half the down-sampling factor, the usual anti-aliasing
   width), weights cut to zero beyond ``truncate · σ`` (4, scipy's default) and renormalised per
   output voxel, so borders average only the voxels that exist. It is separable:
   ``out = A ⊗ A ⊗ A · occupancy``
   with ``A = gaussian_downsample_matrix(...)``.

Fast path (``method="sparse"``, the default) — exact up to one documented approximation:
  The fine grid is cut into 16³ blocks, those into 4³ sub-blocks. For every (block, view), interval
  arithmetic on the projection (``cameras.box_pixel_bounds``) gives a pixel rectangle holding every
  bilinear tap of the block's voxel centres, and summed-area tables of per-cell counts (8×8-pixel
  cells) of "matte > eps" and "matte < 1" say whether the matte is ≤ eps (factor exactly log eps)
  or ≥ 1 (factor exactly 0) over all of it: the view is then CONSTANT on the block, as it is on a
  block it does not see at all (the outside policy). A block whose views are all constant has a
  known occupancy and enters the output through the column sums of ``A``; the others are refined
  to sub-blocks, and only the (sub-block, view) pairs that are still not constant are sampled voxel
  by voxel, by the definition above. The one approximation: a (sub-)block whose occupancy is
  certainly ``≤ skip_below`` (default 1e-6 = eps, i.e. some view is ≤ eps under all of it) while
  not known is read as 0, so the output differs from the definition by at most ``skip_below``
  (weights are a mean) plus float32 rounding (~1e-6; 1.0e-6 measured at the benchmark's scale).
  Work is chunked in ``lax.while_loop``s with static shapes, so memory is bounded whatever the
  scene; mattes with no exact 0/1 regions (raw soft mattes) degrade towards the dense cost, never
  to a wrong value.
``method="dense"`` evaluates every voxel (in x-slabs) and is the jit reference of the definition.

NaN in a matte propagates to the output where it is read (a NaN pixel never counts as flat).

XLA:CPU notes (jax 0.10), each measured on this code: reductions over a leading axis, tiny
(N, 3) @ (3, 3) dots, log-step scans and gathers whose index math is fused in were each 5-50×
slower than the forms used here (unrolled sums, written-out products, loop-carried taps).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from tcjax import cameras as cm
from tcjax.rotations import vertical_rotation

EPS = 1e-6
OutsidePolicy = Literal["unknown", "empty"]
OUTSIDE_POLICIES = ("unknown", "empty")

_BLOCK = 16  # coarse block edge, fine voxels
_SUB = 4  # sub-block edge, fine voxels (_BLOCK // _SUB sub-blocks per axis)
_CELL_BITS = 3
_CELL = 2**_CELL_BITS  # pixels per side of the cells whose counts bound a block's footprint
# Safety margins of the block classification against float32 rounding of the per-voxel path:
# a block is "wholly inside" a view only with this much room (pixels / metres).
_PIXEL_MARGIN = 0.05
_DEPTH_MARGIN = 1e-4


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VoxelGrid:
    """A cube of ``n³`` voxels of edge ``voxel_size`` (m) centred on ``centre`` (3,) metres.

    ``n = round(extent / voxel_size)``; the grid's true edge is ``n · voxel_size`` (``edge``).
    Voxel ``[i, j, k]`` sits at ``centre + (idx − (n−1)/2) · voxel_size`` along world x, y, z.
    """

    centre: jax.Array
    extent: float = dataclasses.field(metadata=dict(static=True), default=2.0)
    voxel_size: float = dataclasses.field(metadata=dict(static=True), default=0.01)

    def __post_init__(self):
        if self.voxel_size <= 0 or self.extent <= 0:
            raise ValueError(
                f"extent, voxel_size: expected positive metres, got {self.extent}, "
                f"{self.voxel_size}"
            )
        # Pytree transforms rebuild the class with placeholder leaves; check real arrays only.
        shape = getattr(self.centre, "shape", (3,))
        if tuple(shape) != (3,):
            raise ValueError(f"centre: expected shape (3,), got {tuple(shape)}")

    @property
    def n(self) -> int:
        return max(1, int(round(self.extent / self.voxel_size)))

    @property
    def edge(self) -> float:
        return self.n * self.voxel_size

    def axis_offsets(self) -> np.ndarray:
        """Voxel-centre offsets from ``centre`` along one axis, (n,) metres (float64)."""
        return (np.arange(self.n) - (self.n - 1) / 2) * self.voxel_size

    def voxel_centres(self) -> jax.Array:
        """Centres of all voxels (n, n, n, 3), metres; materialises n³ points (small grids)."""
        a = jnp.asarray(self.axis_offsets(), dtype=jnp.float32)
        grid = jnp.stack(jnp.meshgrid(a, a, a, indexing="ij"), axis=-1)
        return grid + jnp.asarray(self.centre, dtype=jnp.float32)


def gaussian_downsample_matrix(
    n: int, voxel_size: float, out_size: int, sigma_out_voxels: float = 0.5, truncate: float = 4.0
) -> np.ndarray:
    """The 1-D down-sampling weights ``A`` (out_size, n), float64, rows summing to 1 (step 4 above).

    ``A[o, i] ∝ exp(−(p_o − q_i)² / 2σ²)`` for ``|p_o − q_i| ≤ truncate·σ`` (else 0), where ``q_i``
    and ``p_o`` are the fine and output voxel centres relative to the grid centre.
    """
    if not 1 <= out_size <= n:
        raise ValueError(f"out_size: expected 1 <= out_size <= n = {n}, got {out_size}")
    if sigma_out_voxels <= 0 or truncate <= 0:
        raise ValueError(
            f"sigma_out_voxels, truncate: expected positive, got {sigma_out_voxels}, {truncate}"
        )
    out_voxel = n * voxel_size / out_size
    q = (np.arange(n) - (n - 1) / 2) * voxel_size
    p = (np.arange(out_size) - (out_size - 1) / 2) * out_voxel
    sigma = sigma_out_voxels * out_voxel
    d = p[:, None] - q[None, :]
    w = np.exp(-0.5 * (d / sigma) ** 2) * (np.abs(d) <= truncate * sigma)
    if np.any(w.sum(1) == 0):
        raise ValueError("sigma_out_voxels: too small, an output voxel has no fine voxel in reach")
    return w / w.sum(1, keepdims=True)


# ----------------------------------------------------------------------------------------------
# The per-voxel definition (steps 2–3)
# ----------------------------------------------------------------------------------------------


def _outside_log(outside: str, eps: float) -> float:
    if outside not in OUTSIDE_POLICIES:
        raise ValueError(f"outside: expected one of {OUTSIDE_POLICIES}, got {outside!r}")
    return 0.0 if outside == "unknown" else math.log(eps)


class _Taps(NamedTuple):
    """Where one view reads its matte for N points: flat index of the top-left tap and weights."""

    i00: jax.Array  # (N,) int32 into all views' mattes, flattened
    fu: jax.Array  # (N,) weight of the right-hand column
    fv: jax.Array  # (N,) weight of the lower row
    sees: jax.Array  # (N,) bool: z > 0 and inside the image
    bad: jax.Array  # (N,) bool: NaN point or camera


def _view_taps(cam: cm.Camera, base: jax.Array, X_Nx3: jax.Array) -> _Taps:
    """Bilinear taps of one view (matte starting at flat index ``base``) for world points."""
    H, W = cam.height, cam.width
    uv, z = cm.project(cam, X_Nx3)
    u, v = uv[:, 0], uv[:, 1]
    sees = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    # NaN rays (NaN camera or point) fail every comparison; keep them NaN, not "outside".
    bad = jnp.isnan(z) | ((z > 0) & (jnp.isnan(u) | jnp.isnan(v)))
    # Indices must be sane even where the view does not see the point: the gathers promise bounds.
    u = jnp.where(sees, u, 0.0)
    v = jnp.where(sees, v, 0.0)
    u0 = jnp.minimum(jnp.floor(u), W - 2)
    v0 = jnp.minimum(jnp.floor(v), H - 2)
    i00 = base + v0.astype(jnp.int32) * W + u0.astype(jnp.int32)
    return _Taps(i00, u - u0, v - v0, sees, bad)


def _blend_log(mattes_flat: jax.Array, taps: _Taps, W: int, outside_log: float,
               eps: float) -> jax.Array:
    """The log factor at the taps: ``log(clip(bilinear, eps, 1))``, or the outside policy."""

    def tap(offset):
        return mattes_flat.at[taps.i00 + offset].get(mode="promise_in_bounds")

    fu, fv = taps.fu, taps.fv
    top = tap(0) * (1 - fu) + tap(1) * fu
    bottom = tap(W) * (1 - fu) + tap(W + 1) * fu
    log_p = jnp.log(jnp.clip(top * (1 - fv) + bottom * fv, eps, 1.0))
    return jnp.where(taps.bad, jnp.nan, jnp.where(taps.sees, log_p, outside_log))


def _log_occupancy(
    mattes_CxHxW: jax.Array, cameras: cm.Camera, X_Nx3: jax.Array, outside_log: float, eps: float
) -> tuple[jax.Array, jax.Array]:
    """Σ over views of log factors (N,) and the number of views that see each point (N,).

    A loop over views, software-pipelined: the taps of view c+1 are computed while view c is
    read, so XLA keeps them in the loop carry. Fused into the four gathers instead, the projection
    ran once per tap; and a vmap over views summed by a reduction over the leading axis, which
    XLA:CPU (jax 0.10) does some 20× slower than a running sum.
    """
    C, H, W = mattes_CxHxW.shape
    flat = mattes_CxHxW.reshape(-1)

    def taps_of(c):
        cam = jax.tree.map(lambda a: a[c], cameras)
        return _view_taps(cam, c * (H * W), X_Nx3)

    def step(c, carry):
        total, seen, taps = carry
        upcoming = taps_of(jnp.minimum(c + 1, C - 1))
        total = total + _blend_log(flat, taps, W, outside_log, eps)
        return total, seen + taps.sees.astype(jnp.int32), upcoming

    zeros = jnp.zeros(X_Nx3.shape[0], jnp.float32)
    total, seen, _ = lax.fori_loop(
        0, C, step, (zeros, zeros.astype(jnp.int32), taps_of(jnp.int32(0)))
    )
    return total, seen


def occupancy_at_points(
    mattes_CxHxW: ArrayLike,
    cameras: cm.Camera,
    X_Nx3: ArrayLike,
    *,
    outside: OutsidePolicy = "unknown",
    eps: float = EPS,
) -> jax.Array:
    """The PVH occupancy (N,) in [0, 1] at arbitrary world points (metres), steps 2–3 above.

    ``mattes_CxHxW`` float in [0, 1] (or uint8, read as /255), ``cameras`` stacked (C).
    """
    mattes = _as_float(_check_mattes(mattes_CxHxW, cameras, batched=False))
    X = cm._check_points(X_Nx3, "X_Nx3", 3).astype(jnp.float32)
    log_occ, _ = _log_occupancy(mattes, cameras, X, _outside_log(outside, eps), eps)
    return jnp.exp(log_occ)


# ----------------------------------------------------------------------------------------------
# Static plan (filter matrices, block tables) and the per-frame cell tables
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Plan:
    n: int
    m: int
    A: np.ndarray  # (m, n_pad) with zero columns for padding voxels
    S: np.ndarray  # (m, nb) column sums of A over each coarse block
    win: np.ndarray  # (nb, R, _BLOCK): rows r0[b] .. r0[b]+R of A's block-b columns
    r0: np.ndarray  # (nb,) int
    coarse_mid: np.ndarray  # (nb,) metres, mid of each coarse block's voxel centres
    sub_rel: np.ndarray  # (64, 3) sub-block mids relative to their coarse block's mid
    vox_rel: np.ndarray  # (64, 3) voxel centres relative to their sub-block's mid

    @property
    def nb(self) -> int:
        return self.S.shape[1]

    @property
    def R(self) -> int:
        return self.win.shape[1]


@functools.lru_cache(maxsize=16)
def _plan(n: int, voxel_size: float, m: int, sigma_out_voxels: float, truncate: float) -> _Plan:
    A = gaussian_downsample_matrix(n, voxel_size, m, sigma_out_voxels, truncate)
    nb = -(-n // _BLOCK)
    n_pad = nb * _BLOCK
    A_pad = np.zeros((m, n_pad))
    A_pad[:, :n] = A
    cols = A_pad.reshape(m, nb, _BLOCK)
    touched = cols.any(-1)  # (m, nb): output rows a block reaches
    r0 = np.array([np.flatnonzero(touched[:, b]).min() if touched[:, b].any() else 0
                   for b in range(nb)])
    r1 = np.array([np.flatnonzero(touched[:, b]).max() if touched[:, b].any() else 0
                   for b in range(nb)])
    R = int((r1 - r0).max()) + 1
    A_ext = np.concatenate([A_pad, np.zeros((R, n_pad))])
    win = np.stack([A_ext[r0[b] : r0[b] + R, b * _BLOCK : (b + 1) * _BLOCK] for b in range(nb)])
    coarse_mid = (np.arange(nb) * _BLOCK + (_BLOCK - 1) / 2 - (n - 1) / 2) * voxel_size
    per = _BLOCK // _SUB
    s = (np.arange(per) * _SUB + (_SUB - 1) / 2 - (_BLOCK - 1) / 2) * voxel_size
    vx = (np.arange(_SUB) - (_SUB - 1) / 2) * voxel_size
    return _Plan(
        n=n, m=m, A=A_pad, S=cols.sum(-1), win=win, r0=r0, coarse_mid=coarse_mid,
        sub_rel=_cube_offsets(s), vox_rel=_cube_offsets(vx),
    )


def _cube_offsets(a: np.ndarray) -> np.ndarray:
    """All (len(a)³, 3) combinations of ``a`` along x, y, z, x slowest (row-major ``[i, j, k]``)."""
    return np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)


def _flat_tables(mattes_CxHxW: jax.Array, eps: float) -> jax.Array:
    """Summed-area tables of per-cell pixel counts, flattened from (wc, 2C, hc) int32.

    Cells are ``_CELL``×``_CELL`` pixels; ``hc, wc`` cells per column and row. Planes ``0..C−1``
    count the pixels above ``eps`` (the matte is not "zero" there), planes ``C..2C−1`` the pixels
    below 1 (not "one"). Entry ``[c, p, r]`` sums cells ``0..r × 0..c``. A rectangle with no pixel
    above eps has a log factor of exactly ``log(eps)`` wherever it is sampled; one with none below
    1, exactly 0.
    """
    C, H, W = mattes_CxHxW.shape
    hc, wc = -(-H // _CELL), -(-W // _CELL)
    # Both indicators in one int32 so the full-resolution mattes are read once; a cell counts at
    # most _CELL² pixels, so base _CELL² + 1 keeps the two counts apart. Written as negations so
    # that a NaN pixel counts in both: its blocks are never flat and the NaN reaches the output
    # through the exact per-voxel path.
    base = _CELL * _CELL + 1
    not_zero = ~(mattes_CxHxW <= eps)
    not_one = ~(mattes_CxHxW >= 1)
    code = not_zero.astype(jnp.int32) + base * not_one.astype(jnp.int32)
    if (hc * _CELL, wc * _CELL) != (H, W):
        code = jnp.pad(code, ((0, 0), (0, hc * _CELL - H), (0, wc * _CELL - W)))
    cells = code.reshape(C, hc, _CELL, wc, _CELL).sum(axis=(2, 4))
    counts = jnp.concatenate([cells % base, cells // base])  # (2C, hc, wc)

    # Prefix sums as loops over rows, then over columns, with the scanned axis leading and a long
    # minor axis: XLA:CPU's cumsum (a reduce-window), log-step scans (fused into exponential
    # recomputation) and transposes to a short minor axis were each 5-20× slower.
    def running(total, row):
        total = total + row
        return total, total

    rows = jnp.moveaxis(counts, 1, 0)  # (hc, 2C, wc)
    _, down = lax.scan(running, jnp.zeros_like(rows[0]), rows)
    cols = jnp.transpose(down, (2, 1, 0))  # (wc, 2C, hc)
    _, table = lax.scan(running, jnp.zeros_like(cols[0]), cols)
    return table.reshape(-1)


def _rect_counts(tables: jax.Array, shape: tuple[int, int, int], plane, r0, r1, c0,
                 c1) -> jax.Array:
    """Pixel counts of table ``plane`` over inclusive cell rectangles rows r0..r1, cols c0..c1."""
    C, hc, wc = shape

    def at(r, c):  # sum of cells [0, r) × [0, c)
        value = tables[((c - 1) * 2 * C + plane) * hc + (r - 1)]
        return jnp.where((r > 0) & (c > 0), value, 0)

    return at(r1 + 1, c1 + 1) - at(r0, c1 + 1) - at(r1 + 1, c0) + at(r0, c0)


def _box_rects(
    cam: cm.Camera, mids_Bx3: jax.Array, half: float
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Where one view sees B cubic boxes (voxel-centre mids ± half, metres).

    Returns pixel rectangles ``r0, r1, c0, c1`` (B,) int32 holding every bilinear tap of every
    point of a box that lies wholly ``inside`` the view (B,) bool, and ``unseen`` (B,) bool for a
    box the view sees none of (behind the camera or off the image). Boxes neither inside nor
    unseen are partly seen; their rectangles are 0.
    """
    H, W = cam.height, cam.width
    uv_lo, uv_hi, z_lo, z_hi = cm.box_pixel_bounds(cam, mids_Bx3, jnp.full(3, half, jnp.float32))
    u_lo, v_lo, u_hi, v_hi = uv_lo[:, 0], uv_lo[:, 1], uv_hi[:, 0], uv_hi[:, 1]
    m = _PIXEL_MARGIN
    front = z_lo > _DEPTH_MARGIN
    inside = front & (u_lo >= m) & (u_hi <= W - 1 - m) & (v_lo >= m) & (v_hi <= H - 1 - m)
    off_image = (u_hi < -m) | (u_lo > W - 1 + m) | (v_hi < -m) | (v_lo > H - 1 + m)
    unseen = (z_hi < -_DEPTH_MARGIN) | (front & off_image)

    def pixel_range(lo, hi, size):
        # Bilinear taps of any u in [lo, hi] lie in [⌊lo⌋, ⌊hi⌋+1] (the margin covers rounding).
        a = jnp.where(inside, jnp.floor(lo - m), 0).clip(0, size - 1).astype(jnp.int32)
        b = jnp.where(inside, jnp.floor(hi + m) + 1, 0).clip(0, size - 1).astype(jnp.int32)
        return a, b

    c0, c1 = pixel_range(u_lo, u_hi, W)
    r0, r1 = pixel_range(v_lo, v_hi, H)
    return r0, r1, c0, c1, inside, unseen


def _box_log_bounds(
    cameras: cm.Camera,
    tables: jax.Array,
    mids_Bx3: jax.Array,
    half: float,
    outside_log: float,
    eps: float,
) -> tuple[jax.Array, jax.Array]:
    """Bounds ``lo, hi`` (B, C) of each view's log factor over every voxel centre of B boxes.

    ``tables``: ``_flat_tables`` of the frame. ``lo == hi`` exactly when the factor is the same for
    all of a box's voxels: the matte is ≤ eps (or ≥ 1) under the whole footprint, or the view
    sees none of the box.
    """
    C = cm.num_cameras(cameras)
    shape = (C, -(-cameras.height // _CELL), -(-cameras.width // _CELL))
    # The rectangles come out of a loop over views so that XLA materialises them: fused into the
    # table look-ups, the interval arithmetic was re-run for every look-up (measured 5-10×).
    # Views stay the major axis (C, B) until the end: neighbouring boxes then read neighbouring
    # table entries of one view, which matters because the look-ups are memory-latency bound.
    r0, r1, c0, c1, inside, unseen = lax.map(lambda cam: _box_rects(cam, mids_Bx3, half), cameras)
    view = jnp.arange(C, dtype=jnp.int32)[:, None]
    cells = (r0 >> _CELL_BITS, r1 >> _CELL_BITS, c0 >> _CELL_BITS, c1 >> _CELL_BITS)
    zero = inside & (_rect_counts(tables, shape, view, *cells) == 0)
    one = inside & (_rect_counts(tables, shape, C + view, *cells) == 0)
    log_eps = math.log(eps)
    lo = jnp.where(unseen, outside_log, jnp.where(one, 0.0, log_eps))
    hi = jnp.where(unseen, outside_log, jnp.where(zero, log_eps, 0.0))
    return lo.T, hi.T


# ----------------------------------------------------------------------------------------------
# One frame: dense reference and sparse fast path
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Config:
    n: int
    voxel_size: float
    out_size: int
    eps: float
    sigma_out_voxels: float
    truncate: float
    skip_below: float
    chunk_blocks: int
    chunk_pairs: int
    method: str

    @property
    def plan(self) -> _Plan:
        return _plan(self.n, self.voxel_size, self.out_size, self.sigma_out_voxels, self.truncate)



def _separable(A: jax.Array, vol: jax.Array) -> jax.Array:
    """``A ⊗ A ⊗ A`` applied to a cube (k, k, k) with A (m, k) → (m, m, m)."""
    vol = jnp.einsum("ai,ijk->ajk", A, vol)
    vol = jnp.einsum("bj,ajk->abk", A, vol)
    return jnp.einsum("ck,abk->abc", A, vol)


def _pvh_dense_frame(mattes, cameras, centre, outside_log, cfg: _Config) -> jax.Array:
    plan = cfg.plan
    n_pad = plan.A.shape[1]
    q = jnp.asarray((np.arange(n_pad) - (cfg.n - 1) / 2) * cfg.voxel_size, jnp.float32)
    slab = _BLOCK // _SUB
    A = jnp.asarray(plan.A, jnp.float32)
    yz = jnp.stack(jnp.meshgrid(q, q, indexing="ij"), axis=-1).reshape(-1, 2)

    def step(i, partial_mxn_pad):
        xs = lax.dynamic_slice(q, (i * slab,), (slab,))
        X = jnp.concatenate(
            [jnp.repeat(xs, yz.shape[0])[:, None], jnp.tile(yz, (slab, 1))], axis=1
        ) + centre
        log_occ, _ = _log_occupancy(mattes, cameras, X, outside_log, cfg.eps)
        occ = jnp.exp(log_occ).reshape(slab, n_pad, n_pad)
        a = lax.dynamic_slice(A, (0, i * slab), (plan.m, slab))
        return partial_mxn_pad + jnp.einsum("ai,ijk->ajk", a, occ)

    partial = lax.fori_loop(0, n_pad // slab, step, jnp.zeros((plan.m, n_pad, n_pad), jnp.float32))
    partial = jnp.einsum("bj,ajk->abk", A, partial)
    return jnp.einsum("ck,abk->abc", A, partial)


def _pvh_sparse_frame(mattes, cameras, centre, outside_log, cfg: _Config) -> jax.Array:
    plan = cfg.plan
    C, H, W = mattes.shape
    nb, m, R = plan.nb, plan.m, plan.R
    K1, K2 = cfg.chunk_blocks, cfg.chunk_pairs
    log_skip = math.log(cfg.skip_below)
    flat = mattes.reshape(-1)
    tables = _flat_tables(mattes, cfg.eps)
    def bounds(mids_Bx3, half):
        return _box_log_bounds(cameras, tables, mids_Bx3, half, outside_log, cfg.eps)


    # Coarse blocks: which are known, which need refining.
    cm1 = jnp.asarray(_cube_offsets(plan.coarse_mid), jnp.float32) + centre  # (nb³, 3)
    half1 = (_BLOCK - 1) / 2 * cfg.voxel_size
    lo1, hi1 = bounds(cm1, half1)
    flat1 = lo1 == hi1
    known1 = flat1.all(-1)
    occ_known = jnp.where(known1, jnp.exp(jnp.where(flat1, lo1, 0.0).sum(-1)), 0.0)
    out = _separable(jnp.asarray(plan.S, jnp.float32), occ_known.reshape(nb, nb, nb))
    refine = ~known1 & ~(hi1.sum(-1) <= log_skip)  # NaN bounds refine
    B = nb**3
    n_slots = -(-B // K1) * K1
    ids = jnp.nonzero(refine, size=n_slots, fill_value=0)[0]
    n_refine = refine.sum()

    sub_rel = jnp.asarray(plan.sub_rel, jnp.float32)
    vox_rel = jnp.asarray(plan.vox_rel, jnp.float32)
    win = jnp.asarray(plan.win, jnp.float32)
    r0 = jnp.asarray(plan.r0, jnp.int32)
    n_sub = sub_rel.shape[0]
    half2 = (_SUB - 1) / 2 * cfg.voxel_size
    bases = jnp.arange(C, dtype=jnp.int32) * (H * W)

    def chunk(i, out_pad):
        blk = lax.dynamic_slice(ids, (i * K1,), (K1,))
        ok = i * K1 + jnp.arange(K1) < n_refine
        mids = (cm1[blk][:, None, :] + sub_rel).reshape(-1, 3)  # (K1·64, 3)
        lo2, hi2 = bounds(mids, half2)
        # Both bound the same factor: intersect, so a view flat over a block stays flat inside it.
        lo2 = jnp.maximum(lo2, jnp.repeat(lo1[blk], n_sub, axis=0))
        hi2 = jnp.minimum(hi2, jnp.repeat(hi1[blk], n_sub, axis=0))
        flat2 = lo2 == hi2
        log_known2 = jnp.where(flat2, lo2, 0.0).sum(-1)
        mixed2 = ~flat2.all(-1)
        drop2 = mixed2 & (hi2.sum(-1) <= log_skip)
        ok2 = jnp.repeat(ok, n_sub)
        # Pairs in view-major order: consecutive samples then read nearby pixels of one matte.
        pairs = (~flat2 & (~drop2 & ok2)[:, None]).T.reshape(-1)
        n_pairs = pairs.sum()
        pair_slots = -(-pairs.shape[0] // K2) * K2
        pid = jnp.nonzero(pairs, size=pair_slots, fill_value=0)[0]
        dump = mids.shape[0]

        def pair_taps(j):
            p = lax.dynamic_slice(pid, (j * K2,), (K2,))
            view, sub = p // dump, p % dump
            X = mids[sub][:, None, :] + vox_rel  # (K2, 64, 3)
            cam = jax.tree.map(lambda a: a[view], cameras)
            return sub, jax.vmap(_view_taps)(cam, bases[view], X)

        def sample(j, carry):
            # Software-pipelined: the taps of chunk j were computed in the previous iteration, so
            # XLA holds them in the loop carry instead of fusing the projection into each of the
            # four gathers (which ran the projection four times per sample, ~2× slower overall).
            acc, (sub, taps) = carry
            upcoming = pair_taps(j + 1)
            logs = _blend_log(flat, taps, W, outside_log, cfg.eps)
            sub = jnp.where(j * K2 + jnp.arange(K2) < n_pairs, sub, dump)
            return acc.at[sub].add(logs), upcoming

        acc, _ = lax.fori_loop(
            0, -(-n_pairs // K2), sample,
            (jnp.zeros((dump + 1, vox_rel.shape[0]), jnp.float32), pair_taps(0)),
        )
        occ = jnp.exp(log_known2[:, None] + acc[:-1])
        occ = jnp.where((drop2 | ~ok2)[:, None], 0.0, occ)
        per, s = _BLOCK // _SUB, _SUB
        occ = occ.reshape(K1, per, per, per, s, s, s).transpose(0, 1, 4, 2, 5, 3, 6)
        occ = occ.reshape(K1, _BLOCK, _BLOCK, _BLOCK)
        b = jnp.stack([blk // (nb * nb), (blk // nb) % nb, blk % nb], axis=-1)  # (K1, 3)
        wx, wy, wz = win[b[:, 0]], win[b[:, 1]], win[b[:, 2]]
        t = jnp.einsum("kai,kijl->kajl", wx, occ)
        t = jnp.einsum("kbj,kajl->kabl", wy, t)
        t = jnp.einsum("kcl,kabl->kabc", wz, t)
        rows = r0[b][:, :, None] + jnp.arange(R)  # (K1, 3, R)
        return out_pad.at[
            rows[:, 0, :, None, None], rows[:, 1, None, :, None], rows[:, 2, None, None, :]
        ].add(t)

    out_pad = lax.fori_loop(0, -(-n_refine // K1), chunk, jnp.zeros((m + R,) * 3, jnp.float32))
    return out + out_pad[:m, :m, :m]


@functools.partial(jax.jit, static_argnames=("cfg",))
def _pvh_frames(mattes, cameras, centres, outside_log, cfg: _Config) -> jax.Array:
    """(C,H,W) mattes with a (3,) centre, or (T,C,H,W) with (T,3) looped over frames."""
    frame = _pvh_sparse_frame if cfg.method == "sparse" else _pvh_dense_frame

    def one(args):
        m, centre = args
        return jnp.clip(frame(_as_float(m), cameras, centre, outside_log, cfg), 0.0, 1.0)

    # A single frame stays unbatched: adding the axis outside jit would copy the mattes.
    if mattes.ndim == 3:
        return one((mattes, centres.astype(jnp.float32)))
    return lax.map(one, (mattes, centres.astype(jnp.float32)))


def _check_cameras(cameras: cm.Camera) -> int:
    C = cm.num_cameras(cameras)
    if C == 0:
        raise ValueError("cameras: expected stacked cameras (see stack_cameras), got a single one")
    return C


def _check_mattes(mattes: ArrayLike, cameras: cm.Camera, batched: bool | None) -> jax.Array:
    """Validates (C,H,W) or (T,C,H,W) mattes against the rig; returns them as an array."""
    C = _check_cameras(cameras)
    mattes = jnp.asarray(mattes)
    ndims = {False: (3,), True: (4,), None: (3, 4)}[batched]
    expected = (C, cameras.height, cameras.width)
    name = "mattes_CxHxW" if ndims == (3,) else "mattes"
    if mattes.ndim not in ndims or tuple(mattes.shape[-3:]) != expected:
        lead = {(3,): "", (4,): "T, ", (3, 4): "[T,] "}[ndims]
        raise ValueError(f"{name}: expected shape ({lead}{', '.join(map(str, expected))}), "
                         f"got {mattes.shape}")
    if mattes.dtype != jnp.uint8 and not jnp.issubdtype(mattes.dtype, jnp.floating):
        raise ValueError(f"{name}: expected float in [0, 1] or uint8, got dtype {mattes.dtype}")
    return mattes


def _as_float(mattes: jax.Array) -> jax.Array:
    """uint8 mattes → float32 /255; float mattes → float32."""
    if mattes.dtype == jnp.uint8:
        return mattes.astype(jnp.float32) / 255.0
    return mattes.astype(jnp.float32)


def pvh_volume(
    mattes: ArrayLike,
    cameras: cm.Camera,
    centre: ArrayLike,
    extent: float = 2.0,
    voxel_size: float = 0.01,
    out_size: int = 30,
    *,
    outside: OutsidePolicy = "unknown",
    eps: float = EPS,
    sigma_out_voxels: float = 0.5,
    truncate: float = 4.0,
    method: Literal["sparse", "dense"] = "sparse",
    skip_below: float = EPS,
    chunk_blocks: int = 32,
    chunk_pairs: int = 1024,
) -> jax.Array:
    """PVH volume(s) (out_size³) float32 in [0, 1], world x, y, z axes (module docstring).

    Args:
      mattes: soft foreground mattes ``(C, H, W)`` or a batch of frames ``(T, C, H, W)``, float in
        [0, 1] (uint8 is read as /255); ``H, W`` must match ``cameras``.
      cameras: C stacked cameras (``stack_cameras``).
      centre: grid centre ``(3,)`` or one per frame ``(T, 3)``, metres.
      extent, voxel_size: cube edge and fine voxel edge, metres (n = round(extent / voxel_size)).
      out_size: output voxels per axis.
      outside: policy for views that do not see a voxel: "unknown" (ignore the view) or "empty".
      eps: lower clip of the matte before the log.
      sigma_out_voxels, truncate: the down-sampling Gaussian, in output voxels and in sigmas.
      method: "sparse" (coarse-to-fine, default) or "dense" (every voxel; the jit reference).
      skip_below: sparse only; blocks certainly below this occupancy are read as 0 (the only
        approximation; output error ≤ skip_below).
      chunk_blocks, chunk_pairs: sparse only; coarse blocks and (sub-block, view) pairs per chunk,
        which bound memory (about ``chunk_pairs · 64 · 60`` bytes of temporaries) not results.

    Returns:
      ``(out_size, out_size, out_size)``, or ``(T, out_size, out_size, out_size)`` for a batch.
    """
    mattes = _check_mattes(mattes, cameras, batched=None)
    centre = jnp.asarray(centre, dtype=jnp.float32)
    batched = mattes.ndim == 4
    T = mattes.shape[0] if batched else None
    want = (T, 3) if batched else (3,)
    if centre.shape != want:
        raise ValueError(f"centre: expected shape {want} to match mattes {mattes.shape}, "
                         f"got {centre.shape}")
    if method not in ("sparse", "dense"):
        raise ValueError(f"method: expected 'sparse' or 'dense', got {method!r}")
    if not (0 < eps < 1) or skip_below < 0:
        raise ValueError(f"eps, skip_below: expected 0 < eps < 1, skip_below ≥ 0, got {eps}, "
                         f"{skip_below}")
    if chunk_blocks < 1 or chunk_pairs < 1:
        raise ValueError(f"chunk_blocks, chunk_pairs: expected ≥ 1, got {chunk_blocks}, "
                         f"{chunk_pairs}")
    grid = VoxelGrid(jnp.zeros(3), extent, voxel_size)
    cfg = _Config(
        n=grid.n, voxel_size=float(voxel_size), out_size=int(out_size),
        eps=float(eps), sigma_out_voxels=float(sigma_out_voxels), truncate=float(truncate),
        skip_below=float(max(skip_below, 1e-38)), chunk_blocks=int(chunk_blocks),
        chunk_pairs=int(chunk_pairs), method=method,
    )
    cfg.plan  # noqa: B018 — validates out_size and sigma before tracing
    # The policy is a traced value, so both policies share one compilation.
    outside_log = jnp.float32(_outside_log(outside, eps))
    return _pvh_frames(mattes, cameras, centre, outside_log, cfg)


# ----------------------------------------------------------------------------------------------
# Centre finder and augmentation
# ----------------------------------------------------------------------------------------------


def _average_pool(mattes_CxHxW: jax.Array, k: int) -> jax.Array:
    """k×k box average (C, ⌊H/k⌋, ⌊W/k⌋); the few rows/columns past a multiple of k are dropped."""
    C, H, W = mattes_CxHxW.shape
    h, w = H // k, W // k
    return mattes_CxHxW[:, : h * k, : w * k].reshape(C, h, k, w, k).mean(axis=(2, 4))


@functools.partial(jax.jit, static_argnames=("shape", "voxel_size", "pool", "threshold",
                                             "min_views", "chunk"))
def _find_centres(mattes, cameras, lo_3, outside_log, shape, voxel_size, pool, threshold,
                  min_views, chunk):
    H, W = mattes.shape[-2:]
    # A pooled pixel j averages pixels [j·pool, (j+1)·pool): scale_image's centre rule, floor size.
    small = dataclasses.replace(cm.scale_image(cameras, 1.0 / pool), width=W // pool,
                                height=H // pool)
    axes = [jnp.arange(s, dtype=jnp.float32) * voxel_size for s in shape]
    X = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) + lo_3
    n = X.shape[0]
    X = jnp.pad(X, ((0, -n % chunk), (0, 0)), mode="edge").reshape(-1, chunk, 3)
    def one(mattes):
        m = _average_pool(_as_float(mattes), pool)

        def occ(Xc):
            log_occ, seen = _log_occupancy(m, small, Xc, outside_log, EPS)
            occ = jnp.exp(log_occ)
            return jnp.where((seen >= min_views) & (occ >= threshold), occ, 0.0)

        w = lax.map(occ, X).reshape(-1)[:n]
        total = w.sum()
        centroid = w @ X.reshape(-1, 3)[:n] / total
        return jnp.where(total > 0, centroid, jnp.nan)

    return one(mattes) if mattes.ndim == 3 else lax.map(one, mattes)


def find_performer_centre(
    mattes: ArrayLike,
    cameras: cm.Camera,
    search_lo_3: ArrayLike,
    search_hi_3: ArrayLike,
    *,
    voxel_size: float = 0.08,
    pool: int = 8,
    threshold: float = 0.5,
    min_views: int | None = None,
    outside: OutsidePolicy = "unknown",
) -> jax.Array:
    """Performer centre (3,) or (T, 3), metres, from mattes alone (no ground truth).

    A coarse PVH (``voxel_size`` voxels over the box ``search_lo_3 .. search_hi_3``, metres) is
    built from mattes box-averaged by ``pool`` (so thin limbs are not lost between voxel centres;
    the cameras are rescaled with ``scale_image``). The centre is the occupancy-weighted centroid of
    the voxels with occupancy ≥ ``threshold`` that at least ``min_views`` views see (default:
    half the views, which keeps unseen corners of the box — occupancy 1 under "unknown" — out).
    NaN where no voxel qualifies.
    """
    C = _check_cameras(cameras)
    mattes = _check_mattes(mattes, cameras, batched=None)
    lo = cm._check_vector(search_lo_3, "search_lo_3")
    hi = cm._check_vector(search_hi_3, "search_hi_3")
    if not bool(jnp.all(hi > lo)):
        raise ValueError(f"search_hi_3: expected > search_lo_3 = {lo}, got {hi}")
    if pool < 1 or cameras.width // pool < 2 or cameras.height // pool < 2:
        raise ValueError(f"pool: expected ≥ 1 leaving images of at least 2×2, got {pool}")
    shape = tuple(int(s) for s in np.floor(np.asarray(hi - lo) / voxel_size).astype(int) + 1)
    min_views = (C + 1) // 2 if min_views is None else int(min_views)
    return _find_centres(mattes, cameras, lo.astype(jnp.float32),
                         jnp.float32(_outside_log(outside, EPS)), shape, float(voxel_size),
                         int(pool), float(threshold), min_views, 16384)


def rotate_volume_about_vertical(volume_DxHxW: ArrayLike, theta: ArrayLike) -> jax.Array:
    """The volume of the world turned by ``theta`` radians about +y through the grid centre.

    Axes are world x, y, z (``volume[i, j, k]``) with cubic voxels. Output voxel p takes the input,
    trilinearly, at ``Rᵀ (p − c) + c`` with ``R = rotations.vertical_rotation(theta)`` and ``c``
    the grid centre; what comes from outside the grid is 0. A point ``X`` of the scene appears at
    ``R (X − c) + c``: rotate joints with the same R about the grid centre for augmentation.
    """
    vol = jnp.asarray(volume_DxHxW)
    if vol.ndim != 3:
        raise ValueError(f"volume_DxHxW: expected 3 dimensions, got shape {vol.shape}")
    if not jnp.issubdtype(vol.dtype, jnp.floating):
        vol = vol.astype(jnp.float32)
    theta = jnp.asarray(theta, dtype=vol.dtype)
    if theta.shape != ():
        raise ValueError(f"theta: expected a scalar, got shape {theta.shape}")
    R = vertical_rotation(theta).astype(vol.dtype)
    c = (jnp.asarray(vol.shape, vol.dtype) - 1) / 2
    idx = jnp.stack(jnp.meshgrid(*[jnp.arange(s, dtype=vol.dtype) for s in vol.shape],
                                 indexing="ij"), axis=-1)
    src = (idx - c) @ R + c  # row-vector form of Rᵀ (p − c)
    coords = [src[..., a] for a in range(3)]
    return jax.scipy.ndimage.map_coordinates(vol, coords, order=1, mode="constant", cval=0.0)
