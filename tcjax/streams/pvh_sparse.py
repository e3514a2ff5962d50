"""The PVH's exact coarse-to-fine fast path (``tcjax.streams.pvh.pvh_volume(method="sparse")``).

Internal to ``tcjax.streams.pvh``, whose docstring defines the volume this computes. The fine grid
is cut into ``BLOCK``³ blocks (16³), those into ``SUB``³ sub-blocks (4³). For every (block, view),
interval arithmetic on the projection (``cameras.box_pixel_bounds``) gives a pixel rectangle holding
every bilinear tap of the block's voxel centres, and summed-area tables of per-cell counts
(``CELL``² = 8×8-pixel cells) of "matte > eps" and "matte < 1" say whether the matte is ≤ eps
(factor exactly log eps) or ≥ 1 (factor exactly 0) over all of it: the view is then CONSTANT on the
block, as it is on a block it does not see at all (the outside policy). A block whose views are all
constant has a known occupancy and enters the output through the column sums of ``A``; the others
are refined to sub-blocks, and only the (sub-block, view) pairs that are still not constant are
sampled voxel by voxel, by the definition (``tcjax.streams.pvh_sampling``). The one approximation: a
(sub-)block whose occupancy is certainly ``≤ skip_below`` (some view is ≤ eps under all of it) while
not known is read as 0, so the output differs from the definition by at most ``skip_below`` (weights
are a mean) plus float32 rounding (~1e-6 at ``benchmarks.pvh_bench``'s scale). Work is chunked
in ``lax.fori_loop``s with static shapes, so memory is bounded whatever the scene; mattes with no
exact 0/1 regions (raw soft mattes) degrade towards the dense cost, never to a wrong value.

NaN in a matte never counts as flat, so it reaches the output through the per-voxel path.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tcjax.geometry import cameras as cm
from tcjax.streams.pvh_sampling import blend_log, view_taps

BLOCK = 16  # coarse block edge, fine voxels
SUB = 4  # sub-block edge, fine voxels (BLOCK // SUB sub-blocks per axis)
CELL_BITS = 3
CELL = 2**CELL_BITS  # pixels per side of the cells whose counts bound a block's footprint
# Safety margins of the block classification against float32 rounding of the per-voxel path:
# a block is "wholly inside" a view only with this much room (pixels / metres).
_PIXEL_MARGIN = 0.05
_DEPTH_MARGIN = 1e-4

# (mids_Bx3, half) → (lo, hi) (B, C): a frame's bounds of each view's log factor over boxes.
Bounds = Callable[[jax.Array, float], tuple[jax.Array, jax.Array]]


# ----------------------------------------------------------------------------------------------
# Static plan: filter matrices and block tables
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BlockPlan:
    """The down-sampling matrix cut into blocks, and the offsets of blocks, sub-blocks, voxels."""

    n: int
    m: int
    A: np.ndarray  # (m, n_pad) with zero columns for padding voxels
    S: np.ndarray  # (m, nb) column sums of A over each coarse block
    win: np.ndarray  # (nb, R, BLOCK): rows r0[b] .. r0[b]+R of A's block-b columns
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


def block_plan(A_mxn: np.ndarray, voxel_size: float) -> BlockPlan:
    """The plan of a grid of n fine voxels of ``voxel_size`` metres per axis, down-sampled to m
    by ``A_mxn`` (``tcjax.streams.pvh.gaussian_downsample_matrix``)."""
    m, n = A_mxn.shape
    nb = -(-n // BLOCK)
    n_pad = nb * BLOCK
    A_pad = np.zeros((m, n_pad))
    A_pad[:, :n] = A_mxn
    cols = A_pad.reshape(m, nb, BLOCK)
    touched = cols.any(-1)  # (m, nb): output rows a block reaches
    r0 = np.array([np.flatnonzero(touched[:, b]).min() if touched[:, b].any() else 0
                   for b in range(nb)])
    r1 = np.array([np.flatnonzero(touched[:, b]).max() if touched[:, b].any() else 0
                   for b in range(nb)])
    R = int((r1 - r0).max()) + 1
    A_ext = np.concatenate([A_pad, np.zeros((R, n_pad))])
    win = np.stack([A_ext[r0[b] : r0[b] + R, b * BLOCK : (b + 1) * BLOCK] for b in range(nb)])
    coarse_mid = (np.arange(nb) * BLOCK + (BLOCK - 1) / 2 - (n - 1) / 2) * voxel_size
    per = BLOCK // SUB
    s = (np.arange(per) * SUB + (SUB - 1) / 2 - (BLOCK - 1) / 2) * voxel_size
    vx = (np.arange(SUB) - (SUB - 1) / 2) * voxel_size
    return BlockPlan(
        n=n, m=m, A=A_pad, S=cols.sum(-1), win=win, r0=r0, coarse_mid=coarse_mid,
        sub_rel=cube_offsets(s), vox_rel=cube_offsets(vx),
    )


def cube_offsets(a: np.ndarray) -> np.ndarray:
    """All (len(a)³, 3) combinations of ``a`` along x, y, z, x slowest (row-major ``[i, j, k]``)."""
    return np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)


# ----------------------------------------------------------------------------------------------
# Per-frame cell tables and the bounds of a view over a box
# ----------------------------------------------------------------------------------------------


def flat_tables(mattes_CxHxW: jax.Array, eps: float) -> jax.Array:
    """Summed-area tables of per-cell pixel counts, flattened from (wc, 2C, hc) int32.

    Cells are ``CELL``×``CELL`` pixels; ``hc, wc`` cells per column and row. Planes ``0..C−1``
    count the pixels above ``eps`` (the matte is not "zero" there), planes ``C..2C−1`` the pixels
    below 1 (not "one"). Entry ``[c, p, r]`` sums cells ``0..r × 0..c``. A rectangle with no pixel
    above eps has a log factor of exactly ``log(eps)`` wherever it is sampled; one with none below
    1, exactly 0.
    """
    C, H, W = mattes_CxHxW.shape
    hc, wc = -(-H // CELL), -(-W // CELL)
    # Both indicators in one int32 so the full-resolution mattes are read once; a cell counts at
    # most CELL² pixels, so base CELL² + 1 keeps the two counts apart. Written as negations so
    # that a NaN pixel counts in both: its blocks are never flat and the NaN reaches the output
    # through the exact per-voxel path.
    base = CELL * CELL + 1
    not_zero = ~(mattes_CxHxW <= eps)
    not_one = ~(mattes_CxHxW >= 1)
    code = not_zero.astype(jnp.int32) + base * not_one.astype(jnp.int32)
    if (hc * CELL, wc * CELL) != (H, W):
        code = jnp.pad(code, ((0, 0), (0, hc * CELL - H), (0, wc * CELL - W)))
    cells = code.reshape(C, hc, CELL, wc, CELL).sum(axis=(2, 4))
    counts = jnp.concatenate([cells % base, cells // base])  # (2C, hc, wc)

    # Prefix sums as loops over rows, then over columns, with the scanned axis leading and a long
    # minor axis: XLA:CPU's cumsum (a reduce-window), log-step scans (fused into exponential
    # recomputation) and transposes to a short minor axis were each several times slower.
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


def box_log_bounds(
    cameras: cm.Camera,
    tables: jax.Array,
    mids_Bx3: jax.Array,
    half: float,
    outside_log: float,
    eps: float,
) -> tuple[jax.Array, jax.Array]:
    """Bounds ``lo, hi`` (B, C) of each view's log factor over every voxel centre of B boxes.

    ``tables``: ``flat_tables`` of the frame. ``lo == hi`` exactly when the factor is the same for
    all of a box's voxels: the matte is ≤ eps (or ≥ 1) under the whole footprint, or the view
    sees none of the box.
    """
    C = cm.num_cameras(cameras)
    shape = (C, -(-cameras.height // CELL), -(-cameras.width // CELL))
    # The rectangles come out of a loop over views so that XLA materialises them: fused into the
    # table look-ups, the interval arithmetic would be re-run for every look-up.
    # Views stay the major axis (C, B) until the end: neighbouring boxes then read neighbouring
    # table entries of one view, which matters because the look-ups are memory-latency bound.
    r0, r1, c0, c1, inside, unseen = lax.map(lambda cam: _box_rects(cam, mids_Bx3, half), cameras)
    view = jnp.arange(C, dtype=jnp.int32)[:, None]
    cells = (r0 >> CELL_BITS, r1 >> CELL_BITS, c0 >> CELL_BITS, c1 >> CELL_BITS)
    zero = inside & (_rect_counts(tables, shape, view, *cells) == 0)
    one = inside & (_rect_counts(tables, shape, C + view, *cells) == 0)
    log_eps = math.log(eps)
    lo = jnp.where(unseen, outside_log, jnp.where(one, 0.0, log_eps))
    hi = jnp.where(unseen, outside_log, jnp.where(zero, log_eps, 0.0))
    return lo.T, hi.T


# ----------------------------------------------------------------------------------------------
# One frame, coarse to fine
# ----------------------------------------------------------------------------------------------


def separable(A: jax.Array, vol: jax.Array) -> jax.Array:
    """``A ⊗ A ⊗ A`` applied to a cube (k, k, k) with A (m, k) → (m, m, m)."""
    vol = jnp.einsum("ai,ijk->ajk", A, vol)
    vol = jnp.einsum("bj,ajk->abk", A, vol)
    return jnp.einsum("ck,abk->abc", A, vol)


class _Coarse(NamedTuple):
    """The coarse pass over all nb³ blocks of a frame."""

    mids: jax.Array  # (nb³, 3) world metres, mid of each block's voxel centres
    lo: jax.Array  # (nb³, C) bounds of each view's log factor over the block
    hi: jax.Array  # (nb³, C)
    out: jax.Array  # (m, m, m) the output of the blocks whose occupancy is known
    ids: jax.Array  # (slots,) the blocks to refine first, padded with block 0
    n_refine: jax.Array  # () int: how many of ``ids`` are real


def _coarse_pass(plan: BlockPlan, centre: jax.Array, bounds: Bounds, voxel_size: float,
                 log_skip: float, chunk_blocks: int) -> _Coarse:
    """Bounds every block; the known ones go to the output, the others are listed for refining."""
    nb = plan.nb
    mids = jnp.asarray(cube_offsets(plan.coarse_mid), jnp.float32) + centre  # (nb³, 3)
    lo, hi = bounds(mids, (BLOCK - 1) / 2 * voxel_size)
    flat = lo == hi
    known = flat.all(-1)
    occ_known = jnp.where(known, jnp.exp(jnp.where(flat, lo, 0.0).sum(-1)), 0.0)
    out = separable(jnp.asarray(plan.S, jnp.float32), occ_known.reshape(nb, nb, nb))
    refine = ~known & ~(hi.sum(-1) <= log_skip)  # NaN bounds refine
    n_slots = -(-(nb**3) // chunk_blocks) * chunk_blocks
    ids = jnp.nonzero(refine, size=n_slots, fill_value=0)[0]
    return _Coarse(mids, lo, hi, out, ids, refine.sum())


def _sample_pairs(mattes_flat: jax.Array, bases: jax.Array, cameras: cm.Camera, W: int,
                  mids_Nx3: jax.Array, pairs: jax.Array, vox_rel: jax.Array, chunk_pairs: int,
                  outside_log: float, eps: float) -> jax.Array:
    """Σ of log factors (N + 1, 64) over the (view, sub-block) ``pairs`` (C·N,) bool, view-major,
    per voxel of each of the N sub-blocks; row N collects the padding. ``bases`` (C,): where each
    view's matte starts in ``mattes_flat``."""
    K2 = chunk_pairs
    n_pairs = pairs.sum()
    pair_slots = -(-pairs.shape[0] // K2) * K2
    pid = jnp.nonzero(pairs, size=pair_slots, fill_value=0)[0]
    dump = mids_Nx3.shape[0]

    def pair_taps(j):
        p = lax.dynamic_slice(pid, (j * K2,), (K2,))
        view, sub = p // dump, p % dump
        X = mids_Nx3[sub][:, None, :] + vox_rel  # (K2, 64, 3)
        cam = jax.tree.map(lambda a: a[view], cameras)
        return sub, jax.vmap(view_taps)(cam, bases[view], X)

    def sample(j, carry):
        # Software-pipelined: the taps of chunk j were computed in the previous iteration, so
        # XLA holds them in the loop carry instead of fusing the projection into each of the
        # four gathers (which would run the projection four times per sample).
        acc, (sub, taps) = carry
        upcoming = pair_taps(j + 1)
        logs = blend_log(mattes_flat, taps, W, outside_log, eps)
        sub = jnp.where(j * K2 + jnp.arange(K2) < n_pairs, sub, dump)
        return acc.at[sub].add(logs), upcoming

    acc, _ = lax.fori_loop(
        0, -(-n_pairs // K2), sample,
        (jnp.zeros((dump + 1, vox_rel.shape[0]), jnp.float32), pair_taps(0)),
    )
    return acc


def _filter_blocks(plan: BlockPlan, blk: jax.Array, occ_KxBxBxB: jax.Array,
                   out_pad: jax.Array) -> jax.Array:
    """Adds K blocks' fine occupancies, down-sampled by their windows of A, to ``out_pad``
    (m + R)³."""
    nb, R = plan.nb, plan.R
    win = jnp.asarray(plan.win, jnp.float32)
    r0 = jnp.asarray(plan.r0, jnp.int32)
    b = jnp.stack([blk // (nb * nb), (blk // nb) % nb, blk % nb], axis=-1)  # (K1, 3)
    wx, wy, wz = win[b[:, 0]], win[b[:, 1]], win[b[:, 2]]
    t = jnp.einsum("kai,kijl->kajl", wx, occ_KxBxBxB)
    t = jnp.einsum("kbj,kajl->kabl", wy, t)
    t = jnp.einsum("kcl,kabl->kabc", wz, t)
    rows = r0[b][:, :, None] + jnp.arange(R)  # (K1, 3, R)
    return out_pad.at[
        rows[:, 0, :, None, None], rows[:, 1, None, :, None], rows[:, 2, None, None, :]
    ].add(t)


def _refine_chunk(i: jax.Array, out_pad: jax.Array, coarse: _Coarse, plan: BlockPlan,
                  bounds: Bounds, sample: Callable[[jax.Array, jax.Array], jax.Array],
                  voxel_size: float, log_skip: float, chunk_blocks: int) -> jax.Array:
    """Chunk ``i`` of the blocks to refine: their sub-blocks bounded, the pairs still unknown
    sampled (``sample(mids, pairs)``), the blocks' occupancies added to ``out_pad``."""
    K1 = chunk_blocks
    sub_rel = jnp.asarray(plan.sub_rel, jnp.float32)
    n_sub = sub_rel.shape[0]
    blk = lax.dynamic_slice(coarse.ids, (i * K1,), (K1,))
    ok = i * K1 + jnp.arange(K1) < coarse.n_refine
    mids = (coarse.mids[blk][:, None, :] + sub_rel).reshape(-1, 3)  # (K1·64, 3)
    lo2, hi2 = bounds(mids, (SUB - 1) / 2 * voxel_size)
    # Both bound the same factor: intersect, so a view flat over a block stays flat inside it.
    lo2 = jnp.maximum(lo2, jnp.repeat(coarse.lo[blk], n_sub, axis=0))
    hi2 = jnp.minimum(hi2, jnp.repeat(coarse.hi[blk], n_sub, axis=0))
    flat2 = lo2 == hi2
    log_known2 = jnp.where(flat2, lo2, 0.0).sum(-1)
    mixed2 = ~flat2.all(-1)
    drop2 = mixed2 & (hi2.sum(-1) <= log_skip)
    ok2 = jnp.repeat(ok, n_sub)
    # Pairs in view-major order: consecutive samples then read nearby pixels of one matte.
    pairs = (~flat2 & (~drop2 & ok2)[:, None]).T.reshape(-1)
    acc = sample(mids, pairs)
    occ = jnp.exp(log_known2[:, None] + acc[:-1])
    occ = jnp.where((drop2 | ~ok2)[:, None], 0.0, occ)
    per, s = BLOCK // SUB, SUB
    occ = occ.reshape(K1, per, per, per, s, s, s).transpose(0, 1, 4, 2, 5, 3, 6)
    occ = occ.reshape(K1, BLOCK, BLOCK, BLOCK)
    return _filter_blocks(plan, blk, occ, out_pad)


def sparse_frame(
    mattes_CxHxW: jax.Array,
    cameras: cm.Camera,
    centre: jax.Array,
    outside_log: jax.Array,
    plan: BlockPlan,
    *,
    voxel_size: float,
    eps: float,
    skip_below: float,
    chunk_blocks: int,
    chunk_pairs: int,
) -> jax.Array:
    """One frame's PVH (m, m, m) float32 (before clipping to [0, 1]), coarse to fine.

    ``mattes_CxHxW`` float32 in [0, 1], ``cameras`` stacked (C), ``centre`` (3,) metres;
    ``chunk_blocks`` blocks and ``chunk_pairs`` (sub-block, view) pairs are processed at a time.
    """
    C, H, W = mattes_CxHxW.shape
    m, R = plan.m, plan.R
    log_skip = math.log(skip_below)
    flat = mattes_CxHxW.reshape(-1)
    tables = flat_tables(mattes_CxHxW, eps)

    def bounds(mids_Bx3, half):
        return box_log_bounds(cameras, tables, mids_Bx3, half, outside_log, eps)

    vox_rel = jnp.asarray(plan.vox_rel, jnp.float32)
    bases = jnp.arange(C, dtype=jnp.int32) * (H * W)

    def sample(mids_Nx3, pairs):
        return _sample_pairs(flat, bases, cameras, W, mids_Nx3, pairs, vox_rel, chunk_pairs,
                             outside_log, eps)

    coarse = _coarse_pass(plan, centre, bounds, voxel_size, log_skip, chunk_blocks)

    def chunk(i, out_pad):
        return _refine_chunk(i, out_pad, coarse, plan, bounds, sample, voxel_size, log_skip,
                             chunk_blocks)

    n_chunks = -(-coarse.n_refine // chunk_blocks)
    out_pad = lax.fori_loop(0, n_chunks, chunk, jnp.zeros((m + R,) * 3, jnp.float32))
    return coarse.out + out_pad[:m, :m, :m]
