"""The probabilistic visual hull (PVH) of Trumble et al. (BMVC 2017) §3.1, jit-compiled and chunked.

Definition (the NumPy oracle ``tcjax/testing/pvh_numpy.py`` implements exactly this, plainly):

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

Fast path (``method="sparse"``, the default; ``tcjax.streams.pvh_sparse``) — exact up to one
documented
approximation: interval bounds of each view's log factor over 16³ blocks and 4³ sub-blocks, from
summed-area tables of the mattes' exact 0 and 1 regions, leave only the (sub-block, view) pairs
that are not constant to be sampled voxel by voxel. A (sub-)block certainly ``≤ skip_below``
(default 1e-6 = eps) is read as 0, so the output differs from the definition by at most
``skip_below`` plus float32 rounding (~1e-6). Memory is bounded whatever the scene.
``method="dense"`` evaluates every voxel (in x-slabs) and is the jit reference of the definition.

NaN in a matte propagates to the output where it is read (a NaN pixel never counts as flat).

XLA:CPU notes (jax 0.10), each timed on this code: reductions over a leading axis, tiny
(N, 3) @ (3, 3) dots, log-step scans and gathers whose index math is fused in were each several
to many times slower than the forms used here (unrolled sums, written-out products, loop-carried
taps). ``python -m benchmarks.pvh_bench`` times the PVH at the paper's scale.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from tcjax.geometry import cameras as cm
from tcjax.geometry.rotations import vertical_rotation
from tcjax.streams import pvh_sparse
from tcjax.streams.pvh_sampling import log_occupancy

EPS = 1e-6
OutsidePolicy = Literal["unknown", "empty"]
OUTSIDE_POLICIES = ("unknown", "empty")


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
# The per-voxel definition (steps 2–3; the sampling itself is tcjax.streams.pvh_sampling)
# ----------------------------------------------------------------------------------------------


def _outside_log(outside: str, eps: float) -> float:
    if outside not in OUTSIDE_POLICIES:
        raise ValueError(f"outside: expected one of {OUTSIDE_POLICIES}, got {outside!r}")
    return 0.0 if outside == "unknown" else math.log(eps)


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
    log_occ, _ = log_occupancy(mattes, cameras, X, _outside_log(outside, eps), eps)
    return jnp.exp(log_occ)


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
    def plan(self) -> pvh_sparse.BlockPlan:
        return _plan(self.n, self.voxel_size, self.out_size, self.sigma_out_voxels, self.truncate)


@functools.lru_cache(maxsize=16)
def _plan(n: int, voxel_size: float, m: int, sigma_out_voxels: float,
          truncate: float) -> pvh_sparse.BlockPlan:
    A = gaussian_downsample_matrix(n, voxel_size, m, sigma_out_voxels, truncate)
    return pvh_sparse.block_plan(A, voxel_size)


def _pvh_dense_frame(mattes, cameras, centre, outside_log, cfg: _Config) -> jax.Array:
    plan = cfg.plan
    n_pad = plan.A.shape[1]
    q = jnp.asarray((np.arange(n_pad) - (cfg.n - 1) / 2) * cfg.voxel_size, jnp.float32)
    slab = pvh_sparse.BLOCK // pvh_sparse.SUB
    A = jnp.asarray(plan.A, jnp.float32)
    yz = jnp.stack(jnp.meshgrid(q, q, indexing="ij"), axis=-1).reshape(-1, 2)

    def step(i, partial_mxn_pad):
        xs = lax.dynamic_slice(q, (i * slab,), (slab,))
        X = jnp.concatenate(
            [jnp.repeat(xs, yz.shape[0])[:, None], jnp.tile(yz, (slab, 1))], axis=1
        ) + centre
        log_occ, _ = log_occupancy(mattes, cameras, X, outside_log, cfg.eps)
        occ = jnp.exp(log_occ).reshape(slab, n_pad, n_pad)
        a = lax.dynamic_slice(A, (0, i * slab), (plan.m, slab))
        return partial_mxn_pad + jnp.einsum("ai,ijk->ajk", a, occ)

    partial = lax.fori_loop(0, n_pad // slab, step, jnp.zeros((plan.m, n_pad, n_pad), jnp.float32))
    partial = jnp.einsum("bj,ajk->abk", A, partial)
    return jnp.einsum("ck,abk->abc", A, partial)


def _pvh_sparse_frame(mattes, cameras, centre, outside_log, cfg: _Config) -> jax.Array:
    return pvh_sparse.sparse_frame(
        mattes, cameras, centre, outside_log, cfg.plan, voxel_size=cfg.voxel_size, eps=cfg.eps,
        skip_below=cfg.skip_below, chunk_blocks=cfg.chunk_blocks, chunk_pairs=cfg.chunk_pairs,
    )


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
            log_occ, seen = log_occupancy(m, small, Xc, outside_log, EPS)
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


def rotate_volume_about_vertical(volume_DxHxW: ArrayLike, theta: ArrayLike,
                                 shift_3: ArrayLike | None = None, *, scale: ArrayLike = 1.0,
                                 pivot_3: ArrayLike | None = None) -> jax.Array:
    """The volume of the world turned by ``theta`` radians about +y and scaled by ``scale``,
    both about the point ``pivot_3`` (voxels from the grid centre; default the centre), then
    moved by ``shift_3`` voxels (default none).

    Axes are world x, y, z (``volume[i, j, k]``) with cubic voxels. With ``A = scale · R``,
    ``R = rotations.vertical_rotation(theta)``, ``c`` the grid centre, ``o = c + pivot`` and
    ``s`` the shift, output voxel p takes the input, trilinearly, at ``A⁻¹ (p − o − s) + o``;
    what comes from outside the grid is 0. A point ``X`` of the scene appears at
    ``A (X − o) + o + s``: move joints with the same A, pivot and s for augmentation. One
    resampling does all three, so a scale and a shift cost nothing more than the turn.
    """
    vol = jnp.asarray(volume_DxHxW)
    if vol.ndim != 3:
        raise ValueError(f"volume_DxHxW: expected 3 dimensions, got shape {vol.shape}")
    if not jnp.issubdtype(vol.dtype, jnp.floating):
        vol = vol.astype(jnp.float32)
    theta = jnp.asarray(theta, dtype=vol.dtype)
    if theta.shape != ():
        raise ValueError(f"theta: expected a scalar, got shape {theta.shape}")
    scale = jnp.asarray(scale, dtype=vol.dtype)
    if scale.shape != ():
        raise ValueError(f"scale: expected a scalar, got shape {scale.shape}")
    shift = jnp.zeros(3, vol.dtype) if shift_3 is None else jnp.asarray(shift_3, vol.dtype)
    if shift.shape != (3,):
        raise ValueError(f"shift_3: expected shape (3,), got {shift.shape}")
    pivot = jnp.zeros(3, vol.dtype) if pivot_3 is None else jnp.asarray(pivot_3, vol.dtype)
    if pivot.shape != (3,):
        raise ValueError(f"pivot_3: expected shape (3,), got {pivot.shape}")
    R = vertical_rotation(theta).astype(vol.dtype)
    o = (jnp.asarray(vol.shape, vol.dtype) - 1) / 2 + pivot
    idx = jnp.stack(jnp.meshgrid(*[jnp.arange(s, dtype=vol.dtype) for s in vol.shape],
                                 indexing="ij"), axis=-1)
    src = (idx - o - shift) @ R / scale + o  # row-vector form of A⁻¹ (p − o − s), R⁻¹ = Rᵀ
    coords = [src[..., a] for a in range(3)]
    return jax.scipy.ndimage.map_coordinates(vol, coords, order=1, mode="constant", cval=0.0)


def principal_heading(volume_BxDxHxW: jax.Array, voxel_m_B: jax.Array,
                      band_m: tuple[float, float] = (-0.25, 0.4)) -> jax.Array:
    """The turn ``theta_B`` (radians, in (−π/2, π/2]) about the vertical that brings each
    volume's principal horizontal axis onto world x: the axis of largest spread, in x and z,
    of the occupancy of the voxels between heights ``band_m`` (metres above the volume centre).

    Axes are world x, y, z as in :func:`rotate_volume_about_vertical`, whose turn by
    ``theta_B`` does it. The band's default, 0.85-1.5 m above a floor 1.1 m below the centre,
    holds a standing adult's torso (and the arms beside it), whose widest horizontal axis is
    the lateral one, so after the turn the performer faces ±z. Heading is told only modulo π:
    front and back look alike to second moments. The turn follows the volume: the volume
    turned by α needs a turn α smaller (mod π), up to the resampling. An empty band gives 0.
    """
    if volume_BxDxHxW.ndim != 4:
        raise ValueError(f"volume_BxDxHxW: expected shape (B, D, H, W), got {volume_BxDxHxW.shape}")
    b, d, h, w = volume_BxDxHxW.shape
    if voxel_m_B.shape != (b,):
        raise ValueError(f"voxel_m_B: expected shape ({b},), got {voxel_m_B.shape}")
    lo, hi = (float(v) for v in band_m)
    if not lo < hi:
        raise ValueError(f"band_m: expected (low, high) metres with low < high, got {band_m}")
    vol = lax.stop_gradient(volume_BxDxHxW.astype(jnp.float32))
    centred = [jnp.arange(n, dtype=jnp.float32) - (n - 1) / 2 for n in (d, h, w)]
    y_BxH_m = centred[1][None, :] * voxel_m_B[:, None].astype(jnp.float32)
    in_band = ((y_BxH_m >= lo) & (y_BxH_m <= hi)).astype(jnp.float32)
    weight = vol * in_band[:, None, :, None]
    # Moments of the band seen from above: sum over heights, then over x and z.
    plan_BxDxW = weight.sum(axis=2)
    x, z = centred[0][None, :, None], centred[2][None, None, :]
    mass = plan_BxDxW.sum(axis=(1, 2)) + 1e-6

    def mean(f):
        return (plan_BxDxW * f).sum(axis=(1, 2)) / mass

    mx, mz = mean(x), mean(z)
    dx, dz = x - mx[:, None, None], z - mz[:, None, None]
    sxx, szz, sxz = mean(dx * dx), mean(dz * dz), mean(dx * dz)
    return 0.5 * jnp.arctan2(2.0 * sxz, sxx - szz)


def rotate_about_vertical(
    volume_BxDxHxW: jax.Array, targets_BxJx3: jax.Array, theta_B: jax.Array, *,
    shift_Bx3_m: jax.Array | None = None, voxel_m_B: jax.Array | None = None,
    scale_B: jax.Array | None = None, floor_y_m_B: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Turns each volume and its targets together by ``theta`` radians about the vertical (+y),
    scales both by ``scale_B`` (default 1) about the point of the floor below the volume centre,
    then moves both by ``shift_Bx3_m`` metres.

    ``voxel_m_B``, each volume's voxel edge in metres, converts metres to voxels: give it with a
    shift or a scale. ``floor_y_m_B`` is the floor's height relative to the volume centre
    (metres; −1.1 for a centre 1.1 m above the floor), required with a scale: a performer made
    taller or shorter about the floor still stands on it, as a taller or shorter performer
    would. The turn is about the vertical through the centre, which passes through that point.
    Targets are relative to the centre, so they take the same turn, scale and shift.
    """
    if volume_BxDxHxW.ndim != 4:
        raise ValueError(f"volume_BxDxHxW: expected shape (B, D, H, W), got {volume_BxDxHxW.shape}")
    b = volume_BxDxHxW.shape[0]
    if targets_BxJx3.ndim != 3 or targets_BxJx3.shape[0] != b or targets_BxJx3.shape[2] != 3:
        raise ValueError(f"targets_BxJx3: expected shape ({b}, J, 3), got {targets_BxJx3.shape}")
    if theta_B.shape != (b,):
        raise ValueError(f"theta_B: expected shape ({b},), got {theta_B.shape}")
    if (shift_Bx3_m is not None or scale_B is not None) and voxel_m_B is None:
        raise ValueError("voxel_m_B: give it with shift_Bx3_m or scale_B (it converts their "
                         "metres to voxels)")
    if (scale_B is None) != (floor_y_m_B is None):
        raise ValueError("scale_B, floor_y_m_B: give both (a scale and the floor it is about) "
                         "or neither")
    dtype = volume_BxDxHxW.dtype
    if shift_Bx3_m is None:
        shift_Bx3_m = jnp.zeros((b, 3), dtype)
    if scale_B is None:
        scale_B, floor_y_m_B = jnp.ones((b,), dtype), jnp.zeros((b,), dtype)
    if voxel_m_B is None:
        voxel_m_B = jnp.ones((b,), dtype)
    for name, value, shape in (("shift_Bx3_m", shift_Bx3_m, (b, 3)), ("voxel_m_B", voxel_m_B, (b,)),
                               ("scale_B", scale_B, (b,)), ("floor_y_m_B", floor_y_m_B, (b,))):
        if value.shape != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {value.shape}")
    pivot_Bx3_m = jnp.zeros((b, 3), dtype).at[:, 1].set(floor_y_m_B)
    volume = jax.vmap(rotate_volume_about_vertical)(
        volume_BxDxHxW, theta_B, shift_Bx3_m / voxel_m_B[:, None], scale=scale_B,
        pivot_3=pivot_Bx3_m / voxel_m_B[:, None])
    A_Bx3x3 = vertical_rotation(theta_B) * scale_B[:, None, None]
    moved = jnp.einsum("bij,bkj->bki", A_Bx3x3, targets_BxJx3 - pivot_Bx3_m[:, None, :])
    return volume, moved + pivot_Bx3_m[:, None, :] + shift_Bx3_m[:, None, :]
