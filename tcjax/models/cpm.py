"""A Convolutional Pose Machine (Wei et al., CVPR 2016), Tri-CPM's per-view 2-D joint detector.

Crops ``(B, S, S, 3)`` in [0, 1] → every stage's belief maps ``(B, T, S/s, S/s, J+1)``, stride
``s = 2^len(trunk_features)``; channel J is the background. Wei et al. Fig. 2, 368² input:

* Stage 1, image → beliefs: conv 9×9/128, pool, 9×9/128, pool, 9×9/128, pool (368 → 46),
  5×5/32, then 9×9/512, 1×1/512, 1×1/(J+1).
* Stages t ≥ 2: image features x' from a second net of the same shape, 9×9/128 + pool ×3,
  5×5/32, computed once and shared by every later stage (Fig. 2, "x'"; the released Caffe
  model, as we read it, gives stages ≥ 3 their own 5×5/32 on stage 2's pooled trunk instead).
  Each stage concatenates x', the previous stage's beliefs and the centre map, then
  11×11/128 ×3, 1×1/128, 1×1/(J+1), with its own weights.
* ReLU after every convolution but the belief layers; 'SAME' padding (k // 2 each side, as
  Caffe's); max-pools 3×3 stride 2 (Caffe's ceil mode: 368 → 184 → 92 → 46, = 'SAME' here).
  Inputs are shifted to [−½, ½], as Wei et al.'s ``x/256 − 0.5``.
* The centre map: a Gaussian (σ = 21 px) at the crop's centre, sampled at the cells' centres
  (Wei et al. average-pool a 368² map, nearly the same), telling a stage which person to follow.
  Our crops are cut around the one performer, so it is a constant channel: a fixed prior
  that the body sits mid-crop. ``PAPER_SIZE`` includes it; ``DEMO_SIZE`` does not.

``PAPER_SIZE`` is this, 6 stages (31.4 M parameters at J = 21). ``DEMO_SIZE``, to train on a
CPU with 64² crops (0.44 M parameters at J = 21): 3 stages, stride 4 (two conv + pool pairs:
16² maps, 4 px per cell), widths 32 (image nets, later stages) and 64 (stage 1's head) rather
than 128 and 512, 5×5 kernels in the image nets and stage 1 rather than 9×9, two 7×7 convs per
later stage rather than three 11×11, 2×2 pools, no centre map. Two 7×7 layers on 16² maps
already span 52 of the crop's 64 pixels before x''s own field, so a later stage still sees the
whole crop, as Wei et al. design theirs to. Trained on synthetic 64² crops (3 joints, each a
disc in its own colour; batch 8, Adam 1e-3, σ = ``DEMO_SIGMA_PX``), its last stage's decoded
joints go from 31.8 to 0.38 px mean error in 300 steps.

Pools: ``pool_window=2`` is a reshape and a max (:func:`max_pool_2x2`); 3 is ``nnx.max_pool``'s
reduce_window, whose gradient XLA's CPU backend computes through a select-and-scatter, several
times slower than the reshape's, so ``DEMO_SIZE`` pools 2×2. A ``DEMO_SIZE`` training step at
batch 32 on 64² crops is 9.5 GFLOP forward, 27 with the backward pass; ``PAPER_SIZE`` needs
333 GFLOP forward per 368² crop, 981 with the backward pass (XLA's cost analysis): a GPU's job.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from flax import nnx

from tcjax.models._checks import check_float
from tcjax.streams import heatmaps

# Wei et al. Fig. 2 at 368² crops (σ of the centre map: their code's 21 px).
PAPER_SIZE = dict(
    num_stages=6, trunk_features=(128, 128, 128), trunk_kernels=(9, 9, 9),
    image_features=32, image_kernel=5,
    stage1_features=(512, 512), stage1_kernels=(9, 1),
    stage_features=(128, 128, 128, 128), stage_kernels=(11, 11, 11, 1),
    pool_window=3, centre_sigma_px=21.0)
PAPER_CROP_SIZE = 368
PAPER_SIGMA_PX = 7.0  # the label Gaussians' σ in Wei et al.'s code, crop pixels

# Small enough to train in the CPU demo's budget on 64² crops; see the module docstring.
DEMO_SIZE = dict(
    num_stages=3, trunk_features=(32, 32), trunk_kernels=(5, 5),
    image_features=32, image_kernel=5,
    stage1_features=(64, 64), stage1_kernels=(5, 1),
    stage_features=(32, 32, 32), stage_kernels=(7, 7, 1),
    pool_window=2, centre_sigma_px=None)
DEMO_CROP_SIZE = 64
DEMO_SIGMA_PX = 3.0


def sizes() -> dict[str, dict]:
    """The named kwarg sets for :class:`CPM` (copies): ``{"paper": ..., "demo": ...}``."""
    return {"paper": dict(PAPER_SIZE), "demo": dict(DEMO_SIZE)}


def max_pool_2x2(x_BxHxWxC: jax.Array) -> jax.Array:
    """2×2 max-pool, stride 2 ('VALID'; the CPM's maps have even edges), as a reshape and max.

    Ties share the gradient (reduce_window's goes to one); after a ReLU they are windows of
    zeros, whose gradient the ReLU stops either way.
    """
    b, h, w, c = x_BxHxWxC.shape
    x = x_BxHxWxC[:, :h // 2 * 2, :w // 2 * 2]
    return x.reshape(b, h // 2, 2, w // 2, 2, c).max(axis=(2, 4))


def max_pool_3x3(x_BxHxWxC: jax.Array) -> jax.Array:
    """3×3 max-pool, stride 2, Wei et al.'s: n → n/2 on even edges, as Caffe's ceil mode and
    'SAME' both give (they part on odd edges, which the CPM never pools)."""
    return nnx.max_pool(x_BxHxWxC, (3, 3), strides=(2, 2), padding="SAME")


_POOLS = {2: max_pool_2x2, 3: max_pool_3x3}

_RELU_INIT = nnx.initializers.he_normal()      # He et al. 2015: keeps the variance through ReLUs
_BELIEF_INIT = nnx.initializers.lecun_normal()  # the linear belief layers


def _conv(c_in: int, c_out: int, k: int, init, rngs: nnx.Rngs) -> nnx.Conv:
    if k % 2 != 1:
        raise ValueError(f"kernel sizes: expected odd edges (centred 'SAME' padding), got {k}")
    return nnx.Conv(c_in, c_out, (k, k), padding=((k // 2, k // 2),) * 2, kernel_init=init,
                    rngs=rngs)


class _ImageNet(nnx.Module):
    """Conv k×k + ReLU + pool per trunk layer, then a k×k + ReLU reduction: image → features."""

    def __init__(self, trunk_features, trunk_kernels, image_features, image_kernel, pool,
                 rngs: nnx.Rngs):
        widths = (3, *trunk_features)
        self.trunk = nnx.List([
            _conv(c_in, c_out, k, _RELU_INIT, rngs)
            for c_in, c_out, k in zip(widths[:-1], widths[1:], trunk_kernels, strict=True)])
        self.reduce = _conv(widths[-1], image_features, image_kernel, _RELU_INIT, rngs)
        self.pool = pool

    def __call__(self, x_BxSxSx3: jax.Array) -> jax.Array:
        h = x_BxSxSx3
        for conv in self.trunk:
            h = self.pool(jax.nn.relu(conv(h)))
        return jax.nn.relu(self.reduce(h))


class _Head(nnx.Module):
    """Conv + ReLU layers, then a linear 1×1 to the J+1 belief maps."""

    def __init__(self, in_features, features, kernels, num_maps, rngs: nnx.Rngs):
        widths = (in_features, *features)
        self.convs = nnx.List([
            _conv(c_in, c_out, k, _RELU_INIT, rngs)
            for c_in, c_out, k in zip(widths[:-1], widths[1:], kernels, strict=True)])
        self.beliefs = _conv(widths[-1], num_maps, 1, _BELIEF_INIT, rngs)

    def __call__(self, h: jax.Array) -> jax.Array:
        for conv in self.convs:
            h = jax.nn.relu(conv(h))
        return self.beliefs(h)


class CPM(nnx.Module):
    """Wei et al.'s Convolutional Pose Machine: crops_BxSxSx3 → beliefs_BxTxHxWxK (module doc).

    Args:
      num_joints: J; the maps are J joints and a background, K = J + 1.
      num_stages: T ≥ 1 (6 in the paper).
      trunk_features, trunk_kernels: width and odd kernel edge of each conv + pool layer of the
        two image nets; their number n sets the stride, 2ⁿ (paper: 128, 9 ×3; stride 8).
      image_features, image_kernel: the image nets' last conv (paper 32, 5).
      stage1_features, stage1_kernels: stage 1's convs before its belief layer (paper
        512, 512 with 9, 1).
      stage_features, stage_kernels: each later stage's convs before its belief layer (paper
        128 ×4 with 11, 11, 11, 1).
      pool_window: 3 (Wei et al.'s 3×3 stride 2) or 2 (2×2 stride 2, faster on CPU).
      centre_sigma_px: σ in crop pixels of the centre map given to stages ≥ 2 (paper 21), or
        None for none.
      rngs: parameter initialisation (``params`` stream).
    """

    def __init__(self, num_joints: int, *, num_stages: int = 6,
                 trunk_features: Sequence[int] = (128, 128, 128),
                 trunk_kernels: Sequence[int] = (9, 9, 9),
                 image_features: int = 32, image_kernel: int = 5,
                 stage1_features: Sequence[int] = (512, 512),
                 stage1_kernels: Sequence[int] = (9, 1),
                 stage_features: Sequence[int] = (128, 128, 128, 128),
                 stage_kernels: Sequence[int] = (11, 11, 11, 1),
                 pool_window: int = 3, centre_sigma_px: float | None = 21.0,
                 rngs: nnx.Rngs):
        if num_joints < 1:
            raise ValueError(f"num_joints: expected at least 1, got {num_joints}")
        if num_stages < 1:
            raise ValueError(f"num_stages: expected at least 1, got {num_stages}")
        if len(trunk_features) < 1:
            raise ValueError("trunk_features: expected at least one conv + pool layer")
        for name, feats, kernels in (("trunk", trunk_features, trunk_kernels),
                                     ("stage1", stage1_features, stage1_kernels),
                                     ("stage", stage_features, stage_kernels)):
            if len(feats) != len(kernels):
                raise ValueError(f"{name}_kernels: expected {len(feats)} edges (one per "
                                 f"{name}_features), got {tuple(kernels)}")
        if pool_window not in _POOLS:
            raise ValueError(f"pool_window: expected one of {tuple(_POOLS)}, got {pool_window}")
        self.num_joints = num_joints
        self.num_stages = num_stages
        self.stride = 2 ** len(trunk_features)
        self.centre_sigma_px = centre_sigma_px
        num_maps = num_joints + 1
        pool = _POOLS[pool_window]
        image_net = (tuple(trunk_features), tuple(trunk_kernels), image_features, image_kernel,
                     pool)
        self.image1 = _ImageNet(*image_net, rngs=rngs)
        self.head1 = _Head(image_features, stage1_features, stage1_kernels, num_maps, rngs)
        if num_stages > 1:
            self.image2 = _ImageNet(*image_net, rngs=rngs)
        stage_in = image_features + num_maps + (centre_sigma_px is not None)
        self.stages = nnx.List([
            _Head(stage_in, stage_features, stage_kernels, num_maps, rngs)
            for _ in range(num_stages - 1)])

    def __call__(self, crops_BxSxSx3: jax.Array) -> jax.Array:
        """Belief maps of every stage, ``(B, T, S/stride, S/stride, J+1)``, stage 1 first.

        Args:
          crops_BxSxSx3: float RGB in [0, 1]; S (either edge) a multiple of ``stride``.
        """
        x = crops_BxSxSx3
        if x.ndim != 4 or x.shape[-1] != 3 or x.shape[1] % self.stride or x.shape[2] % self.stride:
            raise ValueError(f"crops_BxSxSx3: expected shape (B, S, S, 3) with S a multiple of "
                             f"{self.stride}, got {x.shape}")
        check_float("crops_BxSxSx3", x)
        x = x - 0.5
        beliefs = [self.head1(self.image1(x))]
        if self.num_stages > 1:
            shared = self.image2(x)  # x', once for every later stage
            centre = [] if self.centre_sigma_px is None else [self._centre_map(x.shape)]
            for stage in self.stages:
                # Caffe's concat_stage order (x', beliefs, centre), so its kernels would port.
                beliefs.append(stage(jnp.concatenate([shared, beliefs[-1], *centre], axis=-1)))
        return jnp.stack(beliefs, axis=1)

    def _centre_map(self, crops_shape: tuple[int, ...]) -> jax.Array:
        """The centre map at the maps' resolution, ``(B, H, W, 1)``; a constant XLA folds."""
        b, s_h, s_w, _ = crops_shape
        h, w = s_h // self.stride, s_w // self.stride
        centre_1x1x2 = jnp.array([[[(s_w - 1) / 2, (s_h - 1) / 2]]], jnp.float32)
        centre_1xHxWx1 = heatmaps.gaussian_maps(centre_1x1x2, (h, w), self.stride,
                                                self.centre_sigma_px)
        return jnp.broadcast_to(centre_1xHxWx1, (b, h, w, 1))
