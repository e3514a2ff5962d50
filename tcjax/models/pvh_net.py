"""The PVH 3-D ConvNet (the paper's §3.2.1, Table 1): a 30³ occupancy volume → 3·J coordinates.

Table 1, with the paper's widths: Conv1 5³/64 stride 2, Conv2 3³/96, Conv3 3³/96, MP1 2³ stride 2,
Conv4 3³/96, MP2 2³ stride 2, FC1 1024, FC2 1024, FC3 3·J; ReLU after every layer but the last;
50 % dropout after both max-pools. Layer for layer as the PyTorch peer in
benchmarks/torch_peer.py: convolutions pad k // 2 on both sides (so Conv1 maps 30 → 15
and the 3³ layers keep their size, as 'SAME' would; for the stride-2 5³ layer this samples the
windows PyTorch samples, where 'SAME' would pad 1 before and 2 after), pools are 'VALID'
(15 → 7 → 3), and the flattened 3·3·3·96 = 2592 features feed FC1. The flatten order is
D, H, W, C (channels last) where PyTorch's is C, D, H, W; parameter counts are identical.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
from flax import nnx

from tcjax.models._checks import check_float
from tcjax.models.conv3d import CONV_IMPLS, conv_general_dilated_fn

# How the kernels of the ReLU layers (every convolution, FC1, FC2) start; FC3, linear, always
# starts LeCun-normal (variance-preserving for a linear map). Biases start at zero.
KERNEL_INITS = {
    "lecun_normal": nnx.initializers.lecun_normal,  # flax's default
    "he_normal": nnx.initializers.he_normal,        # He et al. 2015, for ReLU
}

# Table 1: (kernel edge, stride) of the four convolutions; max-pools follow the 3rd and 4th.
_CONV_GEOMETRY = ((5, 2), (3, 1), (3, 1), (3, 1))
_POOL_AFTER = (2, 3)


def _features_after_convs(volume_size: int) -> int:
    """Edge of the volume after Conv1 (stride 2, pad 2) and the two 2³ 'VALID' pools."""
    edge = (volume_size - 1) // 2 + 1
    return edge // 2 // 2


def max_pool_2x2x2(x_BxDxHxWxC: jax.Array) -> jax.Array:
    """2³ max-pool, stride 2, 'VALID' (odd edges drop their last voxel, as PyTorch's floor).

    A reshape and a max rather than nnx.max_pool's reduce_window, whose gradient XLA's CPU
    backend computes through index gathers, several times slower. Where a window holds equal
    maxima the gradient is shared among them (reduce_window's goes to one); after a ReLU such
    ties are windows of zeros, whose gradient the ReLU stops either way.
    """
    b, *spatial, c = x_BxDxHxWxC.shape
    half = [s // 2 for s in spatial]
    x = x_BxDxHxWxC[:, :2 * half[0], :2 * half[1], :2 * half[2]]
    return x.reshape(b, half[0], 2, half[1], 2, half[2], 2, c).max(axis=(2, 4, 6))


class PVHNet(nnx.Module):
    """The paper's 3-D ConvNet, volume_BxDxDxDx1 → joints_BxJx3.

    Args:
      num_joints: J (26 in the paper; the skeleton's joint count here).
      volume_size: D, the input volume's edge in voxels (30 in the paper).
      conv_features: filters of Conv1..Conv4 (64, 96, 96, 96 in the paper).
      fc_features: widths of FC1, FC2 (1024, 1024 in the paper); FC3 has 3·J.
      dropout_rate: dropped fraction after each max-pool (0.5 in the paper).
      kernel_init: a key of ``KERNEL_INITS``, how the ReLU layers' kernels start (the paper does
        not say): ``"lecun_normal"`` (flax's default; variance halves through each ReLU) or
        ``"he_normal"`` (keeps it).
      conv_impl: how the convolutions are computed, numerically the same function:
        ``"xla"`` (the default: lax.conv_general_dilated, cuDNN on a GPU), ``"winograd"``
        (3³ layers by Winograd F(4³, 3³), Conv1 as im2col + GEMM: the fastest on CPU, see
        benchmarks/convnet_bench.py) or ``"gemm"`` (every layer as im2col + GEMM).
      rngs: parameter initialisation.
    """

    def __init__(self, num_joints: int = 26, *, volume_size: int = 30,
                 conv_features: Sequence[int] = (64, 96, 96, 96),
                 fc_features: Sequence[int] = (1024, 1024), dropout_rate: float = 0.5,
                 kernel_init: str = "lecun_normal", conv_impl: str = "xla", rngs: nnx.Rngs):
        if len(conv_features) != len(_CONV_GEOMETRY):
            raise ValueError(f"conv_features: expected {len(_CONV_GEOMETRY)} widths, "
                             f"got {tuple(conv_features)}")
        if len(fc_features) != 2:
            raise ValueError(f"fc_features: expected 2 widths, got {tuple(fc_features)}")
        edge = _features_after_convs(volume_size)
        if edge < 1:
            raise ValueError(f"volume_size: expected at least 7 voxels, got {volume_size}")
        if kernel_init not in KERNEL_INITS:
            raise ValueError(f"kernel_init: expected one of {tuple(KERNEL_INITS)}, "
                             f"got {kernel_init!r}")
        if conv_impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl: expected one of {CONV_IMPLS}, got {conv_impl!r}")
        self.num_joints = num_joints
        self.volume_size = volume_size
        conv_fn = conv_general_dilated_fn(conv_impl)
        relu_init = KERNEL_INITS[kernel_init]()
        widths = (1, *conv_features)
        self.convs = nnx.List([
            nnx.Conv(c_in, c_out, (k, k, k), strides=s, padding=((k // 2, k // 2),) * 3,
                     conv_general_dilated=conv_fn, kernel_init=relu_init, rngs=rngs)
            for (k, s), c_in, c_out in zip(_CONV_GEOMETRY, widths[:-1], widths[1:], strict=True)])
        # No rngs kept: the dropout keys come with each call, so the model holds no RNG state.
        self.dropouts = nnx.List([nnx.Dropout(dropout_rate) for _ in _POOL_AFTER])
        fc_widths = (edge ** 3 * conv_features[-1], *fc_features, 3 * num_joints)
        inits = [relu_init] * (len(fc_widths) - 2) + [nnx.initializers.lecun_normal()]
        self.fcs = nnx.List([
            nnx.Linear(f_in, f_out, kernel_init=init, rngs=rngs)
            for f_in, f_out, init in zip(fc_widths[:-1], fc_widths[1:], inits, strict=True)])

    def __call__(self, volume_BxDxDxDx1: jax.Array, *,
                 rngs: nnx.Rngs | None = None) -> jax.Array:
        """Joints_BxJx3 (the targets' units) from float occupancy volumes, channels last.

        Dropout is on exactly when ``rngs`` (with a ``dropout`` stream) is given: pass
        ``nnx.Rngs(dropout=key)`` to train, nothing to evaluate deterministically.
        """
        d = self.volume_size
        if volume_BxDxDxDx1.ndim != 5 or volume_BxDxDxDx1.shape[1:] != (d, d, d, 1):
            raise ValueError(f"volume_BxDxDxDx1: expected shape (B, {d}, {d}, {d}, 1), "
                             f"got {volume_BxDxDxDx1.shape}")
        check_float("volume_BxDxDxDx1", volume_BxDxDxDx1)
        h = volume_BxDxDxDx1
        dropouts = iter(self.dropouts)
        for i, conv in enumerate(self.convs):
            h = jax.nn.relu(conv(h))
            if i in _POOL_AFTER:
                h = max_pool_2x2x2(h)
                h = next(dropouts)(h, deterministic=rngs is None, rngs=rngs)
        h = h.reshape(h.shape[0], -1)
        for fc in self.fcs[:-1]:
            h = jax.nn.relu(fc(h))
        return self.fcs[-1](h).reshape(h.shape[0], self.num_joints, 3)
